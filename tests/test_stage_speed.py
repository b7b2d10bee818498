"""The routing core's cached quantities and shortcuts change no result.

* `moves.step_cached` keeps each point's removal saving and each route's
  last node up to date (only where a move changes the links); they must
  equal `moves.savings` of the new links bit for bit and the ends of the
  routes, and its moves those of `moves.step`.
* ``symmetric`` reads of a symmetric travel (rows for columns) in the moves
  and in `ruin.perturb` give the same states.
* `routing.solve_arrays` with ``travel_ready`` (no masked copy of the
  travel, symmetric reads) and with already compact masks (no gather) gives
  the routes of the general path.
* `minmax_stage.travel` keeps the promise ``travel_ready`` relies on.
* Large instances run their moves one instance at a time
  (`team.SEQUENTIAL_NODES`): the routes of the batch vmapped whole.
* `team._order_round` orders routes of like length in groups, each at its
  own capacity by one program per rung (`team._reorder_grouped`, and
  `team._reorder_long` with the kicks for routes over `team.GROUPED_UP_TO`
  points): the routes and lengths of one call of `order.reorder` per
  restart at the full capacity.
"""
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import kctss_jax
from kctss_jax import minmax_stage, routing, scenario as scenario_lib, stages
from kctss_jax.routing import links, moves, order, ruin, team
from kctss_jax.types import PlannerConfig

_K, _N = 3, 14


def _team(seed, valid, asymmetric):
  rng = np.random.default_rng(seed)
  xy = rng.random((_K + _N, 2)) * 100
  dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
  if asymmetric:
    dist = dist * rng.uniform(1.0, 1.3, dist.shape)
  dist = dist.astype(np.float32)
  speed = rng.uniform(0.5, 2.0, _K).astype(np.float32)
  assign = rng.integers(0, _K, valid)
  table = np.full((_K, _N), -1, np.int32)
  for a in range(_K):
    r = rng.permutation(np.flatnonzero(assign == a))
    table[a, :len(r)] = r
  pmask = np.arange(_N) < valid
  return jnp.asarray(dist), jnp.asarray(speed), jnp.asarray(table), pmask


def _state(dist, table, objective):
  succ, pred, owner = links.to_links(table, _K + _N)
  return succ, pred, owner, links.lengths(dist, table, objective)


@functools.partial(jax.jit, static_argnames=("objective", "others", "team",
                                             "symmetric"))
def _walk(dist, speed, table, pmask, objective, others, team, symmetric):
  """Eight steps both ways: cached savings, and savings computed afresh."""
  amask = jnp.ones(_K, bool)
  nbr = moves.neighbours(dist, pmask, amask, 4)
  state = _state(dist, table, objective)
  rem = moves.savings(dist, state, _K, objective)
  lasts = moves.route_ends(state[0], state[2], _K)
  plain = state

  def body(carry, _):
    state, rem, lasts, plain = carry
    state, took, rem, lasts = moves.step_cached(
        dist, speed, amask, pmask, nbr, state, rem, lasts, objective, 3,
        others, team, symmetric)
    plain, took_plain = moves.step(dist, speed, amask, pmask, nbr, plain,
                                   objective, 3, others, team)
    fresh = moves.savings(dist, state, _K, objective)
    return (state, rem, lasts, plain), (rem, fresh, state, plain, took,
                                        took_plain, lasts)

  _, trace = jax.lax.scan(body, (state, rem, lasts, plain), None, length=8)
  return trace


def _last_nodes(succ):
  """(K,) the node each start's chain of successors ends at (numpy walk)."""
  succ = np.asarray(succ)
  out = []
  for a in range(_K):
    node = a
    while succ[node] >= 0:
      node = succ[node]
    out.append(node)
  return np.array(out)


def _same(x, y):
  return all(np.array_equal(np.asarray(a), np.asarray(b))
             for a, b in zip(jax.tree.leaves(x), jax.tree.leaves(y)))


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), valid=st.integers(2, _N),
       objective=st.sampled_from(["path", "cycle"]),
       others=st.sampled_from([0, 3]), team=st.booleans(),
       asymmetric=st.booleans())
