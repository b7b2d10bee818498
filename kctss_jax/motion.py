"""Agent motion along planned routes, around blocked cells.

A route from the planner is a list of waypoints. `build_paths` turns each
agent's route into a collision-free polyline: a hop with line of sight
(`geodesic.segment_clear`) stays straight; any other hop follows a shortest
8-connected grid path (no corner cutting) down the distance field of its end
cell. Consecutive points of such a detour are neighbouring cell centres, so
the segment between them lies inside a free 1x2 or 2x2 block of cells; the
first leaves the hop's start from inside the start's own cell.

`follow_path` moves one agent along its polyline for one time step:

* holonomic point: at its speed, straight from point to point, any heading;
* unicycle (state x, y, heading; inputs v, omega): the same path, but the
  agent only drives along its heading, so at each corner it stops and turns in
  place at no more than the turn-rate limit before it drives on (v = 0 while
  turning, omega = 0 while driving). It never leaves the path, so it goes
  around blocked cells exactly as the holonomic point does.

Both models spend a time budget per step (the step, or less when the agent
fails during it) and may pass several path points in one step.
"""
from __future__ import annotations

import collections
import functools
import math

import chex
import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from kctss_jax import buckets
from kctss_jax import geodesic
from kctss_jax import programs

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: chex.Array) -> chex.Array:
  """Angle wrapped to [-pi, pi)."""
  return (a + math.pi) % _TWO_PI - math.pi


def follow_path(pos, heading, path, path_len, idx, speed_mps, budget_s, *,
                turn_rate_rps: float, substeps: int):
  """Moves one agent along its path for a time budget.

  Args:
    pos: (2,) float32 position (x, y) in metres.
    heading: () float32 heading in radians (x axis = 0).
    path: (L, 2) float32 path points; the agent heads for `path[idx]`.
    path_len: () int32 number of valid path points.
    idx: () int32 next path point; the path is finished when idx >= path_len.
    speed_mps: () float32 driving speed, > 0.
    budget_s: () float32 time available in this step (0 = stand still).
    turn_rate_rps: static turn-rate limit in rad/s; `math.inf` gives the
      holonomic point (no turning time, heading = direction of travel).
    substeps: static bound on the path points one step may pass.

  Returns:
    (pos (2,), heading (), idx (), travelled_m ()) after the step.
  """
  num_points = path.shape[0]
  holonomic = math.isinf(turn_rate_rps)

  def body(_, carry):
    pos, heading, idx, tau, dist = carry
    active = (idx < path_len) & (tau > 0)
    target = path[jnp.clip(idx, 0, num_points - 1)]
    delta = target - pos
    d = jnp.sqrt(jnp.sum(delta * delta))
    want = jnp.where(d > 0, jnp.arctan2(delta[1], delta[0]), heading)
    if holonomic:
      new_heading, tau_drive = want, tau
    else:
      err = jnp.where(d > 0, wrap_angle(want - heading), 0.0)
      t_turn = jnp.abs(err) / turn_rate_rps
      turned = t_turn <= tau
      new_heading = jnp.where(turned, want,
                              heading + jnp.sign(err) * turn_rate_rps * tau)
      new_heading = wrap_angle(new_heading)
      tau_drive = jnp.where(turned, tau - t_turn, 0.0)
    reach = d <= speed_mps * tau_drive
    step = jnp.where(reach, d, speed_mps * tau_drive)
    unit = delta / jnp.maximum(d, 1e-12)
    new_pos = jnp.where(reach, target, pos + unit * step)
    new_tau = jnp.where(reach, jnp.maximum(tau_drive - d / speed_mps, 0.0), 0.0)
    # A point reached exactly with nothing left still counts as passed.
    return (jnp.where(active, new_pos, pos),
            jnp.where(active, new_heading, heading),
            jnp.where(active & reach, idx + 1, idx),
            jnp.where(active, new_tau, tau),
            dist + jnp.where(active, step, 0.0))

  pos, heading, idx, _, dist = lax.fori_loop(
      0, substeps, body, (pos, heading, idx, budget_s, jnp.float32(0.0)))
  return pos, heading, idx, dist


