"""Tests of the batched memetic-GA TSP solver against plain numpy references."""
import itertools

import jax
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from kctss_jax import tsp
from kctss_jax.types import TSPConfig

BATCH, NODES = 6, 7
# Small effort: enough for 7 nodes, cheap to compile and run (a step examines
# one node, so 96 steps are about 14 sweeps over 7 nodes).
_SMALL = dict(population=4, children=2, steps=96, moves_per_round=4,
              kick_span=3, chunk=8)
TRACES = {"path": 0, "cycle": 0}


def _counted(objective):
  config = TSPConfig(objective=objective, **_SMALL)

  def run(dist, mask, key):
    TRACES[objective] += 1  # runs once per trace, not per call
    return tsp.solve(dist, mask, key, config)
  return jax.jit(run)


SOLVE = {"path": _counted("path"), "cycle": _counted("cycle")}


def random_instances(rng, batch, nodes):
  points = rng.random((batch, nodes, 2))
  diff = points[:, :, None, :] - points[:, None, :, :]
  return np.sqrt((diff**2).sum(-1)).astype(np.float32)


def random_masks(rng, batch, nodes):
  mask = rng.random((batch, nodes)) < 0.7
  mask[:, 0] = True
  return mask


def reference_length(dist, tour, objective):
  """Length of a node list (no padding) by plain summation."""
  hops = sum(float(dist[a, b]) for a, b in zip(tour[:-1], tour[1:]))
  if objective == "cycle" and len(tour) > 1:
    hops += float(dist[tour[-1], tour[0]])
  return hops


def brute_force(dist, mask, objective):
  """Optimal length over all orders of the valid nodes after node 0."""
  others = [v for v in np.flatnonzero(mask) if v != 0]
  return min(reference_length(dist, [0, *order], objective)
             for order in itertools.permutations(others))


def check_tour(tour, mask):
  valid = np.flatnonzero(mask).tolist()
  count = len(valid)
  assert tour[0] == 0
  assert sorted(tour[:count].tolist()) == valid
  assert (tour[count:] == -1).all()


@pytest.mark.parametrize("objective", ["path", "cycle"])
def test_reaches_optimum_on_tiny_instances(objective):
  rng = np.random.default_rng(1)
  dist = random_instances(rng, BATCH, NODES)
  mask = np.ones((BATCH, NODES), bool)
  mask[-2:] = random_masks(rng, 2, NODES)  # non-prefix subsets too
  tours, length = SOLVE[objective](dist, mask, jax.random.key(0))
  for b in range(BATCH):
    check_tour(np.asarray(tours[b]), mask[b])
    np.testing.assert_allclose(length[b], brute_force(dist[b], mask[b],
                                                      objective), rtol=1e-5)


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       objective=st.sampled_from(["path", "cycle"]))
def test_tours_are_permutations_and_lengths_match(seed, objective):
  rng = np.random.default_rng(seed)
  dist = random_instances(rng, BATCH, NODES)
  mask = random_masks(rng, BATCH, NODES)
  # Masked rows and columns hold junk that must be ignored.
  junk = rng.random((BATCH, NODES, NODES)).astype(np.float32) * 100.0
  dist = np.where(mask[:, :, None] & mask[:, None, :], dist, junk)
  tours, length = SOLVE[objective](dist, mask, jax.random.key(seed))
  tours = np.asarray(tours)
  for b in range(BATCH):
    check_tour(tours[b], mask[b])
    tour = tours[b][tours[b] >= 0].tolist()
    np.testing.assert_allclose(length[b],
                               reference_length(dist[b], tour, objective),
                               rtol=1e-5)


def test_deterministic_for_same_key():
  rng = np.random.default_rng(2)
  dist = random_instances(rng, BATCH, NODES)
  mask = random_masks(rng, BATCH, NODES)
  first = SOLVE["path"](dist, mask, jax.random.key(5))
  second = SOLVE["path"](dist, mask, jax.random.key(5))
  np.testing.assert_array_equal(first[0], second[0])
  np.testing.assert_array_equal(first[1], second[1])


def test_no_retrace_for_same_shapes():
  rng = np.random.default_rng(3)
  SOLVE["path"](random_instances(rng, BATCH, NODES),
                random_masks(rng, BATCH, NODES), jax.random.key(0))
  before = TRACES["path"]
  for seed in range(3):
    SOLVE["path"](random_instances(rng, BATCH, NODES),
                  random_masks(rng, BATCH, NODES), jax.random.key(seed))
  assert TRACES["path"] == before == 1


