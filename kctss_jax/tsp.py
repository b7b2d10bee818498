"""Batched TSP solver: a memetic genetic algorithm with 2-opt and Or-opt.

One concept in one file (the solver: its moves, population and driver).

`solve` plans one tour per instance of a batch in a single jit-able call. Each
instance is solved by the same fixed-shape program, vmapped over the batch:

1. The valid nodes are compacted to the front (node 0 first, then the other
   valid nodes in index order). All work happens on positions of this compact
   order, so masked nodes and extra padding never enter a move or a random
   draw, and an instance gives the same tour alone or inside a padded batch.
2. Both objectives become a Hamiltonian path with two fixed ends: node 0 at
   position 0 and a tail slot after the last valid node. The tail costs 0 to
   reach for an open path and ``dist[0, j]`` for a closed cycle.
3. A few child slots start from nearest-neighbour tours (the first exact,
   the rest on randomly perturbed distances) and are improved by
   best-improvement local search over 2-opt and Or-opt moves (segments of 1 to
   3 nodes, either way round).
4. Steady-state GA: a slot whose tour reaches a local optimum offers it to the
   population (it replaces the worst member if better and distinct, so the
   best is never lost) and restarts from a new child: an order crossover (OX)
   of two tournament-selected parents and/or a short double-bridge kick.
"""
from __future__ import annotations

from typing import Literal

import functools

import jax
import jax.numpy as jnp

from kctss_jax import counter_rng
from kctss_jax.ordered import ordered_sum
from kctss_jax.types import TSPConfig

_INF = jnp.inf
# Or-opt segment lengths; the 2-opt move shares the length-2 forward term.
_OR_LENGTHS = (1, 2, 3)
# A move must gain more than this fraction of the instance's largest distance,
# so float32 rounding cannot make the search cycle between equal tours.
_REL_TOL = 1e-5


def config_for(n: int, objective: Literal["path", "cycle"] = "path"
               ) -> TSPConfig:
  """Returns default solver settings sized for instances of ``n`` nodes.

  Args:
    n: padded number of nodes N (the static size of the instance arrays).
    objective: "path" (open path from node 0) or "cycle" (closed tour).

  Returns:
    A `TSPConfig` whose effort grows with ``n``.
  """
  # A step examines one node, so effort scales with the instance's own
  # number of valid nodes (`steps_per_node`): an instance padded into a
  # larger bucket runs no more steps than it needs.
  if n <= 16:
    return TSPConfig(objective=objective, steps=0, steps_per_node=6,
                     moves_per_round=8, chunk=64, kick_span=6)
  if n <= 32:
    return TSPConfig(objective=objective, steps=0, steps_per_node=8,
                     moves_per_round=8, chunk=64, kick_span=10)
  if n <= 64:
    return TSPConfig(objective=objective, steps=0, steps_per_node=8,
                     moves_per_round=8, chunk=64, kick_span=16)
  return TSPConfig(objective=objective, steps=0, steps_per_node=6,
                   moves_per_round=8, chunk=64, kick_span=24)


def tour_length(dist: jax.Array, tours: jax.Array, mask: jax.Array,
                objective: Literal["path", "cycle"] = "path") -> jax.Array:
  """Length of tours given as node lists with -1 padding.

  Args:
    dist: (B, N, N) float distances.
    tours: (B, N) int32 node indices, node 0 first, -1 after the last node.
    mask: (B, N) bool valid nodes; only used to ignore entries of ``tours``
      that name masked nodes (there are none in `solve`'s output).
    objective: "path" sums the open path from ``tours[:, 0]``; "cycle" adds the
      edge from the last node back to ``tours[:, 0]``.

  Returns:
    (B,) float32 lengths.
  """
  def one(d, t, m):
    safe = jnp.maximum(t, 0)
    on = (t >= 0) & m[safe]
    hop = d[safe[:-1], safe[1:]]
    length = ordered_sum(jnp.where(on[:-1] & on[1:], hop, 0.0))
    if objective == "cycle":
      count = jnp.sum(on)
      last = safe[jnp.maximum(count - 1, 0)]
      length = length + jnp.where(count >= 2, d[last, safe[0]], 0.0)
    return length.astype(jnp.float32)
  return jax.vmap(one)(dist, tours, mask)


# ----------------------------------------------------------------------------
# ----------------------------------------------------------------------------
# Compact working form of one instance.


def _working_matrix(dist: jax.Array, order: jax.Array, n: jax.Array,
                    objective: str) -> jax.Array:
  """Distances between compact positions, with tail slots appended.

  Args:
    dist: (N, N) distances of one instance.
    order: (N,) int32 original node of each compact index, valid nodes first.
    n: () int32 number of valid nodes.
    objective: "path" or "cycle".

  Returns:
    (N + 1, N + 1) float32 matrix W. Entries between valid indices (< n) are
    distances; every index >= n is a tail slot: reaching it from valid index s
    costs 0 (path) or ``dist[0, s]`` (cycle), and tail-to-tail costs 0.
  """
  size = order.shape[0] + 1
  idx = jnp.arange(size)
  node = jnp.concatenate([order, order[:1]])
  w = dist.astype(jnp.float32)[node[:, None], node[None, :]]
  is_valid = idx < n
  if objective == "cycle":
    # Index 0 gets a zero end cost so a single-node tour has length 0.
    end_cost = jnp.where(idx == 0, 0.0, w[0])
  else:
    end_cost = jnp.zeros((size,), jnp.float32)
  end_cost = jnp.where(is_valid, end_cost, 0.0)
  both_valid = is_valid[:, None] & is_valid[None, :]
  tail_row = jnp.where(is_valid[:, None], end_cost[:, None], end_cost[None, :])
  return jnp.where(both_valid, w, tail_row)


