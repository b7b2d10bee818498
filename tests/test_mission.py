"""Mission simulation: sensing kernels, hand-checked missions, guarantees.

Every mission here uses 12 x 12 maps with 3 agent slots, 5 m FoVs (a few
waypoints per agent, so one TSP size) and batches of one scenario (two for
the padding test), so the planner and the time loop compile a few times for
the whole file.
"""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import kctss_jax
from kctss_jax import belief, scenario as scenario_lib
from kctss_jax import sensing as sensing_lib
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig

SHAPE = (12, 12, 3)
# The mission machinery's tests plan with the paper's planner, whose small
# compiles keep them quick (every re-plan shape compiles); the minmax routing's
# missions are checked in test_default_minmax_mission_replans_and_completes.
FAST = PlannerConfig(tsp=TSPConfig(steps=8, population=2, children=2),
                     max_waypoints=64, routing="paper")
CONFIG = MissionConfig(planner=FAST, max_time_s=400.0, replan_batch="full")


def _batch(scenarios):
  return kctss_jax.stack(scenarios, pad_to=SHAPE)


def _random_scenario(seed):
  rng = np.random.default_rng(seed)
  return scenario_lib.random_scenario(rng, height=12, width=12, num_agents=3,
                                      num_obstacles=3, fov_cells_range=(5, 5))


def _corridor(fov=5.0, speed=1.0):
  """One free row of 12 cells; one agent at its west end."""
  free = np.zeros((12, 12), bool)
  free[5, :] = True
  return kctss_jax.Scenario.from_grid(free, [[0.5, 5.5]], [speed], [fov])


def _row(result, i):
  return jax.tree_util.tree_map(lambda x: np.asarray(x)[i], result)


# ---------------------------------------------------------------- kernels


def _bayes_reference(m, n, d, pd, pf):
  """Sequential single-reading Bayes updates (numpy)."""
  m = m.astype(np.float64).copy()
  for cell in np.ndindex(m.shape):
    for j in range(n[cell]):
      hit = j < d[cell]
      lt = pd if hit else 1 - pd
      le = pf if hit else 1 - pf
      den = lt * m[cell] + le * (1 - m[cell])
      m[cell] = lt * m[cell] / den if den > 0 else m[cell]
  return m


@pytest.mark.parametrize("pd,pf", [(0.9, 0.0), (0.8, 0.1), (1.0, 0.05)])
def test_bayes_update_counts_matches_sequential_updates(pd, pf):
  rng = np.random.default_rng(0)
  m = rng.uniform(0.0, 1.0, (6, 7))
  m[0, 0], m[0, 1] = 0.0, 1.0
  n = rng.integers(0, 4, m.shape)
  d = np.minimum(rng.integers(0, 3, m.shape), n)
  if pf == 0.0:
    d[:] = 0  # a detection without a target is impossible there
  got = belief.bayes_update_counts(jnp.asarray(m, jnp.float32), jnp.asarray(n),
                                   jnp.asarray(d), pd, pf)
  np.testing.assert_allclose(np.asarray(got), _bayes_reference(m, n, d, pd, pf),
                             atol=2e-5)
  tabled = belief.bayes_update_counts(jnp.asarray(m, jnp.float32), jnp.asarray(n),
                                      jnp.asarray(d), pd, pf, max_readings=3)
  np.testing.assert_allclose(np.asarray(tabled), _bayes_reference(m, n, d, pd, pf),
                             atol=2e-5)


def test_detections_follow_the_binomial_law():
  n_draws = 40_000
  u = jax.random.uniform(jax.random.key(0), (n_draws,))
  for readings, p in [(1, 0.9), (3, 0.9), (4, 0.2)]:
    d = np.asarray(sensing_lib.draw_detections(
        u, jnp.full((n_draws,), readings, jnp.int32), jnp.full((n_draws,), p > 0.5),
        0.9, 0.2, 4))
    freq = np.bincount(d, minlength=readings + 1) / n_draws
    pmf = [math.comb(readings, j) * p ** j * (1 - p) ** (readings - j)
           for j in range(readings + 1)]
    np.testing.assert_allclose(freq, pmf, atol=0.01)


def _windows_to_masks(rows, cols, valid, shape):
  out = np.zeros((rows.shape[0],) + shape, bool)
  for k, r, c in zip(*np.nonzero(np.asarray(valid))):
    out[k, rows[k, r, c], cols[k, r, c]] = True
  return out


