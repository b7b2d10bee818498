"""Tests of the balanced travel regions start (`construct.regions`)."""
import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, shortest_path

from kctss_jax import counter_rng, routing
from kctss_jax.routing import construct, team
from kctss_jax.types import TSPConfig

def ref_targets(weight, amask, n):
  """Counts from the rounded cumulative shares (float32, as the kernel)."""
  w = np.where(amask, weight, 0.0).astype(np.float32)
  cum = np.cumsum(w, dtype=np.float32) / np.float32(max(w.sum(dtype=np.float32), 1e-30))
  edge = np.round(cum * np.float32(n)).astype(np.int64)
  edge[-1] = n
  edge = np.minimum(edge, n)
  count = edge - np.concatenate([[0], edge[:-1]])
  return np.where(amask, count, 0)


def ref_balance(cost, pmask, amask, target, sweeps):
  """Gauss-Seidel prices: agent j in turn wins its target against the rest."""
  cost = np.asarray(cost, np.float32)
  k, num = cost.shape
  n = int(pmask.sum())
  span = np.float32(np.max(np.where(pmask[None] & amask[:, None], np.abs(cost),
                                    0.0)) + 1.0)
  big = np.float32(4.0) * span
  price = np.zeros(k, np.float32)
  for i in range(sweeps * k):
    j = i % k
    if not amask[j] or n == 0:
      continue
    rows = [a for a in range(k) if amask[a] and a != j]
    best = (np.min(cost[rows] + price[rows, None], axis=0) if rows
            else np.full(num, np.inf, np.float32))
    margin = (np.minimum(best, big) - cost[j])[pmask]
    desc = np.sort(margin)[::-1]
    t = int(target[j])
    if t <= 0:
      value = desc[0] + np.float32(1.0)
    elif t >= n:
      value = desc[n - 1] - np.float32(1.0)
    else:
      value = np.float32(0.5) * (desc[t - 1] + desc[t])
    price[j] = value
  return price


def grid(rng, size, wall_p):
  """A random grid, its largest 4-connected region and its geodesic steps."""
  free = rng.random((size, size)) >= wall_p
  cells = np.argwhere(free)
  index = -np.ones(free.shape, np.int64)
  index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
  r, c = [], []
  for d in ((0, 1), (1, 0)):
    b = cells + d
    ok = (b < size).all(axis=1)
    ok[ok] = free[b[ok, 0], b[ok, 1]]
    r.append(index[cells[ok, 0], cells[ok, 1]])
    c.append(index[b[ok, 0], b[ok, 1]])
  r, c = np.concatenate(r), np.concatenate(c)
  graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(cells),) * 2)
  _, label = connected_components(graph, directed=False)
  keep = label == np.bincount(label).argmax()
  sub = graph.tocsr()[keep][:, keep]
  steps = shortest_path(sub, directed=False, unweighted=True)
  return cells[keep], steps, sub


def instance(rng, size=9, k=3, wall_p=0.25):
  """Points on a grid's free cells, k starts among them, geodesic travel."""
  cells, steps, graph = grid(rng, size, wall_p)
  n = len(cells)
  k = min(k, n)
  at = rng.choice(n, k, replace=False)
  nodes = np.concatenate([at, np.arange(n)])
  travel = steps[nodes][:, nodes].astype(np.float32)
  pts = cells[:, ::-1].astype(np.float32) + 0.5
  speed = rng.uniform(0.5, 2.0, k).astype(np.float32)
  return pts, pts[at].copy(), speed, travel, graph


