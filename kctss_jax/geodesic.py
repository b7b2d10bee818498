"""Travel distances around blocked cells.

Kernels, all pure, jit-able and vmappable with fixed shapes:

* `distance_fields`: exact shortest-path lengths on the 8-connected grid of
  free cells (no corner cutting) from a set of source cells, by repeated
  directional sweeps until a fixed point.
* `segment_clear`: exact, conservative line-of-sight test of a straight
  segment against the blocked cells.
* `travel_matrix`: obstacle-aware travel distances among a cluster's nodes
  (an agent's start plus waypoints), closed under shortest paths.
* `neighbour_travel_matrix`: travel among many waypoints with line-of-sight
  tests only to each one's nearest neighbours, the rest joined through the
  grid geodesics of a few landmarks (N * M segment tests, not N^2 / 2).

Grid index is ``[row, col]``; world coordinates are ``(x, y)`` metres, with
cell ``(r, c)`` centred at ``((c + 0.5) * cell_size, (r + 0.5) * cell_size)``.
"""
from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

_SQRT2 = math.sqrt(2.0)

# Slack, in cells, for the line-of-sight test: a segment passing within this
# distance of a cell's closed square counts as touching it, so rounding can
# only make the test stricter.
_LOS_EPS = 1e-5


def cell_of(xy, cell_size):
  """Returns the grid cell that contains each point.

  Args:
    xy: (..., 2) float, points (x, y) in metres.
    cell_size: () float, metres per cell.

  Returns:
    (..., 2) int32 cell indices (row, col). Not clipped to any grid.
  """
  xy = jnp.asarray(xy, jnp.float32)
  cr = jnp.floor(xy / cell_size).astype(jnp.int32)
  return cr[..., ::-1]


# ---------------------------------------------------------------------------
# Grid geodesics.
# ---------------------------------------------------------------------------


def _sweep_weights(free, cell_size):
  """Edge weights seen by each of the four sweeps.

  A sweep visits lines (rows or columns) in order and relaxes every cell of a
  line from its three neighbours on the previous line: offsets -1, 0, +1
  along the line. The weight is inf where that edge does not exist, which also
  keeps blocked cells at inf.

  Args:
    free: (H, W) bool.
    cell_size: () float, metres per cell.

  Returns:
    (4, 3, H, W) float32 weights for the sweeps down, up, right, left;
    ``[s, o, r, c]`` is the weight of the edge into cell (r, c) from the
    previous line's neighbour at offset ``o - 1``.
  """
  inf = jnp.float32(jnp.inf)
  orth = jnp.asarray(cell_size, jnp.float32)
  diag = orth * jnp.float32(_SQRT2)
  fp = jnp.pad(free, 1)  # (H + 2, W + 2), blocked outside the map.
  # vert[r, c]: edge (r - 1, c)-(r, c) exists, r in 0..H.
  vert = fp[:-1, 1:-1] & fp[1:, 1:-1]  # (H + 1, W)
  # horz[r, c]: edge (r, c - 1)-(r, c) exists, c in 0..W.
  horz = fp[1:-1, :-1] & fp[1:-1, 1:]  # (H, W + 1)
  # block[r, c]: the 2x2 block with bottom-right cell (r, c) is all free, so
  # both of its diagonals are edges (no corner cutting).
  block = fp[:-1, :-1] & fp[:-1, 1:] & fp[1:, :-1] & fp[1:, 1:]  # (H+1, W+1)

  def weights(minus, mid, plus):
    return jnp.stack([jnp.where(minus, diag, inf), jnp.where(mid, orth, inf),
                      jnp.where(plus, diag, inf)])

  down = weights(block[:-1, :-1], vert[:-1], block[:-1, 1:])
  up = weights(block[1:, :-1], vert[1:], block[1:, 1:])
  right = weights(block[:-1, :-1], horz[:, :-1], block[1:, :-1])
  left = weights(block[:-1, 1:], horz[:, 1:], block[1:, 1:])
  return jnp.stack([down, up, right, left])


def _take_line(x, i, axis):
  """x[..., i, ...] along `axis` for a traced scalar i (a plain slice)."""
  starts = [0] * x.ndim
  starts[axis] = i
  sizes = list(x.shape)
  sizes[axis] = 1
  return lax.squeeze(lax.dynamic_slice(x, starts, sizes), (axis,))


