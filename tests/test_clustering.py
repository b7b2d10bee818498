"""Heterogeneous clustering (Algorithm 3) against a plain numpy reference."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from kctss_jax import clustering


def numpy_cluster(rc, reach, start_rc, eta, max_iters, tol, min_points):
  """Plain sequential Algorithm 3 with the fresh-centroid rule."""
  rc = rc.astype(np.float64)
  k = len(start_rc)
  centroids = start_rc.astype(np.float64).copy()

  def assign(c):
    d = np.linalg.norm(rc[:, None] - c[None], axis=-1) * eta[None]
    d = np.where(reach, d, np.inf)
    a = np.argmin(d, axis=1)
    return a, d[np.arange(len(rc)), a]

  prev = np.inf
  for _ in range(max_iters):
    a, best = assign(centroids)
    counts = np.bincount(a, minlength=k)
    for j in range(k):
      if counts[j]:
        centroids[j] = rc[a == j].mean(axis=0)
    if len(rc) >= min_points * k:
      taken = np.zeros(len(rc), bool)
      for j in range(k):
        if counts[j] < min_points:
          score = np.where(reach[:, j] & ~taken, best, -np.inf)
          p = int(np.argmax(score))
          if np.isfinite(score[p]):
            centroids[j] = rc[p]
            taken[p] = True
    cost = best.sum()
    if abs(cost - prev) < tol:
      break
    prev = cost
  return assign(centroids)[0]


def test_competency_is_sr_min_over_sr():
  eta = clustering.competency(jnp.array([1.0, 2.0, 1.0, 9.0]),
                              jnp.array([2.0, 2.0, 6.0, 9.0]),
                              jnp.array([True, True, True, False]))
  np.testing.assert_allclose(np.asarray(eta), [1.0, 0.5, 1.0 / 3.0, 1.0])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 40), k=st.integers(1, 6),
       min_points=st.integers(0, 3), uniform_eta=st.booleans())
def test_matches_numpy_reference(seed, n, k, min_points, uniform_eta):
  rng = np.random.default_rng(seed)
  rc = np.unique(rng.integers(0, 30, size=(n, 2)), axis=0).astype(np.int32)
  n = len(rc)
  reach = rng.random((n, k)) < 0.8
  reach[np.arange(n), rng.integers(0, k, n)] = True  # someone reaches each
  start = rng.uniform(0, 30, size=(k, 2)).astype(np.float32)
  eta = np.ones(k, np.float32) if uniform_eta else rng.uniform(0.2, 1.0, k).astype(np.float32)
  cap = n + 5
  pad = lambda x, v: np.concatenate([x, np.full((cap - n,) + x.shape[1:], v, x.dtype)])
  result = jax.jit(clustering.cluster, static_argnames=("max_iters", "tol", "min_points"))(
      jnp.asarray(pad(rc, 0)), jnp.asarray(pad(np.ones(n, bool), False)),
      jnp.asarray(pad(reach, False)), jnp.asarray(start),
      jnp.ones(k, bool), jnp.asarray(eta), max_iters=30, tol=1e-4,
      min_points=min_points)
  got = np.asarray(result.assignment)
  assert (got[n:] == -1).all()
  got = got[:n]
  # One live, reaching owner per waypoint.
  assert reach[np.arange(n), got].all()
  want = numpy_cluster(rc, reach, start, eta, 30, 1e-4, min_points)
  # float32 vs float64 can break exact distance ties differently; demand
  # agreement on all but a sliver of the points.
  assert np.mean(got == want) >= 0.95


def test_padding_and_padded_agents_do_not_change_the_result():
  rng = np.random.default_rng(0)
  rc = np.unique(rng.integers(0, 40, size=(60, 2)), axis=0).astype(np.int32)
  n, k = len(rc), 4
  reach = np.ones((n, k), bool)
  start = rng.uniform(0, 40, size=(k, 2)).astype(np.float32)
  eta = np.array([1.0, 0.5, 0.8, 0.3], np.float32)
  run = lambda *a: clustering.cluster(*a, max_iters=40, tol=1e-4, min_points=2)
  base = run(jnp.asarray(rc), jnp.ones(n, bool), jnp.asarray(reach),
             jnp.asarray(start), jnp.ones(k, bool), jnp.asarray(eta))
  extra = 17
  padded = run(jnp.asarray(np.concatenate([rc, np.zeros((extra, 2), np.int32)])),
               jnp.asarray(np.arange(n + extra) < n),
               jnp.asarray(np.pad(reach, ((0, extra), (0, 3)), constant_values=True)),
               jnp.asarray(np.concatenate([start, start[:3]])),
               jnp.asarray(np.arange(k + 3) < k),
               jnp.asarray(np.concatenate([eta, np.ones(3, np.float32)])))
  np.testing.assert_array_equal(np.asarray(padded.assignment)[:n],
                                np.asarray(base.assignment))
  assert (np.asarray(padded.assignment)[n:] == -1).all()


def _open_grid_counts(side, starts, eta, tol):
  """Waypoints per agent when every cell of an open side x side grid is one."""
  rc = np.argwhere(np.ones((side, side), bool)).astype(np.int32)
  k = len(starts)
  out = clustering.cluster(jnp.asarray(rc), jnp.ones(len(rc), bool),
                           jnp.ones((len(rc), k), bool),
                           jnp.asarray(starts, jnp.float32), jnp.ones(k, bool),
                           jnp.asarray(eta, jnp.float32), max_iters=50, tol=tol,
                           min_points=1)
  return np.bincount(np.asarray(out.assignment), minlength=k)


def test_competent_agent_gets_more_waypoints():
  start = [[10.2, 4.3], [9.7, 15.1]]
  even = _open_grid_counts(20, start, [1.0, 1.0], 1e-4)
  assert abs(even[0] - even[1]) <= 20
  skewed = _open_grid_counts(20, start, [1.0, 0.5], 1e-4)
  assert skewed[1] > 1.5 * skewed[0]


@pytest.mark.parametrize("rate_ratio, starts", [
    (2.0, [[20.0, 10.0], [20.0, 30.0]]), (4.0, [[5.0, 5.0], [35.0, 35.0]])])
def test_paper_weights_give_the_faster_agent_a_quadratic_share(rate_ratio, starts):
  # Distances weighted by eta make a multiplicatively weighted Voronoi cell,
  # whose area grows like (1 / eta) ** 2: the waf study's WAF comes from this.
  # Weights eta ** 0.5 bring the split closer to the sweep-rate ratio.
  eta = np.array([1.0, 1.0 / rate_ratio], np.float32)
  def share_ratio(weights):
    counts = _open_grid_counts(40, starts, weights, 1e-3)
    return counts[1] / counts[0]
  paper, root = share_ratio(eta), share_ratio(eta ** 0.5)
  assert paper >= rate_ratio ** 2
  assert paper > root > 1.0
  assert abs(np.log(root / rate_ratio)) < abs(np.log(paper / rate_ratio))


def test_fresh_centroid_for_agents_starting_on_the_same_spot():
  rc = np.array([(r, c) for r in range(12) for c in range(12)], np.int32)
  start = np.array([[3.0, 3.0], [3.0, 3.0], [3.0, 3.0]], np.float32)
  reach = np.ones((len(rc), 3), bool)
  def sizes(min_points):
    out = clustering.cluster(jnp.asarray(rc), jnp.ones(len(rc), bool),
                             jnp.asarray(reach), jnp.asarray(start),
                             jnp.ones(3, bool), jnp.ones(3, jnp.float32),
                             max_iters=50, tol=1e-4, min_points=min_points)
    return np.bincount(np.asarray(out.assignment), minlength=3)
  with_rule = sizes(5)
  assert (with_rule >= 5).all(), with_rule
  assert with_rule.sum() == len(rc)
