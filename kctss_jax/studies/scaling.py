"""Planning time against the number of agents and the map size.

Two sweeps of random heterogeneous scenarios (`waf.scenarios`' generator):
team sizes at a fixed 80x80 map, and map sides at a fixed team of 10, plus
the paper's three settings (3 agents / 40x40, 10 / 80x80, 50 / 200x200). For
each setting, one batch of B scenarios planned in one `plan_batch` call and
the first scenario of it planned alone (a batch of one). Every call runs once
to compile, then `repeats` times warm; the tables give the warm medians, and
the compile time (first call minus the warm median) apart. The planner is
the paper's (`PlannerConfig(routing="paper")`, pinned).
"""
from __future__ import annotations

import os
import time

import jax
import numpy as np

from kctss_jax.planner import plan_batch
from kctss_jax.scenario import stack
from kctss_jax.studies import common
from kctss_jax.studies.waf import scenarios
from kctss_jax.types import PlannerConfig

NAME = "scaling"
AGENT_SWEEP = (3, 10, 30, 100)
AGENT_SWEEP_SIDE = 80
SIDE_SWEEP = (40, 80, 200)
SIDE_SWEEP_AGENTS = 10
PAPER_SETTINGS = ((3, 40), (10, 80), (50, 200))


def measure(num_agents: int, side: int, batch_size: int, repeats: int, seed: int = 0):
  """Times `plan_batch` on a batch and on its first scenario alone.

  Returns:
    Dict: batch_s (warm median), per_scenario_s, alone_s (warm median),
    compile_batch_s, compile_alone_s, waypoints (mean), makespan (mean).
  """
  group = scenarios(num_agents, side, batch_size, seed)
  batch = stack(group)
  one = stack(group[:1])
  keys = jax.random.split(jax.random.key(seed), batch_size)
  config = PlannerConfig(routing="paper")

  def times(b, k):
    first, plan = common.timed(plan_batch, b, k, config)
    warm = [common.timed(plan_batch, b, k, config)[0] for _ in range(repeats)]
    return first, common.median(warm), plan

  first_b, warm_b, plan = times(batch, keys)
  first_1, warm_1, _ = times(one, keys[:1])
  return dict(agents=num_agents, side=side, batch=batch_size, batch_s=warm_b,
              per_scenario_s=warm_b / batch_size, alone_s=warm_1,
              speedup=warm_1 * batch_size / warm_b,
              compile_batch_s=max(first_b - warm_b, 0.0),
              compile_alone_s=max(first_1 - warm_1, 0.0),
              waypoints=float(np.asarray(plan.waypoint_mask).sum(axis=1).mean()),
              makespan_s=float(np.asarray(plan.makespan_s).mean()))


def run(out_dir: str = "results", *, quick: bool = False, batch_size: int | None = None,
        repeats: int | None = None) -> dict:
  """Runs both sweeps and writes scaling.md, scaling.csv, scaling.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/scaling/.
    quick: two tiny settings, batch 2, one warm repeat (for tests).
    batch_size: scenarios per batch (default 8).
    repeats: warm calls per measurement (default 1).

  Returns:
    Summary dict with one entry per setting.
  """
  t_start = time.perf_counter()
  b = batch_size or (2 if quick else 8)
  reps = repeats or 1
  if quick:
    settings = [("agents", 3, 24), ("agents", 5, 24), ("side", 3, 32)]
  else:
    settings = ([("agents", k, AGENT_SWEEP_SIDE) for k in AGENT_SWEEP] +
                [("side", SIDE_SWEEP_AGENTS, s) for s in SIDE_SWEEP] +
                [("paper", k, s) for k, s in PAPER_SETTINGS])
  done, results = {}, []
  for sweep, k, side in settings:
    if (k, side) not in done:
      done[(k, side)] = measure(k, side, b, reps, seed=k * 1000 + side)
    results.append(dict(done[(k, side)], sweep=sweep))
  md_rows = [(r["sweep"], r["agents"], f"{r['side']}x{r['side']}", f"{r['waypoints']:.0f}",
              common.fmt(r["batch_s"], 2), common.fmt(r["per_scenario_s"], 3),
              common.fmt(r["alone_s"], 3), common.fmt(r["speedup"], 1),
              common.fmt(r["compile_batch_s"], 1), common.fmt(r["compile_alone_s"], 1))
             for r in results]
  keys = ("sweep", "agents", "side", "batch", "waypoints", "batch_s", "per_scenario_s",
          "alone_s", "speedup", "compile_batch_s", "compile_alone_s", "makespan_s")
  csv_rows = [tuple(r[k] for k in keys) for r in results]
  fig, axes = common.new_figure(2, 1, size=(5.0, 4.0))
  for ax, sweep, xkey, xlabel in ((axes[0, 0], "agents", "agents", "number of agents"),
                                  (axes[0, 1], "side", "side", "map side (cells)")):
    rs = [r for r in results if r["sweep"] == sweep]
    x = [r[xkey] for r in rs]
    ax.plot(x, [r["per_scenario_s"] for r in rs], "o-", label=f"per scenario in a batch of {b}")
    ax.plot(x, [r["alone_s"] for r in rs], "s--", label="one scenario alone")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("planning time (s, warm)")
    ax.set_yscale("log")
    fixed = (f"{rs[0]['side']}x{rs[0]['side']} map" if sweep == "agents"
             else f"{rs[0]['agents']} agents") if rs else ""
    ax.set_title(f"planning time, {fixed}")
    ax.legend(fontsize=8)
  notes = (
      f"Batches of {b} random heterogeneous scenarios (speeds 0.5-2 m/s, FoV 3/5/7 "
      "cells, rectangular obstacles, 1 m cells); warm medians of "
      f"{reps} calls after a compiling call. 'alone' plans the batch's first "
      "scenario as a batch of one; speed-up = alone x B / batch. Compile = first "
      "call minus the warm median (the TSP programs are shared between batch "
      "sizes, so the alone call compiles less). 2-core CPU shared with other jobs "
      f"(load average {os.getloadavg()[0]:.1f} at the end of the run): times are "
      "noisy and slower than on an idle machine; the ratios within one run are "
      "the figures to read.")
  summary = dict(title="Planning time against agents and map size", study=NAME, quick=quick,
                 batch_size=b, repeats=reps, results=results,
                 load_average=os.getloadavg(),
                 run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("sweep", "agents", "map", "waypoints", f"batch of {b} (s)",
                 "per scenario (s)", "alone (s)", "speed-up", "compile batch (s)",
                 "compile alone (s)"),
      md_rows=md_rows, csv_header=keys, csv_rows=csv_rows, summary=summary,
      notes=notes, figure=fig)
