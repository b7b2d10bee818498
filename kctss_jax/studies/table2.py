"""Table II: search time and WAF without and with coverage competency.

Three maps stand in for the paper's Gazebo worlds (built here, see
`build_map`): an apartment (10 x 20 m, 2 robots), a home outdoor area
(40 x 50 m, 3 robots) and a disaster town (100 x 100 m with buildings,
4 robots, target prior from a Gaussian mixture near the buildings). On each
map two heterogeneous teams: one whose robots differ only in speed, one whose
robots differ only in FoV. Each trial draws random start cells and a target
from the prior; the same trial (starts, target, keys) runs once without
coverage competency (eta = 1) and once with it, so the two columns are paired.
The mission runs in search mode until the target is detected.

The rows that reproduce the paper pin its planner
(`PlannerConfig(routing="paper")`); the same trials run again with
`routing="minmax"` (the routing core's split and order of the same
waypoints, in plans and re-plans) for the rows beside them. A run may use
only the first trials of each team (`trials`): they are the same scenarios,
targets and keys as those trials of the full run, so its rows pair with the
full run's. The paper routing's trials can be read back from an earlier
run's CSV (`paper_from`) instead of run again; the run then plans those
trials with the paper's planner and refuses the CSV unless every planned
makespan and WAF matches it.
"""
from __future__ import annotations

import csv
import math
import os
import time

import jax
import numpy as np

from kctss_jax import viz
from kctss_jax.belief import gmm_prior
from kctss_jax.mission import simulate_batch
from kctss_jax.planner import plan_batch
from kctss_jax.scenario import from_grid, largest_region, random_starts, stack
from kctss_jax.studies import common
from kctss_jax.types import MissionConfig, PlannerConfig

NAME = "table2"
# The paper's Table II: (w/o CC time mean, std, WAF, w CC time mean, std, WAF).
PAPER = {
    "apartment": (124.8, 13.2, 0.23, 83.8, 22.4, 0.07),
    "home_outdoor": (72.8, 8.5, 0.31, 58.1, 12.4, 0.12),
    "disaster_town": (252.2, 21.2, 0.37, 189.8, 29.6, 0.18),
}
LABELS = {"apartment": "Apartment (2)", "home_outdoor": "Home Outdoor (3)",
          "disaster_town": "Disaster town (4)"}
MAP_NAMES = ("apartment", "home_outdoor", "disaster_town")
# Trials drawn per map and team (quick: 2); a run of fewer uses the first.
DRAWN_TRIALS = 10
TEAMS = ("speed", "fov")
# Per map: cell size (m), team size, speeds of the speed team (m/s, FoV equal
# to the smallest), FoV sides in cells of the FoV team (speed 1 m/s),
# mission time limit (s).
SETUP = {
    "apartment": dict(cell=0.5, agents=2, speeds=(0.5, 1.5), fov_cells=(3, 7),
                      base_speed=1.0, max_time=900.0),
    "home_outdoor": dict(cell=1.0, agents=3, speeds=(0.5, 1.0, 2.0),
                         fov_cells=(3, 5, 7), base_speed=1.0, max_time=1500.0),
    "disaster_town": dict(cell=2.0, agents=4, speeds=(0.5, 1.0, 1.5, 2.0),
                          fov_cells=(3, 3, 5, 7), base_speed=1.5, max_time=2400.0),
}


def _rect(free, x0, y0, x1, y1, cell, value=False):
  """Sets the cells whose centres lie in [x0, x1) x [y0, y1) metres."""
  c0, c1 = int(round(x0 / cell)), int(round(x1 / cell))
  r0, r1 = int(round(y0 / cell)), int(round(y1 / cell))
  free[r0:r1, c0:c1] = value


