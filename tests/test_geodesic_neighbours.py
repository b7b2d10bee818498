"""geodesic.neighbour_travel_matrix and nearest_nodes against plain numpy."""
import hypothesis
from hypothesis import strategies as st
import jax
import numpy as np

from kctss_jax import geodesic
from test_geodesic import MAPS, SEEDS, _cluster, dijkstra, segment_clear_ref

# One static setting for the property tests: one compile per map shape.
NEIGHBOURS, PIVOTS, MAX_LOS = 4, 3, 6


def nearest_ref(points, mask, count):
  """Stable sort of squared distances: ties to the lower index."""
  n = len(points)
  d = np.sum((points[:, None].astype(np.float64) - points[None]) ** 2, axis=-1)
  nbr = np.full((n, count), -1)
  for i in np.flatnonzero(mask):
    others = [j for j in np.argsort(d[i], kind="stable") if j != i and mask[j]]
    nbr[i, :min(count, len(others))] = others[:count]
  return nbr


def neighbour_travel_ref(points, mask, free, cell_size, max_los, neighbours,
                         pivots, landmark_dist, relax_rounds):
  """The documented construction in float64: straight neighbour edges,
  Dijkstra fields from the pivots, landmark joins, relaxation rounds.

  Returns the matrix, the neighbour lists and their line-of-sight flags."""
  n = len(points)
  points = points.astype(np.float64)
  nbr = nearest_ref(points, mask, neighbours)
  clear = np.zeros(nbr.shape, bool)
  edge = np.full(nbr.shape, np.inf)
  d = np.full((n, n), np.inf)
  for i in range(n):
    for m, j in enumerate(nbr[i]):
      if j >= 0 and segment_clear_ref(points[i], points[j], free, cell_size,
                                      max_los):
        clear[i, m] = True
        edge[i, m] = np.linalg.norm(points[i] - points[j])
        d[i, j] = d[j, i] = min(d[i, j], edge[i, m])
  np.fill_diagonal(d, 0.0)
  rows = [] if landmark_dist is None else list(landmark_dist)
  valid = np.flatnonzero(mask)
  rc = np.floor(points[:, ::-1] / cell_size).astype(int)
  for q in range(pivots):
    k = valid[(q * len(valid)) // pivots]
    field = dijkstra(free, tuple(rc[k]), cell_size)
    rows.append(field[rc[:, 0], rc[:, 1]])
  for r in rows:
    r = np.where(mask, r, np.inf)
    d = np.minimum(d, r[:, None] + r[None, :])
  d[~mask, :], d[:, ~mask] = np.inf, np.inf
  for _ in range(relax_rounds):
    new = d.copy()
    for i in range(n):
      for m, j in enumerate(nbr[i]):
        if j >= 0:
          new[i] = np.minimum(new[i], edge[i, m] + d[j])
    d = np.minimum(new, new.T)
  d[~mask, :], d[:, ~mask] = 0.0, 0.0
  return d, nbr, clear


def check(dist, points, mask, free, cell_size, landmark_dist, relax_rounds,
          neighbours=NEIGHBOURS, pivots=PIVOTS, max_los=MAX_LOS):
  n = len(points)
  assert dist.shape == (n, n) and dist.dtype == np.float32
  np.testing.assert_array_equal(dist, dist.T)
  np.testing.assert_array_equal(np.diag(dist), 0.0)
  assert (dist[~mask] == 0).all() and (dist[:, ~mask] == 0).all()
  ref, nbr, clear = neighbour_travel_ref(points, mask, free, cell_size,
                                         max_los, neighbours, pivots,
                                         landmark_dist, relax_rounds)
  np.testing.assert_allclose(dist, ref, rtol=1e-5, atol=1e-5)
  # Every finite entry is a real path: never below the straight line, and
  # the straight line itself where a tested pair has line of sight.
  v = np.flatnonzero(mask)
  euclid = np.linalg.norm(points[:, None].astype(np.float64) - points[None],
                          axis=-1)
  d = dist.astype(np.float64)
  fin = np.isfinite(d[np.ix_(v, v)])
  assert (d[np.ix_(v, v)][fin] >= euclid[np.ix_(v, v)][fin] * (1 - 1e-6)
          - 1e-5).all()
  for i, m in zip(*np.nonzero(clear)):
    np.testing.assert_allclose(d[i, nbr[i, m]], euclid[i, nbr[i, m]],
                               rtol=1e-6, atol=1e-6)
  return ref


@hypothesis.settings(max_examples=10, deadline=None, derandomize=True)
@hypothesis.given(seed=SEEDS, kind=st.sampled_from(MAPS),
                  cell_size=st.sampled_from([1.0, 2.0]))
def test_neighbour_travel_matrix_matches_numpy(seed, kind, cell_size):
  rng = np.random.default_rng(seed)
  free = kind(rng)
  points, mask, start_dist = _cluster(rng, free, 16, cell_size)
  landmarks = np.stack([start_dist, np.full(16, np.inf, np.float32)])
  dist = np.asarray(geodesic.neighbour_travel_matrix(
      points, mask, free, cell_size, MAX_LOS, NEIGHBOURS, PIVOTS,
      landmark_dist=landmarks, relax_rounds=1))
  check(dist, points, mask, free, cell_size, landmarks, 1)
  # Node 0's start is a landmark reaching every node: all entries finite.
  v = np.flatnonzero(mask)
  assert np.isfinite(dist[np.ix_(v, v)]).all()


def test_neighbour_travel_without_landmarks_or_relaxation():
  rng = np.random.default_rng(3)
  free = MAPS[1](rng)
  points, mask, _ = _cluster(rng, free, 16, 1.0)
  dist = np.asarray(geodesic.neighbour_travel_matrix(
      points, mask, free, 1.0, MAX_LOS, NEIGHBOURS, 0, relax_rounds=0))
  check(dist, points, mask, free, 1.0, None, 0, pivots=0)
  # Only the tested straight edges: at most 2 * N * M finite off-diagonal.
  assert np.sum(np.isfinite(dist) & (dist > 0)) <= 2 * 16 * NEIGHBOURS


def test_neighbour_travel_detours_around_wall():
  free = np.ones((7, 7), bool)
  free[1:7, 3] = False  # a wall with a gap at row 0
  cells = np.array([[6, 2], [0, 5], [0, 1], [5, 5], [6, 4]])
  points = (cells[:, ::-1] + 0.5).astype(np.float32)
  mask = np.ones(5, bool)
  dist = np.asarray(geodesic.neighbour_travel_matrix(
      points, mask, free, 1.0, 10, 2, 1, relax_rounds=1))
  # Node 4's two nearest are nodes 3 (in sight) and 0 (behind the wall).
  # Node 0 is the one pivot: 4 -> 0 is its grid geodesic through the gap.
  np.testing.assert_allclose(dist[0, 4], dijkstra(free, (6, 2), 1.0)[6, 4],
                             rtol=1e-6)
  np.testing.assert_allclose(dist[3, 4], np.sqrt(2.0), rtol=1e-6)
  assert dist[0, 4] > 10.0
  check(dist, points, mask, free, 1.0, None, 1, neighbours=2, pivots=1,
        max_los=10)


def test_neighbour_travel_padding_changes_nothing():
  rng = np.random.default_rng(7)
  free = MAPS[0](rng)
  points, mask, start_dist = _cluster(rng, free, 16, 1.0)
  order = np.argsort(~mask, kind="stable")   # valid nodes first
  points, mask, start_dist = points[order], mask[order], start_dist[order]
  n = int(mask.sum())
  pad = lambda x, v: np.concatenate([x, np.full((8,) + x.shape[1:], v, x.dtype)])
  small = np.asarray(geodesic.neighbour_travel_matrix(
      points[:n], mask[:n], free, 1.0, MAX_LOS, NEIGHBOURS, PIVOTS,
      landmark_dist=start_dist[None, :n]))
  big = np.asarray(geodesic.neighbour_travel_matrix(
      pad(points[:n], 0.0), pad(mask[:n], False), free, 1.0, MAX_LOS,
      NEIGHBOURS, PIVOTS, landmark_dist=pad(start_dist[:n], 0.0)[None]))
  np.testing.assert_array_equal(big[:n, :n], small)
  assert (big[n:] == 0).all() and (big[:, n:] == 0).all()


def test_nearest_nodes_matches_numpy_with_ties():
  # A grid of points: many equal distances, ties go to the lower index.
  g = np.stack(np.meshgrid(np.arange(4), np.arange(3)), -1).reshape(-1, 2)
  points = (g + 0.5).astype(np.float32)
  mask = np.ones(len(points), bool)
  mask[[2, 7]] = False
  nbr, euclid = geodesic.nearest_nodes(points, mask, 5)
  nbr, euclid = np.asarray(nbr), np.asarray(euclid)
  np.testing.assert_array_equal(nbr, nearest_ref(points, mask, 5))
  ok = nbr >= 0
  np.testing.assert_allclose(
      euclid[ok], np.linalg.norm(points[np.nonzero(ok)[0]] - points[nbr[ok]],
                                 axis=-1), rtol=1e-6)
  assert np.isinf(euclid[~ok]).all()


def test_landmark_closure_of_large_matrices_matches_numpy():
  # From CLOSURE_TILED_FROM rows the closure sweeps the blocks on and above
  # the diagonal and mirrors them: every entry must still be the minimum
  # over the landmarks, bit for bit, on sizes the blocks divide unevenly.
  rng = np.random.default_rng(11)
  closure = jax.jit(geodesic._landmark_closure)
  for n in (geodesic.CLOSURE_TILED_FROM - 1, geodesic.CLOSURE_TILED_FROM,
            geodesic.CLOSURE_TILED_FROM + 45):
    d = rng.random((n, n)).astype(np.float32) * 50
    d[rng.random((n, n)) < 0.3] = np.inf
    d = np.minimum(d, d.T)
    np.fill_diagonal(d, 0.0)
    rows = rng.random((5, n)).astype(np.float32) * 30
    rows[:, rng.random(n) < 0.2] = np.inf
    want = d.copy()
    for r in rows:
      want = np.minimum(want, r[:, None] + r[None, :])
    got = np.asarray(closure(d, rows))
    np.testing.assert_array_equal(got.view(np.uint32), want.view(np.uint32))