def test_same_result_alone_and_in_padded_batch():
  rng = np.random.default_rng(4)
  config = TSPConfig(objective="path", **_SMALL)
  solve = jax.jit(tsp.solve, static_argnums=3)
  nodes, padded = 8, 11
  dist = random_instances(rng, 1, nodes)[0]
  mask = np.ones(nodes, bool)
  mask[[2, 5]] = False
  key = jax.random.key(9)
  alone_tour, alone_len = solve(dist[None], mask[None], key[None], config)

  # The same instance at batch index 1, with 3 extra masked nodes spread
  # among its own, next to other random instances.
  place = np.array([0, 1, 2, 4, 5, 6, 8, 10])       # where node v lands
  big = random_instances(rng, 3, padded)
  big_mask = random_masks(rng, 3, padded)
  big[1] = rng.random((padded, padded)) * 50.0
  big[1][np.ix_(place, place)] = dist
  big_mask[1] = False
  big_mask[1][place] = mask
  others = jax.random.split(jax.random.key(1), 3)
  key_data = np.array(jax.random.key_data(others))
  key_data[1] = np.asarray(jax.random.key_data(key))
  keys = jax.random.wrap_key_data(key_data)
  tours, lengths = solve(big, big_mask, keys, config)

  mapped = np.where(alone_tour[0] >= 0, place[np.maximum(alone_tour[0], 0)],
                    -1)
  count = mask.sum()
  np.testing.assert_array_equal(np.asarray(tours[1][:count]), mapped[:count])
  assert (np.asarray(tours[1][count:]) == -1).all()
  np.testing.assert_allclose(lengths[1], alone_len[0], rtol=1e-6)


def test_path_not_longer_than_cycle_of_same_tour():
  rng = np.random.default_rng(5)
  dist = random_instances(rng, BATCH, NODES)
  mask = random_masks(rng, BATCH, NODES)
  tours, path_len = SOLVE["path"](dist, mask, jax.random.key(0))
  cycle_of_same = tsp.tour_length(dist, tours, mask, "cycle")
  assert (np.asarray(path_len) <= np.asarray(cycle_of_same) + 1e-6).all()
  # The cycle solver's tours, measured as paths, cannot beat the path optimum.
  cycle_tours, cycle_len = SOLVE["cycle"](dist, mask, jax.random.key(0))
  as_path = tsp.tour_length(dist, cycle_tours, mask, "path")
  assert (np.asarray(path_len) <= np.asarray(as_path) + 1e-5).all()
  assert (np.asarray(as_path) <= np.asarray(cycle_len) + 1e-6).all()


def test_tour_length_on_a_known_square():
  # Unit square 0-1-2-3: open path 3, closed tour 4; node 4 is padding.
  corners = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [9, 9]], np.float32)
  dist = np.linalg.norm(corners[:, None] - corners[None], axis=-1)[None]
  tours = np.array([[0, 1, 2, 3, -1]], np.int32)
  mask = np.array([[True, True, True, True, False]])
  np.testing.assert_allclose(tsp.tour_length(dist, tours, mask, "path"), [3.0])
  np.testing.assert_allclose(tsp.tour_length(dist, tours, mask, "cycle"),
                             [4.0])


def test_config_for_grows_with_size():
  small, large = tsp.config_for(16), tsp.config_for(128, "cycle")
  assert large.objective == "cycle" and small.objective == "path"
  effort = lambda c, n: (c.steps + c.steps_per_node * n) * c.children
  assert effort(large, 128) >= effort(small, 16) > 0


def test_search_steps_keep_a_valid_tour_and_never_lengthen_it():
  # The don't-look-bit search on compact indices: n valid of N nodes, with
  # the tail slot at position n; the tour stays a permutation with fixed ends,
  # its inverse stays exact, and every applied move shortens it.
  rng = np.random.default_rng(6)
  nodes, n = 14, 11
  for objective in ("path", "cycle"):
    dist = random_instances(rng, 1, nodes)[0]
    order = np.arange(nodes, dtype=np.int32)
    w = tsp._working_matrix(dist, order, np.int32(n), objective)
    nbr = tsp._neighbours(w, np.int32(n), 5)
    size = nodes + 1
    tour = np.arange(size, dtype=np.int32)
    tour[1:n] = 1 + rng.permutation(n - 1)
    pos = np.asarray(tsp._inverse(tour))
    active = np.arange(size) < n
    step = jax.jit(lambda t, p, a: tsp._search_step(w, nbr, t, p, a,
                                                    np.int32(n), 1e-6))
    cost = float(tsp._path_cost(w, tour))
    for _ in range(200):
      tour, pos, active = (np.asarray(v) for v in step(tour, pos, active))
      assert tour[0] == 0 and (tour[n:] == np.arange(n, size)).all()
      assert sorted(tour.tolist()) == list(range(size))
      np.testing.assert_array_equal(pos[tour], np.arange(size))
      new_cost = float(tsp._path_cost(w, tour))
      assert new_cost <= cost + 1e-5
      cost = new_cost
      if not active.any():
        break
    assert not active.any()   # 200 steps reach a local optimum of 11 nodes