def ref_regions(pts, pmask, starts, speed, amask, dist, pick, restart, sweeps):
  """The regions start in numpy, given the kernel's random centre picks."""
  k, num = starts.shape[0], pts.shape[0]
  n = int(pmask.sum())
  weight = np.where(amask, speed.astype(np.float32), 0.0)
  scale = np.max(np.where(pmask[:, None], np.abs(pts), 0.0)) + 1.0
  fresh = np.zeros(k, bool)
  for a in range(k):
    for b in range(a):
      if amask[b] and np.linalg.norm(starts[a] - starts[b]) <= 1e-6 * scale:
        fresh[a] = True
  fresh = (fresh | (restart >= 3)) & (n > 0)
  node = np.where(fresh, k + pick, np.arange(k))
  centre = np.where(fresh[:, None], pts[pick], starts)
  line = np.sqrt(((centre[:, None] - pts[None]) ** 2).sum(-1))
  cost = np.where(pmask[None], dist[node][:, k:] + np.float32(1e-3) * line, 0.0)
  cost = cost.astype(np.float32)
  price = ref_balance(cost, pmask, amask, ref_targets(weight, amask, n), sweeps)
  total = np.where(amask[:, None], cost + price[:, None], np.inf)
  out = np.where(pmask, np.argmin(total, axis=0), -1)
  order = np.sort(total, axis=0)
  gap = order[1] - order[0] if k > 1 else np.full(num, np.inf)
  return out, price, gap


def _run_regions(pts, pmask, starts, speed, amask, travel, key, restart,
                 sweeps=6):
  seed = counter_rng.seed_of(key)
  fn = jax.jit(construct.regions, static_argnames="sweeps")
  return np.asarray(fn(jnp.asarray(pts), jnp.asarray(pmask),
                       jnp.asarray(starts), jnp.asarray(speed),
                       jnp.asarray(amask), jnp.asarray(travel), seed,
                       jnp.int32(restart), sweeps=sweeps)), seed


def test_balance_matches_numpy_reference():
  rng = np.random.default_rng(0)
  for k, num, masked in ((3, 40, 5), (5, 64, 0), (1, 10, 2), (4, 7, 0)):
    cost = (rng.random((k, num)) * 50).astype(np.float32)
    pmask = np.arange(num) < num - masked
    amask = np.ones(k, bool)
    if k > 2:
      amask[-1] = False
    target = ref_targets(rng.uniform(0.5, 2, k), amask, int(pmask.sum()))
    got = np.asarray(jax.jit(construct.balance, static_argnames="sweeps")(
        cost, pmask, amask, jnp.asarray(target, jnp.int32), sweeps=5))
    want = ref_balance(cost, pmask, amask, target, 5)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)
    # The last agent set wins exactly its target (continuous costs: no ties).
    last = int(np.flatnonzero(amask)[-1])
    total = np.where(amask[:, None], cost + got[:, None], np.inf)
    wins = np.argmin(total, axis=0)[pmask]
    assert int((wins == last).sum()) == target[last]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), num=st.integers(2, 70),
       ties=st.booleans())
def test_adjacent_order_stats_equal_the_sorted_entries(seed, num, ties):
  """`construct.adjacent_order_stats` against `np.sort`: every rank, with
  ties, zeros of both signs, negatives and infinities."""
  rng = np.random.default_rng(seed)
  x = rng.standard_normal(num).astype(np.float32) * 100
  if ties:
    x = np.round(x / 50) * 50
  pick = rng.random(num)
  x[pick < 0.1] = 0.0
  x[(pick >= 0.1) & (pick < 0.15)] = -0.0
  x[pick > 0.9] = np.inf
  want = np.sort(x)
  fn = jax.jit(construct.adjacent_order_stats)
  for rank in range(num - 1):
    got = fn(jnp.asarray(x), jnp.int32(rank))
    assert float(got[0]) == want[rank] and float(got[1]) == want[rank + 1]


def test_balance_matches_numpy_reference_with_ties():
  """Integer costs: many margins tie where the prices are set."""
  rng = np.random.default_rng(4)
  for k, num in ((3, 40), (6, 90)):
    cost = np.round(rng.random((k, num)) * 8).astype(np.float32)
    pmask = np.arange(num) < num - 3
    amask = np.ones(k, bool)
    target = ref_targets(rng.uniform(0.5, 2, k), amask, int(pmask.sum()))
    got = np.asarray(jax.jit(construct.balance, static_argnames="sweeps")(
        cost, pmask, amask, jnp.asarray(target, jnp.int32), sweeps=4))
    want = ref_balance(cost, pmask, amask, target, 4)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)