def build_map(name: str) -> tuple[np.ndarray, float, np.ndarray | None, list]:
  """One of the three stand-in maps.

  Apartment, 10 x 20 m at 0.5 m cells: three rooms split by interior walls
  (0.5 m thick) with 1 m doors, a bathroom corner and furniture blocks (bed,
  sofa, table, kitchen counter).
  Home outdoor, 40 x 50 m at 1 m cells: a 14 x 10 m house with an attached
  garage, a fenced garden with a gate, a shed, trees and a parked car.
  Disaster town, 100 x 100 m at 2 m cells: nine buildings (8-16 m sides,
  one per block of a 3 x 3 street grid) and four rubble piles (4 x 6 m)
  partly blocking the streets; the target prior is a Gaussian mixture with
  one component beside each building, on its side facing the town centre
  (an injured person is more likely near a building than in the open),
  scaled to 0.5 at its peak over a floor of 0.05.

  Args:
    name: "apartment", "home_outdoor" or "disaster_town".

  Returns:
    (free (H, W) bool, cell size in metres, prior (H, W) or None for 0.5
    everywhere, list of building rectangles (x0, y0, x1, y1) in metres).
  """
  if name == "apartment":
    cell = 0.5
    free = np.ones((20, 40), bool)                 # 10 m (y) x 20 m (x)
    _rect(free, 7.0, 0.0, 7.5, 10.0, cell)          # wall between living room and bedroom
    _rect(free, 7.0, 4.5, 7.5, 5.5, cell, True)     # door
    _rect(free, 14.0, 0.0, 14.5, 10.0, cell)        # wall to the kitchen / bath side
    _rect(free, 14.0, 7.0, 14.5, 8.0, cell, True)   # door
    _rect(free, 14.5, 4.0, 20.0, 4.5, cell)         # bathroom wall
    _rect(free, 17.0, 4.0, 18.0, 4.5, cell, True)   # bathroom door
    for box in ((0.5, 0.5, 3.0, 2.0), (3.5, 7.5, 6.0, 9.0), (9.0, 1.0, 11.0, 3.0),
                (10.0, 7.0, 12.5, 9.5), (15.0, 8.5, 19.0, 9.5), (18.5, 0.5, 19.5, 2.0)):
      _rect(free, *box, cell)
    return free & largest_region(free), cell, None, []
  if name == "home_outdoor":
    cell = 1.0
    free = np.ones((40, 50), bool)                 # 40 m (y) x 50 m (x)
    _rect(free, 18.0, 14.0, 32.0, 24.0, cell)       # house
    _rect(free, 32.0, 16.0, 38.0, 22.0, cell)       # garage
    _rect(free, 5.0, 30.0, 45.0, 31.0, cell)        # garden fence
    _rect(free, 23.0, 30.0, 26.0, 31.0, cell, True)  # gate
    _rect(free, 40.0, 33.0, 44.0, 37.0, cell)       # shed
    for x, y in ((6, 6), (10, 20), (44, 8), (12, 35), (32, 35), (4, 26)):
      _rect(free, x, y, x + 2, y + 2, cell)         # trees
    _rect(free, 40.0, 6.0, 42.0, 11.0, cell)        # parked car
    return free & largest_region(free), cell, None, []
  if name == "disaster_town":
    cell = 2.0
    free = np.ones((50, 50), bool)                 # 100 m x 100 m
    rng = np.random.default_rng(7)
    buildings = []
    for bx in (8.0, 40.0, 72.0):
      for by in (8.0, 40.0, 72.0):
        w, h = rng.uniform(8.0, 16.0, 2)
        x0, y0 = bx + rng.uniform(0, 18 - w), by + rng.uniform(0, 18 - h)
        buildings.append((x0, y0, x0 + w, y0 + h))
        _rect(free, x0, y0, x0 + w, y0 + h, cell)
    for x, y in ((30.0, 20.0), (60.0, 64.0), (20.0, 62.0), (86.0, 34.0)):
      _rect(free, x, y, x + 4.0, y + 6.0, cell)     # rubble
    free &= largest_region(free)
    means, covs = [], []
    for x0, y0, x1, y1 in buildings:
      # one component beside each building, on the side facing the street
      # crossing nearest the map centre
      cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
      side = np.array([50.0 - cx, 50.0 - cy])
      side = side / (np.linalg.norm(side) + 1e-9)
      half = 0.5 * np.array([x1 - x0, y1 - y0])
      means.append([cx + side[0] * (half[0] + 3.0), cy + side[1] * (half[1] + 3.0)])
      covs.append(np.diag([(half[0] + 3.0) ** 2, (half[1] + 3.0) ** 2]) * 0.5)
    prior = gmm_prior(free, cell, np.asarray(means), np.asarray(covs), peak=0.5,
                      floor=0.05)
    return free, cell, np.asarray(prior), buildings
  raise ValueError(f"name: unknown map {name!r}; expected one of {MAP_NAMES}")


