"""Table I: completion time on SCoPP's 13-robot survey map, coverage mode.

The cells are `data/scopp_baseline_cells.json` of the shared folder: 2 m
cells, 13 robots of equal skill all at the start point, 4 m/s, FoV 2 m. The
robots fly (every cell is traversable); only the survey cells carry prior 0.5
and must be seen. Each trial is a whole mission from `simulate_batch` in
coverage mode with a perfect sensor (one look makes a cell certain, as in
coverage path planning) and its own key; completion time is the moment the
last survey cell is seen (no return leg, SCoPP's measure).

Beside it: the paper's Table I (196.53 +- 14.53 s SCoPP, 180.22 +- 21.23 s
KC-TSS, on the paper's own simulator) and SCoPP's public code on these very
cells, about 143 +- 12 s (mean of 20 runs measured by this project).

The paper's planner (`PlannerConfig(routing="paper")`, pinned) gives the
rows that reproduce the paper; the same trials (scenario, keys, mission)
run again with `routing="minmax"`, the routing core's split and order of
the same waypoints, for the rows beside them.
"""
from __future__ import annotations

import json
import time

import jax
import numpy as np

from kctss_jax import data as shipped_data
from kctss_jax import viz
from kctss_jax.planner import plan_batch
from kctss_jax.mission import simulate_batch
from kctss_jax.scenario import from_grid, stack
from kctss_jax.studies import common
from kctss_jax.types import MissionConfig, PlannerConfig, Scenario

NAME = "table1"
PAPER_SCOPP_S = (196.53, 14.53)
PAPER_KCTSS_S = (180.22, 21.23)
SCOPP_MEASURED_S = (143.0, 12.0)