def step_points(path, idx_before, idx_after, pos, num_points: int):
  """Where an agent takes readings in one step: the path points it passed, then
  its position at the end of the step.

  A robot passing a waypoint sees what the waypoint's FoV sees
  (`kctss_jax.footprint`), whatever the time step; the end position adds
  the view between path points.

  Args:
    path: (L, 2) float32 path points.
    idx_before: () int32 next path point at the start of the step.
    idx_after: () int32 next path point at the end of the step
      (`follow_path`); the points idx_before .. idx_after - 1 were passed.
    pos: (2,) float32 position at the end of the step.
    num_points: static bound on the points one step passes (`substeps`).

  Returns:
    points: (num_points + 1, 2) float32; mask: (num_points + 1,) bool, True
    for the passed points and for the end position (last entry).
  """
  num_path = path.shape[0]
  j = jnp.arange(num_points, dtype=jnp.int32)
  passed = j < (idx_after - idx_before)
  pts = path[jnp.clip(idx_before + j, 0, num_path - 1)]
  pts = jnp.where(passed[:, None], pts, pos[None])
  points = jnp.concatenate([pts, pos[None]], axis=0)
  mask = jnp.concatenate([passed, jnp.ones((1,), bool)])
  return points, mask


def substeps_for(max_speed_mps: float, dt_s: float, cell_size: float) -> int:
  """Path points a step may pass: consecutive points are >= one cell apart
  (waypoints on distinct cell centres, detour cells neighbours), except the
  first point after the start, so one more than the cells a step spans."""
  return int(math.ceil(max_speed_mps * dt_s / cell_size + 1e-6)) + 2


# ---------------------------------------------------------------------------
# Paths from routes.
# ---------------------------------------------------------------------------

_OFFSETS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1),
                     (1, 0), (1, 1)], np.int32)


def _hop_points(start_xy, waypoints_xy, route):
  """(K, R + 1, 2) route points (start first) and (K,) their counts."""
  n = jnp.sum(route >= 0, axis=-1).astype(jnp.int32)
  pts = waypoints_xy[jnp.maximum(route, 0)]
  return jnp.concatenate([start_xy[:, None], pts], axis=1), n


def _los_one(free, cell_size, start_xy, waypoints_xy, route, max_los_cells):
  pts, n = _hop_points(start_xy, waypoints_xy, route)
  clear = geodesic.segment_clear(pts[:, :-1], pts[:, 1:], free, cell_size,
                                 max_los_cells)
  hop_valid = jnp.arange(route.shape[1])[None, :] < n[:, None]
  return hop_valid & ~clear


@functools.partial(programs.stored_jit, static_argnames="max_los_cells")
def detour_hops(free, cell_size, start_xy, waypoints_xy, routes, max_los_cells):
  """Hops without line of sight.

  Args:
    free: (B, H, W) bool.
    cell_size: (B,) float32.
    start_xy: (B, K, 2) agent positions.
    waypoints_xy: (B, Wp, 2) waypoint positions.
    routes: (B, K, R) int32 waypoint indices in visiting order, -1 padding.
    max_los_cells: static longest straight hop, in cells.

  Returns:
    (B, K, R) bool, True for a valid hop (from the start or the previous
    waypoint to route entry r) that needs a detour.
  """
  return jax.vmap(lambda f, c, s, w, r: _los_one(f, c, s, w, r, max_los_cells))(
      free, cell_size, start_xy, waypoints_xy, routes)


def _detour_sources(free, cell_size, start_xy, waypoints_xy, route, need,
                    num_detours):
  """Compacts one scenario's detour hops: (D,) flat hop ids, cells, mask."""
  pts, _ = _hop_points(start_xy, waypoints_xy, route)
  k, r = need.shape
  flat = need.reshape(-1)
  order = jnp.argsort(jnp.where(flat, 0, 1), stable=True)[:num_detours]
  valid = flat[order]
  agent, hop = order // r, order % r
  src = geodesic.cell_of(pts[agent, hop], cell_size)
  dst = geodesic.cell_of(pts[agent, hop + 1], cell_size)
  h, w = free.shape
  src = jnp.clip(src, 0, jnp.array([h - 1, w - 1]))
  dst = jnp.clip(dst, 0, jnp.array([h - 1, w - 1]))
  return order, valid, src, dst