def team(name: str, kind: str) -> tuple[np.ndarray, np.ndarray]:
  """(speed_mps (K,), fov_m (K,)) of a map's team of the given kind ("speed"/"fov")."""
  setup = SETUP[name]
  k, cell = setup["agents"], setup["cell"]
  if kind == "speed":
    return (np.asarray(setup["speeds"], float),
            np.full(k, min(setup["fov_cells"]) * cell))
  if kind == "fov":
    return (np.full(k, setup["base_speed"]),
            np.asarray(setup["fov_cells"], float) * cell)
  raise ValueError(f"kind: expected 'speed' or 'fov', got {kind!r}")


def scenarios(name: str, trials: int, seed: int = 0):
  """Trials of one map: both team kinds, random starts, the targets drawn here.

  Returns:
    (list of 2 * trials scenarios, speed team first; (2 * trials, 2) target
    positions in metres drawn from the prior on reachable cells; the map's
    free grid, cell size and buildings).
  """
  free, cell, prior, buildings = build_map(name)
  rng = np.random.default_rng(seed)
  p = np.where(free, 0.5 if prior is None else prior, 0.0)
  flat = (p / p.sum()).ravel()
  out, targets = [], []
  for kind in ("speed", "fov"):
    speed, fov = team(name, kind)
    for _ in range(trials):
      xy = random_starts(rng, free, len(speed), cell, min_gap_cells=2)
      out.append(from_grid(free, xy, speed, fov, cell_size=cell, prior=prior))
      idx = rng.choice(flat.size, p=flat)
      targets.append(((idx % free.shape[1] + 0.5) * cell, (idx // free.shape[1] + 0.5) * cell))
  return out, np.asarray(targets), (free, cell, buildings)


def _paired(a, b):
  """Mean and standard error of the paired differences b - a."""
  d = np.asarray(b, float) - np.asarray(a, float)
  return float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d))) if len(d) > 1 else float("nan")


def _verdict(kind, d_time, se_time, d_waf, se_waf, planned_ratio):
  """Does competency lower time and WAF; where it does not, why."""
  lower_t = d_time < 0
  lower_w = d_waf < 0
  sig = lambda d, se: math.isfinite(se) and abs(d) > 2 * se
  words = [f"time {'lower' if lower_t else 'not lower'}"
           f"{'' if sig(d_time, se_time) else ' (within noise)'}",
           f"WAF {'lower' if lower_w else 'not lower'}"
           f"{'' if sig(d_waf, se_waf) else ' (within noise)'}"]
  why = ""
  if not lower_t or not lower_w:
    if kind == "fov":
      why = ("waypoints are tiles of the unit (smallest) FoV and each robot "
             "visits every waypoint it is given, so a wider FoV does not clear "
             "waypoints faster; competency hands the wide-FoV robot more "
             f"waypoints at the same speed (planned makespan x{planned_ratio:.2f})")
    else:
      why = ("the search stops at the detection: the target's place, not the "
             "team's balance, decides most trials"
             if not sig(d_time, se_time) else
             f"planned makespan x{planned_ratio:.2f} with competency")
  return "; ".join(words) + (f": {why}" if why else "")


def _mission_config(names, quick, use_competency, routing):
  return MissionConfig(
      mode="search", dt_s=0.5, p_detect=0.9,
      max_time_s=300.0 if quick else max(SETUP[n]["max_time"] for n in names),
      replan_share=0.5, replan_check_s=2.0, replan_batch="pow2",
      planner=PlannerConfig(use_competency=use_competency, routing=routing))


