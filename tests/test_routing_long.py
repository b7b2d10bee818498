"""Routes over 511 points: ordered by `tsp.improve` up to `order.MAX_ROUTE`.

Plain numpy references: route lengths recomputed from the travel matrix, the
index order of a route as the length it must beat, and routes longer than
the ordering's capacity compared element by element with their input.
"""
import dataclasses

import jax
import numpy as np

from kctss_jax import routing, tsp
from kctss_jax.routing import order
from kctss_jax.routing.types import RoutingConfig

# Little effort: one round, one restart, two perturbations.
_LIGHT = RoutingConfig(restarts=1, rounds=1, perturb=2)


def _euclid(xy):
  diff = xy[:, None, :] - xy[None, :, :]
  return np.sqrt((diff**2).sum(-1))


def _route_length(travel, k, agent, route):
  """Open-path metres from the agent's start through its route (numpy)."""
  nodes = np.concatenate([[agent], k + np.asarray(route)]).astype(int)
  return float(travel[nodes[:-1], nodes[1:]].sum())


def test_long_routes_are_ordered_and_lengths_match():
  rng = np.random.default_rng(3)
  n, k = 1200, 3
  pts = rng.random((n, 2)) * 100.0
  starts = rng.random((k, 2)) * 100.0
  travel = _euclid(np.concatenate([starts, pts]))
  speed = np.array([1.0, 1.5, 2.0])
  out, start = routing.solve_with_start(
      pts[None], starts[None], speed[None], jax.random.key(0),
      travel_m=travel[None].astype(np.float32), config=_LIGHT)
  routes = np.asarray(out.routes[0])
  seen = np.concatenate([r[r >= 0] for r in routes])
  np.testing.assert_array_equal(np.sort(seen), np.arange(n))
  assert float(out.makespan_s[0]) <= float(start.makespan_s[0]) + 1e-3
  longest = 0
  for a in range(k):
    r = routes[a][routes[a] >= 0]
    longest = max(longest, len(r))
    length = _route_length(travel, k, a, r)
    np.testing.assert_allclose(out.route_length_m[0, a], length, rtol=1e-4)
    np.testing.assert_allclose(out.route_time_s[0, a], length / speed[a],
                               rtol=1e-4)
    # The same points in index order (the order they had before any
    # ordering) are several times longer than a 2-opt / Or-opt order.
    assert length < 0.3 * _route_length(travel, k, a, np.sort(r))
  assert longest > order.MAX_GA_ROUTE   # the case this file is about


def test_a_single_route_of_600_points_is_ordered():
  # 600 random points, one agent: before long routes were ordered, the
  # route kept its index order (about 0.52 * 100 m per hop).
  rng = np.random.default_rng(4)
  n = 600
  pts = rng.random((n, 2)) * 100.0
  starts = np.zeros((1, 2))
  out = routing.solve(pts[None], starts[None], np.ones((1, 1)),
                      jax.random.key(1), config=_LIGHT)
  route = np.asarray(out.routes[0, 0])
  np.testing.assert_array_equal(np.sort(route), np.arange(n))
  travel = _euclid(np.concatenate([starts, pts]))
  length = _route_length(travel, 1, 0, route)
  np.testing.assert_allclose(out.route_length_m[0, 0], length, rtol=1e-4)
  # A 2-opt local optimum of 600 uniform points in a 100 m square is about
  # 0.75 * sqrt(600 * 100^2) = 1840 m; the index order about 31000 m.
  assert length < 2300.0


def _team(rng, sizes, k):
  """Travel (1, V, V), routes (1, K, N) of the given sizes in a random order."""
  n = sum(sizes)
  xy = rng.random((k + n, 2)) * 50.0
  dist = _euclid(xy).astype(np.float32)
  perm = rng.permutation(n)
  routes = np.full((k, n), -1, np.int32)
  at = 0
  for a, size in enumerate(sizes):
    routes[a, :size] = perm[at:at + size]
    at += size
  return dist[None], routes[None]


def _lengths(dist, routes, k):
  return [_route_length(dist[0], k, a, routes[0, a][routes[0, a] >= 0])
          for a in range(routes.shape[1])]