@pytest.mark.parametrize("cell_size", [1.0, 0.7])
def test_fov_windows_match_fov_mask(cell_size):
  rng = np.random.default_rng(1)
  shape = (9, 11)
  free = jnp.asarray(rng.random(shape) > 0.2)
  fov = jnp.asarray(rng.choice([1.0, 2.0, 3.0, 5.0, 4.2], 40) * cell_size, jnp.float32)
  # Random positions, positions on cell edges and centres, and off the map.
  xy = rng.uniform(-1.0, 12.0, (40, 2)) * cell_size
  xy[:10] = np.round(xy[:10] / cell_size) * cell_size
  xy[10:20] = (np.floor(xy[10:20] / cell_size) + 0.5) * cell_size
  xy = jnp.asarray(xy, jnp.float32)
  sensing = jnp.asarray(rng.random(40) > 0.1)
  window = sensing_lib.fov_window_side(float(fov.max()), cell_size)
  rows, cols, valid = sensing_lib.fov_windows(xy, fov, sensing, free,
                                          jnp.float32(cell_size), window)
  assert rows.shape == (40, window, window)
  got = _windows_to_masks(np.asarray(rows), np.asarray(cols), valid, shape)
  for k in range(40):
    want = (np.asarray(belief.fov_mask(shape, xy[k], fov[k], cell_size)) &
            np.asarray(free) & bool(sensing[k]))
    np.testing.assert_array_equal(got[k], want, err_msg=f"agent {k}")
  assert np.all(np.asarray(rows)[~np.asarray(valid)] == shape[0])


def test_gmm_prior_matches_numpy_density():
  free = np.ones((10, 14), bool)
  free[3:6, 4] = False
  means = np.array([[3.0, 4.0], [10.0, 6.0]])
  covs = np.array([[[2.0, 0.5], [0.5, 1.0]], [[4.0, 0.0], [0.0, 3.0]]])
  weights = np.array([0.3, 0.7])
  got = np.asarray(kctss_jax.gmm_prior(free, 1.0, means, covs, weights, peak=0.5,
                                       floor=0.02))
  ys, xs = np.mgrid[0:10, 0:14] + 0.5
  dens = np.zeros((10, 14))
  for w, mu, c in zip(weights, means, covs):
    d = np.stack([xs - mu[0], ys - mu[1]], -1)
    q = np.einsum("...i,ij,...j->...", d, np.linalg.inv(c), d)
    dens += w * np.exp(-0.5 * q) / (2 * np.pi * np.sqrt(np.linalg.det(c)))
  want = np.where(free, 0.02 + 0.48 * dens / dens[free].max(), 0.0)
  np.testing.assert_allclose(got, want, atol=1e-5)
  with pytest.raises(ValueError, match="^covs:"):
    kctss_jax.gmm_prior(free, 1.0, means, -covs)
  with pytest.raises(ValueError, match="^weights:"):
    kctss_jax.gmm_prior(free, 1.0, means, covs, [1.0, -1.0])


def _predict_reference(m, free, shift_cells, std_cells):
  """Direct sums over sources: m'(x) = sum K(x - y) m(y) / sum K(x - y) free(y)."""
  h, w = m.shape
  out = m.astype(np.float64).copy()

  def k1(dx, s):
    if std_cells > 0:
      return np.exp(-0.5 * ((dx - s) / std_cells) ** 2)
    lo = math.floor(s)
    return (1 - (s - lo)) * (dx == lo) + (s - lo) * (dx == lo + 1)

  for r, c in np.ndindex(h, w):
    if not free[r, c]:
      continue
    num = den = 0.0
    for rr, cc in np.ndindex(h, w):
      if free[rr, cc]:
        kk = k1(c - cc, shift_cells[0]) * k1(r - rr, shift_cells[1])
        if std_cells > 0 and (abs(c - cc - shift_cells[0]) > 4 * std_cells + 1
                              or abs(r - rr - shift_cells[1]) > 4 * std_cells + 1):
          kk = 0.0
        num += kk * m[rr, cc]
        den += kk
    if den > 1e-12:
      out[r, c] = num / den
  return out


@pytest.mark.parametrize("shift,std", [((0.0, 0.0), 0.7), ((1.4, -0.6), 0.0),
                                       ((0.5, 0.5), 0.5)])