def test_batch_not_a_multiple_of_chunk():
  # Padding the batch to whole chunks must not change any instance's tour.
  rng = np.random.default_rng(7)
  config = TSPConfig(objective="path", **_SMALL)
  solve = jax.jit(tsp.solve, static_argnums=3)
  dist = random_instances(rng, 11, NODES)          # chunk 8: 8 + 3
  mask = random_masks(rng, 11, NODES)
  keys = jax.random.split(jax.random.key(3), 11)
  tours, lengths = solve(dist, mask, keys, config)
  alone_tours, alone_lengths = solve(dist[-2:], mask[-2:], keys[-2:], config)
  np.testing.assert_array_equal(np.asarray(tours[-2:]), alone_tours)
  np.testing.assert_allclose(lengths[-2:], alone_lengths, rtol=1e-6)


def test_plain_call_compiles_once_per_shape_and_matches_jit():
  rng = np.random.default_rng(6)
  dist = random_instances(rng, BATCH, NODES)
  mask = random_masks(rng, BATCH, NODES)
  config = TSPConfig(objective="path", **_SMALL)
  before = tsp._solve_jit._cache_size()  # pylint: disable=protected-access
  plain = tsp.solve(dist, mask, jax.random.key(7), config)
  for seed in range(2):
    tsp.solve(random_instances(rng, BATCH, NODES),
              random_masks(rng, BATCH, NODES), jax.random.key(seed), config)
  assert tsp._solve_jit._cache_size() == before + 1  # pylint: disable=protected-access
  # Inside a caller's jit the same settings give the same tours, bit for bit.
  traced = SOLVE["path"](dist, mask, jax.random.key(7))
  np.testing.assert_array_equal(plain[0], traced[0])
  np.testing.assert_array_equal(plain[1], traced[1])


def test_no_config_means_default_config_sized_to_the_instances():
  rng = np.random.default_rng(8)
  dist = random_instances(rng, BATCH, NODES)
  mask = random_masks(rng, BATCH, NODES)
  # Small instances get their own defaults; from 33 nodes on, the planner's.
  assert tsp.default_config(NODES).objective == "path"
  assert tsp.default_config(NODES).children == 1
  for objective in ("path", "cycle"):
    assert (tsp.default_config(64, objective)
            == tsp.config_for(64, objective))
  default = tsp.solve(dist, mask, jax.random.key(1))
  explicit = tsp.solve(dist, mask, jax.random.key(1), tsp.default_config(NODES))
  np.testing.assert_array_equal(default[0], explicit[0])
  tours = np.asarray(default[0])
  for b in range(BATCH):
    check_tour(tours[b], mask[b])
    tour = tours[b][tours[b] >= 0].tolist()
    np.testing.assert_allclose(default[1][b],
                               reference_length(dist[b], tour, "path"),
                               rtol=1e-5)


def _random_tours(rng, mask):
  """(B, N) tours in the form `solve` returns: node 0, then a random order."""
  batch, nodes = mask.shape
  tours = np.full((batch, nodes), -1, np.int32)
  for b in range(batch):
    others = rng.permutation([v for v in np.flatnonzero(mask[b]) if v != 0])
    tours[b, :1 + len(others)] = [0, *others]
  return tours


@pytest.mark.parametrize("objective", ["path", "cycle"])
def test_improve_never_lengthens_and_matches_numpy_lengths(objective):
  rng = np.random.default_rng(11)
  dist = random_instances(rng, BATCH, 12)
  mask = random_masks(rng, BATCH, 12)
  given_tours = _random_tours(rng, mask)
  tours, lengths = tsp.improve(dist, mask, given_tours, objective=objective)
  tours = np.asarray(tours)
  for b in range(BATCH):
    check_tour(tours[b], mask[b])
    count = mask[b].sum()
    before = reference_length(dist[b], given_tours[b][:count], objective)
    after = reference_length(dist[b], tours[b][:count], objective)
    np.testing.assert_allclose(lengths[b], after, rtol=1e-5)
    assert after <= before + 1e-5
  # Applied to its own output, the search finds nothing more to gain.
  again, again_len = tsp.improve(dist, mask, tours, objective=objective)
  np.testing.assert_array_equal(np.asarray(again), tours)
  np.testing.assert_allclose(again_len, lengths, rtol=1e-6)


