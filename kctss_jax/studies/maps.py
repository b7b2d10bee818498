"""The planner and the mission on every MovingAI map shipped in kctss_jax/data.

Each map (1 m cells) gets a team of 8 heterogeneous agents (speeds 0.5-2
m/s) on random cells of its largest free region, with FoV sides of u, u + 2
and u + 4 cells where the unit FoV u is the odd number nearest to a fortieth
of the map's longer side (at least 3), so that the waypoint count stays near
a thousand on the 256-cell maps. All maps are planned in one `plan_batch`
call and simulated in one `simulate_batch` call (coverage mode, perfect
sensor, re-planning only once the whole team has finished), padded to the
largest map; one figure per map shows the first plan.

Every map runs twice on the same teams, keys and mission: with the paper's
planner (`PlannerConfig(routing="paper")`, figures maps/NAME.png) and with
`routing="minmax"` (the routing core's split and order of the same
waypoints, figures maps/NAME_minmax.png). A run may cover some of the maps
or routings only and keep the other rows of an earlier run's summary.json
(`keep_from`); it then plans the maps it runs with each kept routing and
refuses the earlier rows unless the waypoints, planned makespans and WAFs
match them.
"""
from __future__ import annotations

import json
import os
import time

import jax
import numpy as np

from kctss_jax import data
from kctss_jax import viz
from kctss_jax.formats import movingai
from kctss_jax.mission import simulate_batch
from kctss_jax.planner import plan_batch
from kctss_jax.scenario import largest_region, random_scenario, stack
from kctss_jax.studies import common
from kctss_jax.types import MissionConfig, PlannerConfig

NAME = "maps"
NUM_AGENTS = 8


def map_files() -> list[str]:
  """The shipped `.map` files (kctss_jax/data/maps), sorted."""
  return data.map_files()


def unit_fov_cells(height: int, width: int) -> int:
  u = max(3, int(round(max(height, width) / 40.0)))
  return u if u % 2 == 1 else u + 1


def scenario_for(free: np.ndarray, num_agents: int, seed: int):
  """A heterogeneous team on the largest free region of a map."""
  rng = np.random.default_rng(seed)
  region = largest_region(free)
  u = unit_fov_cells(*free.shape)
  # Cells outside the agents' region can never be reached or seen: prior 0.
  return random_scenario(rng, num_agents=num_agents, free=free,
                         fov_cells=(u, u + 2, u + 4), unit_fov="first",
                         min_gap_cells=2, prior=np.where(region, 0.5, 0.0))


def figure_name(name: str, routing: str) -> str:
  """A map's figure file: NAME.png (paper routing), NAME_minmax.png."""
  return f"{name}.png" if routing == "paper" else f"{name}_{routing}.png"


def _map_figure(path, s, p_i, row, k) -> str:
  """One map's plan as maps/NAME.png (NAME_ROUTING.png); returns the file."""
  name, shape = row["map"], (row["height"], row["width"])
  fig, axes = common.new_figure(1, 1, size=(6.0, 6.0 * shape[0] / max(shape[1], 1) + 0.6))
  ax = axes[0, 0]
  viz.plot_plan(s, p_i, ax=ax, title=(
      f"{name}, {common.routing_label(row['routing'])}: {k} agents, "
      f"plan {row['planned_makespan_s']:.0f} s, "
      f"mission {row['completion_time_s']:.0f} s"
      f"{'' if row['complete'] else ' (incomplete)'}"))
  ax.set_xlim(0, shape[1])
  ax.set_ylim(shape[0], 0)
  png = os.path.join(path, figure_name(name, row["routing"]))
  fig.savefig(png, dpi=100, bbox_inches="tight")
  return png


def _summary_figure(rows, k):
  """Completion time and planned makespan against the cells to cover, one
  colour per routing."""
  fig, axes = common.new_figure(1, 1, size=(6.5, 4.5))
  ax = axes[0, 0]
  routings = list(dict.fromkeys(r["routing"] for r in rows))
  for n, routing in enumerate(routings):
    mine = [r for r in rows if r["routing"] == routing]
    label = common.routing_label(routing)
    ax.scatter([r["region_cells"] for r in mine], [r["completion_time_s"] for r in mine],
               color=f"C{n}", label=f"{label}: mission")
    ax.scatter([r["region_cells"] for r in mine], [r["planned_makespan_s"] for r in mine],
               color=f"C{n}", marker="x", label=f"{label}: planned makespan")
  for r in rows:
    if r["routing"] == routings[0]:
      ax.annotate(r["map"], (r["region_cells"], r["completion_time_s"]), fontsize=7)
  ax.set_xscale("log")
  ax.set_yscale("log")
  ax.set_xlabel("cells to cover")
  ax.set_ylabel("time (s)")
  ax.set_title(f"MovingAI maps, {k} agents")
  ax.legend()
  return fig


