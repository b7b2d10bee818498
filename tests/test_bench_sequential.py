"""The sequential reference KC-TSS of experiments/bench_sequential.py.

Its plans must be valid (every waypoint in exactly one route, lengths and
makespan as documented) and its pieces must compute what the planner's
kernels compute, or the benchmark compares unlike things.
"""
import itertools
import os
import sys

from hypothesis import given, settings, strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kctss_jax
from kctss_jax import clustering, geodesic, waypoints

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "experiments"))
try:
  import bench_sequential as bs  # pylint: disable=g-import-not-at-top
finally:
  sys.path.pop(0)


def _scenario(seed, side=None, agents=None):
  rng = np.random.default_rng(seed)
  side = side or int(rng.integers(12, 25))
  return kctss_jax.random_scenario(
      rng, height=side, width=side, num_agents=agents or int(rng.integers(2, 6)),
      num_obstacles=int(rng.integers(0, 4)))


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10**6))
def test_reference_plan_partitions_waypoints_and_recomputes_lengths(seed):
  s = _scenario(seed)
  out = bs.reference_plan(s)
  n = len(out["waypoints"])
  assert n > 0
  routes = out["routes"]
  assert len(routes) == int(np.sum(np.asarray(s.agent_mask)))
  # Every waypoint in exactly one route, the route of the agent it was given.
  np.testing.assert_array_equal(np.sort(np.concatenate(routes)), np.arange(n))
  for a, r in enumerate(routes):
    assert (out["assignment"][r] == a).all()
  xy = np.asarray(s.agents_xy, np.float64)
  speed = np.asarray(s.speed_mps, np.float64)
  free, cs = np.asarray(s.free), float(s.cell_size)
  start_rc = np.floor(xy / cs).astype(int)[:, ::-1]
  fields = bs.distance_fields(free, start_rc, cs)
  for a, r in enumerate(routes):
    if len(r) == 0:
      assert out["route_length_m"][a] == 0.0
      continue
    # The length is that of the open path start -> route, hop by hop over
    # the travel matrix, and at least the straight-line polyline.
    pts = np.vstack([xy[a][None], out["waypoints"][r]])
    rc = np.floor(out["waypoints"][r] / cs).astype(int)[:, ::-1]
    to_centre = np.linalg.norm(xy[a] - (start_rc[a, ::-1] + 0.5) * cs)
    start = np.concatenate([[0.0], fields[a, rc[:, 0], rc[:, 1]] + to_centre])
    dist = bs.travel_matrix(pts, start, free, cs, 24)
    hops = np.arange(len(pts))
    assert out["route_length_m"][a] == pytest.approx(
        dist[hops[:-1], hops[1:]].sum(), rel=1e-9)
    straight = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
    assert out["route_length_m"][a] >= straight - 1e-6
  assert out["makespan_s"] == pytest.approx(
      np.max(out["route_length_m"] / speed), rel=1e-12)


def test_open_path_is_optimal_on_small_instances():
  rng = np.random.default_rng(31)
  for _ in range(5):
    pts = rng.uniform(0, 30, (7, 2))
    dist = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    order = bs.open_path(dist, runs=1)
    assert order[0] == 0 and sorted(order) == list(range(7))
    best = min(bs.path_length(dist, [0, *p])
               for p in itertools.permutations(range(1, 7)))
    assert bs.path_length(dist, order) == pytest.approx(best, rel=1e-3)


def test_segments_clear_matches_the_planner():
  rng = np.random.default_rng(32)
  free = rng.random((20, 17)) > 0.15
  p = (rng.integers(0, [17, 20], (400, 2)) + 0.5).astype(np.float32)
  q = (rng.integers(0, [17, 20], (400, 2)) + 0.5).astype(np.float32)
  q[:50] = p[:50] + rng.integers(-1, 2, (50, 2))        # grazing, diagonal hops
  want = np.asarray(geodesic.segment_clear(p, q, free, 1.0, 12))
  got = bs.segments_clear(p.astype(np.float64), q.astype(np.float64), free, 12)
  assert want.any() and not want.all()
  np.testing.assert_array_equal(got, want)


def test_distance_fields_match_the_planner():
  rng = np.random.default_rng(33)
  free = rng.random((18, 15)) > 0.25
  src = np.argwhere(free)[rng.choice(int(free.sum()), 3, replace=False)]
  want = np.asarray(geodesic.distance_fields(
      jnp.asarray(free), jnp.asarray(src, jnp.int32), jnp.ones(3, bool), 1.0))
  got = bs.distance_fields(free, src, 1.0)
  np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
  fin = np.isfinite(want)
  np.testing.assert_allclose(got[fin], want[fin], rtol=1e-5)


@pytest.mark.parametrize("reach", [(1, 1), (2, 1), (2, 2)])
def test_waypoints_and_clusters_match_the_planner(reach):
  rng = np.random.default_rng(34 + sum(reach))
  free = kctss_jax.scenario.rect_obstacles(rng, 26, 23, 3)
  targets = free & (rng.random(free.shape) > 0.1)
  before, after = reach
  want = np.asarray(jax.jit(waypoints.generate)(
      jnp.asarray(targets), jnp.asarray(free),
      jnp.asarray(reach, jnp.int32)).is_waypoint)
  got = bs.generate_waypoints(targets, free, before, after)
  np.testing.assert_array_equal(got, want)
  # Every target is seen by some waypoint.
  assert (bs._seen_by(got, before, after)[targets] > 0).all()

  rc = np.argwhere(got)
  k = 4
  start_rc = rng.uniform(0, 20, (k, 2)).astype(np.float32)
  eta = rng.uniform(0.2, 1.0, k).astype(np.float32)
  reach_mat = np.ones((len(rc), k), bool)
  reach_mat[rng.random(len(rc)) < 0.2, 0] = False
  want_c = clustering.cluster(
      jnp.asarray(rc, jnp.int32), jnp.ones(len(rc), bool), jnp.asarray(reach_mat),
      jnp.asarray(start_rc), jnp.ones(k, bool), jnp.asarray(eta),
      max_iters=50, tol=1e-3, min_points=1).assignment
  got_c = bs.cluster(rc, reach_mat, start_rc, eta, max_iters=50, tol=1e-3,
                     min_points=1)
  np.testing.assert_array_equal(got_c, np.asarray(want_c))


def test_centre_reach_matches_the_footprint():
  from kctss_jax import footprint
  for fov in (1.0, 2.0, 3.0, 4.0, 5.0, 7.0, 2.5):
    want = tuple(int(v) for v in np.asarray(footprint.centre_reach(fov, 1.0)))
    assert bs.centre_reach(fov, 1.0) == want