def _missions(batch, keys, targets, names, quick, routing):
  """Plans and searches once without and once with competency.

  Returns:
    (per use_competency the times, found flags, WAFs, planned WAFs and
    makespans and the plan; per call the planner and mission seconds).
  """
  out, timings = {}, {}
  for cc in (False, True):
    config = _mission_config(names, quick, cc, routing)
    plan_s, plan = common.timed(plan_batch, batch, keys, config.planner)
    sim_s, res = common.timed(simulate_batch, batch, keys, config,
                              targets_xy=targets)
    out[cc] = dict(time=np.asarray(res.completion_time_s, float),
                   found=np.asarray(res.found, float), waf=np.asarray(res.waf, float),
                   plan_waf=np.asarray(plan.waf, float),
                   makespan=np.asarray(plan.makespan_s, float), plan=plan)
    timings[f"use_competency={cc}"] = dict(plan_s=plan_s, simulate_s=sim_s)
  return out, timings


def read_csv_trials(path: str, routing: str, index: dict) -> dict:
  """One routing's trials from an earlier run's table2.csv.

  Args:
    path: the CSV (columns of this study's CSV; without a "routing" column
      every row is the paper routing's, as before the column existed).
    routing: the routing whose rows to read.
    index: (map, team, trial) -> position in the run's scenario list.

  Returns:
    Per use_competency dict of (len(index),) arrays (time, found, waf,
    plan_waf, makespan), NaN where the CSV has no row.

  Raises:
    ValueError: a row whose target differs from this run's draw, or no rows.
  """
  n = len(index)
  out = {cc: {k: np.full(n, np.nan) for k in ("time", "found", "waf", "plan_waf",
                                              "makespan", "target_x", "target_y")}
         for cc in (False, True)}
  count = 0
  with open(path) as f:
    for row in csv.DictReader(f):
      if row.get("routing", "paper") != routing:
        continue
      key = (row["map"], row["team"], int(row["trial"]))
      if key not in index:
        continue
      i, cc = index[key], row["use_competency"] == "True"
      for name, col in (("time", "search_time_s"), ("waf", "mission_waf"),
                        ("plan_waf", "planned_waf"), ("makespan", "planned_makespan_s"),
                        ("target_x", "target_x_m"), ("target_y", "target_y_m")):
        out[cc][name][i] = float(row[col]) if row[col] else np.nan
      out[cc]["found"][i] = float(row["found"] == "True")
      count += 1
  if not count:
    raise ValueError(f"paper_from: no {routing!r} rows in {path!r}")
  return out


def _check_against(batch, keys, names, quick, routing, stored, idx):
  """Plans the trials `idx` and compares with the stored planned values.

  Returns:
    (per use_competency the plan, the largest absolute difference of the
    planned makespans (s) and WAFs).

  Raises:
    ValueError: when a planned value differs from the stored one.
  """
  plans, worst = {}, 0.0
  for cc in (False, True):
    config = _mission_config(names, quick, cc, routing)
    plan = plan_batch(batch, keys, config.planner)
    got = np.stack([np.asarray(plan.makespan_s, float), np.asarray(plan.waf, float)])
    want = np.stack([stored[cc]["makespan"][idx], stored[cc]["plan_waf"][idx]])
    diff = float(np.max(np.abs(got - want)))
    if not np.allclose(got, want, rtol=1e-6, atol=1e-6):
      raise ValueError(
          f"paper_from: the {routing} planner no longer reproduces the stored "
          f"plans (use_competency={cc}, largest difference {diff:.3g})")
    worst = max(worst, diff)
    plans[cc] = plan
  return plans, worst


