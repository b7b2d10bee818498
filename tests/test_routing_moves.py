"""Ruin and recreate (`routing.ruin`) against a plain numpy reference."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kctss_jax.routing import links, ruin


def _length(dist, k, agent, route, objective):
  nodes = [agent] + [k + p for p in route]
  total = sum(dist[a, b] for a, b in zip(nodes[:-1], nodes[1:]))
  if objective == "cycle" and route:
    total += dist[nodes[-1], agent]
  return total


def reference_perturb(dist, speed, routes, removed, objective):
  """Removes ``removed`` (point indices, in order), then reinserts each.

  Each point goes after the start or after the point (any route) that gives
  the smallest team makespan, then the smallest added time, then the lowest
  node index (starts are nodes 0..K-1, point i is node K + i).
  """
  k = len(routes)
  routes = [[p for p in r if p not in removed] for r in routes]
  for p in removed:
    times = [_length(dist, k, a, r, objective) / speed[a]
             for a, r in enumerate(routes)]
    best = None
    for b, route in enumerate(routes):
      for pos in range(len(route) + 1):
        node = b if pos == 0 else k + route[pos - 1]
        trial = route[:pos] + [p] + route[pos:]
        new = _length(dist, k, b, trial, objective)
        span = max(new / speed[b], max(times))
        added = (new - _length(dist, k, b, route, objective)) / speed[b]
        key = (round(span, 4), round(added, 6), node)
        if best is None or key < best[0]:
          best = (key, b, pos)
    _, b, pos = best
    routes[b].insert(pos, p)
  return routes


@pytest.mark.parametrize("objective", ["path", "cycle"])
def test_perturb_matches_numpy_reference(objective):
  rng = np.random.default_rng(7 if objective == "path" else 8)
  k, n, size = 3, 9, 4
  xy = rng.random((k + n, 2)) * 100
  dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1).astype(np.float32)
  speed = rng.uniform(0.5, 2.0, k).astype(np.float32)
  assign = rng.integers(0, k, n)
  routes = [rng.permutation(np.flatnonzero(assign == a)).tolist()
            for a in range(k)]
  table = np.full((k, n), -1, np.int32)
  for a, r in enumerate(routes):
    table[a, :len(r)] = r
  pmask, amask = jnp.ones(n, bool), jnp.ones(k, bool)
  seed = jnp.array([3, 11], jnp.uint32)

  @jax.jit
  def run(dist, table):
    succ, pred, owner = links.to_links(table, k + n)
    length = links.lengths(dist, table, objective)
    nodes, valid = ruin.cluster(dist, pmask, seed, jnp.int32(5), size)
    out = ruin.perturb(dist, jnp.asarray(speed), amask, pmask,
                       (succ, pred, owner, length), seed, jnp.int32(5),
                       objective, size)
    return nodes, valid, links.from_links(out[0], k, n), out[2], out[3]

  nodes, valid, got, owner, length = run(jnp.asarray(dist), jnp.asarray(table))
  nodes = np.asarray(nodes) - k
  assert np.asarray(valid).all()
  # The cluster: the seed, then its nearest points.
  near = np.argsort(dist[k + nodes[0], k:], kind="stable")
  near = [p for p in near if p != nodes[0]][:size - 1]
  assert nodes.tolist() == [nodes[0]] + near
  want = reference_perturb(dist.astype(np.float64), speed.astype(np.float64),
                           routes, nodes.tolist(), objective)
  got = np.asarray(got)
  for a in range(k):
    row = got[a][got[a] >= 0].tolist()
    assert row == want[a]
    assert all(int(owner[k + p]) == a for p in row)
    np.testing.assert_allclose(
        length[a], _length(dist.astype(np.float64), k, a, row, objective),
        rtol=1e-5, atol=1e-4)


def test_perturb_skips_invalid_points_and_inactive_calls():
  rng = np.random.default_rng(9)
  k, n = 2, 6
  xy = rng.random((k + n, 2)) * 10
  dist = jnp.asarray(np.linalg.norm(xy[:, None] - xy[None], axis=-1),
                     jnp.float32)
  pmask = jnp.array([True, True, True, False, False, False])
  table = jnp.array([[0, 2, -1, -1, -1, -1], [1, -1, -1, -1, -1, -1]],
                    jnp.int32)
  succ, pred, owner = links.to_links(table, k + n)
  length = links.lengths(dist, table, "path")
  state = (succ, pred, owner, length)
  speed, amask = jnp.ones(k), jnp.ones(k, bool)
  seed = jnp.array([1, 2], jnp.uint32)
  nodes, valid = ruin.cluster(dist, pmask, seed, jnp.int32(0), 5)
  # Only the three valid points are picked.
  assert int(valid.sum()) == 3
  assert sorted((np.asarray(nodes)[np.asarray(valid)] - k).tolist()) == [0, 1, 2]
  out = ruin.perturb(dist, speed, amask, pmask, state, seed, jnp.int32(0),
                     "path", 5)
  routes = np.asarray(links.from_links(out[0], k, n))
  assert sorted(routes[routes >= 0].tolist()) == [0, 1, 2]
  same = ruin.perturb(dist, speed, amask, pmask, state, seed, jnp.int32(0),
                      "path", 5, False)
  for x, y in zip(same, state):
    np.testing.assert_array_equal(x, y)


_K, _N = 3, 10


@jax.jit
def _perturb_random(dist, speed, table, pmask, seed, counter):
  succ, pred, owner = links.to_links(table, _K + _N)
  length = links.lengths(dist, table, "cycle")
  out = ruin.perturb(dist, speed, jnp.ones(_K, bool), pmask,
                     (succ, pred, owner, length), seed, counter, "cycle", 4)
  return links.from_links(out[0], _K, _N), out[3]


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), valid=st.integers(1, _N))
def test_perturb_keeps_every_point_once_and_lengths_exact(seed, valid):
  rng = np.random.default_rng(seed)
  xy = rng.random((_K + _N, 2)) * 100
  dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1).astype(np.float32)
  speed = rng.uniform(0.5, 2.0, _K).astype(np.float32)
  assign = rng.integers(0, _K, valid)
  table = np.full((_K, _N), -1, np.int32)
  for a in range(_K):
    r = rng.permutation(np.flatnonzero(assign == a))
    table[a, :len(r)] = r
  pmask = np.arange(_N) < valid
  routes, length = _perturb_random(
      dist, speed, table, pmask, jnp.array([seed % 997, 5], jnp.uint32),
      jnp.int32(seed % 13))
  routes = np.asarray(routes)
  assert sorted(routes[routes >= 0].tolist()) == list(range(valid))
  for a in range(_K):
    row = routes[a][routes[a] >= 0].tolist()
    np.testing.assert_allclose(
        length[a], _length(dist.astype(np.float64), _K, a, row, "cycle"),
        rtol=1e-5, atol=1e-3)