def _path_cost(w: jax.Array, t: jax.Array) -> jax.Array:
  """Cost of visiting compact positions in order ``t``: (M,) -> ()."""
  return ordered_sum(w[t[:-1], t[1:]])


# ----------------------------------------------------------------------------
# Local search: first improvement over candidate 2-opt and Or-opt moves, one
# node at a time, with don't-look bits.
#
# A tour ``t`` (M,) holds compact indices by position; edge k joins positions
# k and k + 1. Positions 0 and >= n never move. Moves are only tried where a
# new edge joins a node to one of its K nearest neighbours (the tail slot n
# counts as a neighbour, so path ends can move). Each search step takes the
# lowest active node, applies its best candidate move if that gains, and
# reactivates the end nodes of every changed edge; otherwise the node turns
# inactive. A tour with no active node is a local optimum. A step costs
# O(K + M) instead of a full O(M^2) scan.
#
# The candidates of the node at position x, per neighbour c at position pc:
#   2-opt adding edge (t[x], c) and joining the successors or the
#   predecessors of the two;
#   Or-opt of a segment of length L in 1..3 that starts or ends at x,
#   inserted next to c, after or before it.


def _neighbours(w: jax.Array, n: jax.Array, k: int) -> jax.Array:
  """K nearest valid indices of every valid index; the tail slot n counts.

  Args:
    w: (M, M) working matrix.
    n: () int32 number of valid nodes.
    k: static list length (at most M - 1).

  Returns:
    (M, K) int32 neighbour indices, M where there is none (rows >= n too).
  """
  size = w.shape[0]
  idx = jnp.arange(size)
  allowed = ((idx[None, :] <= n) & (idx[None, :] != idx[:, None])
             & (idx[:, None] < n))
  # Ties go to the lower index (top_k is stable), independent of padding.
  neg, nbr = jax.lax.top_k(jnp.where(allowed, -w, -_INF), k)
  return jnp.where(jnp.isfinite(neg), nbr, size).astype(jnp.int32)


def _inverse(t: jax.Array) -> jax.Array:
  """Position of every index in tour ``t``: (M,) -> (M,)."""
  return jnp.zeros_like(t).at[t].set(jnp.arange(t.shape[0], dtype=t.dtype))


def _node_move(w: jax.Array, nbr: jax.Array, t: jax.Array, pos: jax.Array,
               x: jax.Array, n: jax.Array):
  """Best candidate move of the node at position ``x``.

  Args:
    w: (M, M) symmetric working matrix.
    nbr: (M, K) int32 neighbour lists from `_neighbours`.
    t: (M,) int32 tour; ``pos`` its inverse.
    x: () int32 position.
    n: () int32 number of valid nodes.

  Returns:
    (delta, code): the change of cost (float32, inf if no move is valid) and
    the move packed by `_pack`.
  """
  terms = lambda cost: _node_terms(cost, nbr, t, pos, x, n)
  if t.shape[0] > _ONE_GATHER_ABOVE:
    return _one_gather(w, terms)
  return terms(lambda u, v: w[u, v])


# Working-matrix side above which a step reads ``w`` in one gather
# (`_one_gather`). Below it the per-term gathers of a step count under
# `xla_flags.THRESHOLD` anyway (14 reads of a 0.4 MB matrix at 320 nodes,
# 5.8 MB), and the programs of small instances stay as they were (the same
# values either way).
_ONE_GATHER_ABOVE = 321


def _one_gather(w: jax.Array, terms):
  """``terms(cost)`` with every ``cost(u, v)`` read from ``w`` in one gather.

  ``terms`` runs twice: once to collect its (u, v) index pairs (the values it
  computes then are dropped), once on the gathered values, in the same order.
  XLA's cost model counts each gather of ``w`` as a read of all of ``w``, so
  one gather instead of one per term makes a search step's loop look as
  small as it is (`xla_flags`).
  """
  pairs = []

  def collect(u, v):
    pairs.append((u, v))
    return jnp.zeros(jnp.broadcast_shapes(jnp.shape(u), jnp.shape(v)),
                     w.dtype)

  terms(collect)
  shape = jnp.broadcast_shapes(*[jnp.broadcast_shapes(jnp.shape(u),
                                                      jnp.shape(v))
                                 for u, v in pairs])
  flat = lambda i: jnp.stack([jnp.broadcast_to(pair[i], shape)
                              for pair in pairs])
  values = iter(list(w[flat(0), flat(1)]))

  def read(u, v):
    value = next(values)
    # A scalar term was broadcast to the common shape: its first entry.
    wanted = jnp.broadcast_shapes(jnp.shape(u), jnp.shape(v))
    return value.reshape(-1)[0] if wanted == () else value.reshape(wanted)

  return terms(read)