def _panels(axes, col, name, plans, results, where, trials, scenario, target, map_info):
  """Column `col`: the first FoV-team trial's plan with competency per
  routing, and the search time without against with competency per trial.

  Args:
    plans: routing -> Plan (with competency) of that trial.
    results: routing -> per use_competency arrays over the scenarios.
    where: (team, trial) -> scenario position of this map.
  """
  h, w = np.shape(map_info[0])
  for row, (routing, plan) in enumerate(plans.items()):
    viz.plot_plan(scenario, plan, ax=axes[row, col],
                  title=f"{LABELS[name]}, FoV team, with CC,\n{common.routing_label(routing)}")
    axes[row, col].plot(*target, "rx", ms=10, mew=2)
    axes[row, col].set_xlim(0, w * map_info[1])
    axes[row, col].set_ylim(h * map_info[1], 0)
  ax = axes[len(plans), col]
  lim = 0.0
  for n, (routing, res) in enumerate(results.items()):
    for kind, marker in (("speed", "o"), ("fov", "s")):
      sl = [where[(kind, j)] for j in range(trials)]
      a, b = res[False]["time"][sl], res[True]["time"][sl]
      ok = np.isfinite(a) & np.isfinite(b)
      ax.scatter(a[ok], b[ok], marker=marker, color=f"C{n}",
                 label=f"{kind} team, {routing}")
      if ok.any():
        lim = max(lim, float(np.max(a[ok])), float(np.max(b[ok])))
  lim = lim * 1.05 or 1.0
  ax.plot([0, lim], [0, lim], "k:", lw=1)
  ax.set_xlabel("search time w/o CC (s)")
  ax.set_ylabel("search time with CC (s)")
  ax.legend(fontsize=7)


def _notes(trials):
  """The study's notes: the setting and how to read the table."""
  notes = (
      f"{trials} paired trials per row (same starts, target and keys without "
      "and with competency); search mode, p_detect 0.9, no false alarms, 0.5 s "
      "steps, re-planning when half the team has finished (checked every 2 s). Time: mean +- std "
      "of the search time (the time limit where the target was not found); WAF: "
      "mean of the WAF of the swept areas at the end of the mission. The verdict "
      "compares the paired means; 'within noise' marks a paired difference "
      "smaller than twice its standard error.\n\nThe maps (built in "
      "`kctss_jax/studies/table2.py`, `build_map`): " + " ".join(
          line.strip() for line in build_map.__doc__.split("Args:")[0].strip()
          .split("\n", 1)[1].splitlines() if line.strip()))
  return notes


def _row(name, kind, routing, source, res, sl, ntrials):
  """One table row (Markdown cells, summary dict) over the scenarios `sl`."""
  a, b = res[False], res[True]
  ta, tb = a["time"][sl], b["time"][sl]
  d_t, se_t = _paired(ta, tb)
  d_w, se_w = _paired(a["waf"][sl], b["waf"][sl])
  ratio = float(b["makespan"][sl].mean() / a["makespan"][sl].mean())
  verdict = _verdict(kind, d_t, se_t, d_w, se_w, ratio)
  paper = PAPER[name]
  speed, fov = team(name, kind)
  team_text = (f"speeds {', '.join(f'{v:g}' for v in speed)} m/s" if kind == "speed"
               else f"FoV {', '.join(f'{v:g}' for v in fov)} m")
  found_wo, found_w = int(np.nansum(a["found"][sl])), int(np.nansum(b["found"][sl]))
  md = (LABELS[name], team_text, routing, f"{ntrials} ({source})",
        common.pm(ta.mean(), ta.std()), common.fmt(a["waf"][sl].mean()),
        common.pm(tb.mean(), tb.std()), common.fmt(b["waf"][sl].mean()),
        f"{found_wo}/{ntrials}, {found_w}/{ntrials}",
        f"{paper[0]} -> {paper[3]}; {paper[2]} -> {paper[5]}", verdict)
  row = dict(map=name, team=kind, routing=routing, trials=ntrials, source=source,
             time_wo=ta.mean(), time_wo_std=ta.std(),
             time_w=tb.mean(), time_w_std=tb.std(),
             waf_wo=a["waf"][sl].mean(), waf_w=b["waf"][sl].mean(),
             planned_waf_wo=a["plan_waf"][sl].mean(),
             planned_waf_w=b["plan_waf"][sl].mean(),
             planned_makespan_wo=a["makespan"][sl].mean(),
             planned_makespan_w=b["makespan"][sl].mean(),
             makespan_ratio=ratio, d_time=d_t, se_time=se_t,
             d_waf=d_w, se_waf=se_w, found_wo=found_wo, found_w=found_w,
             time_lower=bool(d_t < 0), waf_lower=bool(d_w < 0), verdict=verdict)
  return md, row


