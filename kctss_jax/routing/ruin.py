"""Ruin and recreate on linked-list routes: a perturbation of the team.

Ruin: a random valid point (the seed) and its ``size - 1`` nearest valid
points leave their routes. Recreate: they go back one by one, nearest to the
seed first, each at the place (after any start or any assigned point of any
valid agent) that gives the smallest team finishing time, then the smallest
added time. Shapes are fixed (``size`` removals, masked where an instance has
fewer points); one perturbation costs O(size * V).

The state is the one of `moves.step`: (succ, pred, owner, length), with
``(V,) int32`` links and owners (-1: none) and ``(K,) float32`` lengths.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from kctss_jax import counter_rng

_INF = jnp.inf


def _hop(dist, objective: str, x, y, b):
  """Length from x to its successor y (-1: x ends route b)."""
  end = dist[x, b] if objective == "cycle" else jnp.zeros_like(dist[x, b])
  return jnp.where(y >= 0, dist[x, jnp.maximum(y, 0)], end)


def cluster(dist: jax.Array, pmask: jax.Array, seed: jax.Array,
            counter: jax.Array, size: int):
  """The points a ruin removes: a random valid point and its nearest ones.

  Args:
    dist: (V, V) travel, starts first.
    pmask: (N,) bool valid points (valid points first, as compacted).
    seed: (2,) uint32.
    counter: () int32, one draw per value.
    size: static number of points removed.

  Returns:
    nodes (size,) int32 node indices, nearest to the seed first, and
    valid (size,) bool (False past the instance's own point count).
  """
  n = pmask.shape[0]
  k = dist.shape[0] - n
  count = jnp.sum(pmask).astype(jnp.int32)
  u = counter_rng.uniform(seed, counter)
  first = jnp.minimum((u * count).astype(jnp.int32), jnp.maximum(count - 1, 0))
  row = jnp.where(pmask, -dist[k + first, k:], -_INF)
  # The seed itself first, even where another point lies at distance 0.
  row = row.at[first].set(jnp.where(count > 0, _INF, -_INF))
  score, pick = jax.lax.top_k(row, min(size, n))
  return (k + pick).astype(jnp.int32), score > -_INF


def _out_lengths(dist, objective: str, succ, owner):
  """(V,) length of every node's hop to its successor (``_hop`` of it)."""
  c = jnp.arange(succ.shape[0])
  return _hop(dist, objective, c, succ, jnp.maximum(owner, 0))


def _remove(dist, objective, state, out, p, when):
  """The state with node p out of its route (when ``when``), and ``out``
  (`_out_lengths` of the links) kept up to date."""
  succ, pred, owner, length = state
  drop = succ.shape[0]
  u, w, a = pred[p], succ[p], owner[p]
  u_safe, a_safe = jnp.maximum(u, 0), jnp.maximum(a, 0)
  hop_uw = _hop(dist, objective, u_safe, w, a_safe)
  saved = (dist[u_safe, p] + _hop(dist, objective, p, w, a_safe)
           - hop_uw)
  on = when & (a >= 0)
  at = lambda i, cond: jnp.where(on & cond, i, drop)
  succ = succ.at[at(u_safe, True)].set(w, mode="drop")
  pred = pred.at[at(jnp.maximum(w, 0), w >= 0)].set(u, mode="drop")
  succ = succ.at[at(p, True)].set(-1, mode="drop")
  pred = pred.at[at(p, True)].set(-1, mode="drop")
  owner = owner.at[at(p, True)].set(-1, mode="drop")
  length = length.at[jnp.where(on, a_safe, length.shape[0])].add(
      -saved, mode="drop")
  out = out.at[at(u_safe, True)].set(hop_uw, mode="drop")
  out = out.at[at(p, True)].set(_hop(dist, objective, p, jnp.int32(-1),
                                     jnp.int32(0)), mode="drop")
  return (succ, pred, owner, length), out, on


def _insert(dist, speed, amask, objective, state, out, p, when,
            symmetric: bool = False):
  """The state with node p inserted at its best place (when ``when``), and
  ``out`` (`_out_lengths` of the links) kept up to date.

  With ``symmetric`` (static; ``dist`` equal to its transpose) the column
  ``dist[:, p]`` is read as the row ``dist[p]``: the same values.
  """
  succ, pred, owner, length = state
  v, k = succ.shape[0], amask.shape[0]
  c = jnp.arange(v)
  b = owner
  b_safe = jnp.maximum(b, 0)
  ok = (b >= 0) & amask[b_safe] & (c != p)
  x = succ
  into = dist[p] if symmetric else dist[:, p]
  ins = (into + _hop(dist, objective, p, x, b_safe) - out)
  time = jnp.where(amask, length / speed, 0.0)
  rest = jnp.max(time)
  t_new = (length[b_safe] + ins) / speed[b_safe]
  span = jnp.where(ok, jnp.maximum(t_new, rest), _INF)
  added = jnp.where(ok, ins / speed[b_safe], _INF)
  low = jnp.min(span)
  tol = 1e-6 * jnp.abs(low) + 1e-12
  added = jnp.where(span <= low + tol, added, _INF)
  best = jnp.min(added)
  cr = jnp.min(jnp.where(added == best, c, v))
  on = when & (cr < v)
  cr = jnp.minimum(cr, v - 1)
  br, xr = b_safe[cr], x[cr]
  at = lambda i, cond: jnp.where(on & cond, i, v)
  succ = succ.at[at(cr, True)].set(p, mode="drop")
  succ = succ.at[at(p, True)].set(xr, mode="drop")
  pred = pred.at[at(p, True)].set(cr, mode="drop")
  pred = pred.at[at(jnp.maximum(xr, 0), xr >= 0)].set(p, mode="drop")
  owner = owner.at[at(p, True)].set(br, mode="drop")
  length = length.at[jnp.where(on, br, k)].add(ins[cr], mode="drop")
  out = out.at[at(cr, True)].set(into[cr], mode="drop")
  out = out.at[at(p, True)].set(_hop(dist, objective, p, xr, br),
                                mode="drop")
  return (succ, pred, owner, length), out


def ruin_count(seed: jax.Array, counter: jax.Array, low: int,
               size: int) -> jax.Array:
  """() int32 points one ruin removes: uniform in [low, size].

  ``low >= size`` gives ``size`` (every ruin the same size). The draw is its
  own (seed, counter, 1), apart from `cluster`'s (seed, counter).
  """
  if low >= size:
    return jnp.int32(size)
  u = counter_rng.uniform(seed, counter, 1)
  span = size - low + 1
  return jnp.int32(low) + jnp.minimum((u * span).astype(jnp.int32), span - 1)


def perturb(dist, speed, amask, pmask, state, seed, counter, objective: str,
            size: int, active=True, count=None, symmetric: bool = False):
  """One ruin and recreate of the team's routes.

  Args:
    dist: (V, V) travel; speed: (K,) m/s; amask: (K,) bool; pmask: (N,) bool.
    state: (succ, pred, owner, length) as in `moves.step`.
    seed: (2,) uint32; counter: () int32 (one ruin per value).
    objective: "path" or "cycle".
    size: static number of points removed and reinserted.
    active: () bool; False leaves the state as it is.
    count: () int32 points removed (the first ``count`` of the ruin's
      ``size``, nearest to its seed); None: ``size``.
    symmetric: static; True promises ``dist`` equals its transpose, so its
      columns are read as rows (the same result, fewer cache misses).

  Returns:
    The state after the perturbation: every removed point is back in a
    valid agent's route (the removals of points no agent held are skipped).
  """
  nodes, valid = cluster(dist, pmask, seed, counter, size)
  valid = valid & active
  if count is not None:
    valid = valid & (jnp.arange(nodes.shape[0]) < count)

  # Every node's hop to its successor, computed once and then kept up to
  # date by each removal and insertion (an insertion prices every place
  # from it).
  hops = _out_lengths(dist, objective, state[0], state[2])

  def take_out(i, carry):
    st, hops, took = carry
    st, hops, on = _remove(dist, objective, st, hops, nodes[i], valid[i])
    return st, hops, took.at[i].set(on)

  state, hops, took = jax.lax.fori_loop(
      0, nodes.shape[0], take_out,
      (state, hops, jnp.zeros(nodes.shape, bool)))

  def back(i, carry):
    st, hops = carry
    return _insert(dist, speed, amask, objective, st, hops, nodes[i],
                   took[i], symmetric)

  return jax.lax.fori_loop(0, nodes.shape[0], back, (state, hops))[0]
