"""The batched planner against a sequential numpy + LKH-3 KC-TSS, per scenario.

Scenarios: open heterogeneous maps (`kctss_jax.random_scenario`: a few
rectangles, 3-25 agents of speeds 0.5-2 m/s and FoVs of 3/5/7 cells, 30-100
cells a side, 1 m cells), drawn from ``--seed``.

The reference (`reference_plan`) is KC-TSS written as a plain sequential
program, one scenario at a time, vectorised with numpy inside a scenario (no
JAX), with scipy's graph routines for shortest paths and LKH-3 (elkai) for
the routes. It recomputes everything from the scenario itself:

1. grid geodesics from every start (Dijkstra on the 8-connected grid of free
   cells, no corner cutting: the planner's distance fields), the reachable
   uncertain cells, and the waypoints of the paper's Algorithm 2 written in
   numpy the way `kctss_jax.waypoints` places them (unit-FoV tiles, passes,
   pruning), so both planners see the same waypoints (the benchmark reports
   on how many scenarios they agree);
2. the competency-weighted k-means seeded at the robots (Algorithm 3, with
   the fresh-centroid rule), as `kctss_jax.clustering` defines it;
3. per agent, the travel matrix of its start and waypoints as the planner
   builds it (start -> waypoint: the grid geodesic; waypoint -> waypoint:
   the straight segment where it is clear and at most ``max_los_cells``
   long, closed under shortest paths) and an LKH-3 open path from the start
   through its cluster (a dummy node tied to the start);
4. makespan = max over agents of path length / speed, lengths recomputed in
   float64 from the routes.

What differs from the planner: no path-selection stage (the planner may
traverse a tour backwards for information gain; the reference keeps LKH's
open path from the start, the shorter one), and LKH-3 instead of the
planner's memetic GA.

The batched side is the public API with its defaults:
``kctss_jax.plan_batch(kctss_jax.stack(group), key, config)``, one call per
group of scenarios (``--groups`` groups of similar map sides; `stack` pads a
group to its largest map and team), the first call timed apart as compile,
then the median of ``--repeats`` warm calls. Both sides run in this process,
their repeats interleaved, so they share the machine's load.

Usage:
  PYTHONPATH=. python experiments/bench_sequential.py --num 8 --repeats 2
  PYTHONPATH=. python experiments/bench_sequential.py --num 48 --routing paper,minmax
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import platform
import statistics
import time

import elkai
import numpy as np
from scipy import ndimage
from scipy import sparse
from scipy.sparse import csgraph

_SQRT2 = math.sqrt(2.0)
_LOS_EPS = 1e-5          # cells; slack of the line-of-sight test (as the planner's)
_LKH_SCALE = 100.0       # metres -> LKH integer weights (cm)
_PROHIBITIVE = 10**7     # LKH weight of the dummy node's edges except to the start


# ------------------------------------------------------------------ geodesics


def grid_graph(free: np.ndarray, cell_size: float) -> sparse.csr_matrix:
  """8-connected graph of the free cells (no corner cutting), metres.

  Args:
    free: (H, W) bool.
    cell_size: metres per cell.

  Returns:
    (H*W, H*W) sparse symmetric weights; node r * W + c is cell (r, c).
  """
  h, w = free.shape
  ids = np.arange(h * w).reshape(h, w)
  rows, cols, vals = [], [], []

  def add(mask, a, b, weight):
    rows.append(a[mask])
    cols.append(b[mask])
    vals.append(np.full(int(mask.sum()), weight))

  add(free[:, :-1] & free[:, 1:], ids[:, :-1], ids[:, 1:], cell_size)
  add(free[:-1] & free[1:], ids[:-1], ids[1:], cell_size)
  block = free[:-1, :-1] & free[:-1, 1:] & free[1:, :-1] & free[1:, 1:]
  add(block, ids[:-1, :-1], ids[1:, 1:], cell_size * _SQRT2)
  add(block, ids[:-1, 1:], ids[1:, :-1], cell_size * _SQRT2)
  r, c, v = (np.concatenate(x) for x in (rows, cols, vals))
  return sparse.coo_matrix((v, (r, c)), shape=(h * w, h * w)).tocsr()


def distance_fields(free: np.ndarray, start_rc: np.ndarray,
                    cell_size: float) -> np.ndarray:
  """(K, H, W) float64 grid geodesics from each start cell; inf if unreachable."""
  h, w = free.shape
  ids = start_rc[:, 0] * w + start_rc[:, 1]
  d = csgraph.dijkstra(grid_graph(free, cell_size), directed=False, indices=ids)
  d = d.reshape(len(ids), h, w)
  d[:, ~free] = np.inf
  on_block = ~free[start_rc[:, 0], start_rc[:, 1]]
  d[on_block] = np.inf
  return d


# ------------------------------------------------------------------ waypoints


def centre_reach(fov_m: float, cell_size: float) -> tuple[int, int]:
  """(before, after) cells a FoV of side `fov_m` sees from a cell centre."""
  side = fov_m / cell_size
  if abs(side - round(side)) <= 2.0 ** -10:
    side = float(round(side))
  half = 0.5 * side          # cells lo <= c < hi seen from the centre of cell 0
  lo, hi = math.ceil(-half), math.ceil(half)
  return max(-lo, 0), max(hi - 1, 0)


def box_sum(values: np.ndarray, before: int, after: int) -> np.ndarray:
  """Sum over the window [i - before, i + after] of every cell, clipped."""
  h, w = values.shape
  integral = np.zeros((h + 1, w + 1), values.dtype)
  integral[1:, 1:] = np.cumsum(np.cumsum(values, 0), 1)
  r_lo = np.clip(np.arange(h) - before, 0, h)[:, None]
  r_hi = np.clip(np.arange(h) + after + 1, 0, h)[:, None]
  c_lo = np.clip(np.arange(w) - before, 0, w)[None, :]
  c_hi = np.clip(np.arange(w) + after + 1, 0, w)[None, :]
  return (integral[r_hi, c_hi] - integral[r_lo, c_hi]
          - integral[r_hi, c_lo] + integral[r_lo, c_lo])


def _seen_by(is_wp: np.ndarray, before: int, after: int) -> np.ndarray:
  return box_sum(is_wp.astype(np.int64), after, before)


class _Tiles:
  """The tile lattice of one map: views of a grid as (TR, p, TC, p) blocks."""

  def __init__(self, shape, first_row: int, first_col: int, pitch: int):
    h, w = shape
    self.pitch = p = pitch
    # Cell (r, c) sits at lattice (r - first_row + p, c - first_col + p);
    # cells left of / above the lattice belong to no tile.
    self.r0, self.c0 = max(first_row - p, 0), max(first_col - p, 0)
    self.lr0, self.lc0 = self.r0 - first_row + p, self.c0 - first_col + p
    self.tr = -(-(h - self.r0 + self.lr0) // p)
    self.tc = -(-(w - self.c0 + self.lc0) // p)
    self.shape = shape

  def to_tiles(self, x: np.ndarray, fill) -> np.ndarray:
    p = self.pitch
    out = np.full((self.tr * p, self.tc * p), fill, x.dtype)
    h, w = self.shape
    out[self.lr0:self.lr0 + h - self.r0, self.lc0:self.lc0 + w - self.c0] = \
        x[self.r0:, self.c0:]
    return out.reshape(self.tr, p, self.tc, p)

  def from_tiles(self, t: np.ndarray, fill) -> np.ndarray:
    h, w = self.shape
    flat = t.reshape(self.tr * self.pitch, self.tc * self.pitch)
    out = np.full(self.shape, fill, t.dtype)
    out[self.r0:, self.c0:] = flat[self.lr0:self.lr0 + h - self.r0,
                                   self.lc0:self.lc0 + w - self.c0]
    return out

  def per_tile(self, t_reduced: np.ndarray) -> np.ndarray:
    """A (TR, TC) value broadcast back to every cell of its tile, (H, W)."""
    b = np.broadcast_to(t_reduced[:, None, :, None],
                        (self.tr, self.pitch, self.tc, self.pitch))
    return self.from_tiles(np.ascontiguousarray(b), t_reduced.dtype.type(0))


def generate_waypoints(targets: np.ndarray, candidates: np.ndarray,
                       before: int, after: int) -> np.ndarray:
  """Algorithm 2 as `kctss_jax.waypoints.generate` places it: (H, W) bool."""
  h, w = targets.shape
  pitch = before + after + 1
  if not targets.any():
    return np.zeros_like(targets)
  first_row = int(np.argmax(targets.any(axis=1)))
  first_col = int(np.argmax(targets.any(axis=0)))
  tiles = _Tiles(targets.shape, first_row, first_col, pitch)
  rows = np.arange(h)[:, None]
  cols = np.arange(w)[None, :]
  local_r = rows - first_row + pitch
  local_c = cols - first_col + pitch
  dr = local_r - (local_r // pitch) * pitch - before
  dc = local_c - (local_c // pitch) * pitch - before
  tie_key = (dr * dr + dc * dc) * (h * w) + rows * w + cols
  big = np.iinfo(np.int64).max
  is_wp = np.zeros_like(targets)
  placed_in = np.full(targets.shape, -1, np.int64)
  covered = np.zeros_like(targets)
  passes = 0
  while (targets & ~covered).any() and passes <= pitch * pitch:
    uncovered = (targets & ~covered).astype(np.int64)
    unfinished = tiles.to_tiles(uncovered, 0).max(axis=(1, 3)) > 0
    score = box_sum(uncovered, before, after)
    score = np.where(candidates & ~is_wp & tiles.per_tile(unfinished), score, -1)
    best = tiles.to_tiles(score, -1).max(axis=(1, 3))
    is_best = (score == tiles.per_tile(best)) & (score > 0)
    best_key = tiles.to_tiles(np.where(is_best, tie_key, big), big).min(axis=(1, 3))
    chosen = is_best & (tie_key == tiles.per_tile(best_key))
    is_wp |= chosen
    placed_in[chosen] = passes
    covered = (covered | (_seen_by(chosen, before, after) > 0)) & targets
    passes += 1
  return _prune(is_wp, placed_in, targets, before, after)


def _prune(is_wp, placed_in, targets, before, after):
  """Drops redundant waypoints, as `kctss_jax.waypoints.prune`."""
  h, w = targets.shape
  priority_base = placed_in * (h * w) + np.arange(h * w).reshape(h, w)
  fill = np.iinfo(np.int64).min
  size = 2 * (before + after) + 1

  def redundant_of(is_wp):
    sole = (targets & (_seen_by(is_wp, before, after) == 1)).astype(np.int64)
    return is_wp & (box_sum(sole, before, after) == 0)

  redundant = redundant_of(is_wp)
  while redundant.any():
    priority = np.where(redundant, priority_base, -1)
    top = ndimage.maximum_filter(priority, size=size, mode="constant", cval=fill)
    is_wp = is_wp & ~(redundant & (priority == top))
    redundant = redundant_of(is_wp)
  return is_wp


# ----------------------------------------------------------------- clustering


def _assign(rc_f, reach, eta, centroids):
  diff = rc_f[:, None, :] - centroids[None, :, :]
  d = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
  weighted = np.where(reach, eta[None, :] * d, np.inf)
  return np.argmin(weighted, axis=1), np.min(weighted, axis=1)


def cluster(rc: np.ndarray, reach: np.ndarray, start_rc: np.ndarray,
            eta: np.ndarray, *, max_iters: int, tol: float,
            min_points: int) -> np.ndarray:
  """Competency-weighted k-means seeded at the robots (Algorithm 3).

  Args:
    rc: (N, 2) int waypoint cells.
    reach: (N, K) bool, agent k reaches waypoint n (every row has one).
    start_rc: (K, 2) float32 starts in cell units (row, col).
    eta: (K,) float32 distance weights.
    max_iters: the paper's MAXLOOP.
    tol: stop when the weighted cost changes by less than this (cells).
    min_points: an agent with fewer waypoints gets a fresh centroid.

  Returns:
    (N,) int agent of each waypoint.
  """
  k = start_rc.shape[0]
  rc_f = rc.astype(np.float32)
  centroids = start_rc.astype(np.float32)
  prev_cost = np.inf
  for _ in range(max_iters):
    assignment, best = _assign(rc_f, reach, eta, centroids)
    counts = np.bincount(assignment, minlength=k)
    sums = np.zeros((k, 2), np.int64)
    np.add.at(sums, assignment, rc.astype(np.int64))
    means = (sums.astype(np.float32)
             / np.maximum(counts, 1)[:, None].astype(np.float32))
    means = np.where(counts[:, None] > 0, means, centroids)
    if len(rc) >= min_points * k:           # the fresh-centroid rule
      taken = np.zeros(len(rc), bool)
      for a in np.flatnonzero(counts < min_points):
        score = np.where(reach[:, a] & ~taken, best, -np.inf)
        pick = int(np.argmax(score))
        if np.isfinite(score[pick]):
          means[a] = rc_f[pick]
          taken[pick] = True
    cost = np.float32(np.sum(best, dtype=np.float32))
    centroids = means
    done = abs(cost - prev_cost) < tol
    prev_cost = cost
    if done:
      break
  return _assign(rc_f, reach, eta, centroids)[0]


# -------------------------------------------------------------------- routing


def segments_clear(p: np.ndarray, q: np.ndarray, free: np.ndarray,
                   max_cells: int) -> np.ndarray:
  """Exact, conservative line of sight of segments p -> q (cells, (x, y)).

  A segment is clear when every cell whose closed square it touches is free
  and inside the map, and it is at most `max_cells` long (the planner's
  `geodesic.segment_clear`). Each segment is cut into strips one cell wide
  across its major axis; each strip's run of touched cells is checked with
  a prefix count of blocked cells.

  Args:
    p, q: (M, 2) float ends (x, y) in cells.
    free: (H, W) bool.
    max_cells: longest segment that can be clear.

  Returns:
    (M,) bool.
  """
  h, w = free.shape
  blocked = (~free).astype(np.int64)
  # prefix[0][r, c]: blocked cells in column c above row r; prefix[1] rows.
  col_prefix = np.vstack([np.zeros((1, w), np.int64), np.cumsum(blocked, 0)])
  row_prefix = np.vstack([np.zeros((1, h), np.int64), np.cumsum(blocked.T, 0)])
  d = q - p
  steep = np.abs(d[:, 1]) > np.abs(d[:, 0])
  pa = np.where(steep, p[:, 1], p[:, 0])
  pb = np.where(steep, p[:, 0], p[:, 1])
  qa = np.where(steep, q[:, 1], q[:, 0])
  qb = np.where(steep, q[:, 0], q[:, 1])
  swap = qa < pa
  a0, a1 = np.where(swap, qa, pa), np.where(swap, pa, qa)
  b0, b1 = np.where(swap, qb, pb), np.where(swap, pb, qb)
  da, db = a1 - a0, b1 - b0
  n_major = np.where(steep, h, w)[:, None]
  n_minor = np.where(steep, w, h)[:, None]
  safe_da = np.where(da > 0, da, 1.0)[:, None]

  def minor_at(a):
    off = ((a - a0[:, None]) * db[:, None]) / safe_da
    return b0[:, None] + np.where(da[:, None] > 0, off, 0.0)

  n_strips = max_cells + 3
  k_first = np.ceil(a0 - _LOS_EPS).astype(np.int64) - 1
  k_last = np.floor(a1 + _LOS_EPS).astype(np.int64)
  k = k_first[:, None] + np.arange(n_strips)
  active = k <= k_last[:, None]
  kf = k.astype(p.dtype)
  lo_a = minor_at(np.clip(kf, a0[:, None], a1[:, None]))
  hi_a = minor_at(np.clip(kf + 1.0, a0[:, None], a1[:, None]))
  m0 = np.ceil(np.minimum(lo_a, hi_a) - _LOS_EPS).astype(np.int64) - 1
  m1 = np.floor(np.maximum(lo_a, hi_a) + _LOS_EPS).astype(np.int64)
  inside = (k >= 0) & (k < n_major) & (m0 >= 0) & (m1 < n_minor)
  st = np.broadcast_to(steep[:, None], k.shape)
  # Steep segments run along rows (major axis y): strip k is row k, its run
  # is of columns -> row_prefix[., k]; otherwise strip k is column k.
  kc_s = np.clip(k, 0, h - 1)
  kc_f = np.clip(k, 0, w - 1)
  count = np.where(
      st,
      row_prefix[np.clip(m1 + 1, 0, w), kc_s] - row_prefix[np.clip(m0, 0, w), kc_s],
      col_prefix[np.clip(m1 + 1, 0, h), kc_f] - col_prefix[np.clip(m0, 0, h), kc_f])
  strip_clear = ~active | (inside & (count == 0))
  length = np.sqrt(np.sum(d * d, axis=1))
  fits = (length <= max_cells) & (k_last - k_first + 1 <= n_strips)
  return fits & np.all(strip_clear, axis=1)


def travel_matrix(points_xy: np.ndarray, start_dist: np.ndarray,
                  free: np.ndarray, cell_size: float,
                  max_los_cells: int) -> np.ndarray:
  """(N, N) float64 travel among a start (node 0) and its waypoints.

  Start -> waypoint: `start_dist` (grid geodesic); waypoint pairs: the
  straight segment where `segments_clear`; then shortest paths over these
  edges (the planner's `geodesic.travel_matrix`).
  """
  n = len(points_xy)
  iu, ju = np.triu_indices(n - 1, 1)
  iu, ju = iu + 1, ju + 1
  p, q = points_xy[iu] / cell_size, points_xy[ju] / cell_size
  clear = segments_clear(p, q, free, max_los_cells)
  euclid = np.sqrt(np.sum((points_xy[ju] - points_xy[iu]) ** 2, axis=1))
  graph = np.full((n, n), np.inf)
  graph[iu[clear], ju[clear]] = euclid[clear]
  graph[0, 1:] = start_dist[1:]
  graph = np.minimum(graph, graph.T)
  # inf marks a missing edge; a start on a waypoint's cell centre keeps its
  # zero-length edge.
  dist = csgraph.shortest_path(csgraph.csgraph_from_dense(graph, null_value=np.inf),
                               method="D", directed=False)
  np.fill_diagonal(dist, 0.0)
  return dist


def open_path(dist: np.ndarray, runs: int) -> list[int]:
  """An LKH-3 open path from node 0 through every node: node order."""
  m = len(dist)
  if m <= 2:
    return list(range(m))
  w = np.full((m + 1, m + 1), _PROHIBITIVE, np.int64)
  w[:m, :m] = np.rint(dist * _LKH_SCALE).astype(np.int64)
  w[m, 0] = w[0, m] = 0
  w[m, m] = 0
  cyc = elkai.DistanceMatrix(w.tolist()).solve_tsp(runs=runs)[:-1]
  i = cyc.index(0)
  cyc = cyc[i:] + cyc[:i]
  if cyc[1] == m:                  # the dummy next to the start: walk the other way
    cyc = [0] + cyc[1:][::-1]
  return [c for c in cyc if c != m]


def path_length(dist: np.ndarray, order: list[int]) -> float:
  """Open-path length (float64) of a node order starting at node 0."""
  order = np.asarray(order)
  return float(np.sum(dist[order[:-1], order[1:]])) if len(order) > 1 else 0.0


# ------------------------------------------------------------------ the plan


def _entropy(m: np.ndarray) -> np.ndarray:
  m = np.clip(m, 0.0, 1.0)
  with np.errstate(divide="ignore", invalid="ignore"):
    plogp = lambda x: np.where(x > 0, x * np.log(np.maximum(x, 1e-12)), 0.0)
    return -(plogp(m) + plogp(1.0 - m))


def reference_plan(scenario, *, entropy_threshold: float = 0.1,
                   cluster_iters: int = 50, cluster_tol: float = 1e-3,
                   min_points: int = 1, max_los_cells: int = 24,
                   lkh_runs: int = 1, timings: dict | None = None) -> dict:
  """Sequential KC-TSS of one unbatched scenario (numpy, scipy, LKH-3).

  Args:
    scenario: an unbatched `kctss_jax.Scenario` (live agents only are read).
    entropy_threshold, cluster_iters, cluster_tol, min_points,
      max_los_cells: as `PlannerConfig`'s.
    lkh_runs: LKH-3 runs per route.
    timings: optional dict; seconds per step are added to it.

  Returns:
    dict: waypoints (N, 2) metres in raster order, assignment (N,), routes
    (list of K arrays of waypoint indices in visiting order),
    route_length_m (K,) float64, makespan_s (float).
  """
  t = [time.perf_counter()]
  live = np.asarray(scenario.agent_mask, bool)
  free = np.asarray(scenario.free, bool)
  prior = np.asarray(scenario.prior, np.float64)
  xy = np.asarray(scenario.agents_xy, np.float64)[live]
  speed = np.asarray(scenario.speed_mps, np.float64)[live]
  fov = np.asarray(scenario.fov_m, np.float64)[live]
  cs = float(scenario.cell_size)
  k = len(speed)
  start_rc = np.floor(xy / cs).astype(np.int64)[:, ::-1]
  fields = distance_fields(free, start_rc, cs)
  reachable = np.isfinite(fields).any(axis=0) & free
  targets = reachable & (_entropy(prior) > entropy_threshold)
  before, after = centre_reach(float(np.min(fov)), cs)
  is_wp = generate_waypoints(targets, reachable, before, after)
  t.append(time.perf_counter())

  rc = np.argwhere(is_wp)                                    # raster order
  to_centre = np.linalg.norm(xy - (start_rc[:, ::-1] + 0.5) * cs, axis=1)
  start_dist = fields[:, rc[:, 0], rc[:, 1]] + to_centre[:, None]   # (K, N)
  rate = speed * fov
  eta = (rate.min() / rate).astype(np.float32)
  assignment = cluster(rc, np.isfinite(start_dist).T,
                       (xy[:, ::-1] / cs - 0.5).astype(np.float32), eta,
                       max_iters=cluster_iters, tol=cluster_tol,
                       min_points=min_points)
  t.append(time.perf_counter())

  wp_xy = (rc[:, ::-1] + 0.5) * cs
  routes, lengths, t_travel, t_lkh = [], np.zeros(k), 0.0, 0.0
  for a in range(k):
    idx = np.flatnonzero(assignment == a)
    if len(idx) == 0:
      routes.append(idx)
      continue
    t0 = time.perf_counter()
    pts = np.vstack([xy[a][None], wp_xy[idx]])
    dist = travel_matrix(pts, np.concatenate([[0.0], start_dist[a, idx]]),
                         free, cs, max_los_cells)
    t1 = time.perf_counter()
    order = open_path(dist, lkh_runs)
    t_lkh += time.perf_counter() - t1
    t_travel += t1 - t0
    lengths[a] = path_length(dist, order)
    routes.append(idx[np.asarray(order[1:], np.int64) - 1])
  if timings is not None:
    for name, sec in (("waypoints", t[1] - t[0]), ("clustering", t[2] - t[1]),
                      ("travel", t_travel), ("lkh", t_lkh)):
      timings[name] = timings.get(name, 0.0) + sec
  return dict(waypoints=wp_xy, assignment=assignment, routes=routes,
              route_length_m=lengths, makespan_s=float(np.max(lengths / speed)))


# ----------------------------------------------------------------- benchmark


def draw_scenarios(num: int, seed: int):
  """`num` open heterogeneous scenarios: sides 30-100, 3-25 agents, 1-4 rectangles."""
  import kctss_jax
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(num):
    side = int(rng.integers(30, 101))
    out.append(kctss_jax.random_scenario(
        rng, height=side, width=side, num_agents=int(rng.integers(3, 26)),
        num_obstacles=int(rng.integers(1, 5)), max_obstacle_frac=0.2))
  return out


def make_groups(scenarios, num_groups: int) -> list[list[int]]:
  """Scenario indices in `num_groups` groups of consecutive map sides."""
  order = sorted(range(len(scenarios)),
                 key=lambda i: (np.shape(scenarios[i].free)[0], i))
  return [g.tolist() for g in np.array_split(np.asarray(order), num_groups)
          if len(g)]


def _block(tree):
  import jax
  return jax.block_until_ready(tree)


def run(args) -> dict:
  import jax
  import compile_count
  import kctss_jax
  from kctss_jax.types import PlannerConfig

  scenarios = draw_scenarios(args.num, args.seed)
  groups = make_groups(scenarios, args.groups)
  batches = [kctss_jax.stack([scenarios[i] for i in g]) for g in groups]
  key = jax.random.key(args.seed)
  routings = args.routing.split(",")
  load = {"start": os.getloadavg()}
  result = dict(
      command="PYTHONPATH=. python experiments/bench_sequential.py " + " ".join(
          f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items()
          if k != "out"),
      machine=dict(cpus=os.cpu_count(), platform=platform.platform(),
                   jax=jax.__version__, backend=jax.default_backend()),
      scenarios=[dict(side=int(np.shape(s.free)[0]),
                      agents=int(np.sum(np.asarray(s.agent_mask))))
                 for s in scenarios],
      groups=[dict(indices=g, padded_shape=[int(v) for v in
                                            (*np.shape(b.free)[1:],
                                             np.shape(b.speed_mps)[1])])
              for g, b in zip(groups, batches)])

  configs = {r: PlannerConfig(routing=r) for r in routings}
  compile_s = {r: [] for r in routings}
  compiled = {r: [] for r in routings}
  plans = {r: [None] * len(groups) for r in routings}
  for r in routings:                          # first calls: compilation
    for gi, b in enumerate(batches):
      t0 = time.perf_counter()
      with compile_count.counting() as counts:
        plans[r][gi] = _block(kctss_jax.plan_batch(b, key, configs[r]))
      compile_s[r].append(time.perf_counter() - t0)
      compiled[r].append(counts)
      print(f"[{r}] group {gi}: first call {compile_s[r][-1]:.1f} s", flush=True)

  warm = {r: [[] for _ in groups] for r in routings}
  warm_cpu = {r: [[] for _ in groups] for r in routings}
  ref_s = [[] for _ in scenarios]
  ref_cpu = [[] for _ in scenarios]
  ref_steps: dict = {}
  ref = [None] * len(scenarios)
  for rep in range(args.repeats):             # interleaved repeats
    for r in routings:
      for gi, b in enumerate(batches):
        t0, c0 = time.perf_counter(), time.process_time()
        _block(kctss_jax.plan_batch(b, key, configs[r]))
        warm[r][gi].append(time.perf_counter() - t0)
        warm_cpu[r][gi].append(time.process_time() - c0)
    steps = {}
    for i, s in enumerate(scenarios):
      t0, c0 = time.perf_counter(), time.process_time()
      ref[i] = reference_plan(s, lkh_runs=args.lkh_runs, timings=steps)
      ref_s[i].append(time.perf_counter() - t0)
      ref_cpu[i].append(time.process_time() - c0)
    for name, sec in steps.items():
      ref_steps.setdefault(name, []).append(sec)
    print(f"repeat {rep}: planner " + ", ".join(
        f"{r} {sum(w[-1] for w in warm[r]):.2f} s" for r in routings)
          + f"; reference {sum(x[-1] for x in ref_s):.2f} s", flush=True)
  load["end"] = os.getloadavg()

  ref_med = np.array([statistics.median(x) for x in ref_s])
  ref_cpu_med = np.array([statistics.median(x) for x in ref_cpu])
  ref_ms = np.array([x["makespan_s"] for x in ref])
  rows = []
  for r in routings:
    ours_ms = np.zeros(len(scenarios))
    same_wp = np.zeros(len(scenarios), bool)
    same_split = np.zeros(len(scenarios), bool)
    group_rows = []
    for gi, g in enumerate(groups):
      p = plans[r][gi]
      for j, i in enumerate(g):
        ours_ms[i] = float(p.makespan_s[j])
        mask = np.asarray(p.waypoint_mask[j])
        wps = np.asarray(p.waypoints[j])[mask]
        same_wp[i] = (wps.shape == ref[i]["waypoints"].shape
                      and np.allclose(wps, ref[i]["waypoints"]))
        same_split[i] = same_wp[i] and np.array_equal(
            np.asarray(p.assignment[j])[mask], ref[i]["assignment"])
      w = statistics.median(warm[r][gi])
      rs = float(np.sum(ref_med[g]))
      ratio = ours_ms[g] / ref_ms[g]
      group_rows.append(dict(
          group=gi, scenarios=len(g), padded_shape=result["groups"][gi]["padded_shape"],
          compile_s=compile_s[r][gi] - w, first_call_s=compile_s[r][gi],
          first_call_compiled=compiled[r][gi],
          warm_s=w, warm_per_scenario_s=w / len(g),
          reference_per_scenario_s=rs / len(g), speedup=rs / w,
          makespan_ratio_mean=float(np.mean(ratio)),
          no_worse_share=float(np.mean(ratio <= 1.0 + 1e-6))))
    total_warm = sum(statistics.median(x) for x in warm[r])
    total_cpu = sum(statistics.median(x) for x in warm_cpu[r])
    ratio = ours_ms / ref_ms
    rows.append(dict(
        routing=r, groups=group_rows,
        warm_per_scenario_s=total_warm / len(scenarios),
        reference_per_scenario_s=float(np.mean(ref_med)),
        speedup=float(np.sum(ref_med) / total_warm),
        cpu_per_scenario_s=total_cpu / len(scenarios),
        reference_cpu_per_scenario_s=float(np.mean(ref_cpu_med)),
        cpu_speedup=float(np.sum(ref_cpu_med) / total_cpu),
        makespan_ratio_mean=float(np.mean(ratio)),
        makespan_ratio_min=float(np.min(ratio)),
        makespan_ratio_max=float(np.max(ratio)),
        no_worse_share=float(np.mean(ratio <= 1.0 + 1e-6)),
        same_waypoints_share=float(np.mean(same_wp)),
        same_clusters_share=float(np.mean(same_split)),
        compile_s=float(sum(compile_s[r]) - total_warm),
        makespan_s=ours_ms.tolist()))
  result.update(
      load=load, rows=rows,
      reference=dict(lkh_runs=args.lkh_runs, per_scenario_s=ref_med.tolist(),
                     cpu_per_scenario_s=ref_cpu_med.tolist(),
                     makespan_s=ref_ms.tolist(),
                     steps_s={k: statistics.median(v) for k, v in ref_steps.items()}))
  return result


def _table(result: dict) -> str:
  lines = ["| routing | group | scenarios | padded (H, W, K) | warm / scenario (s) "
           "| reference / scenario (s) | speed-up | makespan ours / ref (mean) "
           "| ours no worse | compile (s) |", "|" + " --- |" * 10]
  for row in result["rows"]:
    for g in row["groups"]:
      lines.append(
          f"| {row['routing']} | {g['group']} | {g['scenarios']} | "
          f"{tuple(g['padded_shape'])} | {g['warm_per_scenario_s']:.4f} | "
          f"{g['reference_per_scenario_s']:.4f} | {g['speedup']:.2f}x | "
          f"{g['makespan_ratio_mean']:.3f} | {g['no_worse_share']:.0%} | "
          f"{g['compile_s']:.1f} |")
    lines.append(
        f"| {row['routing']} | all | {len(result['scenarios'])} | - | "
        f"{row['warm_per_scenario_s']:.4f} | {row['reference_per_scenario_s']:.4f} | "
        f"**{row['speedup']:.2f}x** | {row['makespan_ratio_mean']:.3f} | "
        f"{row['no_worse_share']:.0%} | {row['compile_s']:.1f} |")
  return "\n".join(lines)


def main(argv=None):
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--num", type=int, default=16, help="scenarios")
  parser.add_argument("--seed", type=int, default=5151)
  parser.add_argument("--repeats", type=int, default=3,
                      help="warm calls (planner) and runs (reference) timed")
  parser.add_argument("--groups", type=int, default=2,
                      help="groups of similar map sides, one batched call each")
  parser.add_argument("--routing", default="minmax",
                      help="comma-separated PlannerConfig.routing values "
                           "(default: the planner's)")
  parser.add_argument("--lkh-runs", type=int, default=1,
                      help="LKH-3 runs per route of the reference")
  parser.add_argument("--out", default="results/bench_sequential.json")
  args = parser.parse_args(argv)
  for r in args.routing.split(","):
    if r not in ("paper", "minmax"):
      parser.error(f"--routing: unknown value {r!r}")
  result = run(args)
  out = pathlib.Path(args.out)
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(result, indent=1) + "\n")
  print(_table(result))
  for row in result["rows"]:
    print(f"{row['routing']}: CPU time per scenario {row['cpu_per_scenario_s']:.4f} s "
          f"against {row['reference_cpu_per_scenario_s']:.4f} s "
          f"({row['cpu_speedup']:.2f}x); same waypoints {row['same_waypoints_share']:.0%}, "
          f"same clusters {row['same_clusters_share']:.0%}; makespan ours / ref "
          f"{row['makespan_ratio_min']:.3f}-{row['makespan_ratio_max']:.3f}")
  print(f"reference steps (s, all scenarios, median over repeats): "
        f"{result['reference']['steps_s']}; load {result['load']}")


if __name__ == "__main__":
  main()
