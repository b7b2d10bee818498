"""The batched planner: invariants on small random maps, determinism, padding."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import kctss_jax
from kctss_jax import belief, clustering, geodesic, metrics, scenario as scenario_lib
from kctss_jax.types import PlannerConfig

from conftest import count_traces, reachable_from

# Small solver effort keeps the suite fast; the invariants do not depend on it.
# A fixed waypoint capacity keeps the examples in one compiled shape. The
# paper's planner: its route lengths are the travel over each route's own
# points (`_check_plan`); the minmax routing's plans are checked against its
# own travel in test_planner_minmax.
FAST = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=8, population=2, children=2),
                     max_waypoints=64, routing="paper")


def _small_scenario(seed, height=14, width=12, num_agents=3):
  rng = np.random.default_rng(seed)
  return scenario_lib.random_scenario(
      rng, height=height, width=width, num_agents=num_agents, num_obstacles=3,
      fov_cells_range=(3, 5))


def _check_plan(s, p, config=FAST):
  """The planner's invariants for one scenario and its (trimmed) plan."""
  free = np.asarray(s.free)
  cs = float(s.cell_size)
  xy = np.asarray(s.agents_xy)
  k = xy.shape[0]
  starts = np.floor(xy[:, ::-1] / cs).astype(int)
  reach = reachable_from(free, starts)
  uncertain = np.asarray(belief.entropy(s.prior)) > config.entropy_threshold
  targets = reach & uncertain
  t = kctss_jax.trim(p, k)
  wp_rc = np.floor(t["waypoints"][:, ::-1] / cs).astype(int)
  # Waypoints on free reachable cells.
  assert reach[wp_rc[:, 0], wp_rc[:, 1]].all()
  # Coverage: every target cell is inside the unit FoV of some waypoint.
  unit = np.min(np.asarray(s.fov_m))
  half = unit / 2 + 1e-4 * cs
  centres = np.stack(np.meshgrid((np.arange(free.shape[1]) + 0.5) * cs,
                                 (np.arange(free.shape[0]) + 0.5) * cs), -1)
  seen = np.zeros_like(free)
  for w in t["waypoints"]:
    seen |= np.all(np.abs(centres - w) <= half, axis=-1)
  assert not (targets & ~seen).any()
  # One live owner per waypoint, who can reach it (single component here).
  assert ((t["assignment"] >= 0) & (t["assignment"] < k)).all()
  # Every assigned waypoint exactly once in its owner's route.
  for a in range(k):
    mine = np.flatnonzero(t["assignment"] == a)
    np.testing.assert_array_equal(np.sort(t["routes"][a]), mine)
  # Route lengths: recomputed over the owner's travel matrix.
  fields = geodesic.distance_fields(s.free, jnp.asarray(starts), s.agent_mask,
                                    s.cell_size)
  for a in range(k):
    mine = np.flatnonzero(t["assignment"] == a)
    if len(mine) == 0:
      assert t["route_length_m"][a] == 0
      continue
    pts = np.concatenate([xy[a:a + 1], t["waypoints"][mine]])
    off = np.linalg.norm(xy[a] - (starts[a, ::-1] + 0.5) * cs)
    sd = np.concatenate([[0.0], np.asarray(fields[a])[wp_rc[mine, 0], wp_rc[mine, 1]] + off])
    d = np.asarray(geodesic.travel_matrix(
        jnp.asarray(pts, jnp.float32), jnp.ones(len(pts), bool),
        jnp.asarray(sd, jnp.float32), s.free, s.cell_size, config.max_los_cells))
    node = {w: i + 1 for i, w in enumerate(mine)}
    seq = [0] + [node[w] for w in t["routes"][a]]
    length = sum(d[seq[i], seq[i + 1]] for i in range(len(seq) - 1))
    np.testing.assert_allclose(t["route_length_m"][a], length, rtol=1e-4, atol=1e-3)
    euclid = sum(np.linalg.norm(pts[seq[i]] - pts[seq[i + 1]]) for i in range(len(seq) - 1))
    assert t["route_length_m"][a] >= euclid - 1e-3
  speed = np.asarray(s.speed_mps)
  np.testing.assert_allclose(t["makespan_s"], np.max(t["route_length_m"] / speed), rtol=1e-5)
  assert np.isfinite(t["waf"]) and t["waf"] >= 0
  np.testing.assert_allclose(t["allocated_area_m2"].sum(), targets.sum() * cs * cs, rtol=1e-4)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 1000))