def _put_line(x, line, i, axis):
  """Writes `line` at index i along `axis`, in place inside loops."""
  starts = [0] * x.ndim
  starts[axis] = i
  return lax.dynamic_update_slice(x, jnp.expand_dims(line, axis), starts)


def _sweep(dist, weights, axis, reverse):
  """One directional pass of relaxations, line by line.

  Args:
    dist: (H, W, S) float32 current distances (sources on the minor axis, so
      a line is contiguous in memory for row sweeps).
    weights: (3, H, W) float32 edge weights of this sweep.
    axis: 0 to sweep over rows, 1 over columns.
    reverse: sweep from the last line to the first.

  Returns:
    (H, W, S) float32 distances after the pass.
  """
  n = dist.shape[axis]
  inf_line = jnp.full((1, dist.shape[-1]), jnp.inf, dist.dtype)

  def line(i):
    return n - 1 - i if reverse else i

  def body(t, carry):
    dist, prev = carry
    i = line(t)
    cur = _take_line(dist, i, axis)  # (L, S)
    w = _take_line(weights, i, axis + 1)  # (3, L)
    prev_minus = jnp.concatenate([inf_line, prev[:-1]], axis=0)
    prev_plus = jnp.concatenate([prev[1:], inf_line], axis=0)
    new = jnp.minimum(
        jnp.minimum(cur, prev + w[1][:, None]),
        jnp.minimum(prev_minus + w[0][:, None], prev_plus + w[2][:, None]))
    # `cur` must have no other reader, or the update stops being in place.
    return _put_line(dist, new, i, axis), new

  first = _take_line(dist, line(0), axis)
  return lax.fori_loop(1, n, body, (dist, first))[0]


def _sweep_round(dist, weights):
  """Down, up, right and left sweeps: relaxes every directed edge once."""
  dist = _sweep(dist, weights[0], 0, False)
  dist = _sweep(dist, weights[1], 0, True)
  dist = _sweep(dist, weights[2], 1, False)
  return _sweep(dist, weights[3], 1, True)


def distance_fields_and_rounds(free, sources_rc, source_mask, cell_size):
  """`distance_fields`, plus the number of sweep rounds it took.

  Args:
    free: (H, W) bool, True where robots may go.
    sources_rc: (S, 2) int32 source cells (row, col).
    source_mask: (S,) bool, False for padded sources.
    cell_size: () float, metres per cell.

  Returns:
    dist: (S, H, W) float32, as `distance_fields`.
    rounds: () int32 rounds of four sweeps, including the last one that found
      nothing to improve.
  """
  free = jnp.asarray(free, bool)
  sources_rc = jnp.asarray(sources_rc, jnp.int32)
  h, w = free.shape
  rows = jnp.arange(h, dtype=jnp.int32)[:, None, None]
  cols = jnp.arange(w, dtype=jnp.int32)[None, :, None]
  is_source = ((rows == sources_rc[:, 0]) & (cols == sources_rc[:, 1])
               & source_mask & free[:, :, None])  # (H, W, S)
  dist = jnp.where(is_source, 0.0, jnp.inf).astype(jnp.float32)
  weights = _sweep_weights(free, cell_size)

  # Each round is a full Bellman-Ford pass over all edges, so a round with no
  # improvement means every edge is relaxed: the exact fixed point. Rounds
  # needed grow with how often shortest paths turn back on themselves (few
  # around rectangles, more in mazes).
  def cond(state):
    return state[2]

  def body(state):
    dist, rounds, _ = state
    new = _sweep_round(dist, weights)
    return new, rounds + 1, jnp.any(new < dist)

  dist, rounds, _ = lax.while_loop(
      cond, body, (dist, jnp.int32(0), jnp.bool_(True)))
  return jnp.transpose(dist, (2, 0, 1)), rounds