def test_predict_matches_direct_sum(shift, std):
  rng = np.random.default_rng(3)
  free = rng.random((7, 8)) > 0.2
  m = np.where(free, rng.uniform(0, 1, (7, 8)), 0.0)
  kernels = belief.predict_kernels(shift, std, 1.0)
  got = np.asarray(belief.predict(jnp.asarray(m, jnp.float32), jnp.asarray(free), kernels))
  np.testing.assert_allclose(got, _predict_reference(m, free, shift, std), atol=1e-5)
  # A uniform map stays uniform.
  flat = np.where(free, 0.5, 0.0)
  np.testing.assert_allclose(np.asarray(belief.predict(
      jnp.asarray(flat, jnp.float32), jnp.asarray(free), kernels)), flat, atol=1e-6)


# ---------------------------------------------------------------- missions


def test_corridor_completion_time_by_hand():
  # Speed 1 m/s, FoV 5 m, perfect sensor: the last cell (centre x = 11.5) is
  # seen once the agent is past x = 9.0 (the FoV is the half-open square
  # [x - 2.5, x + 2.5)), i.e. at the step ending at 9.0 s (x = 9.5).
  config = dataclasses.replace(CONFIG, p_detect=1.0)
  result = _row(kctss_jax.simulate_batch(_batch([_corridor()]), jax.random.key(0),
                                         config), 0)
  assert result["complete"]
  assert result["completion_time_s"] == pytest.approx(9.0)
  assert result["distance_m"][0] == pytest.approx(9.0, abs=1e-4)
  assert result["swept_area_m2"][0] == pytest.approx(12.0)
  assert result["replans"] == 0
  curve = result["coverage_curve"]
  # Cells 0-2 are seen at t = 0; cell c > 2 when x > c - 2 (t > c - 2.5 s).
  for t_idx in range(30):
    t = (t_idx + 1) * config.dt_s
    seen = min(12, 3 + sum(1 for c in range(3, 12) if t > c - 2.5))
    assert curve[t_idx] == pytest.approx(seen / 12), t


def test_search_finds_a_given_target_when_it_enters_the_fov():
  config = dataclasses.replace(CONFIG, mode="search", p_detect=1.0)
  result = _row(kctss_jax.simulate_batch(
      _batch([_corridor()]), jax.random.key(0), config,
      targets_xy=np.array([[7.5, 5.5]])), 0)
  # Target centre 7.5, FoV half 2.5: seen once past x = 5.0 (half-open
  # square), at the step ending at 5.0 s.
  assert result["found"] and result["complete"]
  assert result["completion_time_s"] == pytest.approx(5.0)
  np.testing.assert_allclose(result["target_xy"], [7.5, 5.5])


def test_unicycle_pays_for_turning():
  # An L-shaped corridor: east along row 0, then south along column 11.
  free = np.zeros((12, 12), bool)
  free[0, :] = True
  free[:, 11] = True
  s = kctss_jax.Scenario.from_grid(free, [[0.5, 0.5]], [1.0], [5.0])
  base = dataclasses.replace(CONFIG, p_detect=1.0)
  holo = _row(kctss_jax.simulate_batch(_batch([s]), jax.random.key(0), base), 0)
  uni_config = dataclasses.replace(base, motion="unicycle", max_turn_rate_rps=0.25)
  uni = _row(kctss_jax.simulate_batch(_batch([s]), jax.random.key(0), uni_config), 0)
  assert holo["complete"] and uni["complete"]
  # The path must pass the corner cell's centre (11.5, 0.5); the last cell
  # (centre y = 11.5) is seen once past y = 9.0: 11 + 9 m of travel at the
  # 0.5 s steps. The unicycle also turns 90 degrees once, at the corner (the
  # step quantises its end up to 0.5 s).
  assert holo["completion_time_s"] == pytest.approx(20.0)
  assert uni["completion_time_s"] == pytest.approx(20.0 + (math.pi / 2) / 0.25, abs=0.5)
  # It drives at 1 m/s whenever it is not turning, until the step ends.
  turn = (math.pi / 2) / 0.25
  assert uni["distance_m"][0] == pytest.approx(uni["completion_time_s"] - turn, abs=1e-3)