def test_improve_same_alone_and_padded():
  rng = np.random.default_rng(12)
  nodes, padded = 9, 13
  dist = random_instances(rng, 1, nodes)[0]
  mask = np.ones(nodes, bool)
  tour = _random_tours(rng, mask[None])[0]
  alone, _ = tsp.improve(dist[None], mask[None], tour[None])
  place = np.array([0, 1, 3, 4, 6, 7, 9, 10, 12])   # where node v lands
  big = rng.random((2, padded, padded)).astype(np.float32) * 50.0
  big[1][np.ix_(place, place)] = dist
  big_mask = np.zeros((2, padded), bool)
  big_mask[0] = True
  big_mask[1][place] = True
  big_tours = np.stack([np.arange(padded, dtype=np.int32),
                        np.concatenate([place[tour], np.full(padded - nodes, -1)])])
  out, _ = tsp.improve(big, big_mask, big_tours.astype(np.int32))
  np.testing.assert_array_equal(np.asarray(out[1][:nodes]), place[np.asarray(alone[0])])
  assert (np.asarray(out[1][nodes:]) == -1).all()


def test_move_field_width_follows_the_static_size():
  # Up to 512 nodes the packed moves keep their 9-bit fields (the traced
  # program of those sizes is unchanged); above, the next power of two.
  assert tsp._field(2) == 512 and tsp._field(513) == 512
  assert tsp._field(514) == 1024 and tsp._field(1025) == 1024
  assert tsp._field(1026) == 2048
  assert tsp._field(tsp.MAX_NODES + 1) == tsp.MAX_NODES
  # The largest code of the widest field (Or-opt of 3, reversed, at the last
  # positions) fits an int32, and unpacks to its fields.
  field = tsp._field(tsp.MAX_NODES + 1)
  code = tsp._pack(np.int32(1), np.int32(field - 1), np.int32(field - 2),
                   np.int32(3), np.int32(1), field)
  assert 0 < int(code) < 2**31 - 1
  assert [int(v) for v in tsp._unpack(code, field)] == [1, field - 1,
                                                        field - 2, 3, 1]
  with pytest.raises(ValueError, match="at most"):
    tsp._field(tsp.MAX_NODES + 2)


def _nearest_neighbour_tour(dist):
  """Greedy tour from node 0 over every node, in plain numpy."""
  nodes = dist.shape[0]
  seen = np.zeros(nodes, bool)
  tour, cur = [0], 0
  seen[0] = True
  for _ in range(nodes - 1):
    cur = int(np.argmin(np.where(seen, np.inf, dist[cur])))
    seen[cur] = True
    tour.append(cur)
  return np.asarray(tour, np.int32)


def _best_candidate_gain(dist, tour, objective, neighbours):
  """Largest gain of any 2-opt or Or-opt move `improve` examines (numpy).

  The tour (all nodes valid, node 0 first) gets a fixed tail slot E after
  its last node: reaching E costs 0 ("path") or the edge back to node 0
  ("cycle"). A move is examined when one of its new edges joins a node to
  one of its ``neighbours`` nearest (ties to the lower index; E counts as a
  neighbour, E itself has none). Returns the largest length decrease over
  those moves.
  """
  n = len(tour)
  d = np.zeros((n + 1, n + 1))
  d[:n, :n] = dist
  if objective == "cycle":
    d[:n, n] = d[n, :n] = dist[:, 0]
  t = np.concatenate([tour, [n]])
  near = np.zeros((n + 1, n + 1), bool)
  for a in range(n):
    row = np.where(np.arange(n + 1) == a, np.inf, d[a])
    near[a, np.argsort(row, kind="stable")[:neighbours]] = True
  best = -np.inf
  p, q = np.triu_indices(n, 1)        # 2-opt: reverse p + 1 .. q
  a, b, c, e = t[p], t[p + 1], t[q], t[q + 1]
  seen = near[a, c] | near[c, a] | near[b, e] | near[e, b]
  gain = d[a, b] + d[c, e] - d[a, c] - d[b, e]
  best = max(best, gain[seen].max(initial=-np.inf))
  for seg in (1, 2, 3):               # Or-opt: t[i .. i + seg - 1] into (j, j + 1)
    i, j = np.meshgrid(np.arange(1, n - seg + 1), np.arange(n), indexing="ij")
    ok = (j <= i - 2) | (j >= i + seg)
    i, j = i[ok], j[ok]
    first, last = t[i], t[i + seg - 1]
    out = d[t[i - 1], first] + d[last, t[i + seg]] - d[t[i - 1], t[i + seg]]
    for x1, x2 in ((first, last), (last, first)):
      seen = near[x1, t[j]] | near[x2, t[j + 1]]
      into = d[t[j], x1] + d[x2, t[j + 1]] - d[t[j], t[j + 1]]
      best = max(best, (out - into)[seen].max(initial=-np.inf))
  return best