@jax.jit
def distance_fields(free, sources_rc, source_mask, cell_size):
  """Exact grid geodesic distances from each source cell to every cell.

  Shortest paths on the 8-connected graph of free cells: an orthogonal step
  costs ``cell_size``, a diagonal step ``sqrt(2) * cell_size`` and is allowed
  only when both cells beside it are free (no corner cutting).

  Args:
    free: (H, W) bool, True where robots may go.
    sources_rc: (S, 2) int32 source cells (row, col).
    source_mask: (S,) bool, False for padded sources.
    cell_size: () float, metres per cell.

  Returns:
    (S, H, W) float32 path lengths in metres; inf at blocked and unreachable
    cells, and everywhere for a masked source or one on a blocked cell.
  """
  return distance_fields_and_rounds(free, sources_rc, source_mask,
                                    cell_size)[0]


# ---------------------------------------------------------------------------
# Line of sight.
# ---------------------------------------------------------------------------


def line_of_sight_tables(free):
  """Running counts of blocked cells along columns and along rows.

  `segment_clear` and `travel_matrix` build these from the map; a caller that
  tests many segments of one map (the planner, one travel matrix per agent)
  builds them once and passes them in.

  Args:
    free: (H, W) bool.

  Returns:
    (2, n + 1, n) int32 with n = max(H, W): ``[0, r, c]`` is the number of
    blocked cells in column c above row r; ``[1, c, r]`` the number in row r
    left of column c. Zero-padded past the map.
  """
  h, w = free.shape
  n = max(h, w)
  blocked = (~free).astype(jnp.int32)

  def table(b):
    t = jnp.concatenate([jnp.zeros((1, b.shape[1]), jnp.int32),
                         jnp.cumsum(b, axis=0)], axis=0)
    return jnp.pad(t, ((0, n + 1 - t.shape[0]), (0, n - t.shape[1])))

  return jnp.stack([table(blocked), table(blocked.T)])


def _segment_clear_cells(p, q, tables, shape, max_cells):
  """`segment_clear` in cell units against precomputed prefix tables.

  The segment is cut into strips one cell wide across its major axis. In each
  strip it spans an interval of the minor axis; the closed cells touching that
  interval form one run, checked with two look-ups of a prefix count.

  Args:
    p: (..., 2) float32 one end (x, y) in cells.
    q: (..., 2) float32 the other end (x, y) in cells.
    tables: output of `line_of_sight_tables`.
    shape: static (H, W) of the map.
    max_cells: static int, longest segment (in cells) that can be clear.

  Returns:
    (...) bool.
  """
  h, w = shape
  delta = q - p
  steep = jnp.abs(delta[..., 1]) > jnp.abs(delta[..., 0])
  # Major axis a, minor axis b.
  pa = jnp.where(steep, p[..., 1], p[..., 0])
  pb = jnp.where(steep, p[..., 0], p[..., 1])
  qa = jnp.where(steep, q[..., 1], q[..., 0])
  qb = jnp.where(steep, q[..., 0], q[..., 1])
  swap = qa < pa
  a0, a1 = jnp.where(swap, qa, pa), jnp.where(swap, pa, qa)
  b0, b1 = jnp.where(swap, qb, pb), jnp.where(swap, pb, qb)
  da, db = a1 - a0, b1 - b0
  n_major = jnp.where(steep, h, w)
  n_minor = jnp.where(steep, w, h)

  # Minor coordinate at major coordinate a (broadcast over strips).
  # Multiplying before dividing keeps it exact where a cell-centre segment
  # crosses a grid line, so corner passes are recognised as such.
  safe_da = jnp.where(da > 0, da, 1.0)[..., None]

  def minor_at(a):
    off = ((a - a0[..., None]) * db[..., None]) / safe_da
    return b0[..., None] + jnp.where(da[..., None] > 0, off, 0.0)

  # Strips k whose closed column [k, k + 1] meets [a0, a1], with slack.
  n_strips = max_cells + 3
  k_first = jnp.ceil(a0 - _LOS_EPS).astype(jnp.int32) - 1
  k_last = jnp.floor(a1 + _LOS_EPS).astype(jnp.int32)
  k = k_first[..., None] + jnp.arange(n_strips, dtype=jnp.int32)
  active = k <= k_last[..., None]
  kf = k.astype(jnp.float32)
  b_lo_a = minor_at(jnp.clip(kf, a0[..., None], a1[..., None]))
  b_hi_a = minor_at(jnp.clip(kf + 1.0, a0[..., None], a1[..., None]))
  b_lo = jnp.minimum(b_lo_a, b_hi_a)
  b_hi = jnp.maximum(b_lo_a, b_hi_a)
  m0 = jnp.ceil(b_lo - _LOS_EPS).astype(jnp.int32) - 1
  m1 = jnp.floor(b_hi + _LOS_EPS).astype(jnp.int32)

  inside = ((k >= 0) & (k < n_major[..., None]) & (m0 >= 0)
            & (m1 < n_minor[..., None]))
  t = jnp.broadcast_to(steep[..., None], k.shape).astype(jnp.int32)
  n = tables.shape[-1]
  kc = jnp.clip(k, 0, n - 1)
  count = (tables[t, jnp.clip(m1 + 1, 0, n), kc]
           - tables[t, jnp.clip(m0, 0, n), kc])
  strip_clear = ~active | (inside & (count == 0))

  length = jnp.sqrt(jnp.sum(delta * delta, axis=-1))
  fits = (length <= max_cells) & (k_last - k_first + 1 <= n_strips)
  return fits & jnp.all(strip_clear, axis=-1)