def _check_guarantees(result, fail_times, config):
  for name in ("completion_time_s", "coverage_curve", "distance_m",
               "swept_area_m2", "waf"):
    assert np.isfinite(result[name]).all(), name
  assert 0 <= result["completion_time_s"] <= config.max_time_s
  curve = result["coverage_curve"]
  assert (np.diff(curve) >= -1e-6).all(), "coverage must not drop"
  alive = np.isinf(fail_times).any() or (fail_times > config.max_time_s).any()
  if alive:
    assert result["complete"] and not result["timed_out"]
    assert curve[-1] == pytest.approx(1.0)
  assert not (result["complete"] and result["timed_out"])
  if np.isfinite(fail_times).all() and fail_times.max() < result["completion_time_s"] + 1e-6:
    assert not result["complete"]
    assert result["completion_time_s"] == pytest.approx(fail_times.max(), abs=1e-5)


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 500),
       fails=st.lists(st.one_of(st.just(np.inf), st.floats(0.0, 30.0)),
                      min_size=3, max_size=3))
def test_guarantees_on_random_maps_with_random_failures(seed, fails):
  fails = np.array(fails)
  result = _row(kctss_jax.simulate_batch(
      _batch([_random_scenario(seed)]), jax.random.key(seed), CONFIG,
      failures=fails[None]), 0)
  _check_guarantees(result, fails, CONFIG)
  # A single failure that the team notices in time leads to a re-plan.
  if np.isfinite(fails).sum() == 1:
    noticed = fails[np.isfinite(fails)][0] + CONFIG.failure_timeout_s + CONFIG.replan_check_s
    if noticed < result["completion_time_s"]:
      assert result["replans"] >= 1


def test_default_minmax_mission_replans_and_completes():
  """A mission with the planner's default routing (minmax, plans and re-plans)
  keeps the guarantees through a failure and its re-plan."""
  assert MissionConfig().planner.routing == "minmax"
  minmax = MissionConfig(planner=dataclasses.replace(FAST, routing=PlannerConfig().routing),
                         max_time_s=400.0, replan_batch="full")
  fails = np.array([6.0, np.inf, np.inf])
  out, stats = kctss_jax.simulate_batch(_batch([_random_scenario(3)]), jax.random.key(3),
                                        minmax, failures=fails[None], return_stats=True)
  result = _row(out, 0)
  _check_guarantees(result, fails, minmax)
  assert result["complete"] and result["replans"] >= 1
  assert stats.planner_calls == 1 + result["replans"]
  # Not the paper planner's mission: the same scenario, keys and failure.
  paper = _row(kctss_jax.simulate_batch(_batch([_random_scenario(3)]), jax.random.key(3),
                                        CONFIG, failures=fails[None]), 0)
  assert CONFIG.planner.routing == "paper"
  assert not np.array_equal(paper["distance_m"], result["distance_m"])


def test_every_agent_failing_stops_incomplete_at_the_last_failure():
  s = _random_scenario(7)
  fails = np.array([[2.0, 3.25, 0.0]])
  out, stats = kctss_jax.simulate_batch(_batch([s]), jax.random.key(1), CONFIG,
                                        failures=fails, return_stats=True)
  r = _row(out, 0)
  # The returned counters: the first plan plus one per re-plan, one row each
  # (padded to the whole batch of one), one loop segment per planner call
  # at most one more.
  assert stats.planner_calls == 1 + r["replans"]
  assert stats.scenarios_planned == stats.scenarios_planned_padded == stats.planner_calls
  assert stats.planner_calls <= stats.segments <= stats.planner_calls + 1
  assert min(stats.plan_s, stats.paths_s, stats.loop_s) > 0
  assert not r["complete"] and not r["timed_out"]   # stopped by the failures
  assert r["completion_time_s"] == pytest.approx(3.25)
  assert r["distance_m"][2] == 0.0 and r["swept_area_m2"][2] == 0.0
  assert np.isfinite(r["coverage_curve"]).all()


def test_time_limit_stops_incomplete():
  config = dataclasses.replace(CONFIG, max_time_s=3.0)
  r = _row(kctss_jax.simulate_batch(_batch([_random_scenario(4)]), jax.random.key(0),
                                    config), 0)
  assert not r["complete"] and r["timed_out"]
  assert r["completion_time_s"] == pytest.approx(3.0)
  assert r["coverage_curve"].shape == (6,)
  assert r["coverage_curve"][-1] < 1.0


def test_alone_equals_padded_batch():
  s = _random_scenario(11)
  other = _random_scenario(12)
  key = jax.random.key(5)
  fails = np.array([4.0, np.inf, np.inf])
  alone = kctss_jax.simulate(scenario_lib.pad(s, *SHAPE), key, CONFIG, fails)
  keys = jnp.stack([jax.random.key(9), key])
  both = kctss_jax.simulate_batch(_batch([other, s]), keys, CONFIG,
                                  failures=np.stack([np.full(3, np.inf), fails]))
  inside = _row(both, 1)
  for name, value in jax.tree_util.tree_map(np.asarray, alone).items():
    np.testing.assert_array_equal(value, inside[name], err_msg=name)
  assert alone.complete