def _node_terms(cost, nbr, t, pos, x, n):
  """`_node_move` with the distances read through ``cost(u, v)``."""
  size = t.shape[0]
  field = _field(size)
  at = lambda p: t[jnp.clip(p, 0, size - 1)]
  edge = lambda p: cost(at(p), at(p + 1))   # edge p: positions p, p + 1
  c = nbr[t[x]]                             # (K,)
  has = c < size
  c = jnp.minimum(c, size - 1)
  pc = jnp.where(has, pos[c], -size)        # none: far out of range
  a = t[x]
  w_ac = cost(a, c)
  c_next, c_prev = at(pc + 1), at(pc - 1)
  e_c, e_cm = edge(pc), edge(pc - 1)
  e_x, e_xm = edge(x), edge(x - 1)

  deltas, codes = [], []
  # 2-opt on edges (p, p + 1), (q, q + 1), p < q: reverse p + 1 .. q.
  for ends, e_a, e_b, other in (
      ((x, pc), e_x, e_c, cost(at(x + 1), c_next)),
      ((x - 1, pc - 1), e_xm, e_cm, cost(at(x - 1), c_prev))):
    p = jnp.minimum(*ends)
    q = jnp.maximum(*ends)
    ok = (p >= 0) & (p < q) & (q <= n - 1)
    deltas.append(jnp.where(ok, w_ac + other - e_a - e_b, _INF))
    codes.append(_pack(0, p, q, 0, 0, field))
  # Or-opt: segment i .. i + L - 1 moves into edge (j, j + 1).
  for seg in _OR_LENGTHS:
    # Segment starting at x: first = t[x], last = t[x + L - 1].
    last = at(x + seg - 1)
    gain_start = e_xm + edge(x + seg - 1) - cost(at(x - 1), at(x + seg))
    # Segment ending at x: first = t[x - L + 1], last = t[x].
    first = at(x - seg + 1)
    gain_end = edge(x - seg) + e_x - cost(at(x - seg), at(x + 1))
    for start, j, rev, tail_w, e_j in (
        # starts at x; after c: c, first .. last, c_next
        (True, pc, 0, cost(last, c_next), e_c),
        # starts at x; before c: c_prev, last .. first, c
        (True, pc - 1, 1, cost(c_prev, last), e_cm),
        # ends at x; after c: c, last .. first, c_next
        (False, pc, 1, cost(first, c_next), e_c),
        # ends at x; before c: c_prev, first .. last, c
        (False, pc - 1, 0, cost(c_prev, first), e_cm)):
      if seg == 1 and not start:
        continue                            # same moves as the start case
      i = x if start else x - (seg - 1)
      gain = gain_start if start else gain_end
      ok = ((i >= 1) & (i + seg - 1 <= n - 1) & (j >= 0) & (j <= n - 1)
            & ((j <= i - 2) | (j >= i + seg)))
      deltas.append(jnp.where(ok, w_ac + tail_w - e_j - gain, _INF))
      codes.append(_pack(1, i, j, seg, rev, field))
  delta = jnp.stack([jnp.broadcast_to(d, c.shape) for d in deltas], -1)
  code = jnp.stack([jnp.broadcast_to(cd, c.shape) for cd in codes], -1)
  delta, code = delta.reshape(-1), code.reshape(-1)
  lowest = jnp.min(delta)
  flat = jnp.min(jnp.where(delta == lowest, jnp.arange(delta.shape[0]),
                           delta.shape[0]))
  return lowest, code[jnp.minimum(flat, delta.shape[0] - 1)]


# Width of a position field of a packed move: positions of a valid move are
# below N (= M - 1), so 9 bits hold every instance of up to 512 nodes. Larger
# instances widen the field to the next power of two; the code
# ((kind * 4 + seg) * 2 + rev) < 16 times field^2 fits an int32 up to
# field 2^13, so instances of up to `MAX_NODES` nodes.
_MIN_FIELD = 1 << 9
MAX_NODES = 1 << 13


def _field(size: int) -> int:
  """Static position field width for a working matrix of side ``size`` = M.

  Args:
    size: M = N + 1, the working matrix side.

  Returns:
    512 for N <= 512 (the program of those sizes is unchanged), else the
    smallest power of two >= N.

  Raises:
    ValueError: for N > `MAX_NODES` (the packed move would overflow int32).
  """
  nodes = size - 1
  if nodes > MAX_NODES:
    raise ValueError(f"dist: at most {MAX_NODES} nodes per instance, got {nodes}")
  return max(_MIN_FIELD, 1 << max(0, (nodes - 1).bit_length()))


def _pack(kind, i, j, seg, rev, field: int = _MIN_FIELD):
  """One int32 naming a move: kind 0 = 2-opt (i, j) = (p, q), 1 = Or-opt.

  ``field`` (static, from `_field`) is the width of the position fields.
  """
  return (((kind * 4 + seg) * 2 + rev) * field + i) * field + j