def test_cached_savings_equal_fresh_ones_and_moves_are_unchanged(
    seed, valid, objective, others, team, asymmetric):
  dist, speed, table, pmask = _team(seed, valid, asymmetric)
  rem, fresh, state, plain, took, took_plain, lasts = _walk(
      dist, speed, table, pmask, objective, others, team, False)
  np.testing.assert_array_equal(np.asarray(rem), np.asarray(fresh))
  assert _same(state, plain)
  np.testing.assert_array_equal(took, took_plain)
  # The routes' last nodes kept up to date by the steps: those of the links.
  for i in range(8):
    np.testing.assert_array_equal(np.asarray(lasts[i]),
                                  _last_nodes(state[0][i]))


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), valid=st.integers(2, _N),
       objective=st.sampled_from(["path", "cycle"]), team=st.booleans())
def test_symmetric_reads_change_no_step(seed, valid, objective, team):
  dist, speed, table, pmask = _team(seed, valid, False)
  assert np.array_equal(np.asarray(dist), np.asarray(dist).T)
  cols = _walk(dist, speed, table, pmask, objective, 0, team, False)
  rows = _walk(dist, speed, table, pmask, objective, 0, team, True)
  assert _same(cols, rows)


@functools.partial(jax.jit, static_argnames=("objective", "symmetric"))
def _perturb(dist, speed, table, pmask, seed, objective, symmetric):
  state = _state(dist, table, objective)
  return ruin.perturb(dist, speed, jnp.ones(_K, bool), pmask, state, seed,
                      jnp.int32(3), objective, 5, True, None, symmetric)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), valid=st.integers(1, _N),
       objective=st.sampled_from(["path", "cycle"]))
def test_symmetric_reads_change_no_perturbation(seed, valid, objective):
  dist, speed, table, pmask = _team(seed, valid, False)
  key = jnp.array([seed % 991, 7], jnp.uint32)
  cols = _perturb(dist, speed, table, pmask, key, objective, False)
  rows = _perturb(dist, speed, table, pmask, key, objective, True)
  assert _same(cols, rows)
  # Each point once, lengths those of the routes (updated by differences).
  routes = np.asarray(links.from_links(rows[0], _K, _N))
  assert sorted(routes[routes >= 0].tolist()) == list(range(valid))
  np.testing.assert_allclose(
      np.asarray(rows[3]),
      np.asarray(links.lengths(dist, jnp.asarray(routes), objective)),
      rtol=1e-5, atol=1e-3)


def _instances(seed, b=3, k=4, n=40):
  """Points valid first, symmetric travel (0 on masked rows), all agents."""
  rng = np.random.default_rng(seed)
  pts = rng.random((b, n, 2)).astype(np.float32) * 50
  starts = rng.random((b, k, 2)).astype(np.float32) * 50
  speed = rng.uniform(0.5, 2.0, (b, k)).astype(np.float32)
  count = rng.integers(n // 2, n + 1, b)
  pmask = np.arange(n)[None, :] < count[:, None]
  amask = np.ones((b, k), bool)
  xy = np.concatenate([starts, pts], axis=1).astype(np.float64)
  travel = np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)
  travel = travel * (1.0 + 0.2 * np.abs(np.sin(xy[:, :, None, 0]
                                               + xy[:, None, :, 0])))
  nodes = np.concatenate([amask, pmask], axis=1)
  travel = np.where(nodes[:, :, None] & nodes[:, None, :], travel, 0.0)
  travel = travel.astype(np.float32)
  assert np.array_equal(travel, np.swapaxes(travel, 1, 2))
  return pts, starts, speed, pmask, amask, travel


def _solve(pts, starts, speed, pmask, amask, travel, ready, config):
  keys = jax.random.split(jax.random.key(5), pts.shape[0])
  out, start = routing.solve_arrays(
      jnp.asarray(pts), jnp.asarray(starts), jnp.asarray(speed), keys,
      jnp.asarray(pmask), jnp.asarray(amask), jnp.asarray(travel), config,
      travel_ready=ready)
  return out, start


_CONFIG = routing.RoutingConfig(rounds=1, perturb=3, restarts=2,
                                kick_work=0, ga_finish=0, team_moves=False)


def test_ready_travel_gives_the_general_routes():
  inst = _instances(3)
  got = _solve(*inst, True, _CONFIG)
  want = _solve(*inst, False, _CONFIG)
  assert _same(got, want)


