"""Moves and ruin and recreate (`routing.moves`, `routing.ruin`) against
plain numpy references."""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kctss_jax.routing import links, moves, ruin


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
  dist, speed, routes, table = _random_team(rng, k, n, n)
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


def _team_score(dist, speed, k, routes, objective):
  """(makespan, total time) of routes by plain summation."""
  times = [_length(dist, k, a, r, objective) / speed[a]
           for a, r in enumerate(routes)]
  return max(times), sum(times)


def reference_step(dist, speed, routes, nbr, objective, candidates, others,
                   team):
  """One step of `moves.step` by enumeration, each move priced from scratch.

  The candidates: the ``candidates`` points of the slowest route whose
  removal saves the most length, then the ``others`` points of the other
  routes whose removal saves the most time. A move is priced by its pair's
  largest new time (``team`` False) or by the team's new (makespan, total).
  Each candidate is relocated after its nearest nodes, their predecessors,
  every start and every route's last node, or swapped with a nearby point of
  another route.

  Returns:
    (took, (makespan, total) after the step).
  """
  k = len(routes)
  owner = {k + p: a for a, r in enumerate(routes) for p in r}
  pred, succ = {}, {}
  for a, r in enumerate(routes):
    nodes = [a] + [k + p for p in r]
    for x, y in zip(nodes[:-1], nodes[1:]):
      succ[x], pred[y] = y, x

  def hop(x, y, b):
    if y is not None:
      return dist[x, y]
    return dist[x, b] if objective == "cycle" else 0.0

  def saving(node):
    b = owner[node]
    u, w = pred[node], succ.get(node)
    return dist[u, node] + hop(node, w, b) - hop(u, w, b)

  times = [_length(dist, k, a, r, objective) / speed[a]
           for a, r in enumerate(routes)]
  a = int(np.argmax(times))
  t_a, total = times[a], sum(times)
  mine = sorted((k + p for p in routes[a]), key=lambda x: (-saving(x), x))
  rest = sorted((x for x in owner if owner[x] != a),
                key=lambda x: (-saving(x) / speed[owner[x]], x))
  cands = mine[:candidates] + rest[:others]

  def relocated(p, c):
    out = [[q for q in r if q != p - k] for r in routes]
    b = c if c < k else owner[c]
    pos = 0 if c < k else out[b].index(c - k) + 1
    out[b].insert(pos, p - k)
    return out

  def swapped(p, q):
    out = [list(r) for r in routes]
    ap, aq = owner[p], owner[q]
    out[ap][out[ap].index(p - k)] = q - k
    out[aq][out[aq].index(q - k)] = p - k
    return out

  trials = []          # (span of the pair or team, total, moved routes)
  for p in cands:
    ap = owner[p]
    near = [int(c) for c in nbr[p - k] if c >= 0]
    lasts = [k + r[-1] if r else b for b, r in enumerate(routes)]
    anchors = near + [pred.get(c, -1) for c in near] + list(range(k)) + lasts
    for c in anchors:
      if c < 0 or c == p or c == pred[p]:
        continue
      new = relocated(p, c)
      b = c if c < k else owner[c]
      trials.append((new, {ap, b}))
    for q in near:
      if q >= k and owner[q] != ap:
        trials.append((swapped(p, q), {ap, owner[q]}))
  best = None
  for new, pair in trials:
    span, tot = _team_score(dist, speed, k, new, objective)
    if not team:
      pair_span = max(_length(dist, k, b, new[b], objective) / speed[b]
                      for b in pair)
      key = (pair_span, 0.0)
    else:
      key = (span, tot)
    if best is None or key < best[0]:
      best = (key, (span, tot))
  if best is None:
    return False, (t_a, total)
  tol = 1e-6 * t_a + 1e-12
  if not team:
    took = best[0][0] < t_a - tol
  else:
    took = best[0][0] < t_a - tol or best[0][1] < total - tol
  return took, best[1] if took else (t_a, total)