@pytest.mark.parametrize("objective", ["path", "cycle"])
def test_improve_long_tour_reaches_a_local_optimum(objective):
  # 700 nodes: wider packed-move fields (1024) than any tour up to 512.
  rng = np.random.default_rng(21)
  nodes = 700
  dist = random_instances(rng, 1, nodes)
  mask = np.ones((1, nodes), bool)
  start = _nearest_neighbour_tour(dist[0])[None]
  # Don't-look bits may stop a run short of a local optimum (a node's
  # moves also depend on edges next to its neighbours); a call that changes
  # nothing examined every node's moves on one tour, so its result is one.
  tours = start
  for _ in range(8):
    out, lengths = tsp.improve(dist, mask, tours, steps_per_node=64,
                               objective=objective)
    if (np.asarray(out) == np.asarray(tours)).all():
      break
    tours = out
  tour = np.asarray(out)[0]
  np.testing.assert_array_equal(tour, np.asarray(tours)[0])   # a fixed point
  check_tour(tour, mask[0])
  before = reference_length(dist[0], start[0], objective)
  after = reference_length(dist[0], tour, objective)
  np.testing.assert_allclose(lengths[0], after, rtol=1e-5)
  assert after < before - 1e-3   # the greedy tour of 700 points is improvable
  tol = tsp._REL_TOL * float(dist.max())
  gain = _best_candidate_gain(dist[0], tour, objective, 8)
  assert gain <= 2 * tol + 1e-6, gain


@pytest.mark.parametrize("nodes", [700, 1100])
def test_improve_long_random_tour_never_lengthens(nodes):
  rng = np.random.default_rng(nodes)
  dist = random_instances(rng, 2, nodes)
  mask = random_masks(rng, 2, nodes)
  given_tours = _random_tours(rng, mask)
  tours, lengths = tsp.improve(dist, mask, given_tours, steps_per_node=4)
  tours = np.asarray(tours)
  for b in range(2):
    check_tour(tours[b], mask[b])
    count = mask[b].sum()
    before = reference_length(dist[b], given_tours[b][:count], "path")
    after = reference_length(dist[b], tours[b][:count], "path")
    np.testing.assert_allclose(lengths[b], after, rtol=1e-4)
    assert after < 0.5 * before   # a random order of hundreds is far off


def test_improve_with_kicks_never_longer_and_same_alone_and_padded():
  rng = np.random.default_rng(31)
  batch, nodes, padded = 4, 60, 80
  dists = random_instances(rng, batch, nodes)
  masks = np.ones((batch, nodes), bool)
  tours = _random_tours(rng, masks)
  keys = jax.random.split(jax.random.key(5), batch)
  _, plain_len = tsp.improve(dists, masks, tours)
  kicked, kicked_len = tsp.improve(dists, masks, tours, keys=keys,
                                   kicks_per_node=4)
  for b in range(batch):
    check_tour(np.asarray(kicked[b]), masks[b])
    np.testing.assert_allclose(
        kicked_len[b], reference_length(dists[b], np.asarray(kicked[b]), "path"),
        rtol=1e-5)
  assert (np.asarray(kicked_len) <= np.asarray(plain_len) + 1e-6).all()
  # 240 kicks per instance shorten some of the four local optima.
  assert float(np.sum(kicked_len)) < float(np.sum(plain_len)) - 1e-3
  # Instance 1's valid nodes scattered in a larger padded one.
  dist, tour = dists[1], tours[1:2]
  place = np.sort(rng.choice(np.arange(1, padded), nodes - 1, replace=False))
  place = np.concatenate([[0], place])
  big = rng.random((padded, padded)).astype(np.float32) * 50.0
  big[np.ix_(place, place)] = dist
  big_mask = np.zeros(padded, bool)
  big_mask[place] = True
  big_tour = np.full(padded, -1, np.int32)
  big_tour[:nodes] = place[tour[0]]
  out, _ = tsp.improve(big[None], big_mask[None], big_tour[None],
                       keys=keys[1:2], kicks_per_node=4)
  np.testing.assert_array_equal(np.asarray(out[0][:nodes]),
                                place[np.asarray(kicked[1])])
  with pytest.raises(ValueError, match="keys"):
    tsp.improve(dist[None], masks[:1], tour, kicks_per_node=1)