def _kept_rows(path: str) -> list[dict]:
  """The rows of an earlier run's summary.json; a row without a routing
  (written before the field existed) is the paper routing's."""
  with open(path) as f:
    rows = json.load(f)["rows"]
  return [dict({"routing": "paper"}, **r) for r in rows]


def _check_kept(batch, keys, kept, names, routing):
  """Plans `batch` with `routing` and compares with the kept rows.

  Returns:
    The largest absolute difference of the planned makespans (s) and WAFs.

  Raises:
    ValueError: when a map's waypoints or planned values differ.
  """
  plan = plan_batch(batch, keys, PlannerConfig(routing=routing))
  counts = np.asarray(plan.waypoint_mask).sum(axis=1)
  makespan, waf = np.asarray(plan.makespan_s), np.asarray(plan.waf)
  worst = 0.0
  for i, name in enumerate(names):
    row = kept[(name, routing)]
    waypoints = int(counts[i])
    got = np.array([float(makespan[i]), float(waf[i])])
    want = np.array([row["planned_makespan_s"], row["planned_waf"]])
    diff = float(np.max(np.abs(got - want)))
    if waypoints != row["waypoints"] or not np.allclose(got, want, rtol=1e-6, atol=1e-6):
      raise ValueError(
          f"keep_from: the {routing} planner no longer reproduces the kept plan of "
          f"{name} (waypoints {waypoints} vs {row['waypoints']}, makespan and WAF "
          f"{got.tolist()} vs {want.tolist()})")
    worst = max(worst, diff)
  return worst


