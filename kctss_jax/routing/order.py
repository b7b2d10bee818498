"""Ordering every route of a team with `tsp.solve` or `tsp.improve`, kept only where shorter."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from kctss_jax import tsp
from kctss_jax.routing import links

# Longest route (points) that `tsp.improve` re-orders, the start included as
# node 0: 4096 nodes. Its working matrices are (R + 1)^2 float32 per route
# (64 MiB at 4096 nodes), a few of them per route at once.
MAX_ROUTE = 4095
# Longest route that the memetic GA (`tsp.solve`, ``config.ga_start``)
# orders: its 512 nodes; a longer route keeps its start order there.
MAX_GA_ROUTE = 511
# A route of more than `GREEDY_FROM` points (its own count) gets
# `tsp.improve` from the shorter of its order and its nearest-neighbour
# order; one of more than `KICK_FROM` points then goes on as an iterated
# local search with `KICKS_PER_POINT` kicks per point. (From 128 points the
# greedy start made planner teams of 12 agents x ~75 waypoints finish up to
# 16% later: the waypoints' index order is a raster scan. Under vmap the
# kicks run in lock step to the longest kicked route, so shorter routes
# kicked beside it cost little more.)
GREEDY_FROM = 255
KICK_FROM = 255
KICKS_PER_POINT = 1


def _local(dist: jax.Array, routes: jax.Array):
  """TSP instances of one team: node 0 the start, then the route's points.

  Args:
    dist: (V, V) travel between nodes.
    routes: (K, R) int32 routes.

  Returns:
    (K, R + 1, R + 1) float32 distances and (K, R + 1) bool masks.
  """
  k = routes.shape[0]
  nodes = jnp.concatenate([jnp.arange(k)[:, None], k + routes], axis=1)
  mask = jnp.concatenate([jnp.ones((k, 1), bool), routes >= 0], axis=1)
  safe = jnp.where(mask, nodes, 0)
  return dist[safe[:, :, None], safe[:, None, :]], mask


def _nearest(local: jax.Array, mask: jax.Array) -> jax.Array:
  """Greedy nearest-neighbour order of one route's TSP instance.

  Args:
    local: (M, M) distances, node 0 the start, valid nodes first.
    mask: (M,) bool valid nodes.

  Returns:
    (M,) int32 tour: node 0, then every valid node once (the nearest
    unvisited one, ties to the lower index), then -1.
  """
  local, mask = jnp.asarray(local), jnp.asarray(mask, bool)
  size = local.shape[0]
  idx = jnp.arange(size)

  def step(carry, _):
    cur, seen = carry
    row = jnp.where(seen | ~mask, jnp.inf, local[cur])
    nxt = jnp.argmin(row).astype(jnp.int32)
    ok = jnp.isfinite(row[nxt])
    return (jnp.where(ok, nxt, cur), seen | (ok & (idx == nxt))), jnp.where(
        ok, nxt, -1)

  _, rest = jax.lax.scan(step, (jnp.int32(0), idx == 0), None,
                         length=size - 1)
  return jnp.concatenate([jnp.zeros((1,), jnp.int32), rest])


def _start_tours(local, mask, given, objective: str, greedy: bool):
  """The tour `tsp.improve` starts from: the given one, or, with ``greedy``,
  on routes of more than `GREEDY_FROM` points the shorter of it and the
  nearest-neighbour tour.

  Args:
    local: (I, M, M) distances; ``mask`` (I, M), node 0 the start;
      ``given`` (I, M) tours.
    objective: "path" or "cycle".
    greedy: static; False where no route can be that long.

  Returns:
    (I, M) int32 tours in `tsp.improve`'s form.
  """
  if not greedy:
    return given
  nearest = jax.vmap(_nearest)(local, mask)
  old = tsp.tour_length(local, given, mask, objective)
  new = tsp.tour_length(local, nearest, mask, objective)
  long = jnp.sum(mask, axis=1) > GREEDY_FROM + 1     # node 0 counts
  return jnp.where((long & (new < old))[:, None], nearest, given)


def reorder(dist: jax.Array, routes: jax.Array, keys: jax.Array,
            config, cap: int, full: bool,
            kick: bool = True) -> tuple[jax.Array, jax.Array]:
  """Re-orders every route of a batch of teams in one TSP call.

  A route keeps its old order unless the new one is strictly shorter.

  Args:
    dist: (I, V, V) travel between nodes of each team.
    routes: (I, K, R) int32 routes.
    keys: (I, K) PRNG keys, one per route.
    config: `RoutingConfig` (static).
    cap: static route capacity of the ordering (at most `MAX_ROUTE`, or
      `MAX_GA_ROUTE` with ``full``); a longer route keeps its order.
    full: static; True orders from scratch with `tsp.solve` (the memetic
      GA), False improves the current order with `tsp.improve`; a route of
      more than `GREEDY_FROM` points starts from the shorter of its current
      order and its nearest-neighbour order (on grid regions of 500-1800
      sub-cells the k-means start's index order ends 2-opt / Or-opt 1.3-6x
      more steps above one step per point than the greedy order does); one
      of more than `KICK_FROM` points is then kicked `KICKS_PER_POINT` times
      per point (iterated local search). Both follow the route's own count,
      not the capacity, so a route is ordered the same way in any batch.
    kick: static; False: no kicks at any size (the local search alone).

  Returns:
    routes: (I, K, R) int32; lengths: (I, K) float32.
  """
  teams, k, r = routes.shape
  cap = min(cap, r, MAX_GA_ROUTE if full else MAX_ROUTE)
  fits = routes[:, :, min(cap, r - 1)] < 0 if cap < r else jnp.ones((teams, k), bool)
  head = jnp.where(fits[..., None], routes[:, :, :cap], -1)
  local, mask = jax.vmap(_local)(dist, head)
  flat = lambda x: x.reshape((teams * k,) + x.shape[2:])
  if full:
    tsp_config = dataclasses.replace(config.tsp, objective=config.objective)
    tours, _ = tsp.solve(flat(local), flat(mask), flat(keys), tsp_config)
  else:
    given = jnp.concatenate(
        [jnp.zeros((teams * k, 1), jnp.int32),
         jnp.where(flat(head) >= 0, jnp.arange(1, cap + 1), -1)], axis=1)
    given = _start_tours(flat(local), flat(mask), given, config.objective,
                         cap > GREEDY_FROM)
    kicked = kick and cap > KICK_FROM
    tours, _ = tsp.improve(flat(local), flat(mask), given,
                           steps_per_node=config.improve_steps,
                           objective=config.objective,
                           neighbours=config.tsp.neighbours,
                           keys=flat(keys) if kicked else None,
                           kicks_per_node=KICKS_PER_POINT if kicked else 0,
                           kick_above=KICK_FROM + 1)
  tours = tours.reshape(teams, k, cap + 1)[:, :, 1:]
  ordered = jnp.take_along_axis(head, jnp.maximum(tours - 1, 0), axis=2)
  ordered = jnp.where(tours >= 1, ordered, -1)
  ordered = jnp.concatenate(
      [ordered, jnp.full((teams, k, r - cap), -1, jnp.int32)], axis=2)
  ordered = jnp.where(fits[..., None], ordered, routes)
  lengths = jax.vmap(links.lengths, in_axes=(0, 0, None))
  old = lengths(dist, routes, config.objective)
  new = lengths(dist, ordered, config.objective)
  better = new < old
  return (jnp.where(better[..., None], ordered, routes),
          jnp.where(better, new, old))