def test_failure_timeout_and_replan_share():
  s = _random_scenario(21)
  fails = np.array([[1.0, np.inf, np.inf]])
  quick = _row(kctss_jax.simulate_batch(_batch([s]), jax.random.key(2), CONFIG,
                                        failures=fails), 0)
  assert quick["complete"] and quick["replans"] >= 1
  assert quick["distance_m"][0] <= 1.0 * float(s.speed_mps[0]) + 1e-4
  # With the share at 1 and no failures, re-plans come only after everyone
  # finished, so there are no more of them than with a share of 1/3.
  all_done = dataclasses.replace(CONFIG, replan_share=1.0)
  third = dataclasses.replace(CONFIG, replan_share=0.34)
  a = _row(kctss_jax.simulate_batch(_batch([s]), jax.random.key(2), all_done), 0)
  b = _row(kctss_jax.simulate_batch(_batch([s]), jax.random.key(2), third), 0)
  assert a["complete"] and b["complete"]
  assert a["replans"] <= b["replans"]


def test_prior_change_triggers_a_replan_and_gmm_prior_mission():
  s = _random_scenario(3)
  free = np.asarray(s.free)
  prior = kctss_jax.gmm_prior(free, 1.0, [[3.0, 3.0]], [[[6.0, 0.0], [0.0, 6.0]]],
                              floor=0.05)
  s_gmm = kctss_jax.Scenario.from_grid(free, s.agents_xy, s.speed_mps, s.fov_m,
                                       prior=np.asarray(prior))
  config = dataclasses.replace(CONFIG, replan_share=1.0)
  r = _row(kctss_jax.simulate_batch(
      _batch([s_gmm]), jax.random.key(0), config,
      prior_updates=(np.array([2.0]), np.where(free, 0.5, 0.0)[None])), 0)
  assert r["replans"] >= 1 and r["complete"]
  search = dataclasses.replace(CONFIG, mode="search", predict="constant_velocity",
                               target_velocity_mps=(0.1, 0.0), predict_noise_mps=0.2,
                               p_false_alarm=0.05)
  r = _row(kctss_jax.simulate_batch(_batch([s_gmm]), jax.random.key(1), search), 0)
  assert np.isfinite(r["coverage_curve"]).all() and np.isfinite(r["completion_time_s"])
  assert r["complete"] == r["found"]


def test_bad_inputs_raise_clear_errors():
  batch = _batch([_random_scenario(0)])
  key = jax.random.key(0)
  cases = [
      (dict(failures=np.zeros((1, 2))), "^failures:"),
      (dict(failures=np.array([[-1.0, 0, 0]])), "^failures:"),
      (dict(failures=np.array([[np.nan, 0, 0]])), "^failures:"),
      (dict(config=dataclasses.replace(CONFIG, dt_s=0.0)), "^config.dt_s:"),
      (dict(config=dataclasses.replace(CONFIG, dt_s=float("nan"))), "^config.dt_s:"),
      (dict(config=dataclasses.replace(CONFIG, mode="hunt")), "^config.mode:"),
      (dict(config=dataclasses.replace(CONFIG, p_false_alarm=0.95)), "^config.p_false_alarm:"),
      (dict(config=dataclasses.replace(CONFIG, replan_share=0.0)), "^config.replan_share:"),
      (dict(config=dataclasses.replace(CONFIG, motion="legs")), "^config.motion:"),
      (dict(config=dataclasses.replace(CONFIG, max_time_s=0.1)), "^config.max_time_s:"),
      (dict(config="fast"), "^config:"),
      (dict(targets_xy=np.array([[100.0, 1.0]])), "^targets_xy:"),
  ]
  for kwargs, pattern in cases:
    with pytest.raises(ValueError, match=pattern):
      kctss_jax.simulate_batch(batch, key, **kwargs)
  with pytest.raises(ValueError, match="^batch:"):
    kctss_jax.simulate_batch(_random_scenario(0), key, CONFIG)
  with pytest.raises(ValueError, match="^failures:"):
    kctss_jax.simulate(_random_scenario(0), key, CONFIG, failures=[1.0])