def test_invariants_on_random_maps(seed):
  s = _small_scenario(seed)
  p = kctss_jax.plan(s, jax.random.key(seed), FAST)
  _check_plan(s, p)


def test_invariants_with_partial_prior_and_cell_size():
  free = np.ones((12, 16), bool)
  free[3:9, 7] = False
  prior = np.full(free.shape, 0.5)
  prior[:, :4] = 0.01  # already searched
  s = kctss_jax.Scenario.from_grid(free, [[1.0, 1.0], [30.0, 20.0]], [1.0, 2.0],
                                   [2.0, 6.0], cell_size=2.0, prior=prior)
  config = dataclasses.replace(FAST, max_waypoints=None)
  p = kctss_jax.plan(s, jax.random.key(1), config)
  _check_plan(s, p, config)
  t = kctss_jax.trim(p, 2)
  assert (t["waypoints"][:, 0] > 4 * 2.0 - 2.0).all()


def test_deterministic_and_same_alone_as_in_padded_batch():
  s = _small_scenario(11, num_agents=3)
  other = _small_scenario(12, height=18, width=15, num_agents=5)
  key = jax.random.key(7)
  alone = kctss_jax.plan(s, key, FAST)
  again = kctss_jax.plan(s, key, FAST)
  batch = kctss_jax.stack([other, s], pad_to=(20, 17, 6))
  keys = jnp.stack([jax.random.key(3), key])
  inside = jax.tree_util.tree_map(lambda x: x[1], kctss_jax.plan_batch(batch, keys, FAST))
  a, b, c = (kctss_jax.trim(x, 3) for x in (alone, again, inside))
  for name in ("waypoints", "assignment", "route_length_m", "reversed_route"):
    np.testing.assert_array_equal(a[name], b[name])
    np.testing.assert_array_equal(a[name], c[name])
  for ra, rb, rc in zip(a["routes"], b["routes"], c["routes"]):
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(ra, rc)
  assert a["makespan_s"] == c["makespan_s"]
  np.testing.assert_allclose(a["waf"], c["waf"], rtol=1e-6)
  assert not np.asarray(inside.reversed_route)[3:].any()
  assert (np.asarray(inside.route_length_m)[3:] == 0).all()


def test_no_recompilation_for_a_second_batch_of_the_same_bucket():
  rng = np.random.default_rng(2)
  make = lambda: kctss_jax.stack(
      [scenario_lib.random_scenario(rng, height=12, width=12, num_agents=3,
                                    num_obstacles=0, fov_cells_range=(3, 3))
       for _ in range(3)], pad_to=(12, 12, 4))
  config = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=4, population=2, children=2),
                         max_waypoints=32, routing="paper")  # the paper's TSP buckets
  kctss_jax.plan_batch(make(), jax.random.key(0), config)
  with count_traces() as again:
    kctss_jax.plan_batch(make(), jax.random.key(1), config)
  # Open 12x12 maps with 3x3 FoVs give 16 waypoints; clusters fall in the
  # same node buckets, so nothing is traced again.
  assert not again, dict(again)