@functools.partial(jax.jit, static_argnames=("max_cells",))
def segment_clear(p_xy, q_xy, free, cell_size, max_cells):
  """Whether the straight segment from p to q stays on free cells.

  Exact and conservative: the segment is clear iff every cell whose closed
  square it touches (edges and corners included) is free and inside the map,
  so grazing a blocked cell's side or passing through a corner it shares is
  not clear. Segments longer than ``max_cells`` cells are reported not clear,
  which keeps the work a fixed ``max_cells + 3`` strips per segment.

  Args:
    p_xy: (..., 2) float, one end (x, y) in metres.
    q_xy: (..., 2) float, other end (x, y) in metres; broadcasts with p_xy.
    free: (H, W) bool, True where robots may go.
    cell_size: () float, metres per cell.
    max_cells: static int, longest segment, in cells, that may be clear.

  Returns:
    (...) bool, the broadcast leading shape of p_xy and q_xy.
  """
  free = jnp.asarray(free, bool)
  p = jnp.asarray(p_xy, jnp.float32) / cell_size
  q = jnp.asarray(q_xy, jnp.float32) / cell_size
  p, q = jnp.broadcast_arrays(p, q)
  return _segment_clear_cells(p, q, line_of_sight_tables(free), free.shape,
                              max_cells)


# ---------------------------------------------------------------------------
# Travel matrix.
# ---------------------------------------------------------------------------


def _floyd_warshall(dist):
  """All-pairs shortest paths of an (N, N) float32 weight matrix."""
  def body(k, d):
    via = (lax.dynamic_index_in_dim(d, k, 1, keepdims=True)
           + lax.dynamic_index_in_dim(d, k, 0, keepdims=True))
    return jnp.minimum(d, via)

  return lax.fori_loop(0, dist.shape[0], body, dist)


def _pivot_closure(dist, mask, num_pivots: int):
  """Shortest paths whose intermediate nodes are among ``num_pivots`` pivots.

  The Floyd-Warshall passes of `_floyd_warshall`, over evenly spaced valid
  nodes only (by rank among the valid nodes, so padding never moves them):
  O(N^2 P) instead of O(N^3). Every entry stays the length of a real path.
  """
  n_valid = jnp.sum(mask).astype(jnp.int32)
  order = jnp.argsort(~mask, stable=True).astype(jnp.int32)
  rank = (jnp.arange(num_pivots, dtype=jnp.int32) * n_valid) // num_pivots
  pivots = order[jnp.minimum(rank, dist.shape[0] - 1)]

  def body(q, d):
    k = pivots[q]
    via = (lax.dynamic_index_in_dim(d, k, 1, keepdims=True)
           + lax.dynamic_index_in_dim(d, k, 0, keepdims=True))
    return jnp.minimum(d, via)

  return lax.fori_loop(0, num_pivots, body, dist)