def test_routes_over_the_capacity_keep_their_order():
  rng = np.random.default_rng(5)
  dist, routes = _team(rng, [40, 300, 9], 3)
  keys = jax.random.split(jax.random.key(2), 3)[None]
  out, length = order.reorder(dist, routes, keys, _LIGHT, 255, False)
  out = np.asarray(out)
  np.testing.assert_array_equal(out[0, 1], routes[0, 1])   # 300 > 255 points
  for a in (0, 2):                                          # reordered
    np.testing.assert_array_equal(np.sort(out[0, a][out[0, a] >= 0]),
                                  np.sort(routes[0, a][routes[0, a] >= 0]))
  before, after = _lengths(dist, routes, 3), _lengths(dist, out, 3)
  np.testing.assert_allclose(np.asarray(length[0]), after, rtol=1e-4)
  assert after[0] < 0.6 * before[0]
  assert after[2] <= before[2] + 1e-4
  assert after[1] == before[1]


def test_ga_start_orders_at_most_the_ga_capacity():
  # With ``full`` (the GA start) a route over `order.MAX_GA_ROUTE` points
  # keeps its order even when the capacity asked for is larger.
  rng = np.random.default_rng(6)
  dist, routes = _team(rng, [order.MAX_GA_ROUTE + 1, 30], 2)
  keys = jax.random.split(jax.random.key(3), 2)[None]
  config = dataclasses.replace(_LIGHT, ga_start=True)
  out, _ = order.reorder(dist, routes, keys, config, 1023, True)
  out = np.asarray(out)
  np.testing.assert_array_equal(out[0, 0], routes[0, 0])
  before, after = _lengths(dist, routes, 2), _lengths(dist, out, 2)
  assert after[1] < 0.6 * before[1]


def _numpy_nearest(d, count):
  """Greedy order from node 0 over nodes 0 .. count - 1 (ties to the lower)."""
  seen = np.zeros(count, bool)
  seen[0] = True
  tour, cur = [0], 0
  for _ in range(count - 1):
    cur = int(np.argmin(np.where(seen, np.inf, d[cur, :count])))
    seen[cur] = True
    tour.append(cur)
  return tour


def test_nearest_order_matches_numpy_with_ties():
  rng = np.random.default_rng(7)
  size = 40
  # Integer grid distances: many ties, broken towards the lower index.
  xy = rng.integers(0, 6, (size, 2)).astype(np.float32)
  d = np.abs(xy[:, None, :] - xy[None, :, :]).sum(-1)
  for count in (1, 2, 17, size):
    mask = np.arange(size) < count
    tour = np.asarray(order._nearest(d, mask))
    assert tour[:count].tolist() == _numpy_nearest(d, count)
    assert (tour[count:] == -1).all()


def test_long_route_starts_from_the_shorter_order():
  # Over `order.KICK_FROM` the search starts from the greedy order where
  # that is shorter than the given one (here a random order) and kicks it:
  # the result is `tsp.improve`'s from the greedy order with the same kicks.
  rng = np.random.default_rng(8)
  dist, routes = _team(rng, [600], 1)
  keys = jax.random.split(jax.random.key(4), 1)[None]
  out, length = order.reorder(dist, routes, keys, _LIGHT, 1023, False)
  local, mask = order._local(jax.numpy.asarray(dist[0]), routes[0, :, :1023])
  nearest = order._nearest(local[0], mask[0])
  search = dict(steps_per_node=_LIGHT.improve_steps,
                neighbours=_LIGHT.tsp.neighbours)
  _, plain_len = tsp.improve(local, mask, nearest[None], **search)
  _, ref_len = tsp.improve(local, mask, nearest[None], keys=keys[0],
                           kicks_per_node=order.KICKS_PER_POINT, **search)
  np.testing.assert_allclose(float(length[0, 0]), float(ref_len[0]), rtol=1e-5)
  assert float(ref_len[0]) <= float(plain_len[0]) + 1e-4
  after = _lengths(dist, np.asarray(out), 1)[0]
  np.testing.assert_allclose(float(length[0, 0]), after, rtol=1e-4)