def _descend(free, field, src, dst, num_steps, cell_size):
  """Cells of a shortest grid path from src down `field` to its source dst.

  Returns (num_steps, 2) cells after src (the last ones repeat dst) and the
  number of moves.
  """
  h, w = free.shape
  fp = jnp.pad(free, 1)
  fieldp = jnp.pad(field, 1, constant_values=jnp.inf)
  offsets = jnp.asarray(_OFFSETS)
  cost = jnp.asarray(np.linalg.norm(_OFFSETS, axis=1), jnp.float32) * cell_size

  def body(cell, _):
    nb = cell + offsets                                   # (8, 2)
    r, c = nb[:, 0] + 1, nb[:, 1] + 1
    ok = fp[r, c]
    diag = (offsets[:, 0] != 0) & (offsets[:, 1] != 0)
    side_a = fp[cell[0] + 1 + offsets[:, 0], cell[1] + 1]
    side_b = fp[cell[0] + 1, cell[1] + 1 + offsets[:, 1]]
    ok = ok & (~diag | (side_a & side_b))
    score = jnp.where(ok, fieldp[r, c] + cost, jnp.inf)
    best = jnp.argmin(score)
    arrived = jnp.all(cell == dst) | ~jnp.isfinite(score[best])
    nxt = jnp.where(arrived, cell, nb[best])
    return nxt, (nxt, ~arrived)

  _, (cells, moved) = lax.scan(body, src, None, length=num_steps)
  del h, w
  return cells, jnp.sum(moved).astype(jnp.int32)


def _assemble_one(free, cell_size, start_xy, waypoints_xy, route, need,
                  num_detours, num_steps, path_capacity):
  pts, n = _hop_points(start_xy, waypoints_xy, route)
  order, valid, src, dst = _detour_sources(free, cell_size, start_xy,
                                           waypoints_xy, route, need,
                                           num_detours)
  fields = geodesic.distance_fields(free, dst, valid, cell_size)
  cells, moves = jax.vmap(
      lambda f, s, d: _descend(free, f, s, d, num_steps, cell_size))(fields, src, dst)
  moves = jnp.where(valid, moves, 0)
  # A detour that used every step without reaching its end needs more steps.
  truncated = jnp.any(valid & (moves >= num_steps) &
                      jnp.any(cells[:, -1] != dst, axis=-1))
  k, r = need.shape
  # Detour slot of every hop (-1 = straight).
  slot = jnp.full((k * r,), -1, jnp.int32).at[jnp.where(valid, order, k * r)].set(
      jnp.arange(num_detours, dtype=jnp.int32), mode="drop").reshape(k, r)
  hop_valid = jnp.arange(r)[None, :] < n[:, None]
  # A detour of m moves contributes its m - 1 inner cells, then the waypoint.
  inner = jnp.where(slot >= 0, jnp.maximum(moves[jnp.maximum(slot, 0)] - 1, 0), 0)
  count = jnp.where(hop_valid, inner + 1, 0)                      # (K, R)
  ends = jnp.cumsum(count, axis=1)                                # (K, R)
  total = ends[:, -1]
  j = jnp.arange(path_capacity)

  def agent_path(ends_k, count_k, slot_k, inner_k, pts_k):
    hop = jnp.searchsorted(ends_k, j, side="right")               # (L,)
    hop_c = jnp.minimum(hop, r - 1)
    t = j - (ends_k[hop_c] - count_k[hop_c])
    s = slot_k[hop_c]
    use_cell = (s >= 0) & (t < inner_k[hop_c])
    cell = cells[jnp.maximum(s, 0), jnp.clip(t, 0, num_steps - 1)]
    cell_xy = (cell[:, ::-1].astype(jnp.float32) + 0.5) * cell_size
    out = jnp.where(use_cell[:, None], cell_xy, pts_k[hop_c + 1])
    return jnp.where((hop < r)[:, None], out, 0.0)

  path = jax.vmap(agent_path)(ends, count, slot, inner, pts)
  return path, total.astype(jnp.int32), truncated


@functools.partial(programs.stored_jit, static_argnames=("num_detours", "num_steps",
                                             "path_capacity"))