@functools.partial(jax.jit, static_argnames=("max_los_cells", "pivots"))
def travel_matrix(points_xy, mask, start_dist, free, cell_size,
                  max_los_cells, los_tables=None, pivots=None):
  """Obstacle-aware travel distances among a cluster's nodes.

  Node 0 is the agent's start, nodes 1.. are waypoints. Direct edges: node 0
  to node j costs ``start_dist[j]`` (a grid geodesic); two waypoints are
  joined by their straight segment when `segment_clear` holds. All-pairs
  shortest paths over these edges then give, for every pair, the length of a
  real obstacle-free path: the Euclidean distance where the segment is clear,
  otherwise the best detour through other nodes (through node 0 at worst).

  The caller guarantees that every valid node is reachable from node 0
  (``start_dist`` finite), so every valid entry is finite; an unreachable
  valid node would keep inf entries.

  Args:
    points_xy: (N, 2) float32 node positions (x, y) in metres; waypoints at
      cell centres.
    mask: (N,) bool, True for real nodes; node 0 must be True.
    start_dist: (N,) float32 grid geodesic from node 0 to each node, in
      metres (inf if unreachable).
    free: (H, W) bool, True where robots may go.
    cell_size: () float, metres per cell.
    max_los_cells: static int, longest waypoint-to-waypoint segment, in cells,
      tested for line of sight.
    los_tables: optional `line_of_sight_tables(free)`, computed once by a
      caller that builds many matrices on one map.
    pivots: static; None closes the graph under all shortest paths
      (Floyd-Warshall, O(N^3)); an int P < N closes it through P evenly
      spaced valid nodes only (O(N^2 P)): every entry is still the length
      of a real obstacle-free path, at most the direct one, and at least the
      exact closure; 0 keeps the direct edges (inf where there is none).

  Returns:
    (N, N) float32 symmetric distances in metres, zero diagonal; rows and
    columns of masked nodes are 0.
  """
  points_xy = jnp.asarray(points_xy, jnp.float32)
  start_dist = jnp.asarray(start_dist, jnp.float32)
  n = points_xy.shape[0]
  # Waypoint pairs i < j, both >= 1, enumerated statically so each segment is
  # tested once and the matrix is filled by a gather, not a scatter.
  iu, ju = np.triu_indices(max(n - 1, 0), 1)
  iu, ju = iu + 1, ju + 1
  n_pairs = iu.shape[0]
  pair_index = np.full((n, n), n_pairs, np.int32)
  pair_index[iu, ju] = np.arange(n_pairs)
  pair_index[ju, iu] = np.arange(n_pairs)

  p, q = points_xy[iu], points_xy[ju]
  if los_tables is None:
    los_tables = line_of_sight_tables(jnp.asarray(free, bool))
  clear = _segment_clear_cells(p / cell_size, q / cell_size, los_tables,
                               np.shape(free), max_los_cells)
  euclid = jnp.sqrt(jnp.sum((q - p) ** 2, axis=-1))
  pair_dist = jnp.concatenate(
      [jnp.where(clear, euclid, jnp.inf), jnp.full((1,), jnp.inf)])
  dist = pair_dist[pair_index]

  node = np.arange(n)
  dist = jnp.where((node == 0)[:, None], start_dist[None, :], dist)
  dist = jnp.where((node == 0)[None, :], start_dist[:, None], dist)
  dist = jnp.where(np.eye(n, dtype=bool), 0.0, dist)
  valid = mask[:, None] & mask[None, :]
  # Masked nodes carry no edges, so they are never used as a detour.
  dist = jnp.where(valid, dist, jnp.inf)
  if pivots is None or pivots >= n:
    dist = _floyd_warshall(dist)
  elif pivots > 0:
    dist = _pivot_closure(dist, mask, pivots)
  return jnp.where(valid, dist, 0.0)


# ---------------------------------------------------------------------------
# Travel matrix from near neighbours and landmarks.
# ---------------------------------------------------------------------------