def test_a_short_route_is_ordered_the_same_beside_a_long_one():
  # The greedy start and the kicks follow each route's own count: a route
  # of 100 points gets the same order at the capacity of its own team (127)
  # and beside a route of 600 points (capacity 639 or 1023); the long route
  # gets the same order at both capacities that hold it.
  rng = np.random.default_rng(9)
  dist, routes = _team(rng, [100, 600], 2)
  keys = jax.random.split(jax.random.key(5), 2)[None]
  short_only = routes.copy()
  short_only[:, 1] = -1                     # the team without its long route
  alone, alone_len = order.reorder(dist, short_only, keys, _LIGHT, 127, False)
  out = {}
  for cap in (639, 1023):
    out[cap] = order.reorder(dist, routes, keys, _LIGHT, cap, False)
  for got, got_len in out.values():
    got = np.asarray(got)
    np.testing.assert_array_equal(got[0, 0], np.asarray(alone)[0, 0])
    np.testing.assert_allclose(float(got_len[0, 0]), float(alone_len[0, 0]),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(got_len[0]), _lengths(dist, got, 2),
                               rtol=1e-4)
  np.testing.assert_array_equal(np.asarray(out[639][0])[0, 1],
                                np.asarray(out[1023][0])[0, 1])
  # The long route was shortened from its random order.
  assert _lengths(dist, np.asarray(out[639][0]), 2)[1] < 0.5 * _lengths(
      dist, routes, 2)[1]


def test_route_of_at_most_greedy_from_points_keeps_its_start_order():
  # Up to `order.GREEDY_FROM` points (here 200, in a capacity that could
  # hold a long route): the local search from the given order, no greedy
  # start, no kicks.
  rng = np.random.default_rng(11)
  size = 200
  assert size <= order.GREEDY_FROM <= order.KICK_FROM
  dist, routes = _team(rng, [size, size], 2)  # capacity 400 > KICK_FROM
  keys = jax.random.split(jax.random.key(6), 2)[None]
  out, length = order.reorder(dist, routes, keys, _LIGHT, 1023, False)
  local, mask = order._local(jax.numpy.asarray(dist[0]), routes[0])
  width = 2 * size + 1
  given = np.where(np.arange(width) <= size, np.arange(width), -1)[None]
  _, ref_len = tsp.improve(local[:1], mask[:1], given,
                           steps_per_node=_LIGHT.improve_steps,
                           neighbours=_LIGHT.tsp.neighbours)
  np.testing.assert_allclose(float(length[0, 0]), float(ref_len[0]), rtol=1e-5)
  np.testing.assert_allclose(float(length[0, 0]),
                             _lengths(dist, np.asarray(out), 2)[0], rtol=1e-4)


def _long_team(seed, n=700, k=2):
  rng = np.random.default_rng(seed)
  pts = rng.random((n, 2)) * 100.0
  starts = rng.random((k, 2)) * 100.0
  travel = _euclid(np.concatenate([starts, pts])).astype(np.float32)
  return pts[None], starts[None], np.array([[1.0, 1.5]]), travel[None]


def test_kicks_in_the_last_round_only():
  """``kick_rounds="last"``: with no round after the start the start's
  ordering is the last one and kicks, so the result equals "all" bit for
  bit; with rounds, earlier orderings run without kicks (a different
  result), and the routes stay valid, with lengths matching numpy."""
  pts, starts, speed, travel = _long_team(5)
  k, n = starts.shape[1], pts.shape[1]

  def run(**kw):
    config = dataclasses.replace(_LIGHT, **kw)
    return routing.solve(pts, starts, speed, jax.random.key(1),
                         travel_m=travel, config=config)

  none_all = run(rounds=0, kick_rounds="all")
  none_last = run(rounds=0, kick_rounds="last")
  np.testing.assert_array_equal(np.asarray(none_all.routes),
                                np.asarray(none_last.routes))
  np.testing.assert_array_equal(np.asarray(none_all.route_length_m),
                                np.asarray(none_last.route_length_m))
  two_all = run(rounds=2, kick_rounds="all")
  two_last = run(rounds=2, kick_rounds="last")
  assert not np.array_equal(np.asarray(two_all.routes),
                            np.asarray(two_last.routes))
  routes = np.asarray(two_last.routes[0])
  seen = np.concatenate([r[r >= 0] for r in routes])
  np.testing.assert_array_equal(np.sort(seen), np.arange(n))
  assert max(int((r >= 0).sum()) for r in routes) > order.KICK_FROM
  for a in range(k):
    r = routes[a][routes[a] >= 0]
    np.testing.assert_allclose(two_last.route_length_m[0, a],
                               _route_length(travel[0], k, a, r), rtol=1e-4)