def assemble_paths(free, cell_size, start_xy, waypoints_xy, routes, need,
                   num_detours, num_steps, path_capacity):
  """Collision-free polylines of a batch of routes.

  Args:
    free: (B, H, W) bool.
    cell_size: (B,) float32.
    start_xy: (B, K, 2) agent positions (inside free cells).
    waypoints_xy: (B, Wp, 2) waypoint positions (cell centres).
    routes: (B, K, R) int32 waypoint indices, -1 padding.
    need: (B, K, R) bool from `detour_hops`.
    num_detours: static, >= the detour hops of any scenario.
    num_steps: static, >= the grid steps of any detour.
    path_capacity: static L, the path points kept per agent.

  Returns:
    paths (B, K, L, 2) float32, lengths (B, K) int32 and truncated (B,)
    bool; a length above L means the capacity was too small, a truncated
    scenario had a detour longer than `num_steps` (the caller grows the
    static size and calls again).
  """
  return lax.map(lambda a: _assemble_one(*a, num_detours, num_steps, path_capacity),
                 (free, cell_size, start_xy, waypoints_xy, routes, need))


# Grid shape (H, W) -> detour step bound that sufficed last (see build_paths):
# a bounded memo (least recently set dropped first); paths never depend on it.
_DETOUR_STEPS: collections.OrderedDict = collections.OrderedDict()
_DETOUR_STEPS_MAX = 64


def _remembered_steps(shape: tuple[int, int]) -> int:
  return _DETOUR_STEPS.get(shape, 32)


def _remember_steps(shape: tuple[int, int], steps: int) -> None:
  _DETOUR_STEPS[shape] = steps
  _DETOUR_STEPS.move_to_end(shape)
  while len(_DETOUR_STEPS) > _DETOUR_STEPS_MAX:
    _DETOUR_STEPS.popitem(last=False)


def build_paths(free, cell_size, start_xy, waypoints_xy, routes, *,
                max_los_cells: int, min_capacity: int = 16,
                min_detours: int = 8, return_detours: bool = False):
  """Host driver: polylines for a batch of routes, with bucketed static sizes.

  Args:
    free: (B, H, W) bool.
    cell_size: (B,) float32.
    start_xy: (B, K, 2) agent positions.
    waypoints_xy: (B, Wp, 2) waypoint positions.
    routes: (B, K, R) int32 waypoint indices, -1 padding.
    max_los_cells: longest straight hop in cells.
    min_capacity: smallest path capacity L to return.
    min_detours: smallest static detour count of `assemble_paths` (a caller
      passing the last call's keeps one compiled size; paths do not depend
      on it).
    return_detours: also return the detour count used.

  Returns:
    paths (B, K, L, 2) float32 and lengths (B, K) int32, L a power of two
    >= every length and >= `min_capacity`; with `return_detours` also the
    static detour count (int).
  """
  routes = np.asarray(routes, np.int32)
  b, k, r = routes.shape
  r_cap = buckets.pow2(max(r, 16))
  if r_cap > r:
    routes = np.pad(routes, ((0, 0), (0, 0), (0, r_cap - r)), constant_values=-1)
  # Host arrays go to the device as they are (jnp.asarray compiles a copy),
  # and the small reductions below run in numpy (an eager jnp reduction
  # compiles a program per shape).
  routes = jax.device_put(routes)
  args = (free, cell_size, start_xy, waypoints_xy, routes)
  need = detour_hops(*args, max_los_cells)
  # Coarse power-of-two buckets (with floors) keep the compiled sizes few.
  most = int(np.max(np.sum(np.asarray(need), axis=(1, 2))))
  num_detours = buckets.pow2(max(8, min_detours, most))
  # The detour length bound starts from the last one that sufficed on this
  # grid shape and doubles when a detour runs out of steps (the paths do not
  # depend on it once it suffices).
  shape = tuple(np.shape(free)[1:])
  num_steps = _remembered_steps(shape)
  capacity = buckets.pow2(max(min_capacity, 2 * r_cap))
  while True:
    paths, lengths, truncated = assemble_paths(*args, need, num_detours,
                                               num_steps, capacity)
    if bool(np.any(np.asarray(truncated))):
      num_steps *= 2
      _remember_steps(shape, num_steps)
      continue
    longest = int(np.max(np.asarray(lengths)))
    if longest <= capacity:
      return (paths, lengths, num_detours) if return_detours else (paths, lengths)
    capacity = buckets.pow2(longest)