def nearest_nodes(points_xy, mask, count: int):
  """Each node's nearest valid other nodes by straight-line distance.

  Ranked by squared distance (exact for cell centres). Ties go to the
  lower index, and masked nodes are never picked, so with the valid nodes
  first the lists do not depend on how much padding follows.

  Args:
    points_xy: (N, 2) float32 positions (x, y) in metres.
    mask: (N,) bool, True for real nodes.
    count: static list length M (at most N - 1).

  Returns:
    nbr: (N, M) int32 node indices, -1 where there is none (and on masked
      rows).
    euclid: (N, M) float32 straight-line metres to them (inf where -1).
  """
  n = points_xy.shape[0]
  count = min(count, max(n - 1, 0))
  # Per coordinate, not over an (N, N, 2) difference: one elementwise
  # fusion, several times faster on the CPU, and the same values.
  x, y = points_xy[:, 0], points_xy[:, 1]
  d2 = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
  node = jnp.arange(n)
  allowed = mask[:, None] & mask[None, :] & (node[:, None] != node[None, :])
  neg, idx = lax.top_k(jnp.where(allowed, -d2, -jnp.inf), count)
  ok = jnp.isfinite(neg)
  idx = jnp.where(ok, idx, -1).astype(jnp.int32)
  gap = points_xy[jnp.maximum(idx, 0)] - points_xy[:, None, :]
  euclid = jnp.sqrt(jnp.sum(gap * gap, axis=-1))
  return idx, jnp.where(ok, euclid, jnp.inf)


# `_landmark_closure` on matrices of at least this many rows works on the
# upper triangle of CLOSURE_PARTS x CLOSURE_PARTS blocks and mirrors it: on
# 1792 waypoints with 82 landmarks 22 ms against 39 ms for the whole
# matrix, the same values.
CLOSURE_TILED_FROM = 256
CLOSURE_PARTS = 4


def _closure_block(dist, rows_a, rows_b):
  """min(dist[i, j], rows_a[l, i] + rows_b[l, j]) over l, one fused sweep."""
  for i in range(rows_a.shape[0]):
    dist = jnp.minimum(dist, rows_a[i][:, None] + rows_b[i][None, :])
  return dist


