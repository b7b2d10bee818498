"""Benchmark of `plan_batch` at scale, against a Python loop calling `plan`.

Default: 256 scenarios x 50 heterogeneous agents x 200x200 grids with
rectangular obstacles, unit FoV 5 cells. Prints compile time (first call minus
a warm call), warm run time (median of repeats), time per scenario, peak
resident memory, the per-stage split, and the ratio against `plan` called per
scenario in a Python loop on the first `--loop` scenarios (warm, same process).

  python experiments/bench_plan.py [--batch 256 --agents 50 --size 200]
      [--routing paper|minmax|both]

The first call's programs (compiled by XLA, read from the compilation cache,
stored programs traced or loaded) are counted in ``first_call_compiled``.

``--routing both`` benchmarks ``PlannerConfig(routing="paper")`` and
``"minmax"`` in the same process, on the same scenarios: both first calls,
then the warm runs alternated (paper, minmax, paper, minmax, ...), so a
machine whose speed drifts slows both alike. It reports the ratio of their
median warm run times, the ratio within each alternated pair, the same for
the process's CPU time, and the ratio of their makespans.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import resource
import statistics
import time

import jax
import numpy as np

import common_args
import compile_count
import kctss_jax
from kctss_jax import planner, stages
from kctss_jax.tracing import count_traces
from kctss_jax.types import PlannerConfig


def make_scenario(rng, size, num_agents, unit_fov_cells):
  """200x200-style map with size // 10 rectangles; speeds 0.5-2 m/s; FoVs
  unit, unit + 2, ..., 2 * unit cells, agent 0 the unit (smallest) one."""
  return kctss_jax.random_scenario(
      rng, height=size, width=size, num_agents=num_agents,
      num_obstacles=size // 10, max_obstacle_side=size // 10,
      fov_cells=np.arange(unit_fov_cells, 2 * unit_fov_cells + 2, 2),
      unit_fov="first")


def timed(fn, *args, **kwargs):
  t0 = time.perf_counter()
  out = fn(*args, **kwargs)
  jax.block_until_ready(out)
  return time.perf_counter() - t0, out


def stage_split(batch, key, config, tsp_workers):
  """Seconds per stage of one warm call."""
  names = ["coverage", "allocate", "route", "select"]
  orig = {n: getattr(stages, n) for n in names}
  spent = {n: 0.0 for n in names}
  def wrap(n):
    def inner(*a, **k):
      dt, out = timed(orig[n], *a, **k)
      spent[n] += dt
      return out
    return inner
  for n in names:
    setattr(stages, n, wrap(n))
  try:
    kctss_jax.plan_batch(batch, key, config, tsp_workers=tsp_workers)
  finally:
    for n in names:
      setattr(stages, n, orig[n])
  labels = dict(coverage="coverage", allocate="allocate", route="tsp",
                select="select")
  return {labels[n]: round(v, 3) for n, v in spent.items()}


def first_call(plan_batch, batch, key, config):
  """The first call of one config: its time, plan, traces and programs."""
  with count_traces() as traces, compile_count.counting() as compiled:
    first, plan = timed(plan_batch, batch, key, config)
  return dict(first=first, plan=plan, traces=dict(traces), compiled=compiled,
              runs=[], cpu=[])


def warm_run(plan_batch, batch, key, config, state, i, repeats):
  """One warm run of one config, appended to ``state``'s wall and CPU times."""
  c0 = time.process_time()
  dt, state["plan"] = timed(plan_batch, batch, key, config)
  state["runs"].append(dt)
  state["cpu"].append(time.process_time() - c0)
  print(f"  {config.routing}: warm run {i + 1}/{repeats}: {dt:.2f} s "
        f"(CPU {state['cpu'][-1]:.2f} s)", flush=True)