def test_improve_kicks_only_instances_over_kick_above():
  # In one batch, an instance of at most ``kick_above`` valid nodes gets the
  # local search alone and a larger one the kicks, each as if alone.
  rng = np.random.default_rng(32)
  nodes = 50
  dists = random_instances(rng, 2, nodes)
  masks = np.ones((2, nodes), bool)
  masks[0, 30:] = False                     # 30 valid nodes
  tours = _random_tours(rng, masks)
  keys = jax.random.split(jax.random.key(6), 2)
  plain, _ = tsp.improve(dists, masks, tours)
  kicked, _ = tsp.improve(dists, masks, tours, keys=keys, kicks_per_node=4)
  mixed, mixed_len = tsp.improve(dists, masks, tours, keys=keys,
                                 kicks_per_node=4, kick_above=40)
  np.testing.assert_array_equal(np.asarray(mixed[0]), np.asarray(plain[0]))
  np.testing.assert_array_equal(np.asarray(mixed[1]), np.asarray(kicked[1]))
  for b in range(2):
    check_tour(np.asarray(mixed[b]), masks[b])
    tour = np.asarray(mixed[b])
    np.testing.assert_allclose(
        mixed_len[b], reference_length(dists[b], tour[tour >= 0], "path"),
        rtol=1e-5)
  # The kicks change the 50-node instance here (else the check is empty).
  assert not np.array_equal(np.asarray(kicked[1]), np.asarray(plain[1]))


_KICK_SIZE = 40   # one tour length: each kernel compiles once per span
_bridge_maps = jax.jit(tsp._bridge_maps, static_argnums=(2, 3))
_double_bridge = jax.jit(tsp._double_bridge, static_argnums=3)
_kicked, _fresh, _inverse = (jax.jit(tsp._kicked), jax.jit(tsp._fresh),
                             jax.jit(tsp._inverse))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), span=st.sampled_from([1, 3, 8]))
def test_kick_maps_match_the_double_bridge_and_fresh(seed, span):
  # `_bridge_maps` is the double bridge as a pair of inverse position maps;
  # `_kicked` gives the kicked tour, its inverse and its nodes on new edges
  # as `_double_bridge` and `_fresh` do, from the parent's inverse alone.
  rng = np.random.default_rng(seed)
  size = _KICK_SIZE
  n = int(rng.integers(1, size + 1))
  t = np.arange(size, dtype=np.int32)
  t[1:n] = 1 + rng.permutation(n - 1)           # positions >= n: own index
  draws = rng.random(3).astype(np.float32)
  src, dst = _bridge_maps(draws, np.int32(n), span, size)
  src, dst = np.asarray(src), np.asarray(dst)
  np.testing.assert_array_equal(src[dst], np.arange(size))
  # numpy reference: cut points as `_bridge_maps` draws them.
  first = 1 + min(int(draws[0] * max(n - 2, 1)), max(n - 2, 1) - 1)
  mid = min(first + 1 + min(int(draws[1] * span), span - 1), n - 1)
  end = min(mid + 1 + min(int(draws[2] * span), span - 1), n)
  want = t.copy()
  if n >= 4:
    want = np.concatenate([t[:first], t[mid:end], t[first:mid], t[end:]])
  child = np.asarray(_double_bridge(draws, t, np.int32(n), span))
  np.testing.assert_array_equal(child, want)
  pos = np.asarray(_inverse(t))
  kicked, kicked_pos, active = _kicked(t, pos, src, dst, np.int32(n))
  fresh_pos, fresh_active = _fresh(child, t, np.int32(n))
  np.testing.assert_array_equal(np.asarray(kicked), child)
  np.testing.assert_array_equal(np.asarray(kicked_pos), np.asarray(fresh_pos))
  np.testing.assert_array_equal(np.asarray(active), np.asarray(fresh_active))