def test_compact_masks_give_the_routes_of_scattered_ones():
  pts, starts, speed, pmask, amask, travel = _instances(4)
  b, n = pmask.shape
  k = amask.shape[1]
  compact = _solve(pts, starts, speed, pmask, amask, travel, False, _CONFIG)
  # The same instances with their valid points scattered among the slots,
  # in their order (so compaction gives back the instances above).
  rng = np.random.default_rng(0)
  old_of_new = np.zeros((b, n), np.int64)
  for i in range(b):
    layout = rng.permutation(pmask[i])
    old_of_new[i, layout] = np.flatnonzero(pmask[i])
    old_of_new[i, ~layout] = np.flatnonzero(~pmask[i])
  assert any(not np.array_equal(pmask[i][old_of_new[i]], pmask[i])
             for i in range(b))
  take = lambda x, idx: np.take_along_axis(x, idx, axis=1)
  pts2 = np.stack([pts[i][old_of_new[i]] for i in range(b)])
  pmask2 = take(pmask, old_of_new)
  nodes = np.concatenate([np.tile(np.arange(k), (b, 1)), k + old_of_new],
                         axis=1)
  travel2 = np.stack([travel[i][np.ix_(nodes[i], nodes[i])]
                      for i in range(b)])
  scattered = _solve(pts2, starts, speed, pmask2, amask, travel2, False,
                     _CONFIG)
  for got, want in zip(scattered, compact):
    routes = np.asarray(got.routes)
    mapped = np.where(routes >= 0,
                      np.take_along_axis(old_of_new[:, None, :],
                                         np.maximum(routes, 0), axis=2), -1)
    np.testing.assert_array_equal(mapped, np.asarray(want.routes))
    np.testing.assert_array_equal(np.asarray(got.route_length_m),
                                  np.asarray(want.route_length_m))


def test_stage_travel_is_symmetric_and_zero_where_masked():
  config = stages.without_options(PlannerConfig(max_waypoints=32))
  rng = np.random.default_rng(2)
  sc = [scenario_lib.random_scenario(rng, height=14, width=14, num_agents=3,
                                     num_obstacles=4, fov_cells_range=(3, 5))
        for _ in range(2)]
  batch = kctss_jax.stack(sc)
  cov = stages.coverage(batch, config.entropy_threshold)
  alloc = stages.allocate(batch, cov, None, config.max_waypoints, config)
  for method in minmax_stage.METHODS:
    t = np.asarray(minmax_stage.travel(batch, alloc, config.max_los_cells,
                                       method))
    assert np.array_equal(t, np.swapaxes(t, 1, 2)), method
    nodes = np.concatenate([np.asarray(batch.agent_mask),
                            np.asarray(alloc.mask)], axis=1)
    assert not nodes.all()
    pair = nodes[:, :, None] & nodes[:, None, :]
    assert (t[~pair] == 0).all(), method


def test_instances_one_at_a_time_give_the_vmapped_routes(monkeypatch):
  inst = _instances(6, b=3, k=4, n=40)
  monkeypatch.setattr(team, "SEQUENTIAL_NODES", 10**9)
  vmapped = _solve(*inst, True, _CONFIG)
  monkeypatch.setattr(team, "SEQUENTIAL_NODES", 0)
  one_by_one = _solve(*inst, True, _CONFIG)
  assert _same(one_by_one, vmapped)
  # Not a trivial pass: the search moved points off the start.
  out, start = one_by_one
  assert not np.array_equal(np.asarray(out.routes), np.asarray(start.routes))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(1, 6))
def test_one_scatter_equals_the_writes_in_order(seed, m):
  """`moves._write` (the step's links in one scatter) against numpy writes
  made one after another, with repeated and skipped indices."""
  rng = np.random.default_rng(seed)
  size = 7
  arr = rng.integers(-1, size, size).astype(np.int32)
  index = rng.integers(0, size + 1, m).astype(np.int32)   # size: skipped
  value = rng.integers(-1, size, m).astype(np.int32)
  want = arr.copy()
  for i, v in zip(index, value):
    if i < size:
      want[i] = v
  got = moves._write(jnp.asarray(arr), jnp.asarray(index), jnp.asarray(value),
                     jnp.int32(size))
  np.testing.assert_array_equal(np.asarray(got), want)


def _split_routes(rng, b, s, k, n, counts):
  """(B, S, K, N) int32 routes: each instance's points dealt to its K agents
  in random order, so that route sizes spread over several group rungs."""
  routes = np.full((b, s, k, n), -1, np.int32)
  for i in range(b):
    for j in range(s):
      # Skewed shares: some routes empty, some long.
      share = rng.dirichlet(np.full(k, 0.4))
      owner = rng.choice(k, counts[i], p=share)
      for a in range(k):
        pts = rng.permutation(np.flatnonzero(owner == a))
        routes[i, j, a, :len(pts)] = pts
  return routes