def _unpack(code, field: int = _MIN_FIELD):
  j = code % field
  i = (code // field) % field
  rest = code // (field * field)
  return rest // 8, i, j, (rest // 2) % 4, rest % 2


def _move_source(kind, i, j, seg, rev, size: int) -> jax.Array:
  """Source position of every position after a move (the move as a gather).

  Args:
    kind, i, j, seg, rev: () int32 move fields (see `_pack`).
    size: M.

  Returns:
    (M,) int32 ``src`` such that the new tour is ``t[src]``.
  """
  k = jnp.arange(size)
  two_opt = jnp.where((k > i) & (k <= j), i + j + 1 - k, k)
  seg_node = lambda off: jnp.where(rev == 1, i + seg - 1 - off, i + off)
  # Segment moves right, to after position j (j >= i + L).
  right = jnp.where((k >= i) & (k <= j - seg), k + seg,
                    jnp.where((k > j - seg) & (k <= j),
                              seg_node(k - (j - seg + 1)), k))
  # Segment moves left, to after position j (j <= i - 2).
  left = jnp.where((k > j) & (k <= j + seg), seg_node(k - j - 1),
                   jnp.where((k > j + seg) & (k <= i + seg - 1), k - seg, k))
  return jnp.where(kind == 0, two_opt, jnp.where(j > i, right, left))


def _search_step(w: jax.Array, nbr: jax.Array, t: jax.Array, pos: jax.Array,
                 active: jax.Array, n: jax.Array, tol: jax.Array):
  """One don't-look-bit step on the lowest active node.

  Args:
    w: (M, M) working matrix; ``nbr`` its (M, K) neighbour lists.
    t: (M,) int32 tour; ``pos`` its inverse.
    active: (M,) bool nodes (compact indices) still to examine.
    n: () int32 number of valid nodes.
    tol: () float32 least gain a move must make.

  Returns:
    (t, pos, active) after the step.
  """
  size = t.shape[0]
  idx = jnp.arange(size)
  node = jnp.argmax(active)
  any_active = active[node]
  delta, code = _node_move(w, nbr, t, pos, pos[node], n)
  improved = any_active & (delta < -tol)
  kind, i, j, seg, rev = _unpack(code, _field(size))
  src = jnp.where(improved, _move_source(kind, i, j, seg, rev, size), idx)
  # The reverse move maps new positions back: its source is the inverse.
  back_i = jnp.where(kind == 0, i, jnp.where(j > i, j - seg + 1, j + 1))
  back_j = jnp.where(kind == 0, j, jnp.where(j > i, i - 1, i + seg - 1))
  dest = jnp.where(improved,
                   _move_source(kind, back_i, back_j, seg, rev, size), idx)
  # End nodes of the removed edges: 2-opt (i, i+1), (j, j+1); Or-opt
  # (i-1, i), (i+L-1, i+L), (j, j+1).
  ends = jnp.where(kind == 0, jnp.stack([i, i + 1, j, j + 1, j, j]),
                   jnp.stack([i - 1, i, i + seg - 1, i + seg, j, j + 1]))
  touched = t[jnp.clip(ends, 0, size - 1)]
  wake = (improved & (idx < n)
          & jnp.any(idx[:, None] == touched[None, :], axis=1))
  active = (active & ~((idx == node) & ~improved)) | wake
  return t[src], dest[pos], active


# ----------------------------------------------------------------------------
# Construction, variation and selection.


def _nearest_neighbour(w: jax.Array, n: jax.Array) -> jax.Array:
  """Greedy nearest-neighbour tour from position 0 over valid indices.

  Args:
    w: (M, M) distances to follow (may be perturbed).
    n: () int32 number of valid nodes.

  Returns:
    (M,) int32 tour; positions >= n hold their own index.
  """
  size = w.shape[0]
  idx = jnp.arange(size)

  def step(carry, s):
    cur, visited = carry
    nearest = jnp.argmin(jnp.where(visited | (idx >= n), _INF, w[cur]))
    nxt = jnp.where(s < n, nearest, s).astype(jnp.int32)
    return (nxt, visited | (idx == nxt)), nxt

  start = (jnp.int32(0), idx == 0)
  _, rest = jax.lax.scan(step, start, jnp.arange(1, size))
  return jnp.concatenate([jnp.zeros((1,), jnp.int32), rest])


def _noisy_matrix(seed: jax.Array, w: jax.Array, noise: jax.Array
                  ) -> jax.Array:
  """Symmetric multiplicative noise on w; entry (a, b) depends on (seed, a, b).

  Each entry is a hash of its own coordinates, so padding does not change the
  noise of valid entries.
  """
  idx = jnp.arange(w.shape[0])
  lo = jnp.minimum(idx[:, None], idx[None, :])
  hi = jnp.maximum(idx[:, None], idx[None, :])
  return w * (1.0 + noise * counter_rng.uniform(seed, lo, hi))


def _bridge_maps(draws: jax.Array, n: jax.Array, span: int, size: int):
  """The double-bridge kick as maps between positions (see `_double_bridge`).

  Args:
    draws: (3,) U[0, 1) values choosing the first cut and the two lengths.
    n: () int32 number of valid nodes.
    span: static longest segment.
    size: static tour length M.

  Returns:
    src: (M,) int32, the kicked tour is ``t[src]``; dst: (M,) int32, its
    inverse (the new position of each old one). Both the identity when
    n < 4.
  """
  first = 1 + _draw_int(draws[0], jnp.maximum(n - 2, 1))
  len_b = 1 + _draw_int(draws[1], span)
  len_c = 1 + _draw_int(draws[2], span)
  mid = jnp.minimum(first + len_b, n - 1)
  end = jnp.minimum(mid + len_c, n)
  k = jnp.arange(size)
  c_len = end - mid
  src = jnp.where((k >= first) & (k < first + c_len), mid + (k - first),
                  jnp.where((k >= first + c_len) & (k < end),
                            first + (k - first - c_len), k))
  # Segment B (first .. mid - 1) moves right by C's length, C left by B's.
  dst = jnp.where((k >= first) & (k < mid), k + c_len,
                  jnp.where((k >= mid) & (k < end), k - (mid - first), k))
  kicked = n >= 4
  return jnp.where(kicked, src, k), jnp.where(kicked, dst, k)


def _double_bridge(draws: jax.Array, t: jax.Array, n: jax.Array,
                   span: int) -> jax.Array:
  """Swaps two adjacent random segments (each at most ``span`` long).

  Args:
    draws: (3,) U[0, 1) values choosing the first cut and the two lengths.
    t: (M,) int32 tour.
    n: () int32 number of valid nodes.
    span: static longest segment.

  Returns:
    (M,) int32 kicked tour (unchanged when n < 4).
  """
  src, _ = _bridge_maps(draws, n, span, t.shape[0])
  return t[src]


def _draw_int(u: jax.Array, count: jax.Array) -> jax.Array:
  """Maps U[0, 1) draws to integers in [0, count)."""
  return jnp.minimum((u * count).astype(jnp.int32), count - 1)


def _order_crossover(draws: jax.Array, mother: jax.Array, father: jax.Array,
                     n: jax.Array) -> jax.Array:
  """Order crossover on positions 1 .. n - 1.

  The child keeps a random slice of ``mother`` in place and fills the other
  positions with the remaining nodes in ``father``'s order.

  Args:
    draws: (2,) U[0, 1) values choosing the two cuts.
    mother, father: (M,) int32 tours.
    n: () int32 number of valid nodes.

  Returns:
    (M,) int32 child tour.
  """
  size = mother.shape[0]
  inner = jnp.maximum(n - 1, 1)
  a = 1 + _draw_int(draws[0], inner)
  b = 1 + _draw_int(draws[1], inner)
  lo, hi = jnp.minimum(a, b), jnp.maximum(a, b)
  k = jnp.arange(size)
  where_in_mother = jnp.zeros((size,), jnp.int32).at[mother].set(k)
  from_mother = (where_in_mother >= lo) & (where_in_mother <= hi)
  keep = (k >= 1) & (k < n) & ~from_mother[father]
  rank = jnp.cumsum(keep) - 1
  target = jnp.where(1 + rank < lo, 1 + rank, 1 + rank + (hi - lo + 1))
  target = jnp.where(keep, target, size)
  child = mother.at[target].set(father, mode="drop")
  return jnp.where(n >= 3, child, mother)


def _tournament(draws: jax.Array, costs: jax.Array) -> jax.Array:
  """Index of the cheapest of ``len(draws)`` uniformly drawn members.

  Empty members (cost inf) never win; if only empty ones are drawn the best
  member is taken.
  """
  picks = _draw_int(draws, costs.shape[0])
  winner = picks[jnp.argmin(costs[picks])]
  return jnp.where(jnp.isfinite(costs[winner]), winner, jnp.argmin(costs))


def _admit(pop: jax.Array, pop_costs: jax.Array, tour: jax.Array,
           cost: jax.Array, admit: jax.Array, tol: jax.Array):
  """Replaces the worst member by ``tour`` if it is better and new.

  A tour whose cost is within ``tol`` of a member's counts as that member, so
  the population keeps distinct local optima. The best member is never
  replaced (elitism).

  Args:
    pop: (P, M) int32 tours.
    pop_costs: (P,) float32, inf for empty members.
    tour: (M,) int32 candidate.
    cost: () float32 its cost.
    admit: () bool, False leaves the population unchanged.
    tol: () float32.

  Returns:
    (pop, pop_costs) updated.
  """
  worst = jnp.argmax(pop_costs)
  fresh = ~jnp.any(jnp.abs(pop_costs - cost) <= tol)
  take = admit & fresh & (cost < pop_costs[worst])
  replace = take & (jnp.arange(pop.shape[0]) == worst)
  return (jnp.where(replace[:, None], tour[None, :], pop),
          jnp.where(replace, cost, pop_costs))


def _make_child(draws: jax.Array, pop: jax.Array, pop_costs: jax.Array,
                n: jax.Array, config: TSPConfig) -> jax.Array:
  """One offspring: order crossover of two parents and/or a kicked parent.

  Args:
    draws: (_NUM_DRAWS,) U[0, 1) values; one batch of draws per child keeps
      the random-number work to one call per step.
    pop: (P, M) int32 tours.
    pop_costs: (P,) float32, inf for empty members.
    n: () int32 number of valid nodes.
    config: solver settings.

  Returns:
    (M,) int32 child tour (not yet improved) and (M,) its first parent.
  """
  k = config.tournament_size
  mother = _tournament(draws[:k], pop_costs)
  father = _tournament(draws[k:2 * k], pop_costs)
  rest = draws[2 * k:]
  use_cx = ((rest[0] < config.crossover_rate)
            & (mother != father) & jnp.isfinite(pop_costs[father]))
  child = jnp.where(use_cx,
                    _order_crossover(rest[1:3], pop[mother], pop[father], n),
                    pop[mother])
  # A copy must be kicked or it would only repeat its parent.
  use_kick = ~use_cx | (rest[3] < config.mutation_rate)
  child = jnp.where(use_kick,
                    _double_bridge(rest[4:7], child, n, config.kick_span),
                    child)
  return child, pop[mother]


def _num_draws(config: TSPConfig) -> int:
  """U[0, 1) values `_make_child` consumes."""
  return 2 * config.tournament_size + 7


# ----------------------------------------------------------------------------
# One instance, then the batch.


def _instance_seed(key: jax.Array):
  """One threefry call per instance; all later draws hash this seed.

  Returns:
    (seed_init, seed_step): two (2,) uint32 seeds.
  """
  typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
  if not typed:
    key = jax.random.wrap_key_data(key)
  seed = jax.random.bits(key, (4,), jnp.uint32)
  return seed[:2], seed[2:]


def _initial_slots(w: jax.Array, n: jax.Array, seed_init: jax.Array,
                   config: TSPConfig):
  """The children's first tours: plain and perturbed nearest-neighbour tours.

  Returns:
    slots (C, S) int32 tours, positions (C, S) their inverses, and active
    (C, S) bool don't-look bits (every valid position on).
  """
  idx = jnp.arange(w.shape[0])
  slot_ids = jnp.arange(config.children)
  noise = jnp.where(slot_ids == 0, 0.0, config.init_noise)
  seed_tour = lambda s, eps: _nearest_neighbour(
      _noisy_matrix(seed_init ^ s.astype(jnp.uint32), w, eps), n)
  slots = jax.vmap(seed_tour)(slot_ids, noise)
  positions = jax.vmap(_inverse)(slots)
  active = jnp.broadcast_to(idx < n, slots.shape)
  return slots, positions, active


def _on_new_edges(gap: jax.Array, child_pos: jax.Array,
                  n: jax.Array) -> jax.Array:
  """(M,) bool nodes of a child on edges its parent lacks.

  Args:
    gap: (M,) int32 distance in the parent between the nodes at child
      positions k and k + 1 (1: an edge the parent has).
    child_pos: (M,) int32 the child's inverse.
    n: () int32 number of valid nodes.
  """
  idx = jnp.arange(gap.shape[0])
  new_edge = (gap != 1) & (idx < n - 1)
  at_pos = new_edge | jnp.roll(new_edge, 1)
  return at_pos[child_pos] & (idx < n)


def _fresh(child: jax.Array, parent: jax.Array, n: jax.Array):
  """Inverse of a child and its nodes on edges its parent lacks."""
  child_pos = _inverse(child)
  parent_pos = _inverse(parent)
  gap = jnp.abs(parent_pos[child] - parent_pos[jnp.roll(child, -1)])
  return child_pos, _on_new_edges(gap, child_pos, n)


def _kicked(t: jax.Array, pos: jax.Array, src: jax.Array, dst: jax.Array,
            n: jax.Array):
  """`_fresh` of the tour ``t[src]`` kicked by `_bridge_maps`, from ``t``'s
  inverse ``pos``: gathers only (the parent's position of the child's entry
  k is ``src[k]``).

  Returns:
    child (M,) int32, its inverse, and (M,) bool its nodes on new edges.
  """
  child_pos = dst[pos]
  gap = jnp.abs(src - jnp.roll(src, -1))
  return t[src], child_pos, _on_new_edges(gap, child_pos, n)


def _solve_one(dist: jax.Array, mask: jax.Array, key: jax.Array,
               config: TSPConfig) -> jax.Array:
  """Solves one instance; see `solve`.

  Steady-state memetic GA: ``config.children`` tours are under local search
  at once. Each step applies one best-improvement move to each; a tour with no
  improving move is a local optimum, offered to the population, and its slot
  restarts from a new child. No step waits for the slowest search.

  Args:
    dist: (N, N) distances.
    mask: (N,) bool valid nodes.
    key: PRNG key of this instance.
    config: solver settings.

  Returns:
    (N,) int32 tour in original node indices, -1 padded.
  """
  num_nodes = dist.shape[0]
  mask = mask.at[0].set(True)
  n = jnp.sum(mask).astype(jnp.int32)
  order = jnp.argsort(~mask, stable=True).astype(jnp.int32)
  w = _working_matrix(dist, order, n, config.objective)
  size = w.shape[0]
  idx = jnp.arange(size)
  valid_pair = (idx[:, None] < n) & (idx[None, :] < n)
  tol = _REL_TOL * jnp.max(jnp.where(valid_pair, w, 0.0)) + 1e-30
  path_cost = lambda t: _path_cost(w, t)
  nbr = _neighbours(w, n, min(config.neighbours, size - 1))

  seed_init, seed_step = _instance_seed(key)

  slot_ids = jnp.arange(config.children)
  slots, positions, active = _initial_slots(w, n, seed_init, config)
  pop = jnp.broadcast_to(slots[0], (config.population, size))
  pop_costs = jnp.full((config.population,), _INF, jnp.float32)
  improve = jax.vmap(lambda t, p, a: _search_step(w, nbr, t, p, a, n, tol))

  def search(_, state):
    return improve(*state)

  def offer(c, state):
    pop, pop_costs, slots, done = state
    pop, pop_costs = _admit(pop, pop_costs, slots[c], path_cost(slots[c]),
                            done[c], tol)
    return pop, pop_costs, slots, done

  def step(s, state):
    slots, positions, active, pop, pop_costs = state
    slots, positions, active = jax.lax.fori_loop(
        0, config.moves_per_round, search, (slots, positions, active))
    done = ~jnp.any(active, axis=1)
    # Offer the optima in turn, so two found in one round both compete.
    pop, pop_costs, _, _ = jax.lax.fori_loop(
        0, config.children, offer, (pop, pop_costs, slots, done))
    draws = counter_rng.uniform(seed_step, s, slot_ids[:, None],
                     jnp.arange(_num_draws(config))[None, :])
    children, parents = jax.vmap(
        _make_child, in_axes=(0, None, None, None, None))(
            draws, pop, pop_costs, n, config)
    child_pos, child_active = jax.vmap(lambda c, p: _fresh(c, p, n))(
        children, parents)
    slots = jnp.where(done[:, None], children, slots)
    positions = jnp.where(done[:, None], child_pos, positions)
    active = jnp.where(done[:, None], child_active, active)
    return slots, positions, active, pop, pop_costs

  # A traced trip count (per instance, from its own n): under vmap the loop
  # runs as long as the chunk's largest instance and the others hold still.
  steps = config.steps + config.steps_per_node * n
  rounds = (steps + config.moves_per_round - 1) // config.moves_per_round
  slots, _, _, pop, pop_costs = jax.lax.fori_loop(
      0, rounds, step, (slots, positions, active, pop, pop_costs))
  # Tours still under search count too: they are valid and may be the best.
  tours = jnp.concatenate([pop, slots])
  costs = jnp.concatenate([pop_costs, jax.vmap(path_cost)(slots)])
  best = tours[jnp.argmin(costs)]
  nodes = order[jnp.minimum(best[:num_nodes], num_nodes - 1)]
  return jnp.where(idx[:num_nodes] < n, nodes, -1).astype(jnp.int32)


def _improve_one(dist: jax.Array, mask: jax.Array, tour: jax.Array,
                 steps_per_node: int, objective: str,
                 neighbours: int, key=None, kicks_per_node: int = 0,
                 kick_span: int = 8, kick_above: int = 0) -> jax.Array:
  """Local search from one given tour; see `improve`."""
  num_nodes = dist.shape[0]
  mask = mask.at[0].set(True)
  n = jnp.sum(mask).astype(jnp.int32)
  order = jnp.argsort(~mask, stable=True).astype(jnp.int32)
  w = _working_matrix(dist, order, n, objective)
  size = w.shape[0]
  idx = jnp.arange(size)
  compact = jnp.zeros((num_nodes,), jnp.int32).at[order].set(
      jnp.arange(num_nodes, dtype=jnp.int32))
  given = jnp.concatenate([tour, jnp.full((1,), -1, tour.dtype)])
  t = jnp.where(idx < n, compact[jnp.clip(given, 0, num_nodes - 1)],
                idx).astype(jnp.int32)
  valid_pair = (idx[:, None] < n) & (idx[None, :] < n)
  tol = _REL_TOL * jnp.max(jnp.where(valid_pair, w, 0.0)) + 1e-30
  nbr = _neighbours(w, n, min(neighbours, size - 1))
  limit = steps_per_node * n

  def descend(t, pos, active, limit):
    def cond(state):
      s, _, _, active = state
      return (s < limit) & jnp.any(active)

    def body(state):
      s, t, pos, active = state
      t, pos, active = _search_step(w, nbr, t, pos, active, n, tol)
      return s + 1, t, pos, active

    _, t, pos, _ = jax.lax.while_loop(
        cond, body, (jnp.int32(0), t, pos, active))
    return t, pos

  t, pos = descend(t, _inverse(t), idx < n, limit)
  if kicks_per_node:
    # Iterated local search: a double-bridge kick of the best tour, the
    # search from the nodes on its new edges, kept where strictly shorter.
    # The best tour's inverse and cost go along, so a kick neither scatters
    # (an inverse) nor sums the best tour again.
    seed = counter_rng.seed_of(key)

    def kick(i, state):
      t, pos, cost = state
      draws = counter_rng.uniform(seed, i, jnp.arange(3))
      src, dst = _bridge_maps(draws, n, kick_span, size)
      child, child_pos, active = _kicked(t, pos, src, dst, n)
      child, child_pos = descend(child, child_pos, active,
                                 _KICK_STEPS * kick_span)
      child_cost = _path_cost(w, child)
      better = child_cost < cost - tol
      return (jnp.where(better, child, t), jnp.where(better, child_pos, pos),
              jnp.where(better, child_cost, cost))

    kicks = jnp.where(n > kick_above, kicks_per_node * n, 0)
    t, _, _ = jax.lax.fori_loop(0, kicks, kick, (t, pos, _path_cost(w, t)))
  nodes = order[jnp.minimum(t[:num_nodes], num_nodes - 1)]
  return jnp.where(idx[:num_nodes] < n, nodes, -1).astype(jnp.int32)


# Search steps after one kick, per node of the kick's longest segment.
_KICK_STEPS = 50


def _improve(dist, mask, tours, steps_per_node: int, objective: str,
             neighbours: int, keys=None, kicks_per_node: int = 0,
             kick_span: int = 8, kick_above: int = 0):
  """`improve`'s traced body."""
  mask = jnp.asarray(mask, bool)
  # keys is None (no leaves) without kicks.
  out = jax.vmap(lambda d, m, t, k: _improve_one(
      d, m, t, steps_per_node, objective, neighbours, k, kicks_per_node,
      kick_span, kick_above))(dist, mask, tours, keys)
  return out, tour_length(dist, out, mask.at[:, 0].set(True), objective)


_improve_jit = jax.jit(_improve, static_argnames=(
    "steps_per_node", "objective", "neighbours", "kicks_per_node",
    "kick_span", "kick_above"))


def improve(dist: jax.Array, mask: jax.Array, tours: jax.Array, *,
            steps_per_node: int = 8,
            objective: Literal["path", "cycle"] = "path",
            neighbours: int = 8, keys: jax.Array | None = None,
            kicks_per_node: int = 0,
            kick_span: int = 8,
            kick_above: int = 0) -> tuple[jax.Array, jax.Array]:
  """Improves given tours by 2-opt and Or-opt moves to a local optimum.

  The local search of `solve` alone (no population, no restarts), started
  from the caller's tours: for re-ordering routes that are already good,
  after a few points moved in or out. Never returns a longer tour (a move
  is taken only when it gains). Works in the compact order of the valid
  nodes, so a tour gives the same result alone or inside a padded batch.
  With ``kicks_per_node`` it goes on as an iterated local search:
  ``kicks_per_node * n`` double-bridge kicks (two adjacent segments of at
  most ``kick_span`` nodes swapped, drawn from the instance's key), each
  searched from the nodes on its new edges and kept where shorter.

  Args:
    dist: (B, N, N) float32 symmetric non-negative distances.
    mask: (B, N) bool valid nodes; node 0 is always taken as valid.
    tours: (B, N) int32: node 0 first, then every valid node exactly once,
      then -1 (the form `solve` returns); the caller guarantees this.
    steps_per_node: at most this many search steps per valid node (each
      step examines one node's candidate moves); the search stops earlier
      at a local optimum.
    objective: "path" (open path from node 0) or "cycle" (closed tour).
    neighbours: candidate list length of the moves.
    keys: (B,) PRNG keys of the kicks; needed where ``kicks_per_node`` > 0.
    kicks_per_node: static kicks per valid node; 0 (the default): the
      local search alone.
    kick_span: static longest kicked segment.
    kick_above: static; only instances of more than this many valid nodes
      (node 0 included) are kicked, the others get the local search alone
      (decided by each instance's own count, so padding changes nothing).

  Returns:
    tours: (B, N) int32 in the same form; length: (B,) float32 objective
    length recomputed from ``dist``.
  """
  dist, mask = jnp.asarray(dist), jnp.asarray(mask, bool)
  tours = jnp.asarray(tours, jnp.int32)
  if kicks_per_node and keys is None:
    raise ValueError("keys: needed for kicks_per_node > 0")
  if not kicks_per_node:
    keys = None
  if _traced(dist, mask, tours, keys):
    return _improve(dist, mask, tours, steps_per_node, objective, neighbours,
                    keys, kicks_per_node, kick_span, kick_above)
  return _improve_jit(dist, mask, tours, steps_per_node=steps_per_node,
                      objective=objective, neighbours=neighbours, keys=keys,
                      kicks_per_node=kicks_per_node, kick_span=kick_span,
                      kick_above=kick_above)


def default_config(n: int, objective: Literal["path", "cycle"] = "path"
                   ) -> TSPConfig:
  """Settings `solve` uses when called without a config.

  Sized for instances of ``n`` padded nodes. Kept apart from `config_for` so
  that tuning the defaults of a plain call never changes the plans of callers
  that pass `config_for`'s settings explicitly. Up to 32 nodes one child slot
  with a longer search per node is faster than several slots at the same
  quality (the local optima of small instances are few, and a slot restarts
  from a new child as soon as it reaches one); from 33 nodes on the settings
  are `config_for`'s.

  Args:
    n: padded number of nodes N.
    objective: "path" or "cycle".

  Returns:
    A `TSPConfig`.
  """
  if n <= 16:
    return TSPConfig(objective=objective, steps=0, steps_per_node=6,
                     children=1, moves_per_round=8, chunk=64, kick_span=6)
  if n <= 32:
    return TSPConfig(objective=objective, steps=0, steps_per_node=16,
                     children=1, moves_per_round=8, chunk=64, kick_span=10)
  return config_for(n, objective)


def _solve(dist: jax.Array, mask: jax.Array, key: jax.Array,
           config: TSPConfig) -> tuple[jax.Array, jax.Array]:
  """`solve`'s traced body (see there)."""
  batch = dist.shape[0]
  keys = counter_rng.instance_keys(key, batch)
  # Chunks of instances keep the working set of the move scans in cache. The
  # batch is padded to whole chunks (copies of instance 0, dropped after), so
  # lax.map compiles one chunk program and no separate remainder program.
  chunk = min(config.chunk, batch)
  extra = -batch % chunk
  grow = lambda x: jnp.concatenate(
      [x, jnp.broadcast_to(x[:1], (extra,) + x.shape[1:])])
  tours = jax.lax.map(
      lambda args: _solve_one(*args, config),
      (grow(dist), grow(mask), grow(keys)), batch_size=chunk)[:batch]
  return tours, tour_length(dist, tours, mask.at[:, 0].set(True),
                            config.objective)


_solve_jit = jax.jit(_solve, static_argnames=("config",))


def _traced(*xs) -> bool:
  return any(isinstance(x, jax.core.Tracer) for x in xs)


def solve(dist: jax.Array, mask: jax.Array, key: jax.Array,
          config: TSPConfig | None = None) -> tuple[jax.Array, jax.Array]:
  """Plans a short tour from node 0 through every valid node, per instance.

  A plain call is compiled once per shape and config (``config`` static);
  inside a caller's ``jax.jit`` it is traced into the caller's program.

  Args:
    dist: (B, N, N) float32 symmetric non-negative distances. Rows and columns
      of masked nodes are ignored.
    mask: (B, N) bool valid nodes, any subset; node 0 is always taken as valid.
    key: one PRNG key (instance b then uses ``fold_in(key, b)``) or (B,) keys
      (instance b uses its own; its result then depends only on its own
      ``dist``, ``mask`` and key, not on the batch or on extra masked nodes).
    config: static solver settings; ``config.objective`` picks the open path
      ("path") or closed tour ("cycle") length to minimise. None:
      ``default_config(N, "path")``, sized to the instances.

  Returns:
    tours: (B, N) int32, node 0 first, then every valid node once, then -1.
    length: (B,) float32 objective length recomputed from ``dist``.
  """
  dist, mask = jnp.asarray(dist), jnp.asarray(mask, bool)
  if config is None:
    config = default_config(dist.shape[1], "path")
  if _traced(dist, mask, key):
    return _solve(dist, mask, key, config)
  return _solve_jit(dist, mask, key, config=config)


__all__ = ["TSPConfig", "config_for", "default_config", "improve", "solve",
           "tour_length"]