def load_scenario(path: str | None = None, *, crop: int | None = None,
                  robots: int | None = None) -> Scenario:
  """SCoPP's survey cells as a scenario (13 robots at the start point).

  Args:
    path: the cells JSON; default `data/scopp_baseline_cells.json` of the
      shared folder.
    crop: keep only the crop x crop cells nearest the start point (tests).
    robots: team size instead of the file's (tests).

  Returns:
    A `Scenario`: free everywhere, prior 0.5 on the survey cells, 0 elsewhere.
  """
  path = path or shipped_data.path("scopp/scopp_baseline_cells.json")
  with open(path) as f:
    data = json.load(f)
  grid = np.array([list(row) for row in data["grid"]])
  survey = grid == "."
  n = int(robots or data["robots"])
  start = np.asarray(data["start_xy_m"], float)
  cell = float(data["cell_size_m"])
  if crop is not None:
    r0 = int(np.clip(start[1] // cell - crop // 2, 0, max(survey.shape[0] - crop, 0)))
    c0 = int(np.clip(start[0] // cell - crop // 2, 0, max(survey.shape[1] - crop, 0)))
    survey = survey[r0:r0 + crop, c0:c0 + crop]
    start = start - np.array([c0, r0]) * cell
  xy = np.repeat(start[None], n, axis=0)
  return from_grid(np.ones(survey.shape, bool), xy,
                   np.full(n, float(data["speed_mps"])),
                   np.full(n, float(data["fov_m"])),
                   cell_size=float(data["cell_size_m"]),
                   prior=np.where(survey, 0.5, 0.0))


def mission_config(quick: bool = False, routing: str = "paper") -> MissionConfig:
  """Coverage mission with a perfect sensor; re-plans when half the team is done.

  Args:
    quick: the tests' shorter time limit.
    routing: `PlannerConfig.routing` of every plan and re-plan.
  """
  return MissionConfig(mode="coverage", dt_s=0.5, p_detect=1.0,
                       max_time_s=200.0 if quick else 600.0,
                       replan_share=0.5, replan_check_s=1.0,
                       planner=PlannerConfig(routing=routing))


def _figure(s, runs, config, survey_cells):
  """Per routing the best trial's first plan, then every trial's coverage
  curve, one colour per routing.

  Args:
    s: the scenario.
    runs: routing -> dict(plan=Plan, result=MissionResult, mean=, std=).
    config: the mission settings (for the time step).
    survey_cells: cells of prior > 0.
  """
  fig, axes = common.new_figure(len(runs) + 1, 1, size=(5.5, 5.0))
  all_cells = int(np.asarray(s.free).sum())
  t_max = PAPER_SCOPP_S[0] * 1.1
  ax = axes[0, len(runs)]
  for col, (routing, run_) in enumerate(runs.items()):
    result, plan = run_["result"], run_["plan"]
    times = np.asarray(result.completion_time_s, np.float64)
    complete = np.asarray(result.complete)
    makespan = np.asarray(plan.makespan_s, np.float64)
    best = int(np.argmin(np.where(complete, times, np.inf)))
    viz.plot_plan(s, jax.tree_util.tree_map(lambda x, b=best: x[b], plan),
                  ax=axes[0, col],
                  title=(f"{common.routing_label(routing)}: first plan of trial "
                         f"{best}\n(makespan {makespan[best]:.1f} s)"))
    t = (np.arange(result.coverage_curve.shape[1]) + 1) * config.dt_s
    # The mission's curve counts every map cell; cells off the survey are
    # certain from the start (prior 0). Rescale to the survey cells.
    for i in range(len(times)):
      curve = np.asarray(result.coverage_curve[i], np.float64) * all_cells
      ax.plot(t, (curve - (all_cells - survey_cells)) / survey_cells, lw=1,
              alpha=0.6, color=f"C{col}",
              label=(f"{common.routing_label(routing)}: {run_['mean']:.1f} +- "
                     f"{run_['std']:.1f} s") if i == 0 else None)
    t_max = max(t_max, float(np.nanmax(times)) * 1.1)
  for label, value, style in (("SCoPP measured", SCOPP_MEASURED_S[0], "--"),
                              ("paper KC-TSS", PAPER_KCTSS_S[0], ":"),
                              ("paper SCoPP", PAPER_SCOPP_S[0], "-.")):
    ax.axvline(value, color="k", ls=style, lw=1, label=f"{label} {value:.0f} s")
  ax.set_xlim(0, t_max)
  ax.set_xlabel("time (s)")
  ax.set_ylabel("share of survey cells seen")
  ax.set_title(f"coverage, {len(times)} trials per routing")
  ax.legend(loc="lower right", fontsize=7)
  return fig


def run(out_dir: str = "results", *, quick: bool = False,
        routings=common.ROUTINGS) -> dict:
  """Runs the study and writes table1.md, table1.csv, table1.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/table1/.
    quick: 2 trials, 3 robots on the 16 x 16 cells nearest the start (tests).
    routings: `PlannerConfig.routing` values, each on the same trials and
      keys; "paper" gives the rows that reproduce the paper.

  Returns:
    Summary dict: per routing (under "routings") the completion times per
    trial, mean, std, completion flags, planned makespans and run times;
    the paper routing's also at the top level; the reference figures.
  """
  t_start = time.perf_counter()
  routings = common.check_routings(routings)
  trials = 2 if quick else 10
  s = load_scenario(crop=16, robots=3) if quick else load_scenario()
  batch = stack([s] * trials)
  keys = jax.random.split(jax.random.key(2024), trials)
  survey_cells = int(np.sum(np.asarray(s.prior) > 0))
  runs, parts = {}, {}
  for routing in routings:
    config = mission_config(quick, routing)
    plan_s, plan = common.timed(plan_batch, batch, keys, config.planner)
    sim_s, result = common.timed(simulate_batch, batch, keys, config)
    times = np.asarray(result.completion_time_s, np.float64)
    complete = np.asarray(result.complete)
    makespan = np.asarray(plan.makespan_s, np.float64)
    mean, std = common.mean_std(times[complete])
    plan_mean, plan_std = common.mean_std(makespan)
    runs[routing] = dict(plan=plan, result=result, mean=mean, std=std)
    parts[routing] = dict(
        routing=routing, completion_time_s=times, complete=complete, mean_s=mean,
        std_s=std, planned_makespan_s=makespan, planned_mean_s=plan_mean,
        planned_std_s=plan_std, replans=np.asarray(result.replans),
        mission_waf=np.asarray(result.waf),
        below_scopp_measured=bool(np.isfinite(mean) and mean < SCOPP_MEASURED_S[0]),
        plan_s=plan_s, simulate_s=sim_s)

  rows = [
      ("Guastella's (paper's Table I)", "3591.8 +- 0.00", "-", "paper"),
      ("SCoPP (paper's Table I)", common.pm(*PAPER_SCOPP_S, 2), "-", "paper"),
      ("KC-TSS (paper's Table I)", common.pm(*PAPER_KCTSS_S, 2), "-", "paper"),
      ("SCoPP public code on these cells (20 runs)",
       common.pm(*SCOPP_MEASURED_S, 0), "-", "measured by this project"),
  ]
  for routing, part in parts.items():
    label = common.routing_label(routing)
    rows.append((f"kctss_jax ({label}), mission simulation",
                 common.pm(part["mean_s"], part["std_s"], 2),
                 f"{int(part['complete'].sum())}/{trials}", "this run"))
  for routing, part in parts.items():
    label = common.routing_label(routing)
    rows.append((f"kctss_jax ({label}), planned makespan (first plan)",
                 common.pm(part["planned_mean_s"], part["planned_std_s"], 2), "-",
                 "this run"))
  notes = (
      f"{survey_cells} survey cells of 2 m, 13 robots at the start point, 4 m/s, "
      f"FoV 2 m, {trials} trials (one key each), coverage mode, perfect sensor, "
      "re-planning when half the team has finished, 0.5 s steps. Completion "
      "time = the last survey cell seen. Paper routing: the paper's planner "
      "(`PlannerConfig(routing=\"paper\")`); minmax routing: the same trials, "
      "keys and mission with `routing=\"minmax\"` (plans and re-plans). " + " ".join(
          f"{common.routing_label(r).capitalize()}: mean {p['mean_s']:.2f} s is "
          f"{'below' if p['below_scopp_measured'] else 'not below'} SCoPP's measured "
          f"{SCOPP_MEASURED_S[0]:.0f} s ({p['mean_s'] / SCOPP_MEASURED_S[0]:.2f}x); "
          f"mission simulation {p['simulate_s']:.1f} s for the batch (compilation "
          "included)." for r, p in parts.items()))
  csv_rows = [(routing, i, p["completion_time_s"][i], bool(p["complete"][i]),
               p["planned_makespan_s"][i], int(p["replans"][i]),
               float(p["mission_waf"][i]))
              for routing, p in parts.items() for i in range(trials)]

  fig = _figure(s, runs, mission_config(quick), survey_cells)

  top = parts.get("paper", {})
  summary = dict(
      title="Table I: completion time on SCoPP's 13-robot map (coverage mode)",
      study=NAME, quick=quick, trials=trials, survey_cells=survey_cells,
      **{k: v for k, v in top.items() if k != "routing"},
      routings=parts, scopp_measured_s=SCOPP_MEASURED_S,
      paper_kctss_s=PAPER_KCTSS_S, paper_scopp_s=PAPER_SCOPP_S,
      run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("method", "completion time (s)", "complete", "source"),
      md_rows=rows,
      csv_header=("routing", "trial", "completion_time_s", "complete",
                  "planned_makespan_s", "replans", "mission_waf"),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