def test_targets_sum_to_the_valid_points_and_follow_the_weights():
  amask = np.array([True, True, False, True])
  got = np.asarray(construct._targets(jnp.array([1.0, 2.0, 5.0, 1.0]),
                                      jnp.asarray(amask), jnp.int32(100)))
  assert got.sum() == 100 and got[2] == 0
  np.testing.assert_array_equal(got, [25, 50, 0, 25])
  np.testing.assert_array_equal(
      got, ref_targets(np.array([1.0, 2.0, 5.0, 1.0]), amask, 100))


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), restart=st.integers(0, 3),
       shared=st.booleans())
def test_regions_match_numpy_reference(seed, restart, shared):
  rng = np.random.default_rng(seed)
  pts, starts, speed, travel, _ = instance(rng, size=8, k=3)
  k, num = starts.shape[0], pts.shape[0]
  if shared and k > 1:
    starts[1] = starts[0]
    travel[1], travel[:, 1] = travel[0], travel[:, 0]
  pmask = np.ones(num, bool)
  amask = np.ones(k, bool)
  got, seed_ = _run_regions(pts, pmask, starts, speed, amask, travel,
                            jax.random.key(seed % 997), restart)
  pick = np.asarray(construct._random_points(seed_, jnp.asarray(pmask), k))
  want, _, gap = ref_regions(pts, pmask, starts, speed, amask, travel, pick,
                             restart, 6)
  # Equal where the reference's best agent is not within rounding of a tie.
  clear = gap > 1e-4
  np.testing.assert_array_equal(got[clear], want[clear])
  assert ((got >= 0) & (got < k)).all()


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), extra_n=st.integers(0, 5),
       extra_k=st.integers(0, 2))
def test_every_valid_point_goes_to_a_valid_agent_alone_as_padded(
    seed, extra_n, extra_k):
  rng = np.random.default_rng(seed)
  pts, starts, speed, travel, _ = instance(rng, size=7, k=3)
  k, num = starts.shape[0], pts.shape[0]
  key = jax.random.key(seed % 991)
  alone, _ = _run_regions(pts, np.ones(num, bool), starts, speed,
                          np.ones(k, bool), travel, key, 1)
  # Padded as the core holds it: valid entries first, junk after them.
  big_p = np.concatenate([pts, rng.random((extra_n, 2)).astype(np.float32) * 99])
  big_s = np.concatenate([starts, rng.random((extra_k, 2)).astype(np.float32)])
  big_v = np.concatenate([speed, np.ones(extra_k, np.float32)])
  pmask = np.arange(num + extra_n) < num
  amask = np.arange(k + extra_k) < k
  kk, nn = k + extra_k, num + extra_n
  big_t = np.zeros((kk + nn, kk + nn), np.float32)
  old = np.concatenate([np.arange(k), k + np.arange(num)])
  new = np.concatenate([np.arange(k), kk + np.arange(num)])
  big_t[np.ix_(new, new)] = travel[np.ix_(old, old)]
  padded, _ = _run_regions(big_p, pmask, big_s, big_v, amask, big_t, key, 1)
  np.testing.assert_array_equal(padded[:num], alone)
  assert (padded[num:] == -1).all()
  assert ((alone >= 0) & (alone < k)).all()
  again, _ = _run_regions(pts, np.ones(num, bool), starts, speed,
                          np.ones(k, bool), travel, key, 1)
  np.testing.assert_array_equal(again, alone)


def _maze():
  """maze-32-32-4 at twice its resolution (as darp_grid) with 8 random starts."""
  from kctss_jax import data, scenario
  free = np.asarray(data.load_map("maze-32-32-4").free, bool)
  region = scenario.largest_region(free)
  sub = np.kron(region, np.ones((2, 2), bool))
  cells = np.argwhere(sub)
  index = -np.ones(sub.shape, np.int64)
  index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
  r, c = [], []
  for d in ((0, 1), (1, 0)):
    b = cells + d
    ok = (b < sub.shape).all(axis=1)
    ok[ok] = sub[b[ok, 0], b[ok, 1]]
    r.append(index[cells[ok, 0], cells[ok, 1]])
    c.append(index[b[ok, 0], b[ok, 1]])
  r, c = np.concatenate(r), np.concatenate(c)
  graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(cells),) * 2).tocsr()
  at = np.random.default_rng(7).choice(len(cells), 8, replace=False)
  steps = shortest_path(graph, directed=False, unweighted=True,
                        indices=np.concatenate([at, np.arange(len(cells))]))
  nodes = np.concatenate([at, np.arange(len(cells))])
  travel = (steps[:, nodes] * 0.5).astype(np.float32)
  pts = ((cells[:, ::-1] + 0.5) * 0.5).astype(np.float32)
  return pts, pts[at].copy(), travel, graph


