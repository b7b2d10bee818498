"""Inter-route moves on the team's finishing time, on linked-list routes.

Each step looks at the slowest route a (largest time, lowest index on ties)
and at its ``candidates`` points whose removal saves the most length, and
optionally at the ``others`` points of the other routes whose removal saves
the most time. For each such point p (of route a_p) it prices:

* relocate: p moves next to one of its nearest nodes (after it or after its
  predecessor), after any start, or after any route's last node, in any route
  b (b = a_p is an intra-route move);
* swap: p trades places with a nearby point q of another route.

Every price uses the routes' own agents' speeds. Two ways to choose:

* by the pair: the move that gives the smallest ``max(new time of a_p, new
  time of b)`` is applied if that is below a's time: the pair's finishing
  time drops and no other route changes, so the makespan never grows;
* by the team: each move's new team makespan (the pair's new times and the
  largest time of the other routes) and its change of the total time; the
  move with the smallest makespan, then the smallest total, is applied if
  the team's (makespan, total) drops. Where the pair falls below another
  route's time, many moves give the same makespan; the one that shortens
  the team most is taken, not the one that empties the pair most.

A step costs O(C * (neighbours + K)) for C examined points, not O(N).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

_INF = jnp.inf
# Most points whose neighbour lists `neighbours` selects at once.
NEIGHBOUR_BLOCK = 256


def neighbours(dist: jax.Array, pmask: jax.Array, amask: jax.Array,
               count: int) -> jax.Array:
  """Nearest valid nodes (starts or points) of every point.

  Rows in blocks of at most `NEIGHBOUR_BLOCK` points: each row's list depends on
  that row alone, and the masked copy that the selection needs is one
  block's, not the whole (N, V) matrix's.

  Args:
    dist: (V, V) travel, starts first.
    pmask: (N,) bool valid points.
    amask: (K,) bool valid agents.
    count: static list length.

  Returns:
    (N, count) int32 node indices, -1 where there is none.
  """
  k, n = amask.shape[0], pmask.shape[0]
  valid = jnp.concatenate([amask, pmask])
  count = min(count, k + n - 1)
  node = jnp.arange(k + n)
  # Blocks of at most NEIGHBOUR_BLOCK nodes, as even as they divide N.
  block = -(-n // max(-(-n // NEIGHBOUR_BLOCK), 1))
  if block == 0:
    return jnp.zeros((0, count), jnp.int32)

  def rows(first):
    # Points first .. first + block - 1 (the last block overlaps the one
    # before it where the block does not divide N: same lists twice).
    sub = jax.lax.dynamic_slice_in_dim(dist, k + first, block)
    point = first + jnp.arange(block)
    allowed = valid[None, :] & (node[None, :] != (k + point)[:, None])
    neg, idx = jax.lax.top_k(jnp.where(allowed, -sub, -_INF), count)
    return jnp.where(jnp.isfinite(neg), idx, -1).astype(jnp.int32)

  firsts = jnp.minimum(jnp.arange(0, n, block), n - block)
  lists = jax.lax.map(rows, firsts)                    # (blocks, block, count)
  point = (firsts[:, None] + jnp.arange(block)[None, :]).reshape(-1)
  return jnp.zeros((n, count), jnp.int32).at[point].set(
      lists.reshape(point.shape[0], count))


def _hop(dist, objective: str, x, y, b):
  """Length from x to its successor y (-1: x ends route b)."""
  end = dist[x, b] if objective == "cycle" else jnp.zeros_like(dist[x, b])
  return jnp.where(y >= 0, dist[x, jnp.maximum(y, 0)], end)


def _savings_at(dist, succ, pred, owner, nodes, hop):
  """Length saved by taking each of ``nodes`` (any shape) out of its route."""
  b_safe = jnp.maximum(owner[nodes], 0)
  u_safe = jnp.maximum(pred[nodes], 0)
  w = succ[nodes]
  return dist[u_safe, nodes] + hop(nodes, w, b_safe) - hop(u_safe, w, b_safe)


def savings(dist: jax.Array, state, k: int, objective: str) -> jax.Array:
  """(N,) float32 length each point's removal saves from its route.

  ``dist[pred, p] + hop(p, succ) - hop(pred, succ)`` of every point p (node
  ``k + i``) from the links of ``state`` (`step`'s); a value of a point in
  no route is never read.
  """
  succ, pred, owner, _ = state
  hop = lambda x, y, b: _hop(dist, objective, x, y, b)
  nodes = k + jnp.arange(succ.shape[0] - k)
  return _savings_at(dist, succ, pred, owner, nodes, hop)


def _removals(dist, succ, pred, owner, pmask, a, k: int, num: int, rem,
              speed, amask, others: int = 0):
  """The points whose removal saves the most: route a's, then the others'.

  The ``num`` points of route a whose removal saves the most length, then
  (``others`` > 0) the ``others`` points of the other valid agents' routes
  whose removal saves the most time (length over the owner's speed).
  ``rem`` (N,) is `savings` of the current links.

  Returns:
    has (C,) bool real candidates; p (C,) their nodes; up, wp (C,) their
    predecessors and successors; rp (C,) the length each removal saves;
    pick (C,) their point indices; own (C,) their routes.
  """
  n = pmask.shape[0]
  nodes = k + jnp.arange(n)
  b = owner[nodes]
  b_safe = jnp.maximum(b, 0)
  mine = (b == a) & pmask
  score, pick = jax.lax.top_k(jnp.where(mine, rem, -_INF), num)
  if others > 0:
    rest = (b >= 0) & (b != a) & amask[b_safe] & pmask
    more, extra = jax.lax.top_k(jnp.where(rest, rem / speed[b_safe], -_INF),
                                min(others, n))
    score, pick = jnp.concatenate([score, more]), jnp.concatenate([pick, extra])
  p = k + pick
  return (jnp.isfinite(score), p, jnp.maximum(pred[p], 0), succ[p], rem[pick],
          pick, b_safe[pick])


def route_ends(succ: jax.Array, owner: jax.Array, k: int) -> jax.Array:
  """(K,) int32 last node of every route: its start where the route is empty.

  Every route has exactly one node without a successor (its last point, or
  its start), so the scatter meets no two writes to one agent.
  """
  v = succ.shape[0]
  return jnp.full((k,), -1, jnp.int32).at[
      jnp.where((succ == -1) & (owner >= 0), owner, k)].set(
          jnp.arange(v, dtype=jnp.int32), mode="drop")


def _relocations(dist, speed, amask, succ, pred, owner, length, near, cand,
                 hop, symmetric: bool = False, lasts=None):
  """Times of every relocation of a candidate after an anchor.

  Anchors: the candidate's nearest nodes, their predecessors, every start and
  every route's last node (``lasts``, `route_ends` of the links; None:
  computed here). Returns (time (C, A) of the pair, anchor c, its
  route b, its successor x, the inserted length ins, the change of the total
  time delta), all (C, A).
  """
  has, p, up, _, rp, a = cand
  a = a[:, None]
  k = amask.shape[0]
  num = p.shape[0]
  near_pred = jnp.where(near >= 0, pred[jnp.maximum(near, 0)], -1)
  if lasts is None:
    lasts = route_ends(succ, owner, k)
  fixed = jnp.concatenate([jnp.arange(k, dtype=jnp.int32), lasts])
  anchor = jnp.concatenate(
      [near, near_pred, jnp.broadcast_to(fixed, (num, 2 * k))], axis=1)
  c = jnp.maximum(anchor, 0)
  b = owner[c]
  b_safe = jnp.maximum(b, 0)
  ok = (has[:, None] & (anchor >= 0) & (b >= 0) & amask[b_safe]
        & (anchor != p[:, None]) & (anchor != up[:, None]))
  x = succ[c]
  # dist[c, p] (as the rows dist[p, c] where the travel is symmetric).
  into = dist[p[:, None], c] if symmetric else dist[c, p[:, None]]
  ins = (into + hop(p[:, None], x, b_safe) - hop(c, x, b_safe))
  same = b == a
  left = length[a] - rp[:, None]
  t_a = jnp.where(same, left + ins, left) / speed[a]
  t_b = (length[b_safe] + ins) / speed[b_safe]
  reloc = jnp.where(ok, jnp.where(same, t_a, jnp.maximum(t_a, t_b)), _INF)
  delta = jnp.where(same, (ins - rp[:, None]) / speed[a],
                    ins / speed[b_safe] - rp[:, None] / speed[a])
  return reloc, c, b_safe, x, ins, delta


def _swaps(dist, speed, succ, pred, owner, length, near, cand, k: int, hop):
  """Times of every swap of a candidate with a nearby point q of another route.

  Returns (time (C, M) of the pair, q, its route bq, q's predecessor uq and
  successor wq, the length changes delta_a, delta_b of the two routes and the
  change of the total time), all (C, M).
  """
  has, p, up, wp, _, a = cand
  a = a[:, None]
  q = near
  q_safe = jnp.maximum(q, 0)
  bq = owner[q_safe]
  bq_safe = jnp.maximum(bq, 0)
  okq = has[:, None] & (q >= k) & (bq >= 0) & (bq != a)
  uq, wq = jnp.maximum(pred[q_safe], 0), succ[q_safe]
  pc, upc, wpc = p[:, None], up[:, None], wp[:, None]
  delta_a = (dist[upc, q_safe] + hop(q_safe, wpc, a)
             - dist[upc, pc] - hop(pc, wpc, a))
  delta_b = (dist[uq, pc] + hop(pc, wq, bq_safe)
             - dist[uq, q_safe] - hop(q_safe, wq, bq_safe))
  t_swap = jnp.maximum((length[a] + delta_a) / speed[a],
                       (length[bq_safe] + delta_b) / speed[bq_safe])
  swap = jnp.where(okq, t_swap, _INF)
  delta = delta_a / speed[a] + delta_b / speed[bq_safe]
  return swap, q_safe, bq_safe, uq, wq, delta_a, delta_b, delta


def _index(i, when, drop):
  return jnp.where(when, i, drop).astype(jnp.int32)


def _relocate(state, cand, reloc_parts, row, col, drop):
  """Candidate ``row`` moved after anchor ``(row, col)``, as writes.

  Returns:
    writes: ((index, value) (4,) of succ, of pred, (2,) of owner), in
      order (a later write to the same index wins; ``drop``: none);
    length (K,) float32 after the move.
  """
  _, _, _, length = state
  _, p, up, wp, rp, own = cand
  _, c, b_safe, x, ins, _ = reloc_parts
  pr, ur, wr, a = p[row], up[row], wp[row], own[row]
  cr, br, xr = c[row, col], b_safe[row, col], x[row, col]
  succ_w = (jnp.stack([_index(ur, True, drop), _index(cr, True, drop),
                       _index(pr, True, drop), drop]),
            jnp.stack([wr, pr, xr, jnp.int32(-1)]).astype(jnp.int32))
  pred_w = (jnp.stack([_index(wr, wr >= 0, drop), _index(pr, True, drop),
                       _index(xr, xr >= 0, drop), drop]),
            jnp.stack([ur, cr, pr, jnp.int32(-1)]).astype(jnp.int32))
  owner_w = (jnp.stack([_index(pr, True, drop), drop]),
             jnp.stack([br, jnp.int32(-1)]).astype(jnp.int32))
  l1 = length.at[a].add(-rp[row]).at[br].add(ins[row, col])
  return (succ_w, pred_w, owner_w), l1


def _swap(state, cand, swap_parts, row, col, drop):
  """Candidate ``row`` and point ``(row, col)`` swapped, as writes
  (`_relocate`'s form)."""
  _, _, _, length = state
  _, p, up, wp, _, own = cand
  _, q_safe, bq_safe, uq, wq, delta_a, delta_b, _ = swap_parts
  ps, us, ws, a = p[row], up[row], wp[row], own[row]
  qs, bs = q_safe[row, col], bq_safe[row, col]
  uqs, wqs = uq[row, col], wq[row, col]
  succ_w = (jnp.stack([_index(us, True, drop), _index(qs, True, drop),
                       _index(uqs, True, drop), _index(ps, True, drop)]),
            jnp.stack([qs, ws, ps, wqs]).astype(jnp.int32))
  pred_w = (jnp.stack([_index(qs, True, drop), _index(ws, ws >= 0, drop),
                       _index(ps, True, drop), _index(wqs, wqs >= 0, drop)]),
            jnp.stack([us, qs, uqs, ps]).astype(jnp.int32))
  owner_w = (jnp.stack([_index(ps, True, drop), _index(qs, True, drop)]),
             jnp.stack([bs, a]).astype(jnp.int32))
  l2 = (length.at[a].add(delta_a[row, col])
        .at[bs].add(delta_b[row, col]))
  return (succ_w, pred_w, owner_w), l2


def _write(arr, index, value, drop):
  """``arr`` after the writes ``arr[index[j]] = value[j]`` in order of j.

  One scatter: a write that a later one to the same index overrides is
  dropped first, so no two writes of the scatter meet.
  """
  m = index.shape[0]
  later = jnp.stack([jnp.any(index[j + 1:] == index[j]) if j + 1 < m
                     else jnp.bool_(False) for j in range(m)])
  return arr.at[jnp.where(later, drop, index)].set(value, mode="drop")


def _rest(time, x, y):
  """Largest time over the routes other than x and y (broadcast), -inf if none."""
  top = min(3, time.shape[0])
  vals, idx = jax.lax.top_k(time, top)
  out = jnp.full(jnp.broadcast_shapes(x.shape, y.shape), -_INF, time.dtype)
  for j in reversed(range(top)):
    out = jnp.where((idx[j] != x) & (idx[j] != y), vals[j], out)
  return out


def step(dist, speed, amask, pmask, nbr, state, objective: str,
         candidates: int, others: int = 0, team: bool = False):
  """One best move, if it improves the team: `step_with_savings` with the
  savings computed from ``state``.

  Returns:
    (state, took), as `step_with_savings`.
  """
  k = amask.shape[0]
  rem = savings(dist, state, k, objective)
  state, took, _ = step_with_savings(dist, speed, amask, pmask, nbr, state,
                                     rem, objective, candidates, others, team)
  return state, took


def step_with_savings(dist, speed, amask, pmask, nbr, state, rem,
                      objective: str, candidates: int, others: int = 0,
                      team: bool = False, symmetric: bool = False):
  """One best move, if it improves the team: `step_cached` with the route
  ends computed from ``state``.

  Returns:
    (state, took, rem), as `step_cached`.
  """
  lasts = route_ends(state[0], state[2], amask.shape[0])
  state, took, rem, _ = step_cached(dist, speed, amask, pmask, nbr, state,
                                    rem, lasts, objective, candidates, others,
                                    team, symmetric)
  return state, took, rem


def step_cached(dist, speed, amask, pmask, nbr, state, rem, lasts,
                objective: str, candidates: int, others: int = 0,
                team: bool = False, symmetric: bool = False):
  """One best move, if it improves the team.

  The candidates: the slowest route's ``candidates`` points whose removal
  saves the most length, then the ``others`` points of the other routes
  whose removal saves the most time. With ``team`` False, a move is priced
  by its pair's new finishing time, ``max(new time of a, new time of b)``,
  and the lowest is taken where it is below the slowest route's time. With
  ``team`` True, a move is priced by the team's new (makespan, total time):
  the lowest makespan, then the lowest total, is taken where the team's
  (makespan, total) drops, so a step may shorten the team without a new
  makespan.

  Args:
    dist: (V, V) travel; speed: (K,) m/s; amask: (K,) bool; pmask: (N,) bool.
    nbr: (N, M) int32 from `neighbours`.
    state: (succ, pred, owner, length): (V,), (V,), (V,) int32, (K,) float32.
    rem: (N,) float32 `savings` of ``state`` (kept up to date here: a move
      changes the links of at most six nodes, so only their savings are
      computed again, a step costing O(C * (neighbours + K)) gathers from
      ``dist`` instead of O(N)).
    lasts: (K,) int32 `route_ends` of ``state`` (kept up to date here: a
      route's last node changes only where a move relinks it).
    objective: "path" or "cycle".
    candidates: static points of the slowest route examined.
    others: static points of the other routes examined.
    team: static pricing, by the team (True) or by the pair (False).
    symmetric: static; True promises ``dist`` equals its transpose, so its
      columns are read as rows (the same result, fewer cache misses).

  Returns:
    (state, took, rem, lasts): the state after the step, whether a move was
    taken (when not, the state is unchanged and so would be every later
    step's), and the savings and route ends of the new state (equal to
    `savings` and `route_ends` of it).
  """
  succ, pred, owner, length = state
  k, n = amask.shape[0], pmask.shape[0]
  time = jnp.where(amask, length / speed, -_INF)
  a = jnp.argmax(time)
  t_a = time[a]
  hop = lambda x, y, b: _hop(dist, objective, x, y, b)

  has, p, up, wp, rp, pick, own = _removals(
      dist, succ, pred, owner, pmask, a, k, min(candidates, n), rem, speed,
      amask, others)
  cand = (has, p, up, wp, rp, own)
  near = nbr[pick]                                # (C, M)
  reloc_parts = _relocations(dist, speed, amask, succ, pred, owner, length,
                             near, cand, hop, symmetric, lasts)
  swap_parts = _swaps(dist, speed, succ, pred, owner, length, near, cand,
                      k, hop)
  reloc, swap = reloc_parts[0], swap_parts[0]
  tol = 1e-6 * jnp.abs(t_a) + 1e-12

  flat = jnp.concatenate([reloc.reshape(-1), swap.reshape(-1)])
  if team:
    own_c = own[:, None]
    span = jnp.concatenate([
        jnp.maximum(reloc, _rest(time, own_c, reloc_parts[2])).reshape(-1),
        jnp.maximum(swap, _rest(time, own_c, swap_parts[2])).reshape(-1)])
    delta = jnp.concatenate([reloc_parts[-1].reshape(-1),
                             swap_parts[-1].reshape(-1)])
    low = jnp.min(span)
    eligible = span <= jnp.minimum(low, t_a) + tol
    score = jnp.where(eligible, delta, _INF)
    best = jnp.min(score)
    where = jnp.min(jnp.where(eligible & (score == best),
                              jnp.arange(flat.shape[0]), flat.shape[0]))
    take = jnp.isfinite(t_a) & ((low < t_a - tol) | (best < -tol))
  else:
    best = jnp.min(flat)
    where = jnp.min(jnp.where(flat == best, jnp.arange(flat.shape[0]),
                              flat.shape[0]))
    take = jnp.isfinite(t_a) & (best < t_a - tol)
  where = jnp.minimum(where, flat.shape[0] - 1)
  is_swap = where >= reloc.size
  i_r = jnp.minimum(where, reloc.size - 1)
  i_s = jnp.clip(where - reloc.size, 0, swap.size - 1)
  drop = jnp.int32(k + n)                          # scatter index that is skipped
  row_r, col_r = i_r // reloc.shape[1], i_r % reloc.shape[1]
  row_s, col_s = i_s // swap.shape[1], i_s % swap.shape[1]

  # The move as a few writes per array, chosen before they are made (one
  # scatter per array, not one copy per write of both moves). The nodes
  # whose links it changes (a relocation five, a swap six); the savings of
  # every other point stay as they were.
  writes_r, len_r = _relocate(state, cand, reloc_parts, row_r, col_r, drop)
  writes_s, len_s = _swap(state, cand, swap_parts, row_s, col_s, drop)
  chosen = jax.tree.map(lambda r, w: jnp.where(is_swap, w, r), writes_r,
                        writes_s)
  links_new = tuple(_write(arr, jnp.where(take, index, drop), value, drop)
                    for arr, (index, value) in zip(state[:3], chosen))
  length_new = jnp.where(take, jnp.where(is_swap, len_s, len_r), state[3])
  new = links_new + (length_new,)
  touched_r = jnp.stack([p[row_r], up[row_r], wp[row_r],
                         reloc_parts[1][row_r, col_r],
                         reloc_parts[3][row_r, col_r], jnp.int32(-1)])
  touched_s = jnp.stack([p[row_s], up[row_s], wp[row_s],
                         swap_parts[1][row_s, col_s],
                         swap_parts[3][row_s, col_s],
                         swap_parts[4][row_s, col_s]])
  touched = jnp.where(take & is_swap, touched_s,
                      jnp.where(take, touched_r, -1)).astype(jnp.int32)
  fresh = _savings_at(dist, new[0], new[1], new[2], jnp.maximum(touched, 0),
                      hop)
  slot = jnp.where(touched >= k, touched - k, n)
  rem = rem.at[slot].set(fresh, mode="drop")
  # Every node whose links changed is touched, so a route's new last node
  # is one of them (one without a successor).
  safe = jnp.maximum(touched, 0)
  route = new[2][safe]
  is_end = (touched >= 0) & (new[0][safe] == -1) & (route >= 0)
  lasts = lasts.at[jnp.where(is_end, route, k)].set(safe, mode="drop")
  return new, take, rem, lasts