def run(out_dir: str = "results", *, quick: bool = False,
        routings=common.ROUTINGS, only=None, keep_from: str | None = None) -> dict:
  """Plans and simulates every map; writes maps.md, maps.csv and one PNG per
  map and routing.

  Args:
    out_dir: parent folder; outputs go to out_dir/maps/.
    quick: the two smallest maps cropped to 16x16, 3 agents (for tests).
    routings: `PlannerConfig.routing` values, each on the same teams and keys.
    only: names of the maps to run (default all); each keeps the team and
      key it has in the full run.
    keep_from: an earlier run's summary.json: its rows of the maps and
      routings not run here are kept (their figures are the files already
      in the folder); the maps run here are planned with each kept routing
      first and must match its rows (ValueError otherwise).

  Returns:
    Summary dict with one row per map and routing.
  """
  routings = common.check_routings(routings)
  t_start = time.perf_counter()
  files = map_files()
  if quick:
    files = [f for f in files if os.path.basename(f).startswith(("empty", "room-32"))][:2]
  k = 3 if quick else NUM_AGENTS
  names, group = [], []
  for i, path in enumerate(files):
    grid = movingai.load_movingai(path)
    free = grid.free[:16, :16] if quick else grid.free
    names.append(os.path.splitext(os.path.basename(path))[0])
    group.append(scenario_for(free, k, seed=i))
  all_names = list(names)
  keys = jax.random.split(jax.random.key(9), len(group))
  if only is not None:
    unknown = sorted(set(only) - set(names))
    if unknown:
      raise ValueError(f"only: unknown maps {unknown}; expected among {names}")
    idx = [i for i, n in enumerate(names) if n in set(only)]
    names, group, keys = [names[i] for i in idx], [group[i] for i in idx], keys[np.asarray(idx)]
  shapes = [tuple(np.shape(s.free)) for s in group]
  batch = stack(group)
  kept, checks = {}, {}
  if keep_from is not None:
    kept = {(r["map"], r["routing"]): r for r in _kept_rows(keep_from)}
    for routing in sorted({r for _, r in kept} - set(routings)):
      if all((n, routing) in kept for n in names):
        t0 = time.perf_counter()
        worst = _check_kept(batch, keys, kept, names, routing)
        checks[routing] = dict(summary=keep_from, maps_planned=names,
                               largest_difference=worst,
                               seconds=time.perf_counter() - t0)
      else:
        raise ValueError(f"keep_from: {keep_from!r} lacks {routing} rows of maps run here")
  path = common.study_dir(out_dir, NAME)
  md_rows, rows = [], []
  figures, timings = [], {}
  for routing in routings:
    config = MissionConfig(mode="coverage", dt_s=0.5, p_detect=1.0,
                           max_time_s=300.0 if quick else 4000.0, replan_share=1.0,
                           replan_check_s=2.0, replan_batch="pow2",
                           planner=PlannerConfig(routing=routing))
    plan_s, plan = common.timed(plan_batch, batch, keys, config.planner)
    sim_s, res = common.timed(simulate_batch, batch, keys, config)
    timings[routing] = dict(plan_s=plan_s, simulate_s=sim_s)
    for i, (name, shape) in enumerate(zip(names, shapes)):
      s = group[i]
      p_i = jax.tree_util.tree_map(lambda x, i=i: x[i], plan)
      row = dict(map=name, routing=routing, height=shape[0], width=shape[1],
                 free_cells=int(np.asarray(s.free).sum()),
                 region_cells=int((np.asarray(s.prior) > 0).sum()),
                 unit_fov=float(np.min(np.asarray(s.fov_m))),
                 waypoints=int(np.asarray(p_i.waypoint_mask).sum()),
                 planned_makespan_s=float(p_i.makespan_s), planned_waf=float(p_i.waf),
                 completion_time_s=float(res.completion_time_s[i]),
                 complete=bool(res.complete[i]), mission_waf=float(res.waf[i]),
                 replans=int(res.replans[i]))
      rows.append(row)
      figures.append(_map_figure(path, s, p_i, row, k))
  fresh = {(r["map"], r["routing"]) for r in rows}
  for key, row in kept.items():
    if key not in fresh and key[0] in all_names:
      row = dict(row, source="kept")
      rows.append(row)
      png = os.path.join(path, figure_name(row["map"], row["routing"]))
      if os.path.exists(png):
        figures.append(png)
  for row in rows:
    row.setdefault("source", "this run")
  order = {n: i for i, n in enumerate(all_names)}
  rank = {r: i for i, r in enumerate(common.ROUTINGS)}
  rows.sort(key=lambda r: (order[r["map"]], rank[r["routing"]]))
  csv_rows = [tuple(r[c] for c in rows[0]) for r in rows]
  # Table rows map by map, the routings of one map together.
  names = all_names
  for name in names:
    for row in (r for r in rows if r["map"] == name):
      md_rows.append((name, row["routing"] + ("" if row["source"] == "this run"
                                              else " (kept)"),
                      f"{row['height']}x{row['width']}",
                      row["region_cells"], f"{row['unit_fov']:.0f}",
                      row["waypoints"], common.fmt(row["planned_makespan_s"], 1),
                      common.fmt(row["planned_waf"], 3),
                      common.fmt(row["completion_time_s"], 1),
                      "yes" if row["complete"] else "no",
                      common.fmt(row["mission_waf"], 3), row["replans"]))
  ratios = {}
  if {"paper", "minmax"} <= {r["routing"] for r in rows}:
    by = {(r["map"], r["routing"]): r for r in rows}
    ratios = {name: dict(
        planned=by[(name, "minmax")]["planned_makespan_s"]
        / by[(name, "paper")]["planned_makespan_s"],
        mission=by[(name, "minmax")]["completion_time_s"]
        / by[(name, "paper")]["completion_time_s"])
        for name in names if (name, "minmax") in by and (name, "paper") in by}
  fig = _summary_figure(rows, k)
  notes = (
      f"{len(names)} maps, {k} agents each (speeds 0.5-2 m/s, FoV u/u+2/u+4 cells), "
      "coverage mode with a perfect sensor, 0.5 s steps, re-planning only when "
      "the whole working team has finished (or an agent fails). Routing paper: "
      "the paper's planner; minmax: the routing core's split and order of the "
      "same waypoints (plans and re-plans), same teams and keys. All maps in one "
      "padded batch per routing: " + "; ".join(
          f"{r}: plan_batch {t['plan_s']:.1f} s, simulate_batch {t['simulate_s']:.1f} s"
          for r, t in timings.items()) + " (compilation included). "
      "Cells to cover: the largest free region (where the agents start). "
      "One figure per map and routing: maps/NAME.png (paper), maps/NAME_minmax.png."
      + ("" if not ratios else " Minmax / paper routing, planned makespan: " + ", ".join(
          f"{v['planned']:.2f}" for v in ratios.values()) + "; mission time: " + ", ".join(
          f"{v['mission']:.2f}" for v in ratios.values()) + " (maps in table order).")
      + "".join(
          f" Rows marked (kept): {r} routing rows kept from {c['summary']}; this run "
          f"planned {', '.join(c['maps_planned'])} with the {r} routing and every "
          "waypoint count, planned makespan and WAF matched them (largest difference "
          f"{c['largest_difference']:.2g})." for r, c in checks.items()))
  summary = dict(title="Planner and mission on the MovingAI maps", study=NAME, quick=quick,
                 rows=rows, map_figures=figures, timings=timings, kept_checks=checks,
                 minmax_over_paper=ratios,
                 all_complete=all(r["complete"] for r in rows),
                 run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      path, NAME,
      md_header=("map", "routing", "size", "cells to cover", "unit FoV", "waypoints",
                 "planned makespan (s)", "planned WAF", "mission time (s)", "complete",
                 "mission WAF", "re-plans"),
      md_rows=md_rows, csv_header=tuple(rows[0].keys()) if rows else ("map",),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