def run(out_dir: str = "results", *, quick: bool = False, routings=common.ROUTINGS,
        trials: int | None = None, paper_from: str | None = None) -> dict:
  """Runs the study and writes table2.md, table2.csv, table2.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/table2/.
    quick: the apartment only, 2 trials per team, 300 s limit (for tests).
    routings: `PlannerConfig.routing` values run here, on the same trials.
    trials: the first `trials` of each team's drawn trials (default all:
      10, quick 2).
    paper_from: an earlier run's table2.csv whose paper-routing trials (all
      it has of the drawn ones) stand in for running "paper" (which must
      then not be in `routings`); checked by planning this run's trials
      with the paper's planner (ValueError on any difference).

  Returns:
    Summary dict with per-row statistics and the verdicts.
  """
  t_start = time.perf_counter()
  routings = common.check_routings(routings)
  if paper_from is not None and "paper" in routings:
    raise ValueError("paper_from: the paper routing is read from a CSV or run, not both")
  drawn = 2 if quick else DRAWN_TRIALS
  trials = drawn if trials is None else int(trials)
  if not 1 <= trials <= drawn:
    raise ValueError(f"trials: expected 1..{drawn}, got {trials}")
  names = ("apartment",) if quick else MAP_NAMES
  # Every map and team drawn in full (so that fewer trials are the first ones
  # of the full run); the trials run go in one padded batch (padding never
  # changes a result): one mission call without and one with competency.
  group, targets, offsets, maps_ = [], [], {}, {}
  for col, name in enumerate(names):
    g, t, info = scenarios(name, drawn, seed=col)
    offsets[name] = len(group)
    group += g
    targets.append(t)
    maps_[name] = info
  targets = np.concatenate(targets)
  keys = jax.random.split(jax.random.key(100), len(group))
  index = {(name, kind, j): offsets[name] + t_i * drawn + j
           for name in names for t_i, kind in enumerate(TEAMS) for j in range(drawn)}
  idx = np.asarray([index[(name, kind, j)] for name in names for kind in TEAMS
                    for j in range(trials)])
  batch = stack([group[i] for i in idx])
  sub_keys, sub_targets = keys[idx], targets[idx]

  results, trial_count, sources, timings, plans_w = {}, {}, {}, {}, {}
  paper_check = None
  if paper_from is not None:
    stored = read_csv_trials(paper_from, "paper", index)
    for cc in (False, True):
      if not (np.allclose(stored[cc]["target_x"][idx], sub_targets[:, 0])
              and np.allclose(stored[cc]["target_y"][idx], sub_targets[:, 1])):
        raise ValueError(f"paper_from: targets in {paper_from!r} differ from this draw")
    t0 = time.perf_counter()
    plans, worst = _check_against(batch, sub_keys, names, quick, "paper", stored, idx)
    paper_check = dict(csv=paper_from, trials_planned=int(len(idx)) * 2,
                       largest_difference=worst, seconds=time.perf_counter() - t0)
    results["paper"] = stored
    have = np.isfinite(stored[True]["time"]) & np.isfinite(stored[False]["time"])
    trial_count["paper"] = {
        (name, kind): int(sum(have[index[(name, kind, j)]] for j in range(drawn)))
        for name in names for kind in TEAMS}
    sources["paper"] = f"from {os.path.basename(paper_from)}"
    plans_w["paper"] = plans[True]
  for routing in routings:
    out, timings[routing] = _missions(batch, sub_keys, sub_targets, names, quick, routing)
    full = {cc: {k: np.full(len(group), np.nan) for k in
                 ("time", "found", "waf", "plan_waf", "makespan")} for cc in (False, True)}
    for cc in (False, True):
      for k in full[cc]:
        full[cc][k][idx] = out[cc][k]
    results[routing] = full
    trial_count[routing] = {(name, kind): trials for name in names for kind in TEAMS}
    sources[routing] = "this run"
    plans_w[routing] = out[True]["plan"]
  order = [r for r in common.ROUTINGS if r in results]
  results = {r: results[r] for r in order}

  md_rows, csv_rows, rows = [], [], []
  ncols = len(names)
  fig, axes = common.new_figure(ncols, len(plans_w) + 1, size=(4.2, 3.8))
  position = {i: n for n, i in enumerate(idx)}
  for col, name in enumerate(names):
    for kind in TEAMS:
      for routing in order:
        count = trial_count[routing][(name, kind)]
        sets = [count] + ([trials] if count > trials else [])
        for n in sets:
          sl = [index[(name, kind, j)] for j in range(n)]
          source = sources[routing] + (f", trials 0-{n - 1}" if n < count else "")
          md, row = _row(name, kind, routing, source, results[routing], sl, n)
          md_rows.append(md)
          rows.append(row)
      for routing in order:
        for j in range(drawn):
          i = index[(name, kind, j)]
          for cc in (False, True):
            r = results[routing][cc]
            if not np.isfinite(r["time"][i]):
              continue
            csv_rows.append((name, kind, routing, j, cc, r["time"][i], bool(r["found"][i]),
                             r["waf"][i], r["plan_waf"][i], r["makespan"][i],
                             targets[i, 0], targets[i, 1]))
    first = index[(name, "fov", 0)]
    p = position[first]
    plans = {r: jax.tree_util.tree_map(lambda x, p=p: x[p], plan)
             for r, plan in plans_w.items()}
    where = {(kind, j): index[(name, kind, j)] for kind in TEAMS for j in range(trials)}
    _panels(axes, col, name, plans, results, where, trials, group[first],
            targets[first], maps_[name])
  if {"paper", "minmax"} <= set(results):
    # minmax - paper with competency on the same trials, per map and team
    for row in rows:
      if row["routing"] != "minmax":
        continue
      sl = [index[(row["map"], row["team"], j)] for j in range(row["trials"])]
      d, se = _paired(results["paper"][True]["time"][sl], results["minmax"][True]["time"][sl])
      row.update(minmax_minus_paper_time_w=d, minmax_minus_paper_time_w_se=se,
                 planned_makespan_w_over_paper=float(
                     results["minmax"][True]["makespan"][sl].mean()
                     / results["paper"][True]["makespan"][sl].mean()))
  notes = _notes(trials if not paper_from else "Up to 10")
  notes += (
      "\n\nRouting paper: the paper's planner (`PlannerConfig(routing=\"paper\")`); "
      "minmax: the same trials (starts, target, keys, mission) with "
      "`routing=\"minmax\"` in plans and re-plans. Trials: how many per row and "
      "where they come from.")
  if paper_check:
    notes += (
        f" The paper routing's rows are read from {paper_from} (the earlier run's "
        f"10 trials per team, and its trials 0-{trials - 1}, the ones run here with "
        f"minmax routing); this run planned those {len(idx)} trials with the paper's "
        "planner without and with competency and every planned makespan and WAF "
        f"matched the CSV (largest difference {paper_check['largest_difference']:.2g}).")
  summary = dict(title="Table II: search time (s) and WAF without and with coverage competency",
                 study=NAME, quick=quick, trials=trials, drawn_trials=drawn,
                 routings=order, rows=rows, timings=timings, paper_check=paper_check,
                 run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("map (robots)", "team", "routing", "trials", "w/o CC time (s)", "WAF",
                 "with CC time (s)", "WAF", "found (w/o, with)", "paper time; WAF",
                 "competency lowers"),
      md_rows=md_rows,
      csv_header=("map", "team", "routing", "trial", "use_competency", "search_time_s",
                  "found", "mission_waf", "planned_waf", "planned_makespan_s",
                  "target_x_m", "target_y_m"),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
