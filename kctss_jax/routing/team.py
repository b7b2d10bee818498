"""`solve`: the batched composition (start, moves and ruin-and-recreate
perturbations, re-ordering, best of restarts).

Each stage is one jitted call over the whole batch; between rounds the host
reads the longest route to size the next ordering (`_capacity`).
"""
from __future__ import annotations

import functools
import os
from concurrent import futures

import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import buckets, counter_rng, programs
from kctss_jax.ordered import ordered_sum
from kctss_jax.routing import construct, links, moves, order, ruin, validate
from kctss_jax.routing.types import Routes, RoutingConfig

# Instances of at least this many nodes (K + N) run their moves and
# perturbations one instance at a time, its restarts vmapped (`_move`):
# their steps cost far more than a loop iteration's overhead, and each
# instance runs only its own steps instead of the slowest lane's of the
# batch. Smaller ones are vmapped whole. The routes are the same. (On
# bench_plan's 16 scenarios, V = 1842 and K = 50, the three rounds of moves
# took 1.5x as long vmapped whole, in one process under load ~11.)
SEQUENTIAL_NODES = 512

# Orderings of routes of at most GROUPED_UP_TO points (the call's capacity)
# run on groups of ORDER_GROUP routes of like length (`_reorder_grouped`),
# each at the `_rung` (at least MIN_RUNG) that holds its longest route, one
# program per rung; the GA start orders every route at the call's capacity.
GROUPED_UP_TO = 255
ORDER_GROUP = 64
MIN_RUNG = 15
# Longer routes (up to the call's capacity) are ordered one at a time
# (`_reorder_long`), each at the rung of `_capacity`'s ladder that holds it,
# with the kicks, one program per rung, the routes dealt to ORDER_THREADS
# threads (None: `order_threads()`) that run side by side. (Ordered together
# at the call's capacity, every route ran the kicks of the longest one in
# lock step: on 16 scenarios of 99 x 99 cells and 24 agents, one route of
# over 255 points made the start's ordering 14.6 s of a 16.8 s call. On a
# 10-agent 200 x 200 scenario with routes of 150-1133 points, ordering them
# in groups of like length took 21.7 s warm, one at a time on 2 threads
# 8.6 s, in groups of 2 or 4 on 2 threads 9.8 s and 10.9 s, in groups of 4
# on one thread 21.1 s.)
ORDER_THREADS = None


def order_threads() -> int:
  """Threads ordering the long routes side by side: the CPUs, up to 4."""
  if ORDER_THREADS is not None:
    return max(1, int(ORDER_THREADS))
  return max(1, min(4, os.cpu_count() or 1))


def _compact(mask: jax.Array) -> jax.Array:
  """(L,) int32 order putting valid entries first, each group in index order."""
  return jnp.argsort(~mask, stable=True).astype(jnp.int32)


def _euclid(starts: jax.Array, points: jax.Array) -> jax.Array:
  """(V, V) straight-line distances between starts then points."""
  xy = jnp.concatenate([starts, points]).astype(jnp.float32)
  diff = xy[:, None, :] - xy[None, :, :]
  return jnp.sqrt(jnp.sum(diff * diff, axis=-1))


def _score(length, speed, amask):
  """(makespan, total time) of one team's lengths."""
  time = jnp.where(amask, length / speed, 0.0)
  return jnp.max(time), ordered_sum(time)


def _better(m1, t1, m2, t2):
  """True where (m1, t1) beats (m2, t2) lexicographically."""
  return (m1 < m2) | ((m1 == m2) & (t1 < t2))


def _descend(dist, speed, amask, pmask, nbr, state, config, count,
             symmetric: bool = False):
  """Inter-route moves from ``state`` until none helps or ``count`` steps."""
  def cond(carry):
    i, took = carry[:2]
    return (i < count) & took

  def body(carry):
    i, _, state, rem, lasts = carry
    state, took, rem, lasts = moves.step_cached(
        dist, speed, amask, pmask, nbr, state, rem, lasts, config.objective,
        config.candidates, config.others, config.team_moves, symmetric)
    return i + 1, took, state, rem, lasts

  # A step that takes no move leaves the state as it is, so the descent ends.
  # The points' removal savings and the routes' last nodes are computed
  # once and then only where a move changes the links.
  k = amask.shape[0]
  rem = moves.savings(dist, state, k, config.objective)
  lasts = moves.route_ends(state[0], state[2], k)
  state = jax.lax.while_loop(
      cond, body, (jnp.int32(0), jnp.bool_(True), state, rem, lasts))[2]
  return state