def _random_team(rng, k, n, valid):
  xy = rng.random((k + n, 2)) * 100
  dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1).astype(np.float32)
  speed = rng.uniform(0.5, 2.0, k).astype(np.float32)
  assign = rng.integers(0, k, valid)
  routes = [rng.permutation(np.flatnonzero(assign == a)).tolist()
            for a in range(k)]
  table = np.full((k, n), -1, np.int32)
  for a, r in enumerate(routes):
    table[a, :len(r)] = r
  return dist, speed, routes, table


@functools.partial(jax.jit, static_argnames=("objective", "candidates",
                                             "others", "team", "neighbours"))
def _step(dist, speed, table, pmask, objective, candidates, others, team,
          neighbours):
  k, n = table.shape
  amask = jnp.ones(k, bool)
  nbr = moves.neighbours(dist, pmask, amask, neighbours)
  succ, pred, owner = links.to_links(table, k + n)
  length = links.lengths(dist, table, objective)
  state, took = moves.step(dist, speed, amask, pmask, nbr,
                           (succ, pred, owner, length), objective,
                           candidates, others, team)
  return nbr, links.from_links(state[0], k, n), state, took


@pytest.mark.parametrize("objective", ["path", "cycle"])
@pytest.mark.parametrize("others, team", [(0, False), (0, True), (3, True),
                                          (3, False)])
def test_step_matches_numpy_reference(objective, others, team):
  rng = np.random.default_rng(11 + others + 5 * team)
  k, n = 3, 12
  for trial in range(4):
    dist, speed, routes, table = _random_team(rng, k, n, n)
    pmask = np.ones(n, bool)
    nbr, got, state, took = _step(dist, speed, table, pmask, objective, 3,
                                  others, team, 4)
    want_took, want = reference_step(
        dist.astype(np.float64), speed.astype(np.float64), routes,
        np.asarray(nbr), objective, 3, others, team)
    assert bool(took) == want_took, trial
    got = np.asarray(got)
    rows = [got[a][got[a] >= 0].tolist() for a in range(k)]
    assert sorted(sum(rows, [])) == list(range(n))
    span, total = _team_score(dist.astype(np.float64),
                              speed.astype(np.float64), k, rows, objective)
    np.testing.assert_allclose([span, total], want, rtol=1e-5)
    for a in range(k):
      np.testing.assert_allclose(
          state[3][a], _length(dist.astype(np.float64), k, a, rows[a],
                               objective), rtol=1e-5, atol=1e-3)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), valid=st.integers(1, _N),
       others=st.sampled_from([0, 4]), team=st.booleans())
def test_steps_never_worsen_the_team_and_track_lengths(seed, valid, others,
                                                       team):
  rng = np.random.default_rng(seed)
  dist, speed, routes, table = _random_team(rng, _K, _N, valid)
  pmask = np.arange(_N) < valid
  before = _team_score(dist.astype(np.float64), speed.astype(np.float64),
                       _K, routes, "path")
  _, got, state, took = _step(dist, speed, table, pmask, "path", 2, others,
                              team, 3)
  got = np.asarray(got)
  rows = [got[a][got[a] >= 0].tolist() for a in range(_K)]
  assert sorted(sum(rows, [])) == list(range(valid))
  owner = np.asarray(state[2])
  assert all(owner[_K + p] == a for a, r in enumerate(rows) for p in r)
  after = _team_score(dist.astype(np.float64), speed.astype(np.float64),
                      _K, rows, "path")
  assert after[0] <= before[0] * (1 + 1e-6) + 1e-9
  if team and bool(took):
    # A taken move lowers the makespan, or keeps it and lowers the total.
    assert (after[0] < before[0] * (1 - 1e-7)
            or after[1] < before[1] - 1e-7 * before[0])
  if not bool(took):
    assert rows == routes
  for a in range(_K):
    np.testing.assert_allclose(
        state[3][a], _length(dist.astype(np.float64), _K, a, rows[a], "path"),
        rtol=1e-5, atol=1e-3)