def test_regions_on_a_maze_are_balanced_where_kmeans_is_not():
  pts, starts, travel, graph = _maze()
  k, num = starts.shape[0], pts.shape[0]
  speed = np.ones(k, np.float32)
  got, _ = _run_regions(pts, np.ones(num, bool), starts, speed,
                        np.ones(k, bool), travel, jax.random.key(0), 1, 32)
  count = np.bincount(got, minlength=k)
  assert np.abs(count - num / k).max() <= 0.02 * num / k
  # Straight-line k-means from the same starts: regions 25% off the mean.
  means = np.asarray(jax.jit(construct.kmeans, static_argnames="iters")(
      pts, np.ones(num, bool), starts, speed, np.ones(k, bool),
      counter_rng.seed_of(jax.random.key(0)), jnp.int32(1), iters=12))
  count = np.bincount(means, minlength=k)
  assert np.abs(count - num / k).max() > 0.2 * num / k
  # The points are nearer their agents' starts along the maze (the
  # transport the prices solve), balanced as they are.
  near = lambda x: travel[x, k + np.arange(num)].mean()
  assert near(got) < 0.8 * near(means)


_TSP = TSPConfig(population=3, children=2, steps=0, steps_per_node=4,
                 moves_per_round=4, kick_span=3, chunk=16)


def _config(**kw):
  return routing.RoutingConfig(restarts=2, kmeans_iters=3, rounds=1,
                               moves_per_point=2, candidates=4, neighbours=4,
                               perturb=2, ruin_size=3, perturb_moves=2,
                               tsp=_TSP, **kw)


def test_begin_uses_regions_only_for_the_last_restarts_with_a_travel():
  rng = np.random.default_rng(3)
  pts, starts, speed, travel, _ = instance(rng, size=7, k=3)
  k, num = starts.shape[0], pts.shape[0]
  args = (pts[None], starts[None], speed[None],
          jax.random.split(jax.random.key(5), 1), np.ones((1, num), bool),
          np.ones((1, k), bool))
  def begin(travel_m, **kw):
    return np.asarray(team._begin(*args, travel_m, _config(**kw))[2][0])
  line = begin(None)
  # Without a travel the start is k-means whatever region_starts says.
  np.testing.assert_array_equal(begin(None, region_starts=2), line)
  geo0 = begin(travel[None], region_starts=0)
  geo1 = begin(travel[None], region_starts=1)
  geo2 = begin(travel[None], region_starts=2)
  np.testing.assert_array_equal(geo1[0], geo0[0])
  np.testing.assert_array_equal(geo1[1], geo2[1])
  key = jax.random.split(jax.random.key(5), 1)[0]
  for r in (0, 1):
    seed = counter_rng.seed_of(jax.random.fold_in(key, r))
    want = np.asarray(construct.regions(pts, np.ones(num, bool), starts,
                                        speed, np.ones(k, bool), travel, seed,
                                        jnp.int32(r), 8))
    routes = geo2[r]
    assign = np.full(num, -1)
    for a in range(k):
      assign[routes[a][routes[a] >= 0]] = a
    np.testing.assert_array_equal(assign, want)


def test_straight_line_solve_is_unchanged_by_region_starts():
  rng = np.random.default_rng(4)
  pts = (rng.random((2, 12, 2)) * 50).astype(np.float32)
  starts = (rng.random((2, 3, 2)) * 50).astype(np.float32)
  speed = rng.uniform(0.5, 2, (2, 3)).astype(np.float32)
  a = routing.solve(pts, starts, speed, jax.random.key(1),
                    config=_config(region_starts=0))
  b = routing.solve(pts, starts, speed, jax.random.key(1),
                    config=_config(region_starts=2))
  np.testing.assert_array_equal(np.asarray(a.routes), np.asarray(b.routes))
  np.testing.assert_array_equal(np.asarray(a.makespan_s),
                                np.asarray(b.makespan_s))