def kick_count(pmask: jax.Array, config) -> jax.Array:
  """() int32 perturbations of one round of one instance.

  ``config.perturb``, or ``config.kick_work`` over the instance's own valid
  point count where that is more (at most ``config.max_kicks``): a small
  instance gets more perturbations, and the count never depends on
  padding.
  """
  n = jnp.maximum(jnp.sum(pmask), 1).astype(jnp.int32)
  extra = jnp.minimum(config.kick_work // n, config.max_kicks)
  return jnp.maximum(jnp.int32(config.perturb), extra).astype(jnp.int32)


def _search(dist, speed, amask, pmask, nbr, routes, seed, config, live,
            symmetric: bool = False):
  """One round on one instance's routes (K, R): moves, then perturbations.

  The moves descend from ``routes``; each of `kick_count` perturbations then
  ruins and recreates the team (`ruin.perturb`, ``config.ruin_min`` to
  ``config.ruin_size`` points) and descends again (at most
  ``config.perturb_moves`` moves). A perturbed team is kept where its
  makespan is below the current one's times ``1 + accept_slack * (1 -
  i / kicks)`` (a threshold falling to 0 over the round), or where its
  (makespan, total time) is no worse; the best team of the round is
  returned, so a round never ends worse than it began. ``symmetric``
  (static) promises ``dist`` equals its transpose (`solve_arrays`'
  ``travel_ready``, or straight-line travel).
  """
  k, r = routes.shape
  v = dist.shape[0]
  succ, pred, owner = links.to_links(routes, v)
  length = links.lengths(dist, routes, config.objective)
  count = jnp.where(live, config.moves_per_point * jnp.sum(pmask), 0)
  count = count.astype(jnp.int32)
  kick_moves = jnp.where(live, config.perturb_moves, 0)
  kicks = kick_count(pmask, config)

  # Iteration 0 only descends (and is always kept: the moves never raise the
  # makespan); iteration i > 0 perturbs first. One loop, so the moves
  # compile once.
  def kick(i, carry):
    state, best = carry
    size = ruin.ruin_count(seed, i, config.ruin_min, config.ruin_size)
    trial = ruin.perturb(dist, speed, amask, pmask, state, seed, i,
                         config.objective, config.ruin_size, i > 0, size,
                         symmetric)
    trial = _descend(dist, speed, amask, pmask, nbr, trial, config,
                     jnp.where(i > 0, kick_moves, count).astype(jnp.int32),
                     symmetric)
    m_new, t_new = _score(trial[3], speed, amask)
    m_old, t_old = _score(state[3], speed, amask)
    slack = config.accept_slack * (1.0 - i.astype(jnp.float32) / kicks)
    near = m_new < m_old * (1.0 + slack)
    keep = (i == 0) | (live & (~_better(m_old, t_old, m_new, t_new) | near))
    state = tuple(jnp.where(keep, a, b) for a, b in zip(trial, state))
    m_best, t_best = _score(best[3], speed, amask)
    m_now, t_now = _score(state[3], speed, amask)
    up = (i == 0) | ~_better(m_best, t_best, m_now, t_now)
    best = tuple(jnp.where(up, a, b) for a, b in zip(state, best))
    return state, best

  state = (succ, pred, owner, length)
  _, best = jax.lax.fori_loop(0, kicks + 1, kick, (state, state))
  return links.from_links(best[0], k, r)


def _keys(keys: jax.Array, restarts: int, k: int, rnd) -> jax.Array:
  """(B, S, K) keys of round ``rnd``: fold_in(fold_in(fold_in(key_b, s), rnd), a)."""
  def per(key):
    def per_restart(s):
      key_r = jax.random.fold_in(jax.random.fold_in(key, s), rnd + 1)
      return jax.vmap(lambda a: jax.random.fold_in(key_r, a))(jnp.arange(k))
    return jax.vmap(per_restart)(jnp.arange(restarts))
  return jax.vmap(per)(keys)


def _prepare_one(points, starts, speed, pmask, amask, travel, k: int,
                 compact: bool, ready: bool):
  """One instance compacted (valid points and agents first) with its travel.

  The travel's masked rows and columns are set to 0 (unless ``ready``: they
  are already). With ``compact`` (the valid points and agents already first)
  the orders are the identity and the travel is not gathered again.
  """
  if compact:
    porder = jnp.arange(pmask.shape[0], dtype=jnp.int32)
    aorder = jnp.arange(amask.shape[0], dtype=jnp.int32)
  else:
    porder, aorder = _compact(pmask), _compact(amask)
  pts = points[porder].astype(jnp.float32)
  st = starts[aorder].astype(jnp.float32)
  if travel is None:
    dist = _euclid(st, pts)
  else:
    travel = travel.astype(jnp.float32)
    if not ready:
      valid = jnp.concatenate([amask, pmask])
      travel = jnp.where(valid[:, None] & valid[None, :], travel, 0.0)
    if compact:
      dist = travel
    else:
      nodes = jnp.concatenate([aorder, k + porder])
      dist = travel[nodes[:, None], nodes[None, :]]
  return (pts, st, speed[aorder].astype(jnp.float32), pmask[porder],
          amask[aorder], dist, porder, aorder)


def _is_compact(mask) -> bool:
  """Whether every row of a (B, L) mask has its valid entries first (host)."""
  mask = np.asarray(mask, bool)
  count = mask.sum(axis=-1, keepdims=True)
  return bool(np.array_equal(mask, np.arange(mask.shape[-1]) < count))


@functools.partial(programs.stored_jit,
                   static_argnames=("config", "compact", "ready"))
def _begin(points_xy, starts_xy, speed_mps, keys, point_mask, agent_mask,
           travel_m, config, compact: bool = False, ready: bool = False):
  """Compacted instances, their neighbour lists and the restarts' starts.

  Args:
    compact: static; True where every instance has its valid points and
      agents first already (`_is_compact`): the same result, without
      reordering the travel matrix.
    ready: static; the caller promises ``travel_m`` is 0 on every masked
      row and column already (`solve_arrays`' ``travel_ready``).

  Masked points, starts and speeds are set to 0, 0 and 1 first: they may
  hold anything (NaN included) and never enter a cost or a seed.

  Returns:
    inst: (pts, st, sp, pm, am, dist, porder, aorder), batched, dist None
      where ``compact`` and ``ready`` with float32 travel (it is
      ``travel_m`` itself); nbr (B, N, M);
    routes (B, S, K, N) int32 starts in compact indices (`construct.assign`).
  """
  k = starts_xy.shape[1]
  points_xy = jnp.where(point_mask[..., None], points_xy, 0.0)
  starts_xy = jnp.where(agent_mask[..., None], starts_xy, 0.0)
  speed_mps = jnp.where(agent_mask, speed_mps, 1.0)
  travel_axis = None if travel_m is None else 0
  inst = jax.vmap(functools.partial(_prepare_one, k=k, compact=compact,
                                    ready=ready),
                  in_axes=(0, 0, 0, 0, 0, travel_axis))(
                      points_xy, starts_xy, speed_mps, point_mask, agent_mask,
                      travel_m)
  pts, st, sp, pm, am, dist = inst[:6]
  nbr = jax.vmap(moves.neighbours, in_axes=(0, 0, 0, None))(
      dist, pm, am, config.neighbours)

  def start(points, pmask, starts, speed, amask, key, travel):
    assignment = construct.assign(points, pmask, starts, speed, amask, travel,
                                  key, config)
    return jax.vmap(lambda a: links.from_assignment(a, k))(assignment)

  routes = jax.vmap(start)(pts, pm, st, sp, am, keys,
                           None if travel_m is None else dist)
  if compact and ready and travel_m.dtype == jnp.float32:
    # The travel exactly as given: `_run` passes the caller's array on
    # instead of a copy of it made here (one (B, V, V) matrix less).
    inst = inst[:5] + (None,) + inst[6:]
  return inst, nbr, routes


def _seeds(keys: jax.Array, restarts: int, rnd) -> jax.Array:
  """(B, S, 2) uint32 perturbation seeds of round ``rnd`` of every restart."""
  def per(key):
    return jax.vmap(lambda s: counter_rng.seed_of(jax.random.fold_in(
        jax.random.fold_in(jax.random.fold_in(key, s), rnd + 1), 7919)))(
            jnp.arange(restarts))
  return jax.vmap(per)(keys)


@functools.partial(programs.stored_jit,
                   static_argnames=("config", "symmetric", "sequential"))
def _move(dist, speed, amask, pmask, nbr, routes, keys, rnd, config,
          symmetric: bool = False, sequential: bool = False):
  """One round of inter-route moves and perturbations on every restart: (B, S, K, N).

  ``symmetric`` (static): every instance's ``dist`` equals its transpose.
  ``sequential`` (static): the instances one after another (`lax.map`),
  each with its restarts vmapped; otherwise the whole batch is vmapped.
  The same routes either way.
  """
  seeds = _seeds(keys, routes.shape[1], rnd)
  search = functools.partial(_search, symmetric=symmetric)
  if not sequential:
    search = jax.vmap(jax.vmap(search, in_axes=(None,) * 5 + (0, 0, None, None)),
                      in_axes=(0,) * 7 + (None, None))
    return search(dist, speed, amask, pmask, nbr, routes, seeds, config, True)

  # One instance at a time, its restarts side by side: each instance runs
  # its own number of steps (a loop vmapped over the batch runs every lane
  # until the slowest one is done).
  def instance(args):
    d, sp, am, pm, nb, rs, ss = args
    return jax.vmap(search, in_axes=(None,) * 5 + (0, 0, None, None))(
        d, sp, am, pm, nb, rs, ss, config, True)

  return jax.lax.map(instance, (dist, speed, amask, pmask, nbr, routes,
                                seeds))


@functools.partial(programs.stored_jit,
                   static_argnames=("config", "cap", "full", "kick"))
def _order(dist, routes, keys, rnd, best, best_len, speed, amask, config,
           cap: int, full: bool, kick: bool = True):
  """Every route of every restart re-ordered at ``cap``, then the best so far kept.

  Mapped over the restarts with the (B, V, V) travel shared by all of them
  (no per-restart copy of it); ``kick`` as `order.reorder`'s. The
  re-ordered routes replace ``best`` where
  their (makespan, total time) is smaller (`_keep`); ``best_len`` all +inf
  keeps every re-ordered team (round 0, where nothing is best yet).

  Returns:
    (routes (B, S, K, N), lengths (B, S, K)) re-ordered, and the best so
    far in the same form.
  """
  _, s, k, _ = routes.shape
  route_keys = _keys(keys, s, k, rnd)
  reorder = lambda r, kk: order.reorder(dist, r, kk, config, cap, full, kick)
  ordered, length = jax.vmap(reorder, in_axes=(1, 1), out_axes=(1, 1))(
      routes, route_keys)
  return (ordered, length) + _keep(ordered, length, best, best_len, speed,
                                   amask)


def _order_round(dist, routes, keys, rnd, best, best_len, speed, amask,
                 config, full: bool, kick: bool = True):
  """`_order` of one round at the capacity of its longest route (`_capacity`).

  Where the start is not the GA's, the routes are ordered in groups of like
  length instead (`_reorder_grouped`; those of more than `GROUPED_UP_TO`
  points one at a time on threads, `_reorder_long`; then `_order_done`):
  the same routes and lengths.
  ``kick``: whether routes of more than `order.KICK_FROM` points are kicked
  (`_kicks_in`).

  Returns:
    As `_order`.
  """
  host = np.asarray(routes)
  cap = _capacity(host, config)
  if full:
    return _order(dist, routes, keys, rnd, best, best_len, speed, amask,
                  config, cap, full, kick)
  rank, moved, length = _reorder_grouped(dist, routes, config, cap, host)
  long = ()
  if min(cap, routes.shape[-1]) > GROUPED_UP_TO:
    long = _reorder_long(dist, routes, keys, rnd, config, cap, kick, host)
  return _order_done(dist, routes, rank, moved, length, long,
                     _put_like(np.int32(cap), dist), best,
                     _put_like(best_len, dist), speed, amask, config)


def _kicks_in(rnd: int, config) -> bool:
  """Whether round ``rnd``'s ordering kicks long routes (``config.kick_rounds``)."""
  return config.kick_rounds == "all" or rnd == config.rounds


def _put_like(x, like: jax.Array) -> jax.Array:
  """``x`` on the device of ``like`` (committed as the stages' outputs are, so
  host-made and computed inputs give a program the same compiled form)."""
  sharding = getattr(like, "sharding", None)
  if isinstance(sharding, jax.sharding.SingleDeviceSharding):
    return jax.device_put(x, sharding)
  return jax.device_put(x)


def _rung(size: int) -> int:
  """Width of the group ordering holding routes of ``size`` points: one less
  than a power of two, at least `MIN_RUNG` (few rungs: each is a program)."""
  return max(MIN_RUNG, buckets.pow2(size + 1) - 1)


def _groups(host: np.ndarray, cap: int):
  """The groups of `_reorder_grouped` (host).

  Args:
    host: (B, S, K, N) int32 routes.
    cap: capacity of the call; a route of more points keeps its order.

  Returns:
    rank (G, group) int32 rows of the flat (B * S * K) routes, by point
    count (stable; the last group padded with the longest route; routes of
    more than `GROUPED_UP_TO` points count as empty: `_order_rung` leaves
    them to `_reorder_long`); width (G,) int32 the `_rung` of each group's
    longest route (of at most ``cap`` points), at most N.
  """
  n = host.shape[-1]
  count = np.sum(host >= 0, axis=-1).reshape(-1)
  # Longer routes are `_reorder_long`'s (empty routes here).
  count = np.where(count > GROUPED_UP_TO, 0, count)
  total = count.size
  group = min(ORDER_GROUP, total)
  rank = np.argsort(count, kind="stable").astype(np.int32)
  rank = np.concatenate([rank, np.full((-total % group,), rank[-1], np.int32)])
  rank = rank.reshape(-1, group)
  longest = np.minimum(count[rank].max(axis=1), cap)
  width = np.asarray([min(_rung(int(z)), n) for z in longest], np.int32)
  return rank, width


def _reorder_grouped(dist, routes, config, cap: int, host=None):
  """`order.reorder` of every team, run on groups of routes of like length.

  The routes of the whole batch (B * S * K) are sorted by point count and
  taken `ORDER_GROUP` at a time (`_groups`); each group is ordered at the
  `_rung` of its longest route, as teams of one route over their own
  (c + 1, c + 1) travel (node 0 the agent's start, then the route's points
  in order), by one program per rung (`_order_rung`, shared by every call
  whose groups need that rung). Routes of at most `order.KICK_FROM` points
  are not kicked, so the ordering draws nothing (no keys). The ordering
  gives a route the same
  order and length at any capacity that holds it (its search works in the
  compact order of its own valid nodes, its lengths are `ordered_sum`s,
  whose trailing zeros change nothing), so `_order_done` of the result is
  that of one call at ``cap``; each group's search runs as long as its own
  longest route needs, at its own width, instead of the batch's longest.

  Args:
    dist: (B, V, V) travel; routes (B, S, K, N) int32.
    config: `RoutingConfig`; cap: capacity of the call (at most
      `GROUPED_UP_TO`); a route of more points keeps its order.
    host: ``routes`` on the host, where the caller holds them already.

  Returns:
    rank (G, group) int32 rows of the flat routes; moved (G, group, W)
    int32 their routes ordered (W = min(N, `GROUPED_UP_TO`)); length
    (G, group).
  """
  host = np.asarray(routes) if host is None else host
  rank, width = _groups(host, cap)
  # One width W for the ordered groups of every call, so the rung programs
  # do not depend on the call's capacity.
  widest = min(routes.shape[-1], GROUPED_UP_TO)
  moved = _put_like(np.zeros(rank.shape + (widest,), np.int32), dist)
  length = _put_like(np.zeros(rank.shape, np.float32), dist)
  rungs = sorted(set(width.tolist()))
  rank, width = _put_like(rank, dist), _put_like(width, dist)
  for c in rungs:
    moved, length = _order_rung(dist, routes, rank, width, moved, length,
                                config, c)
  return rank, moved, length


def _order_heads(dist, head, rows, s: int, k: int, keys, config,
                 kick: bool):
  """Routes ordered alone, each as a team of one route over its own travel.

  Args:
    dist: (B, V, V) travel.
    head: (G, c) int32 the routes' points in order, -1 padded (or blanked).
    rows: (G,) int32 their rows among the flat (B * S * K) routes.
    s, k: restarts and agents per instance (static).
    keys: (G, 1) keys of the kicks, or None (routes of at most
      `order.KICK_FROM` points draw none).
    config: `RoutingConfig`; kick: static, as `order.reorder`'s.

  Returns:
    ordered (G, c) int32 point indices, -1 padded; length (G,) float32.
  """
  g, c = head.shape
  team_of, agent = rows // (s * k), rows % k
  nodes = jnp.concatenate([agent[:, None], k + head], axis=1)
  on = jnp.concatenate([jnp.ones((g, 1), bool), head >= 0], axis=1)
  safe = jnp.where(on, nodes, 0)
  local = dist[team_of[:, None, None], safe[:, :, None], safe[:, None, :]]
  own = jnp.where(head >= 0, jnp.arange(c, dtype=jnp.int32), -1)
  out, size = order.reorder(local, own[:, None], keys, config, c, False, kick)
  pos = out[:, 0]
  ordered = jnp.where(pos >= 0, jnp.take_along_axis(
      head, jnp.maximum(pos, 0), axis=1), -1)
  return ordered, size[:, 0]


@functools.partial(programs.stored_jit, static_argnames=("config", "c"))
def _order_rung(dist, routes, rank, width, moved, length, config, c: int):
  """The groups of width ``c`` of `_reorder_grouped` ordered; the others as given.

  Args:
    dist: (B, V, V); routes (B, S, K, N) int32.
    rank: (G, group) int32 rows of the flat routes; width (G,) int32.
    moved: (G, group, W) int32 and length (G, group) float32, the groups
      ordered so far.

  Returns:
    (moved, length) with the groups of width ``c`` ordered.
  """
  if c > order.KICK_FROM:
    raise ValueError(f"c: at most order.KICK_FROM = {order.KICK_FROM}, got {c}")
  b, s, k, n = routes.shape
  flat = routes.reshape(b * s * k, n)
  group, wide = rank.shape[1], moved.shape[2]

  def run(rows):
    head = flat[rows, :c]                                   # (G, c)
    if n > GROUPED_UP_TO:   # `_reorder_long`'s routes (-1 padded) left out
      head = jnp.where((flat[rows, GROUPED_UP_TO] >= 0)[:, None], -1, head)
    out, size = _order_heads(dist, head, rows, s, k, None, config, True)
    out = jnp.concatenate(
        [out, jnp.full((group, wide - c), -1, jnp.int32)], axis=1)
    return out, size

  def one_group(args):
    rows, w, done, done_len = args
    return jax.lax.cond(w == c, run, lambda _: (done, done_len), rows)

  return jax.lax.map(one_group, (rank, width, moved, length))


def _long_rung(size: int, cap: int) -> int:
  """Width of `_reorder_long`'s ordering of routes of ``size`` points.

  One less than a rung of `buckets.pow2_quarters` (as `_capacity`), at most
  ``cap``.
  """
  return min(buckets.pow2_quarters(size + 1) - 1, cap)


def _long_lanes(host: np.ndarray, cap: int, threads: int):
  """The routes of `_reorder_long`, dealt to ``threads`` lanes (host).

  The routes of more than `GROUPED_UP_TO` and at most ``cap`` points, each
  at its `_long_rung`, go to the lanes longest first, each to the lane with
  the least work so far (work: points times rung, about the kicks' cost);
  within a lane they are sorted by rung, and the routes of one rung make a
  span.

  Args:
    host: (B, S, K, N) int32 routes.
    cap: capacity of the call (at most N).
    threads: lanes.

  Returns:
    A list of the non-empty lanes, each (rows, spans): rows (T,) int32 the
    lane's flat (T = B * S * K) route rows first (the rest 0), spans a list
    of (c, lo, hi): the routes ``rows[lo:hi]`` ordered at width c.
  """
  count = np.sum(host >= 0, axis=-1).reshape(-1)
  total = count.size
  long = np.flatnonzero((count > GROUPED_UP_TO) & (count <= cap))
  long = long[np.argsort(-count[long], kind="stable")]
  work = [0] * threads
  lanes = [[] for _ in range(threads)]
  for row in long:
    c = _long_rung(int(count[row]), cap)
    lane = int(np.argmin(work))
    work[lane] += int(count[row]) * (c + 1)
    lanes[lane].append((c, int(row)))
  out = []
  for jobs in lanes:
    if not jobs:
      continue
    jobs.sort()
    rows = np.zeros((total,), np.int32)
    rows[:len(jobs)] = [row for _, row in jobs]
    spans = []
    for i, (c, _) in enumerate(jobs):
      if spans and spans[-1][0] == c:
        spans[-1] = (c, spans[-1][1], i + 1)
      else:
        spans.append((c, i, i + 1))
    out.append((rows, spans))
  return out


def _reorder_long(dist, routes, keys, rnd, config, cap: int, kick: bool,
                  host=None):
  """`order.reorder` of the routes of more than `GROUPED_UP_TO` points.

  Each such route is ordered alone at the `_long_rung` of its count (one
  program per rung, `_order_long_rung`), as a team of one route over its
  own (c + 1, c + 1) travel, with the kicks (``kick``) drawn from the key
  `_order` gives the same route, so it gets the order and length of
  `_order` at ``cap``; the routes are dealt to `order_threads()` lanes
  (`_long_lanes`) run side by side, each lane's routes one after another.

  Args:
    dist: (B, V, V) travel; routes (B, S, K, N) int32; keys (B,) the
      instances' keys; rnd: the round.
    config: `RoutingConfig`; cap: capacity of the call; a route of more
      points keeps its order.
    kick: static; as `order.reorder`'s.
    host: ``routes`` on the host, where the caller holds them already.

  Returns:
    A tuple of one (out (T, N) int32, out_len (T,) float32) per lane: the
    orders and lengths of its routes in their flat rows, -1 and 0 in the
    other rows.
  """
  host = np.asarray(routes) if host is None else host
  total, n = host[..., 0].size, routes.shape[-1]

  def lane(rows_spans):
    rows, spans = rows_spans
    out = _put_like(np.full((total, n), -1, np.int32), dist)
    out_len = _put_like(np.zeros((total,), np.float32), dist)
    rows = _put_like(rows, dist)
    for c, lo, hi in spans:
      out, out_len = _order_long_rung(
          dist, routes, keys, rnd, rows, _put_like(np.int32(lo), dist),
          _put_like(np.int32(hi), dist), out, out_len, config, c, kick)
    return jax.block_until_ready((out, out_len))

  lanes = _long_lanes(host, cap, order_threads())
  if len(lanes) <= 1:
    return tuple(lane(x) for x in lanes)
  with futures.ThreadPoolExecutor(len(lanes)) as pool:
    return tuple(pool.map(lane, lanes))


@functools.partial(programs.stored_jit,
                   static_argnames=("config", "c", "kick"))
def _order_long_rung(dist, routes, keys, rnd, rows, lo, hi, out, out_len,
                     config, c: int, kick: bool):
  """The routes ``rows[lo:hi]`` of `_reorder_long` ordered at width ``c``,
  one after another.

  Args:
    dist: (B, V, V); routes (B, S, K, N) int32; keys (B,); rnd: round.
    rows: (T,) int32 rows of the flat routes; lo, hi: () int32.
    out: (T, N) int32 and out_len (T,) float32, written in those rows.

  Returns:
    (out, out_len).
  """
  b, s, k, n = routes.shape
  flat = routes.reshape(b * s * k, n)
  route_keys = _keys(keys, s, k, rnd).reshape(b * s * k)

  def one_route(j, carry):
    out, out_len = carry
    row = rows[j][None]                                     # (1,)
    ordered, size = _order_heads(dist, flat[row, :c], row, s, k,
                                 route_keys[row][:, None], config, kick)
    ordered = jnp.concatenate([ordered[0], jnp.full((n - c,), -1, jnp.int32)])
    return out.at[row[0]].set(ordered), out_len.at[row[0]].set(size[0])

  return jax.lax.fori_loop(lo, hi, one_route, (out, out_len))


@functools.partial(programs.stored_jit, static_argnames="config")
def _order_done(dist, routes, rank, moved, length, long, cap, best, best_len,
                speed, amask, config):
  """`_reorder_grouped`'s groups back in the routes' places, then `_keep`.

  ``long``: `_reorder_long`'s lanes (a tuple of (out, out_len), maybe
  empty), taken for the routes of more than `GROUPED_UP_TO` points (each
  such row is written by one lane; the others hold -1 and 0 there, below
  any order and length). A route of more than ``cap`` (traced int32) points
  keeps its order and length. Returns as `_order`.
  """
  b, s, k, n = routes.shape
  total, wide = b * s * k, moved.shape[2]
  flat = routes.reshape(total, n)
  count = jnp.sum(flat >= 0, axis=1).astype(jnp.int32)
  rows = rank.reshape(-1)
  # Every route once (the padding rows repeat the last one, same values).
  out = jnp.zeros((total, wide), jnp.int32).at[rows].set(
      moved.reshape(-1, wide))
  out_len = jnp.zeros((total,), jnp.float32).at[rows].set(length.reshape(-1))
  out = jnp.concatenate([out, jnp.full((total, n - wide), -1, jnp.int32)],
                        axis=1)
  if long:
    is_long = count > GROUPED_UP_TO
    out = jnp.where(is_long[:, None],
                    functools.reduce(jnp.maximum, [x[0] for x in long]), out)
    out_len = jnp.where(is_long,
                        functools.reduce(jnp.maximum, [x[1] for x in long]),
                        out_len)
  kept = jax.vmap(jax.vmap(links.lengths, in_axes=(None, 0, None)),
                  in_axes=(0, 0, None))(dist, routes, config.objective)
  fits = count <= cap
  out = jnp.where(fits[:, None], out, flat).reshape(b, s, k, n)
  out_len = jnp.where(fits, out_len, kept.reshape(total)).reshape(b, s, k)
  return (out, out_len) + _keep(out, out_len, best, best_len, speed, amask)


def _keep(moved, moved_len, best, best_len, speed, amask):
  """The best routes so far of every restart (smaller makespan, then total)."""
  score = jax.vmap(jax.vmap(_score, in_axes=(0, None, None)))
  m_new, t_new = score(moved_len, speed, amask)
  m_old, t_old = score(best_len, speed, amask)
  keep = _better(m_new, t_new, m_old, t_old)
  return (jnp.where(keep[..., None, None], moved, best),
          jnp.where(keep[..., None], moved_len, best_len))


def _capacity(routes, config) -> int:
  """Route capacity of this round's ordering: the longest route, bucketed.

  One less than a rung of `buckets.pow2_quarters` (the start takes node 0)
  from the routes themselves (one host read); the ordering gives a route the
  same order at any capacity that holds it, so in any batch. Routes over
  `order.MAX_ROUTE` points (or ``config.tsp_capacity``) keep the order the
  moves gave them.
  """
  longest = int(np.max(np.sum(np.asarray(routes) >= 0, axis=-1)))
  limit = order.MAX_ROUTE if config.tsp_capacity is None else min(
      config.tsp_capacity, order.MAX_ROUTE)
  rung = buckets.pow2_quarters(longest + 1) - 1
  return max(1, min(rung, limit, routes.shape[-1]))


def _teams(inst, nbr, routes, keys, speed_mps, agent_mask, config,
           symmetric: bool = False):
  """All restarts of a batch of compacted instances; the best of each.

  Round 0 orders the start (`tsp.improve` from the k-means order, or
  `tsp.solve` with ``config.ga_start``); rounds 1.. move points between
  routes and perturb the team (`_search`), then improve every route's order
  with `tsp.improve`. Each round's
  route capacity follows the longest route (`_capacity`). In instances of
  at most ``config.ga_finish`` valid points the best restart's routes are
  then ordered again by `tsp.solve` (the memetic GA; routes up to
  `order.MAX_GA_ROUTE` points), each new order kept only where shorter.

  ``symmetric``: every instance's travel equals its transpose (the moves
  and perturbations then read its columns as rows; the same routes).

  Returns:
    (routes, start): `Routes` of the best result and of the best start over
    the restarts, in the caller's indices (`_finish`).
  """
  _, _, speed, pmask, amask, dist, porder, aorder = inst
  s = config.restarts
  # Nothing is best yet: lengths of +inf keep every ordered team.
  none = np.full(routes.shape[:-1], np.inf, np.float32)
  start, start_len, best, best_len = _order_round(
      dist, routes, keys, 0, routes, none, speed, amask, config,
      config.ga_start, _kicks_in(0, config))
  moved = start
  for rnd in range(1, config.rounds + 1):
    moved = _move(dist, speed, amask, pmask, nbr, moved, keys, rnd, config,
                  symmetric, dist.shape[-1] >= SEQUENTIAL_NODES)
    moved, _, best, best_len = _order_round(dist, moved, keys, rnd, best,
                                            best_len, speed, amask, config,
                                            False, _kicks_in(rnd, config))
  # Skipped where no instance of the batch is small enough: each instance's
  # result is the same either way.
  small = np.sum(np.asarray(pmask), axis=-1) <= config.ga_finish
  if config.ga_finish <= 0 or not small.any():
    return _pick_finish(best, best_len, start, start_len, speed, amask,
                        porder, aorder, speed_mps, agent_mask, s)
  best, start = _pick(best, best_len, start, start_len, speed, amask, s)
  routes, length = best
  # Sized by the small instances' routes alone.
  head = np.where(small[:, None, None], np.asarray(routes), -1)
  cap = min(_capacity(head[:, None], config), order.MAX_GA_ROUTE)
  best = _finish_order(dist, routes, length, small, keys, config, cap)
  return _finish(best, start, porder, aorder, speed_mps, agent_mask)


@functools.partial(programs.stored_jit, static_argnames=("config", "cap"))
def _finish_order(dist, routes, length, small, keys, config, cap: int):
  """The small instances' routes (B, K, N) ordered again by `tsp.solve`.

  Instances with ``small`` False keep their routes and lengths.
  """
  head = jnp.where(small[:, None, None], routes, -1)
  out, new = order.reorder(dist, head, _keys(keys, 1, routes.shape[1],
                                             config.rounds + 1)[:, 0],
                           config, cap, True)
  return (jnp.where(small[:, None, None], out, routes),
          jnp.where(small[:, None], new, length))


def _pick_body(best, best_len, start, start_len, speed, amask, s: int):
  """The best restart of the result and of the start, per instance."""
  score = jax.vmap(jax.vmap(_score, in_axes=(0, None, None)))

  def pick(routes, length):
    makespan, total = score(length, speed, amask)
    i = jax.vmap(lambda m, t: jnp.lexsort((jnp.arange(s), t, m))[0])(
        makespan, total)
    take = lambda x: jax.vmap(lambda xb, ib: xb[ib])(x, i)
    return take(routes), take(length)

  # Each restart's result is no worse than its own start, so the best result
  # is no worse than the best start.
  return pick(best, best_len), pick(start, start_len)


_pick = functools.partial(programs.stored_jit, static_argnames="s")(_pick_body)


def _expand(routes, length, porder, aorder, k, n):
  """Compact routes and lengths back to the caller's indices."""
  inv_a = jnp.zeros((k,), jnp.int32).at[aorder].set(jnp.arange(k, dtype=jnp.int32))
  routes = routes[inv_a]
  routes = jnp.where(routes >= 0, porder[jnp.maximum(routes, 0)], -1)
  return routes, length[inv_a]


def _finish_body(best, start, porder, aorder, speed_mps, agent_mask):
  """Both results in the caller's indices, as `Routes`."""
  k, n = best[0].shape[1], porder.shape[1]
  speed_mps = jnp.where(agent_mask, speed_mps, 1.0)

  def finish(routes, length, porder, aorder, speed, amask):
    routes, length = _expand(routes, length, porder, aorder, k, n)
    length = jnp.where(amask, length, 0.0)
    time = jnp.where(amask, length / speed.astype(jnp.float32), 0.0)
    assign_of = jnp.full((n,), -1, jnp.int32).at[
        jnp.where(routes >= 0, routes, n)].set(
            jnp.broadcast_to(jnp.arange(k, dtype=jnp.int32)[:, None],
                             routes.shape), mode="drop")
    return Routes(assignment=assign_of, routes=routes, route_length_m=length,
                  route_time_s=time, makespan_s=jnp.max(time))

  finish = jax.vmap(finish)
  return (finish(*best, porder, aorder, speed_mps, agent_mask),
          finish(*start, porder, aorder, speed_mps, agent_mask))


_finish = programs.stored_jit(_finish_body)


@functools.partial(programs.stored_jit, static_argnames="s")
def _pick_finish(best, best_len, start, start_len, speed, amask, porder,
                 aorder, speed_mps, agent_mask, s: int):
  """`_pick`, then `_finish`, in one program."""
  best, start = _pick_body(best, best_len, start, start_len, speed, amask, s)
  return _finish_body(best, start, porder, aorder, speed_mps, agent_mask)


def _run(points_xy, starts_xy, speed_mps, keys, point_mask, agent_mask,
         travel_m, config, travel_ready: bool = False):
  """The whole search on checked arrays; a few host reads between rounds.

  Masked points, starts and speeds may hold anything (`_begin` sets them
  to 0, 0 and 1 before they enter a cost or a seed).
  ``travel_ready``: the caller promises ``travel_m`` is exactly symmetric
  and 0 on masked rows and columns (`solve_arrays`).
  """
  compact = _is_compact(point_mask) and _is_compact(agent_mask)
  ready = travel_ready and travel_m is not None
  inst, nbr, routes = _begin(points_xy, starts_xy, speed_mps, keys,
                             point_mask, agent_mask, travel_m, config,
                             compact, ready)
  if inst[5] is None:
    inst = inst[:5] + (jnp.asarray(travel_m),) + inst[6:]
  # Straight-line travel is symmetric bit for bit ((a - b)^2 = (b - a)^2).
  return _teams(inst, nbr, routes, keys, speed_mps, agent_mask, config,
                travel_m is None or ready)


def solve_with_start(points_xy, starts_xy, speed_mps, key, *, point_mask=None,
                     agent_mask=None, travel_m=None,
                     config: RoutingConfig | None = None):
  """`solve`, also returning the start it improved (the best over restarts).

  Returns:
    (routes, start): two `Routes`; ``start.makespan_s >= routes.makespan_s``.
  """
  config = RoutingConfig() if config is None else config
  validate.check_config(config)
  validate.check_inputs(points_xy, starts_xy, speed_mps, point_mask,
                         agent_mask, travel_m)
  points_xy = jnp.asarray(points_xy, jnp.float32)
  starts_xy = jnp.asarray(starts_xy, jnp.float32)
  speed_mps = jnp.asarray(speed_mps, jnp.float32)
  batch, n, _ = points_xy.shape
  k = starts_xy.shape[1]
  point_mask = jnp.asarray(np.ones((batch, n), bool) if point_mask is None
                           else point_mask, bool)
  agent_mask = jnp.asarray(np.ones((batch, k), bool) if agent_mask is None
                           else agent_mask, bool)
  # Masked entries may hold anything (NaN included); they never enter a cost
  # (`_begin` sets them).
  if travel_m is not None:
    # Its masked rows and columns are set to 0 in `_begin`.
    travel_m = jnp.asarray(travel_m, jnp.float32)
  keys = counter_rng.instance_keys(jnp.asarray(key) if not hasattr(key, "dtype")
                               else key, batch)
  return _run(points_xy, starts_xy, speed_mps, keys, point_mask, agent_mask,
              travel_m, config)


def solve(points_xy, starts_xy, speed_mps, key, *, point_mask=None,
          agent_mask=None, travel_m=None,
          config: RoutingConfig | None = None) -> Routes:
  """Min-max routing of a team over given points, per instance of a batch.

  Minimises the team's finishing time (the largest route time), then the
  total time. A start from a competency-weighted k-means (for the last
  ``config.region_starts`` restarts, where ``travel_m`` is given, balanced
  regions of the travel around the starts: `construct.regions`) with every
  route ordered by `tsp.improve` is improved by inter-route moves on the slowest
  route (relocations and swaps priced with each agent's speed), ruin and
  recreate perturbations (kept where the team is no worse) and re-ordering;
  the best of ``config.restarts`` starts is kept. Compiled once
  per shape (``config`` static).

  Args:
    points_xy: (B, N, 2) points to visit, metres.
    starts_xy: (B, K, 2) agent starts, metres.
    speed_mps: (B, K) agent speeds, m/s, > 0.
    key: one PRNG key (instance b uses ``fold_in(key, b)``) or (B,) keys
      (instance b then depends only on its own inputs and key, not on the
      batch or on extra masked points or agents).
    point_mask: (B, N) bool valid points; default all.
    agent_mask: (B, K) bool valid agents; default all.
    travel_m: (B, K + N, K + N) symmetric non-negative metres between nodes,
      starts first, then points; default straight-line.
    config: `RoutingConfig` (default ``RoutingConfig()``);
      ``config.objective`` "path" (open) or "cycle" (back to the start, the
      return leg counted).

  Returns:
    `Routes` with assignment (B, N), routes (B, K, N), route_length_m and
    route_time_s (B, K), makespan_s (B,).

  Raises:
    ValueError: naming the field and value for bad shapes, NaN, a speed
      <= 0, a negative, asymmetric or infinite ``travel_m`` entry, or an
      instance with points and no valid agent.
  """
  routes, _ = solve_with_start(points_xy, starts_xy, speed_mps, key,
                               point_mask=point_mask, agent_mask=agent_mask,
                               travel_m=travel_m, config=config)
  return routes


def solve_arrays(points_xy, starts_xy, speed_mps, keys, point_mask,
                 agent_mask, travel_m, config: RoutingConfig = RoutingConfig(),
                 *, travel_ready: bool = False):
  """`solve_with_start` for a caller that already holds checked jax arrays.

  No numpy checks (a few host reads of route sizes between rounds, so not
  inside a caller's `jax.jit`): the caller guarantees what `solve` checks,
  masked entries included (masked points, agents and their `travel_m` rows
  may hold anything finite).

  Args:
    points_xy: (B, N, 2) float32 metres.
    starts_xy: (B, K, 2) float32 metres.
    speed_mps: (B, K) float32, > 0 where ``agent_mask``.
    keys: (B,) PRNG keys, one per instance.
    point_mask: (B, N) bool.
    agent_mask: (B, K) bool.
    travel_m: None or (B, K + N, K + N) float32 metres, finite.
    config: `RoutingConfig`; a route longer than ``config.tsp_capacity``
      (or `order.MAX_ROUTE`) keeps the order the moves give it.
    travel_ready: the caller promises ``travel_m`` equals its transpose bit
      for bit and is 0 on every masked row and column (as
      `minmax_stage.travel` builds it): the same routes, without a masked
      copy of the matrix, and its columns read as rows (fewer cache misses).

  Returns:
    (routes, start): two `Routes`, as `solve_with_start`.
  """
  # As `solve_with_start`: masked entries never enter a cost or a seed
  # (`_begin` sets them, and the travel's masked rows and columns).
  return _run(points_xy, starts_xy, speed_mps, keys, point_mask, agent_mask,
              travel_m, config, travel_ready)