def finish(args, scenarios, batch, key, config, workers, state):
  """Stage split and the `plan` loop of one config after its warm runs."""
  run = statistics.median(state["runs"])
  split = stage_split(batch, key, config, workers)
  keys = kctss_jax.planner.batch_keys(key, args.batch)
  loop_n = min(args.loop, args.batch)
  for i in range(loop_n):  # warm-up: compiles every bucket these need
    kctss_jax.plan(scenarios[i], keys[i], config)
  t0 = time.perf_counter()
  for i in range(loop_n):
    jax.block_until_ready(kctss_jax.plan(scenarios[i], keys[i], config))
  loop_per = (time.perf_counter() - t0) / max(loop_n, 1)
  plan = state["plan"]
  return dict(
      routing=config.routing, compile_s=state["first"] - run,
      first_call_s=state["first"], run_s=run, runs_s=state["runs"],
      cpu_s=statistics.median(state["cpu"]), cpus_s=state["cpu"],
      per_scenario_s=run / args.batch,
      loop_per_scenario_s=loop_per if loop_n else None,
      speedup_vs_loop=loop_per / (run / args.batch) if loop_n else None,
      stage_s=split, traces=state["traces"],
      first_call_compiled=state["compiled"],
      waypoints_mean=float(np.asarray(plan.waypoint_mask).sum(1).mean()),
      makespan_s_mean=float(np.mean(plan.makespan_s)),
      waf_mean=float(np.mean(plan.waf)))


def bench(args, scenarios, batch, configs, workers):
  """First calls of every config, then their warm runs alternated, then the
  stage split and the `plan` loop of each."""
  key = jax.random.key(args.seed)
  plan_batch = functools.partial(kctss_jax.plan_batch, tsp_workers=workers)
  states = [first_call(plan_batch, batch, key, c) for c in configs]
  for i in range(args.repeats):
    for config, state in zip(configs, states):
      warm_run(plan_batch, batch, key, config, state, i, args.repeats)
  return [finish(args, scenarios, batch, key, c, workers, s)
          for c, s in zip(configs, states)]


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  common_args.workload(parser, batch=256, agents=50, size=200)
  parser.add_argument("--unit-fov", type=int, default=5)
  common_args.runs(parser, repeats=3)
  parser.add_argument("--loop", type=int, default=8,
                      help="scenarios planned one by one with plan() for the ratio")
  parser.add_argument("--tsp-threads", type=int, default=None,
                      help="threads running the TSP buckets (default: the planner's)")
  parser.add_argument("--routing", choices=("paper", "minmax", "both"),
                      default=PlannerConfig().routing,
                      help="PlannerConfig.routing (default: the planner's)")
  common_args.output(parser, "results/bench_plan.json")
  args = parser.parse_args()

  workers = (planner.default_tsp_workers() if args.tsp_threads is None
             else args.tsp_threads)
  rng = np.random.default_rng(args.seed)
  scenarios = [make_scenario(rng, args.size, args.agents, args.unit_fov)
               for _ in range(args.batch)]
  batch = kctss_jax.stack(scenarios)
  routings = ("paper", "minmax") if args.routing == "both" else (args.routing,)
  results = bench(args, scenarios, batch,
                  [PlannerConfig(routing=r) for r in routings], workers)
  peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
  result = dict(batch=args.batch, agents=args.agents, size=args.size,
                unit_fov_cells=args.unit_fov, peak_rss_gb=peak_gb,
                cpu_count=os.cpu_count(), tsp_threads=workers,
                load_average=os.getloadavg()[0], **results[0])
  if len(results) == 2:
    paper, minmax = results
    result["minmax"] = minmax
    result["minmax_over_paper_run"] = minmax["run_s"] / paper["run_s"]
    result["minmax_over_paper_run_pairs"] = [
        m / p for p, m in zip(paper["runs_s"], minmax["runs_s"])]
    result["minmax_over_paper_cpu"] = minmax["cpu_s"] / paper["cpu_s"]
    result["minmax_over_paper_makespan"] = (minmax["makespan_s_mean"]
                                            / paper["makespan_s_mean"])
  print(json.dumps(result, indent=1))
  os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
  with open(args.out, "w") as f:
    json.dump(result, f, indent=1)


if __name__ == "__main__":
  main()