def _landmark_closure(dist, rows):
  """min(dist[i, j], rows[l, i] + rows[l, j]) over the landmarks l.

  Unrolled over the (static, few) landmarks: XLA fuses the passes into one
  sweep over the matrix, several times faster than a loop of passes. From
  `CLOSURE_TILED_FROM` rows only the blocks on and above the diagonal are
  swept and the rest is their transpose: the same values where ``dist`` is
  symmetric (a sum of two lengths is the same either way round).

  Args:
    dist: (N, N) float32, symmetric.
    rows: (L, N) float32 path lengths from each landmark to each node.
  """
  n = dist.shape[0]
  if n < CLOSURE_TILED_FROM:
    return _closure_block(dist, rows, rows)
  edge = [(n * i) // CLOSURE_PARTS for i in range(CLOSURE_PARTS + 1)]
  part = [slice(edge[i], edge[i + 1]) for i in range(CLOSURE_PARTS)]
  block = {(a, b): _closure_block(dist[part[a], part[b]], rows[:, part[a]],
                                  rows[:, part[b]])
           for a in range(CLOSURE_PARTS) for b in range(a, CLOSURE_PARTS)}
  return jnp.concatenate([
      jnp.concatenate([block[a, b] if b >= a else block[b, a].T
                       for b in range(CLOSURE_PARTS)], axis=1)
      for a in range(CLOSURE_PARTS)], axis=0)


def _relax_through_neighbours(dist, nbr, edge):
  """One round of paths i -> (direct edge) -> nbr[i, m] -> ... -> j.

  Args:
    dist: (N, N) float32 current lengths.
    nbr: (N, M) int32 neighbour lists (-1: none).
    edge: (N, M) float32 direct edge lengths to them (inf: no edge).

  Returns:
    (N, N) float32, symmetric if `dist` is.
  """
  def body(m, d):
    via = edge[:, m][:, None] + dist[jnp.maximum(nbr[:, m], 0)]
    return jnp.minimum(d, jnp.where((nbr[:, m] >= 0)[:, None], via, jnp.inf))

  out = lax.fori_loop(0, nbr.shape[1], body, dist)
  return jnp.minimum(out, out.T)


@functools.partial(jax.jit, static_argnames=("max_los_cells", "neighbours",
                                             "pivots", "relax_rounds"))
def neighbour_travel_matrix(points_xy, mask, free, cell_size, max_los_cells,
                            neighbours, pivots, landmark_dist=None,
                            los_tables=None, relax_rounds=1):
  """Obstacle-aware travel among waypoints without testing every pair.

  Every entry is the length of a real obstacle-free path, built from:

  * straight segments between each waypoint and its ``neighbours`` nearest
    waypoints (straight-line order), where `segment_clear` holds;
  * grid geodesics (`distance_fields`) from ``pivots`` waypoints evenly
    spaced by rank among the valid ones, and the caller's
    ``landmark_dist`` rows (e.g. the agents' starts): a pair is joined
    through the landmark where that is shorter;
  * ``relax_rounds`` rounds of paths that first take a straight neighbour
    edge (around a wall that hides a near pair from each other).

  A tested pair with line of sight gets exactly its straight-line length;
  line-of-sight tests cost N * neighbours segments instead of N^2 / 2, and
  the closure O(N^2 (pivots + L + relax_rounds * neighbours)). With the
  valid waypoints first, padding changes nothing.

  Args:
    points_xy: (N, 2) float32 waypoint positions (x, y) in metres, at cell
      centres (the geodesic legs run between cell centres).
    mask: (N,) bool, True for real waypoints.
    free: (H, W) bool, True where robots may go.
    cell_size: () float, metres per cell.
    max_los_cells: static int, longest segment, in cells, tested for sight.
    neighbours: static int, waypoints tested for sight from each waypoint.
    pivots: static int >= 0, waypoints whose grid geodesics serve as
      landmarks.
    landmark_dist: optional (L, N) float32 metres of real paths from other
      landmarks to each waypoint (inf: none).
    los_tables: optional `line_of_sight_tables(free)`.
    relax_rounds: static int >= 0.

  Returns:
    (N, N) float32 symmetric metres, zero diagonal, inf between waypoints
    with no path found; 0 on masked rows and columns.
  """
  points_xy = jnp.asarray(points_xy, jnp.float32)
  mask = jnp.asarray(mask, bool)
  free = jnp.asarray(free, bool)
  n = points_xy.shape[0]
  if los_tables is None:
    los_tables = line_of_sight_tables(free)
  nbr, euclid = nearest_nodes(points_xy, mask, neighbours)         # (N, M)
  q = points_xy[jnp.maximum(nbr, 0)]                               # (N, M, 2)
  p = jnp.broadcast_to(points_xy[:, None, :], q.shape)
  clear = _segment_clear_cells(p / cell_size, q / cell_size, los_tables,
                               free.shape, max_los_cells) & (nbr >= 0)
  edge = jnp.where(clear, euclid, jnp.inf)                         # (N, M)
  rows = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], nbr.shape)
  cols = jnp.where(nbr >= 0, nbr, n)
  # Each direction its own scatter: the matrix is symmetric without a
  # transpose pass. (One scatter of the two concatenated took 15 ms more on
  # 1792 waypoints: XLA fused the line-of-sight tests into the concatenation
  # and ran them twice, on one thread. The same values.)
  dist = jnp.full((n, n), jnp.inf, jnp.float32).at[rows, cols].min(
      edge, mode="drop").at[cols, rows].min(edge, mode="drop")
  node = jnp.arange(n)
  dist = jnp.where(node[:, None] == node[None, :], 0.0, dist)

  landmarks = []
  if pivots > 0:
    n_valid = jnp.sum(mask).astype(jnp.int32)
    order = jnp.argsort(~mask, stable=True).astype(jnp.int32)
    rank = (jnp.arange(pivots, dtype=jnp.int32) * n_valid) // pivots
    pivot = order[jnp.minimum(rank, n - 1)]
    rc = cell_of(points_xy, cell_size)                             # (N, 2)
    fields = distance_fields(free, rc[pivot], mask[pivot], cell_size)
    h, w = free.shape
    r = jnp.clip(rc[:, 0], 0, h - 1)
    c = jnp.clip(rc[:, 1], 0, w - 1)
    landmarks.append(fields[:, r, c])                              # (P, N)
  if landmark_dist is not None:
    landmarks.append(jnp.asarray(landmark_dist, jnp.float32))
  valid = mask[:, None] & mask[None, :]
  if landmarks:
    rows_l = jnp.where(mask[None, :], jnp.concatenate(landmarks), jnp.inf)
    dist = _landmark_closure(dist, rows_l)
  dist = jnp.where(valid, dist, jnp.inf)
  for _ in range(relax_rounds):
    dist = _relax_through_neighbours(dist, nbr, edge)
  return jnp.where(valid, dist, 0.0)
