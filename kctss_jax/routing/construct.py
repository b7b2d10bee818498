"""Starts of the local search: competency-weighted k-means seeded at the
starts, and balanced regions of a travel matrix around the starts (`regions`,
for the last ``RoutingConfig.region_starts`` restarts where a travel is given;
`assign` picks).

Agent j's distance is weighted by ``(v_min / v_j) ** alpha``, so faster agents
take more points (alpha 1 is the paper's competency with equal FoVs, alpha 0
plain k-means). An agent whose start coincides with an earlier agent's (a
shared start) is seeded at a random point instead, so the team spreads out.
Restart ``s`` uses alpha ``ALPHAS[s % len(ALPHAS)]``; restarts from the
second round of alphas on seed every agent at a random point.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from kctss_jax.ordered import ordered_sum
from kctss_jax import counter_rng

ALPHAS = (1.0, 0.0, 0.5)


def _random_points(seed: jax.Array, pmask: jax.Array, k: int) -> jax.Array:
  """(K,) distinct random valid point indices (repeats only if n < K).

  Every point gets a hashed score of its own index; the K best valid ones are
  taken, so extra masked points never change the pick.
  """
  num = pmask.shape[0]
  score = jnp.where(pmask, counter_rng.uniform(seed, jnp.arange(num)), -1.0)
  if num < k:
    score = jnp.concatenate([score, jnp.full((k - num,), -2.0)])
  _, top = jax.lax.top_k(score, k)
  n = jnp.maximum(jnp.sum(pmask), 1)
  return jnp.where(top < n, top, jnp.arange(k) % n).astype(jnp.int32)


def _fresh_centres(points: jax.Array, pmask: jax.Array, starts: jax.Array,
                   amask: jax.Array, restart: jax.Array) -> jax.Array:
  """(K,) bool agents centred at a random point instead of their start.

  An agent whose start coincides with an earlier valid agent's (a shared
  start), and every agent from the second round of alphas on.
  """
  k = starts.shape[0]
  scale = jnp.max(jnp.where(pmask[:, None], jnp.abs(points), 0.0)) + 1.0
  gap = jnp.linalg.norm(starts[:, None] - starts[None, :], axis=-1)
  earlier = jnp.arange(k)[None, :] < jnp.arange(k)[:, None]
  shared = jnp.any((gap <= 1e-6 * scale) & earlier & amask[None, :], axis=1)
  return shared | (restart >= len(ALPHAS))


def kmeans(points: jax.Array, pmask: jax.Array, starts: jax.Array,
           speed: jax.Array, amask: jax.Array, seed: jax.Array,
           restart: jax.Array, iters: int) -> jax.Array:
  """Competency-weighted k-means assignment of one instance.

  Args:
    points: (N, 2) metres, valid points first.
    pmask: (N,) bool valid points.
    starts: (K, 2) metres, valid agents first.
    speed: (K,) m/s.
    amask: (K,) bool valid agents.
    seed: (2,) uint32.
    restart: () int32 restart index (picks alpha and the seeding).
    iters: static number of Lloyd iterations.

  Returns:
    (N,) int32 agent per point, -1 for masked points.
  """
  k = starts.shape[0]
  n = jnp.sum(pmask).astype(jnp.int32)
  alpha = jnp.asarray(ALPHAS, jnp.float32)[restart % len(ALPHAS)]
  vmin = jnp.min(jnp.where(amask, speed, jnp.inf))
  weight = jnp.where(amask, (vmin / speed) ** alpha, 1.0)
  picks = points[jnp.clip(_random_points(seed, pmask, k), 0,
                          points.shape[0] - 1)]
  fresh = _fresh_centres(points, pmask, starts, amask, restart)
  centres = jnp.where(fresh[:, None] & (n > 0), picks, starts)

  def assign(centres):
    d = jnp.linalg.norm(points[:, None, :] - centres[None, :, :], axis=-1)
    # A masked agent never takes a point (not even at distance 0).
    cost = jnp.where(amask[None, :], d * weight[None, :], jnp.inf)
    return jnp.argmin(cost, axis=1).astype(jnp.int32)

  def step(_, centres):
    hot = (assign(centres)[:, None] == jnp.arange(k)[None, :]) & pmask[:, None]
    count = jnp.sum(hot, axis=0)
    total = ordered_sum(jnp.where(hot[:, :, None], points[:, None, :], 0.0),
                        axis=0)
    mean = total / jnp.maximum(count, 1)[:, None].astype(jnp.float32)
    return jnp.where(count[:, None] > 0, mean, centres)

  centres = jax.lax.fori_loop(0, iters, step, centres)
  return jnp.where(pmask, assign(centres), -1)


# Weight of the straight-line distance added to the travel in `regions`: it
# only breaks the travel's ties (grid travel is a multiple of one step).
TIE_BREAK = 1e-3
# `regions` gives agent j a share of the points proportional to
# ``speed_j ** REGION_ALPHA``: equal times where a route's length follows its
# point count.
REGION_ALPHA = 1.0


def _targets(weight: jax.Array, amask: jax.Array, n: jax.Array) -> jax.Array:
  """(K,) int32 point counts proportional to ``weight``, summing to ``n``.

  Each count is the rounded cumulative share less the previous one, so the
  counts always sum to ``n`` and masked agents get 0.
  """
  w = jnp.where(amask, weight, 0.0)
  cum = jnp.cumsum(w) / jnp.maximum(jnp.sum(w), 1e-30)
  edge = jnp.round(cum * n.astype(jnp.float32)).astype(jnp.int32)
  edge = jnp.where(jnp.arange(w.shape[0]) == w.shape[0] - 1, n, edge)
  edge = jnp.minimum(edge, n)
  return jnp.where(amask, edge - jnp.concatenate([jnp.zeros((1,), jnp.int32),
                                                  edge[:-1]]), 0)


def _sort_key(x: jax.Array) -> jax.Array:
  """uint32 keys in the order of float32 ``x`` (-0.0 taken as 0.0)."""
  bits = jax.lax.bitcast_convert_type(jnp.where(x == 0, 0.0, x).astype(
      jnp.float32), jnp.uint32)
  return jnp.where(bits >> 31 == 1, ~bits, bits | jnp.uint32(1 << 31))


def _from_key(key: jax.Array) -> jax.Array:
  """The float32 of each `_sort_key`."""
  bits = jnp.where(key >> 31 == 1, key & jnp.uint32(0x7FFFFFFF), ~key)
  return jax.lax.bitcast_convert_type(bits, jnp.float32)


def adjacent_order_stats(x: jax.Array, rank: jax.Array):
  """Entries ``rank`` and ``rank + 1`` of ``jnp.sort(x)``, without sorting.

  A bitwise search on order-preserving integer keys for entry ``rank`` (32
  passes, each counting the entries at or below a candidate key: O(32 N)
  instead of a sort), then the next entry from one count and one minimum.

  Args:
    x: (N,) float32, no NaN.
    rank: () int32 in [0, N - 1).

  Returns:
    Two () float32: ``jnp.sort(x)[rank]`` and ``jnp.sort(x)[rank + 1]``
    (a zero as +0.0).
  """
  keys = _sort_key(x)
  rank = jnp.asarray(rank, jnp.int32)

  def bit(b, found):
    step = jnp.uint32(1) << (31 - b).astype(jnp.uint32)
    # The largest key with this bit 0 under the bits found so far.
    trial = found | (step - jnp.uint32(1))
    return jnp.where(jnp.sum(keys <= trial) >= rank + 1, found, found | step)

  found = jax.lax.fori_loop(0, 32, bit, jnp.uint32(0))
  above = jnp.min(jnp.where(keys > found, keys, jnp.uint32(0xFFFFFFFF)))
  after = jnp.where(jnp.sum(keys <= found) >= rank + 2, found, above)
  return _from_key(found), _from_key(after)


def balance(cost: jax.Array, pmask: jax.Array, amask: jax.Array,
            target: jax.Array, sweeps: int) -> jax.Array:
  """(K,) prices making ``argmin_j cost[j] + price[j]`` near ``target``.

  Coordinate ascent on the dual of the transport of the points to the
  agents with ``target`` points each: agent j's price is set in turn so
  that it wins ``target[j]`` points against the others' current prices
  (half-way between its ``target[j]``-th and next largest margin),
  ``sweeps`` times over the agents in index order.

  Args:
    cost: (K, N) finite costs.
    pmask: (N,) bool valid points.
    amask: (K,) bool valid agents.
    target: (K,) int32 points per agent, summing to the valid count.
    sweeps: static passes over the agents.

  Returns:
    (K,) float32 prices (0 for masked agents).
  """
  cost, pmask, amask = jnp.asarray(cost), jnp.asarray(pmask), jnp.asarray(amask)
  target = jnp.asarray(target)
  k, num = cost.shape
  n = jnp.sum(pmask).astype(jnp.int32)
  span = jnp.max(jnp.where(pmask[None, :] & amask[:, None], jnp.abs(cost),
                           0.0)) + 1.0
  big = 4.0 * span

  def update(j, state):
    price, before, after = state
    # The others' best offer for each point: the agents before j at this
    # sweep's prices (a running minimum), those after j at the last sweep's
    # (a suffix minimum taken once per sweep): the same values as the
    # minimum over every other agent at the current prices, in O(N).
    others = jnp.minimum(before, after[j + 1])
    margin = jnp.minimum(others, big) - cost[j]
    # The margins in descending order (masked points last): the first, the
    # last valid one, and the t-th and (t + 1)-th.
    t = target[j]
    first = jnp.max(jnp.where(pmask, margin, -jnp.inf))
    last = jnp.min(jnp.where(pmask, margin, jnp.inf))
    before_t, at = adjacent_order_stats(jnp.where(pmask, -margin, jnp.inf),
                                        jnp.clip(t - 1, 0, max(num - 2, 0)))
    at = jnp.where(t <= 0, before_t, at)      # both entry 0 of the order
    hi = jnp.where(t > 0, -before_t, 0.0)
    lo = jnp.where(t < n, -at, 0.0)
    value = jnp.where(t <= 0, first + 1.0,
                      jnp.where(t >= n, last - 1.0, 0.5 * (hi + lo)))
    price = price.at[j].set(jnp.where(amask[j] & (n > 0), value, price[j]))
    offer = jnp.where(amask[j], cost[j] + price[j], jnp.inf)
    return price, jnp.minimum(before, offer), after

  def sweep(_, price):
    offers = jnp.where(amask[:, None], cost + price[:, None], jnp.inf)
    # after[j]: the best offer of agents j .. K - 1; after[K]: none.
    after = jnp.concatenate([jax.lax.cummin(offers, axis=0, reverse=True),
                             jnp.full((1, num), jnp.inf, offers.dtype)])
    start = (price, jnp.full((num,), jnp.inf, offers.dtype), after)
    return jax.lax.fori_loop(0, k, update, start)[0]

  price = jnp.zeros((k,), jnp.float32)
  return jax.lax.fori_loop(0, sweeps, sweep, price)


def regions(points: jax.Array, pmask: jax.Array, starts: jax.Array,
            speed: jax.Array, amask: jax.Array, dist: jax.Array,
            seed: jax.Array, restart: jax.Array, sweeps: int) -> jax.Array:
  """Balanced regions of the travel around the starts: one instance's assignment.

  Point i goes to the agent minimising ``travel(centre_j, i) + price_j``
  (plus `TIE_BREAK` times the straight line), the prices set by `balance`
  so that agent j takes a share of the points proportional to
  ``speed_j ** REGION_ALPHA``: the assignment of the balanced
  transport of the points to the centres. Every centre is its agent's
  start, except that an agent sharing an earlier agent's start (and every
  agent from the second round of alphas on) is centred at a random point,
  as in `kmeans`. The regions follow the travel, so a wall between two
  straight-line neighbours can put them in different regions. They are not
  always connected: a point on a shortest path from a centre to one of its
  points is the centre's as well only where nothing ties, and geodesic
  travel on a grid ties on whole side branches (every point of a branch is
  the same amount nearer one start than another), which the tie-break and
  the balance then split. On maze-32-32-4 at twice its resolution with 8
  agents: counts within 1% of the share, 23% of the points outside their
  agent's largest connected piece (the straight-line k-means: 24%, counts
  up to 34% off the share).

  Args:
    points: (N, 2) metres, valid points first.
    pmask: (N,) bool valid points.
    starts: (K, 2) metres, valid agents first.
    speed: (K,) m/s.
    amask: (K,) bool valid agents.
    dist: (K + N, K + N) travel, starts first (masked rows may hold
      anything finite).
    seed: (2,) uint32.
    restart: () int32 restart index (from ``len(ALPHAS)`` on, every centre
      is a random point).
    sweeps: static passes of `balance`.

  Returns:
    (N,) int32 agent per point, -1 for masked points.
  """
  points, pmask, starts, speed, amask, dist = (
      jnp.asarray(x) for x in (points, pmask, starts, speed, amask, dist))
  k = starts.shape[0]
  num = points.shape[0]
  n = jnp.sum(pmask).astype(jnp.int32)
  weight = jnp.where(amask, speed ** REGION_ALPHA, 0.0)
  pick = jnp.clip(_random_points(seed, pmask, k), 0, num - 1)
  fresh = _fresh_centres(points, pmask, starts, amask, restart) & (n > 0)
  node = jnp.where(fresh, k + pick, jnp.arange(k))
  centre = jnp.where(fresh[:, None], points[pick], starts)
  travel = dist[node][:, k:]
  line = jnp.linalg.norm(centre[:, None, :] - points[None, :, :], axis=-1)
  cost = jnp.where(pmask[None, :], travel + TIE_BREAK * line, 0.0)
  price = balance(cost, pmask, amask, _targets(weight, amask, n), sweeps)
  total = jnp.where(amask[:, None], cost + price[:, None], jnp.inf)
  return jnp.where(pmask, jnp.argmin(total, axis=0).astype(jnp.int32), -1)


def assign(points: jax.Array, pmask: jax.Array, starts: jax.Array,
           speed: jax.Array, amask: jax.Array, dist: jax.Array | None,
           key: jax.Array, config) -> jax.Array:
  """Every restart's start of one instance: `kmeans`, or `regions` of the travel.

  Restart r draws from ``seed_of(fold_in(key, r))``. The last
  ``config.region_starts`` restarts start from `regions` where a travel is
  given (``dist`` not None); every other one from `kmeans`, which is all of
  them without a travel.

  Args:
    points, pmask, starts, speed, amask: as `kmeans`.
    dist: (K + N, K + N) travel, or None (straight-line: `kmeans` only).
    key: the instance's PRNG key.
    config: `RoutingConfig` (static).

  Returns:
    (S, N) int32 agent per point of each of the S = ``config.restarts``
    restarts, -1 for masked points.
  """
  total = config.restarts
  first = total if dist is None else total - min(max(config.region_starts, 0),
                                                 total)
  seeds = jax.vmap(lambda r: counter_rng.seed_of(jax.random.fold_in(key, r)))(
      jnp.arange(total))
  means = jax.vmap(lambda seed, r: kmeans(points, pmask, starts, speed, amask,
                                          seed, r, config.kmeans_iters))(
                                              seeds[:first], jnp.arange(first))
  if first == total:
    return means
  travel = jax.vmap(lambda seed, r: regions(points, pmask, starts, speed,
                                            amask, dist, seed, r,
                                            config.region_sweeps))(
                                                seeds[first:],
                                                jnp.arange(first, total))
  return jnp.concatenate([means, travel]) if first > 0 else travel