def _round_and_one_call(travel, routes, inst_keys, config, cap, kick):
  """`team._order_round` (not the GA's start) of round 1, and one vmapped
  call of `order.reorder` at the full capacity with the same keys."""
  b, s, k, _ = routes.shape
  keys = team._keys(inst_keys, s, k, 1)
  dist = jnp.asarray(travel)
  none = np.full((b, s, k), np.inf, np.float32)
  got = jax.device_get(team._order_round(
      dist, routes, inst_keys, 1, routes, none, jnp.ones((b, k)),
      jnp.ones((b, k), bool), config, False, kick))
  whole = jax.jit(lambda d, r, kk: jax.vmap(
      lambda rr, kr: order.reorder(d, rr, kr, config, cap, False, kick),
      in_axes=(1, 1), out_axes=(1, 1))(r, kk))
  return got, jax.device_get(whole(dist, routes, keys))


@pytest.mark.parametrize("group, limit", [(4, None), (5, 40)])
def test_grouped_ordering_equals_one_call_at_the_full_capacity(
    monkeypatch, group, limit):
  b, s, k, n = 3, 2, 6, 150
  pts, starts, speed, pmask, amask, travel = _instances(8, b=b, k=k, n=n)
  counts = pmask.sum(axis=1)
  rng = np.random.default_rng(3)
  routes = jnp.asarray(_split_routes(rng, b, s, k, n, counts))
  sizes = np.asarray(jnp.sum(routes >= 0, axis=-1))
  config = routing.RoutingConfig(objective="path", tsp_capacity=limit)
  cap = team._capacity(routes, config)
  monkeypatch.setattr(team, "ORDER_GROUP", group)
  _, width = team._groups(np.asarray(routes), cap)
  # Several rungs are used, and (with the limit) some routes do not fit.
  assert len(set(width.tolist())) >= 3
  if limit is not None:
    assert (sizes > cap).any()
  got, want = _round_and_one_call(
      travel, routes, jax.random.split(jax.random.key(1), b), config, cap,
      True)
  np.testing.assert_array_equal(got[0], want[0])
  np.testing.assert_array_equal(got[1], want[1])
  # Not a trivial pass: the ordering changed some routes.
  assert not np.array_equal(got[0], np.asarray(routes))


@pytest.mark.parametrize("limit, threads", [(None, 1), (None, 2), (300, 2)])
def test_ordering_of_long_routes_equals_one_call_at_the_full_capacity(
    monkeypatch, limit, threads):
  # Routes over `team.GROUPED_UP_TO` points (kicked) beside short ones, on
  # one or two threads, and with a capacity one of them does not fit: the
  # routes and lengths of `order.reorder` at the call's capacity, the kicks
  # drawn from the same keys.
  b, s, k = 2, 1, 3
  sizes = np.array([[40, 260, 330], [280, 0, 120]])
  n = int(sizes.sum(axis=1).max())
  pts, starts, speed, pmask, amask, travel = _instances(12, b=b, k=k, n=n)
  routes = np.full((b, s, k, n), -1, np.int32)
  rng = np.random.default_rng(4)
  for i in range(b):
    pts_i = rng.permutation(n)
    cut = np.concatenate([[0], np.cumsum(sizes[i])])
    for a in range(k):
      routes[i, 0, a, :sizes[i, a]] = pts_i[cut[a]:cut[a + 1]]
  routes = jnp.asarray(routes)
  config = routing.RoutingConfig(objective="path", tsp_capacity=limit)
  cap = team._capacity(routes, config)
  assert cap > team.GROUPED_UP_TO
  monkeypatch.setattr(team, "ORDER_THREADS", threads)
  lanes = team._long_lanes(np.asarray(routes), cap, team.order_threads())
  fitting = np.flatnonzero(((sizes > team.GROUPED_UP_TO)
                            & (sizes <= cap)).reshape(-1))
  # Every long route that fits in exactly one lane, as many lanes as threads.
  dealt = np.concatenate([rows[:spans[-1][2]] for rows, spans in lanes])
  assert sorted(dealt.tolist()) == fitting.tolist()
  assert len(lanes) == min(threads, fitting.size)
  got, want = _round_and_one_call(
      travel, routes, jax.random.split(jax.random.key(2), b), config, cap,
      True)
  np.testing.assert_array_equal(got[0], want[0])
  np.testing.assert_array_equal(got[1], want[1])
  long = sizes > team.GROUPED_UP_TO
  changed = np.any(got[0][:, 0] != np.asarray(routes)[:, 0], axis=-1)
  # Every long route that fits was re-ordered; one that does not kept its order.
  assert changed[long & (sizes <= cap)].all()
  if limit is not None:
    assert not changed[sizes > cap].any()