def test_without_competency_uses_unit_weights():
  s = _small_scenario(3)
  p = kctss_jax.plan(s, jax.random.key(0), dataclasses.replace(FAST, use_competency=False))
  np.testing.assert_array_equal(np.asarray(p.eta), 1.0)
  q = kctss_jax.plan(s, jax.random.key(0), FAST, eta=np.array([1.0, 0.5, 0.25]))
  np.testing.assert_allclose(np.asarray(q.eta), [1.0, 0.5, 0.25])
  # competency_exponent: weights eta ** q, the same plan as passing them;
  # the WAF is still scored with the paper's eta.
  paper = np.asarray(clustering.competency(s.speed_mps, s.fov_m, s.agent_mask))
  r = kctss_jax.plan(s, jax.random.key(0), dataclasses.replace(FAST, competency_exponent=0.5))
  np.testing.assert_allclose(np.asarray(r.eta), paper ** 0.5, rtol=1e-6)
  e = kctss_jax.plan(s, jax.random.key(0), FAST, eta=paper ** 0.5)
  np.testing.assert_array_equal(np.asarray(r.assignment), np.asarray(e.assignment))
  np.testing.assert_allclose(
      float(r.waf), float(metrics.waf(r.allocated_area_m2, jnp.asarray(paper), s.agent_mask)),
      rtol=1e-5)


def test_bad_planner_inputs():
  s = _small_scenario(0)
  batch = kctss_jax.stack([s, s])
  with pytest.raises(ValueError, match="^key:"):
    kctss_jax.plan_batch(batch, jax.random.split(jax.random.key(0), 3), FAST)
  with pytest.raises(ValueError, match="^eta:"):
    kctss_jax.plan_batch(batch, jax.random.key(0), FAST, eta=np.zeros((2, 3)))
  with pytest.raises(ValueError, match="^config.cluster_iters:"):
    kctss_jax.plan_batch(batch, jax.random.key(0), PlannerConfig(cluster_iters=0))
  with pytest.raises(ValueError, match="^config.competency_exponent:"):
    kctss_jax.plan_batch(batch, jax.random.key(0), PlannerConfig(competency_exponent=-1.0))
  with pytest.raises(ValueError, match="^config.max_waypoints:"):
    kctss_jax.plan_batch(batch, jax.random.key(0), PlannerConfig(max_waypoints=2))
  with pytest.raises(ValueError, match="^batch:"):
    kctss_jax.plan_batch(s, jax.random.key(0), FAST)
  with pytest.raises(ValueError, match="^scenario:"):
    kctss_jax.plan(batch, jax.random.key(0), FAST)


def test_waf_is_zero_for_a_split_in_proportion_to_ability():
  speed = jnp.array([1.0, 2.0, 1.0])
  fov = jnp.array([2.0, 2.0, 6.0])
  mask = jnp.ones(3, bool)
  from kctss_jax import clustering
  eta = clustering.competency(speed, fov, mask)
  rate = speed * fov
  assert float(metrics.waf(10.0 * rate, eta, mask)) == pytest.approx(0.0, abs=1e-6)
  assert float(metrics.waf(jnp.array([10.0, 10.0, 10.0]), eta, mask)) > 0.3
  assert float(metrics.waf(jnp.array([5.0, 0.0, 0.0]), eta, jnp.array([True, False, False]))) == 0.0


def test_tsp_programs_are_shared_across_batch_sizes():
  rng = np.random.default_rng(2)
  # Two agents each, so both batches' clusters fill one smallest chunk (4).
  make = lambda n: kctss_jax.stack(
      [scenario_lib.random_scenario(rng, height=12, width=12, num_agents=2,
                                    num_obstacles=0, fov_cells_range=(3, 3))
       for _ in range(n)], pad_to=(12, 12, 4))
  config = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=4, population=2, children=2),
                         max_waypoints=32, routing="paper")  # the paper's TSP buckets
  kctss_jax.plan_batch(make(2), jax.random.key(0), config)
  with count_traces() as traces:
    kctss_jax.plan_batch(make(1), jax.random.key(1), config)
  # A new batch size retraces the stages that read the batch (the gather of
  # the clusters' inputs among them), but the travel matrices and the TSP
  # solve work on chunks of clusters and are reused.
  assert traces["_stage_gather"] == 1
  assert traces["_stage_travel"] == 0 and traces["_stage_tsp"] == 0
