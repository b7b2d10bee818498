"""Homogeneous grid coverage in DARP's setting, against DARP's bound.

DARP (Kapoutsis et al.) covers a grid map with n robots at twice its
resolution: every free cell is split 2 x 2 into sub-cells of half a cell, a
robot sees one sub-cell and moves one sub-cell per step. A converged DARP
split gives every robot the same number of cells, and its spanning-tree path
then covers 4 * free / n sub-cells in 4 * free / n - 1 steps, the bound this
script compares against (DARP's own numbers are not stored here).

Each setting (map, robots, seeded starts) is planned at that resolution:
the map upsampled 2 x 2 (`np.kron`), cell size 0.5 m, FoV 0.5 m (one
sub-cell), speed 0.5 m/s, so one step = 1 s and the makespan in seconds is the
makespan in steps (open paths: a robot stops at its last sub-cell). Modes:

* ``paper`` / ``minmax``: `kctss_jax.planner.plan_batch` with
  ``PlannerConfig(routing=...)``;
* ``core``: `kctss_jax.routing.solve` directly over the sub-cell centres
  with a grid-geodesic ``travel_m`` (4-connected steps of 0.5 m).

Every (setting, mode) runs in its own process under ``--timeout`` seconds,
so a run that does not fit (time or memory) is reported as such with its
sizes, and the others still run. Starts: `scenario.random_starts` on the
largest free region of the original map with ``numpy.random.default_rng(
[seed, setting index])``, one robot per distinct cell, each placed at the
upper-left sub-cell of its cell.

Usage (from the project root; PYTHONPATH=. makes the checkout's own package
the one imported, in this process and in every run's process):
  PYTHONPATH=. python experiments/darp_grid.py --list
  PYTHONPATH=. python experiments/darp_grid.py [--settings 0,1] [--modes paper,minmax,core]
      [--timeout 300] [--cold] [--json results/darp_grid.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

SUB = 0.5          # sub-cell side, metres
SPEED = 0.5        # m/s: one sub-cell per second
SETTINGS = (       # (map, robots)
    ("empty-48-48", 4),
    ("random-32-32-10", 4),
    ("random-64-64-20", 4),
    ("room-32-32-4", 4),
    ("room-64-64-8", 4),
    ("maze-32-32-4", 4),
    ("random-32-32-10", 8),
    ("maze-32-32-4", 8),
)
MODES = ("paper", "minmax", "core")


def setting_grid(index: int, seed: int = 0):
  """The sub-grid, the starts and DARP's bound of one setting.

  Returns:
    dict with free_sub (2H, 2W) bool, starts_xy (n, 2) metres on the
    sub-grid, free (cells of the original map's largest region), bound_steps
    (4 * free / n - 1) and the names.
  """
  from kctss_jax import data, scenario  # pylint: disable=g-import-not-at-top
  name, n = SETTINGS[index]
  free = np.asarray(data.load_map(name).free, bool)
  region = scenario.largest_region(free)
  rng = np.random.default_rng([seed, index])
  starts = scenario.random_starts(rng, region, n, 1.0, min_gap_cells=1)
  cells = np.floor(starts[:, ::-1]).astype(int)          # (row, col)
  sub_xy = (2 * cells[:, ::-1] + 0.5) * SUB              # upper-left sub-cell
  free_sub = np.kron(region, np.ones((2, 2), bool))
  return dict(map=name, robots=n, free_cells=int(region.sum()),
              sub_cells=int(free_sub.sum()), free_sub=free_sub,
              starts_xy=sub_xy, start_cells=cells.tolist(),
              bound_steps=4 * int(region.sum()) / n - 1)


def _grid_steps(free: np.ndarray, sources_rc: np.ndarray) -> np.ndarray:
  """(S, F) 4-connected steps from each source cell to every free cell
  (row-major order of ``np.argwhere(free)``); inf where cut off."""
  from scipy.sparse import coo_matrix  # pylint: disable=g-import-not-at-top
  from scipy.sparse.csgraph import shortest_path  # pylint: disable=g-import-not-at-top
  cells = np.argwhere(free)
  index = -np.ones(free.shape, np.int64)
  index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
  rows, cols = [], []
  for dr, dc in ((0, 1), (1, 0)):
    a = cells
    b = cells + (dr, dc)
    ok = (b[:, 0] < free.shape[0]) & (b[:, 1] < free.shape[1])
    a, b = a[ok], b[ok]
    ok = free[b[:, 0], b[:, 1]]
    rows.append(index[a[ok, 0], a[ok, 1]])
    cols.append(index[b[ok, 0], b[ok, 1]])
  r, c = np.concatenate(rows), np.concatenate(cols)
  graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(cells),) * 2).tocsr()
  src = index[sources_rc[:, 0], sources_rc[:, 1]]
  return shortest_path(graph, directed=False, unweighted=True, indices=src)


def run_planner(g, mode: str, key: int, warm: bool = True):
  import jax  # pylint: disable=g-import-not-at-top
  from kctss_jax import planner, scenario  # pylint: disable=g-import-not-at-top
  from kctss_jax.types import PlannerConfig  # pylint: disable=g-import-not-at-top
  n = g["robots"]
  s = scenario.from_grid(g["free_sub"], g["starts_xy"], np.full(n, SPEED),
                         np.full(n, SUB), cell_size=SUB)
  batch = scenario.stack([s])
  config = PlannerConfig(routing=mode)
  t0 = time.perf_counter()
  plan = planner.plan_batch(batch, jax.random.key(key), config)
  span = float(np.asarray(plan.makespan_s)[0])
  first = time.perf_counter() - t0
  row = dict(makespan_steps=span, first_call_s=first,
             waypoints=int(np.asarray(plan.waypoint_mask)[0].sum()))
  if warm:
    t0 = time.perf_counter()
    plan = planner.plan_batch(batch, jax.random.key(key), config)
    np.asarray(plan.makespan_s)
    row["warm_s"] = time.perf_counter() - t0
  return row


def run_core(g, key: int):
  import jax  # pylint: disable=g-import-not-at-top
  from kctss_jax import routing  # pylint: disable=g-import-not-at-top
  from kctss_jax.routing import validate  # pylint: disable=g-import-not-at-top
  free_sub = g["free_sub"]
  cells = np.argwhere(free_sub)                           # (N, 2) row, col
  pts = (cells[:, ::-1] + 0.5) * SUB
  n = g["robots"]
  speed = np.full((1, n), SPEED)
  sizes = dict(points=len(pts), travel_m_entries=(n + len(pts)) ** 2,
               travel_m_mib=4 * (n + len(pts)) ** 2 / 2**20)
  # The input checks run before the (large) travel matrix is built.
  try:
    validate.check_inputs(pts[None], g["starts_xy"][None], speed, None, None,
                          None)
  except ValueError as e:
    return dict(refused=str(e), **sizes)
  k_rc = np.floor(g["starts_xy"][:, ::-1] / SUB).astype(int)
  nodes = np.concatenate([k_rc, cells])
  steps = _grid_steps(free_sub, nodes)                    # (K + N, N)
  index = -np.ones(free_sub.shape, np.int64)
  index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
  travel = steps[:, index[nodes[:, 0], nodes[:, 1]]] * SUB
  config = routing.RoutingConfig()
  t0 = time.perf_counter()
  out = routing.solve(pts[None], g["starts_xy"][None], speed,
                      jax.random.key(key), travel_m=travel[None], config=config)
  span = float(out.makespan_s[0])
  first = time.perf_counter() - t0
  return dict(makespan_steps=span, first_call_s=first,
              **_route_stats(out.routes[0], out.route_length_m[0], pts, travel,
                             n), **sizes)


def _route_stats(routes, length_m, pts, travel, k):
  """Route sizes and how many of a route's hops are not one sub-cell step."""
  routes = np.asarray(routes)
  sizes, long_hops, excess = [], [], []
  for a in range(routes.shape[0]):
    r = routes[a][routes[a] >= 0]
    sizes.append(int(len(r)))
    if not len(r):
      long_hops.append(0)
      excess.append(0.0)
      continue
    nodes = np.concatenate([[a], k + r])
    hops = travel[nodes[:-1], nodes[1:]]
    long_hops.append(int(np.sum(hops[1:] > SUB + 1e-6)))
    # Steps beyond one per point (the bound's count) of this route.
    excess.append(float(np.asarray(length_m)[a] / SUB - len(r) + 1
                        - hops[0] / SUB))
  return dict(route_points=sizes, long_hops=long_hops,
              extra_steps=excess)


def one(index: int, mode: str, seed: int, key: int, warm: bool = True) -> dict:
  g = setting_grid(index, seed)
  row = dict(setting=index, map=g["map"], robots=g["robots"], mode=mode,
             free_cells=g["free_cells"], sub_cells=g["sub_cells"],
             start_cells=g["start_cells"], bound_steps=g["bound_steps"])
  if mode == "core":
    row.update(run_core(g, key))
  else:
    row.update(run_planner(g, mode, key, warm))
  row["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
  if "makespan_steps" in row:
    row["ratio_to_bound"] = row["makespan_steps"] / g["bound_steps"]
  return row


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--list", action="store_true", help="print the settings")
  parser.add_argument("--settings", default=",".join(map(str, range(len(SETTINGS)))))
  parser.add_argument("--modes", default=",".join(MODES))
  parser.add_argument("--seed", type=int, default=0, help="seed of the starts")
  parser.add_argument("--key", type=int, default=0, help="PRNG key")
  parser.add_argument("--timeout", type=float, default=300.0,
                      help="seconds per (setting, mode) run")
  parser.add_argument("--json", default=None)
  parser.add_argument("--cold", action="store_true",
                      help="planner modes: one call (compile included), no warm repeat")
  parser.add_argument("--one", default=None, help=argparse.SUPPRESS)
  args = parser.parse_args(argv)
  if args.one is not None:
    index, mode = args.one.split(":")
    print("ROW " + json.dumps(one(int(index), mode, args.seed, args.key,
                                  not args.cold)),
          flush=True)
    return
  if args.list:
    for i, (name, n) in enumerate(SETTINGS):
      g = setting_grid(i, args.seed)
      print(f"{i}: {name:16s} robots {n}  free cells {g['free_cells']:5d}  "
            f"sub-cells {g['sub_cells']:6d}  bound {g['bound_steps']:.0f} "
            f"steps  start cells {g['start_cells']}")
    return
  rows = []
  for index in (int(i) for i in args.settings.split(",")):
    for mode in args.modes.split(","):
      cmd = [sys.executable, os.path.abspath(__file__), "--one",
             f"{index}:{mode}", "--seed", str(args.seed), "--key",
             str(args.key)] + (["--cold"] if args.cold else [])
      t0 = time.perf_counter()
      try:
        proc = subprocess.run(cmd, capture_output=True, text=True,
                              timeout=args.timeout)
        lines = [x for x in proc.stdout.splitlines() if x.startswith("ROW ")]
        if lines:
          row = json.loads(lines[-1][4:])
        else:
          tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
          row = dict(setting=index, mode=mode, failed=f"exit {proc.returncode}: {tail}")
      except subprocess.TimeoutExpired:
        row = dict(setting=index, mode=mode,
                   failed=f"did not finish within {args.timeout:.0f} s")
      row["wall_s"] = time.perf_counter() - t0
      name, n = SETTINGS[index]
      row.setdefault("map", name)
      row.setdefault("robots", n)
      rows.append(row)
      if "makespan_steps" in row:
        what = (f"makespan {row['makespan_steps']:8.1f} steps  bound "
                f"{row['bound_steps']:7.0f}  ratio {row['ratio_to_bound']:.3f}")
        if "warm_s" in row:
          what += f"  warm {row['warm_s']:.1f} s"
        what += (f"  first call {row['first_call_s']:.1f} s  peak "
                 f"{row['peak_rss_mib']:.0f} MiB")
        if "route_points" in row:
          what += (f"  route points {row['route_points']} extra steps "
                   f"{[round(x) for x in row['extra_steps']]}")
      elif "refused" in row:
        what = (f"refused ({row['points']} points, travel_m would be "
                f"{row['travel_m_mib']:.0f} MiB): {row['refused']}")
      else:
        what = row["failed"]
      print(f"{index}: {name:16s} n={n} {mode:6s} {what}  [{row['wall_s']:.0f} s]",
            flush=True)
      if args.json:
        os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
        with open(args.json, "w") as f:
          json.dump(rows, f, indent=1)


if __name__ == "__main__":
  main()
