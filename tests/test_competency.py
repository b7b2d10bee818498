"""Fitted competency: the surrogate against numpy references, its gradient, the fit."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kctss_jax
from kctss_jax import clustering, competency, planner, scenario as scenario_lib
from kctss_jax.types import PlannerConfig

CONFIG = competency.FitConfig(steps=40, eval_every=10, soft_iters=4)
# One compiled program per kernel: every problem below has 28 waypoint slots
# and 3 agents.
_fit = jax.jit(competency.fit, static_argnums=2)
_soft = jax.jit(competency.soft_assignment, static_argnums=(2, 3))
_times = jax.jit(competency.agent_times, static_argnums=2)
_value_and_grad = jax.jit(jax.value_and_grad(competency.surrogate), static_argnums=3)
_surrogate = jax.jit(competency.surrogate, static_argnums=3)
_cluster = jax.jit(clustering.cluster, static_argnames=("max_iters", "tol", "min_points"))


def random_problem(rng, n=24, k=3, pitch=3, unreachable=True):
  """Waypoints on a lattice of a random open map, Euclidean start distances."""
  cells = np.argwhere(np.ones((8 * pitch, 8 * pitch), bool))
  rc = cells[rng.choice(len(cells), n, replace=False)]
  cap = n + 4
  rc_p = np.zeros((cap, 2), np.int32)
  rc_p[:n] = rc
  mask = np.arange(cap) < n
  start_rc = rng.uniform(0, 8 * pitch, (k, 2))
  dist = np.linalg.norm(rc_p[None].astype(float) - start_rc[:, None], axis=-1)
  if unreachable:
    dist[rng.random((k, cap)) < 0.15] = np.inf
    dist[0, :n] = np.linalg.norm(rc[None] - start_rc[:1, None], axis=-1)[0]
  agent_mask = np.ones(k, bool)
  if k > 2:
    agent_mask[-1] = rng.random() < 0.5
  return competency.Problem(
      rc=jnp.asarray(rc_p), mask=jnp.asarray(mask),
      area_m2=jnp.asarray(np.where(mask, rng.uniform(4, 9, cap), 0.0), jnp.float32),
      start_dist=jnp.asarray(dist, jnp.float32),
      start_rc=jnp.asarray(start_rc, jnp.float32),
      speed_mps=jnp.asarray(rng.uniform(0.5, 2.0, k), jnp.float32),
      width_m=jnp.asarray(rng.choice([3.0, 5.0, 9.0], k), jnp.float32),
      agent_mask=jnp.asarray(agent_mask), pitch_cells=jnp.float32(pitch),
      cell_size=jnp.float32(1.0))


def _np(p):
  return {f.name: np.asarray(getattr(p, f.name), np.float64)
          for f in dataclasses.fields(p)}


def soft_assignment_ref(p, eta, temperature, iters):
  x, reach = p["rc"], _reach_ref(p)
  tau = temperature * float(p["pitch_cells"])

  def probs(c):
    out = np.zeros(reach.shape)
    for w in range(len(x)):
      if not reach[w].any():
        continue
      d = np.sqrt(((x[w] - c) ** 2).sum(-1) + 1e-6)
      z = np.where(reach[w], -eta * d / tau, -np.inf)
      e = np.exp(z - z.max())
      out[w] = e / e.sum()
    return out

  c = p["start_rc"].copy()
  for _ in range(iters):
    w = probs(c)
    total = w.sum(0)
    means = (w.T @ x) / np.maximum(total, 1e-6)[:, None]
    c = np.where(total[:, None] > 1e-3, means, c)
  return probs(c)


def _reach_ref(p):
  return np.isfinite(p["start_dist"]).T & (p["mask"][:, None] > 0) & \
      (p["agent_mask"][None, :] > 0)


def agent_times_ref(p, weights, temperature_m):
  """Loops: area share over sweep rate plus (soft-)nearest start distance."""
  k = weights.shape[1]
  reach = _reach_ref(p)
  out = np.zeros(k)
  for a in range(k):
    if not p["agent_mask"][a]:
      continue
    sweep = (weights[:, a] * p["area_m2"]).sum() / (p["speed_mps"][a] * p["width_m"][a])
    d = np.where(reach[:, a], p["start_dist"][a], 0.0)
    if temperature_m == 0:
      own = weights[:, a] > 0.5
      travel = d[own].min() if own.any() else 0.0
      present = float(own.any())
    else:
      near = d[reach[:, a]].min() if reach[:, a].any() else 0.0
      q = weights[:, a] * np.exp(-(d - near) / temperature_m)
      travel = (q * d).sum() / max(q.sum(), 1e-12)
      present = 1 - np.exp(-weights[:, a].sum())
    out[a] = sweep + present * travel / p["speed_mps"][a]
  return out


def surrogate_ref(theta, p, scale, config):
  live = p["agent_mask"] > 0
  eta = np.where(live, np.exp(theta - theta[live].mean()), 1.0)
  w = soft_assignment_ref(p, eta, config.assign_temperature, config.soft_iters)
  t = agent_times_ref(p, w, config.travel_temperature * float(p["pitch_cells"]))
  tau = config.max_temperature * scale
  z = t[live] / tau
  return tau * (z.max() + np.log(np.exp(z - z.max()).sum()))


@pytest.mark.parametrize("seed", range(3))
def test_soft_assignment_and_times_match_reference(seed):
  rng = np.random.default_rng(seed)
  p = random_problem(rng)
  eta = rng.uniform(0.3, 1.0, 3)
  got = _soft(p, jnp.asarray(eta, jnp.float32), 0.5, 4)
  want = soft_assignment_ref(_np(p), eta, 0.5, 4)
  np.testing.assert_allclose(np.asarray(got), want, atol=2e-4)
  np.testing.assert_allclose(np.asarray(got).sum(1), np.asarray(p.mask), atol=1e-5)
  for temp in (0, 2.5):
    t = _times(p, got, temp)
    np.testing.assert_allclose(np.asarray(t), agent_times_ref(_np(p), want, temp),
                               rtol=2e-3, atol=1e-3)


@pytest.mark.parametrize("seed", range(2))
def test_surrogate_gradient_matches_finite_differences(seed):
  rng = np.random.default_rng(20 + seed)
  p = random_problem(rng, unreachable=False)
  theta = rng.normal(0, 0.3, 3)
  scale = 50.0
  value, grad = _value_and_grad(jnp.asarray(theta, jnp.float32), p,
                                jnp.float32(scale), CONFIG)
  pn = _np(p)
  np.testing.assert_allclose(float(value), surrogate_ref(theta, pn, scale, CONFIG),
                             rtol=1e-3)
  live = pn["agent_mask"] > 0
  eps = 1e-5
  fd = np.zeros(3)
  for j in range(3):
    e = np.zeros(3)
    e[j] = eps
    fd[j] = (surrogate_ref(theta + e, pn, scale, CONFIG)
             - surrogate_ref(theta - e, pn, scale, CONFIG)) / (2 * eps)
  g = np.asarray(grad)
  np.testing.assert_allclose(g[live], fd[live], rtol=2e-2,
                             atol=2e-3 * np.abs(fd).max() + 1e-4)
  # The surrogate depends on weight ratios only.
  shifted = _surrogate(jnp.asarray(theta + 0.7, jnp.float32), p,
                       jnp.float32(scale), CONFIG)
  np.testing.assert_allclose(float(shifted), float(value), rtol=1e-5)


@pytest.mark.parametrize("seed", range(3))
def test_hard_score_and_fit_never_worse(seed):
  rng = np.random.default_rng(40 + seed)
  p = random_problem(rng)
  eta0 = rng.uniform(0.2, 1.0, 3).astype(np.float32)
  out = _fit(p, jnp.asarray(eta0), CONFIG)
  # The hard score is the largest numpy agent time under the planner's clustering.
  for eta, score in ((eta0, out.paper_score), (np.asarray(out.eta), out.score)):
    res = _cluster(p.rc, p.mask, jnp.asarray(_reach_ref(_np(p))),
                             p.start_rc, p.agent_mask, jnp.asarray(eta),
                             max_iters=CONFIG.cluster_iters, tol=1e-3, min_points=1)
    a = np.asarray(res.assignment)
    onehot = (a[:, None] == np.arange(3)[None]) & np.asarray(p.mask)[:, None]
    want = agent_times_ref(_np(p), onehot.astype(float), 0).max()
    np.testing.assert_allclose(float(score), want, rtol=1e-4)
  assert float(out.score) <= float(out.paper_score) + 1e-6
  live = np.asarray(p.agent_mask)
  assert np.all(np.asarray(out.eta)[live] > 0)
  np.testing.assert_allclose(np.max(np.asarray(out.eta)[live]), 1.0, rtol=1e-6)
  assert np.all(np.asarray(out.eta)[~live] == 1.0)


def test_fit_corrects_a_wide_fov_that_unit_tiles_waste():
  """Two equal-speed agents in opposite corners of an open square, one with a
  FoV 5x wider: with unit tiles both sweep at the same rate, so the paper's
  weights (1 : 1/5) overload the wide one and the fit moves towards 1 : 1."""
  pitch, side, cap = 3, 5, 28
  rc = np.zeros((cap, 2), np.int32)
  rc[:side * side] = np.stack(np.meshgrid(np.arange(side), np.arange(side),
                                          indexing="ij"), -1).reshape(-1, 2) * pitch + 1
  mask = np.arange(cap) < side * side
  start_rc = np.array([[0.0, 0.0], [side * pitch - 1.0, side * pitch - 1.0],
                       [0.0, 0.0]])
  dist = np.linalg.norm(rc[None].astype(float) - start_rc[:, None], axis=-1)
  p = competency.Problem(
      rc=jnp.asarray(rc), mask=jnp.asarray(mask),
      area_m2=jnp.asarray(np.where(mask, pitch ** 2, 0.0), jnp.float32),
      start_dist=jnp.asarray(dist, jnp.float32),
      start_rc=jnp.asarray(start_rc, jnp.float32),
      speed_mps=jnp.ones(3, jnp.float32), width_m=jnp.full(3, float(pitch)),
      agent_mask=jnp.asarray([True, True, False]), pitch_cells=jnp.float32(pitch),
      cell_size=jnp.float32(1.0))
  eta0 = np.asarray(clustering.competency(jnp.ones(3), jnp.array([3.0, 15.0, 3.0]),
                                          p.agent_mask))
  out = _fit(p, jnp.asarray(eta0), CONFIG)
  assert float(out.score) < 0.8 * float(out.paper_score)
  ratio = float(out.eta[1] / out.eta[0])
  assert eta0[1] / eta0[0] < ratio <= 1.0 / 0.8


def test_fit_without_waypoints_keeps_the_start():
  rng = np.random.default_rng(5)
  p = random_problem(rng)
  p = p.replace(mask=jnp.zeros_like(p.mask))
  eta0 = jnp.asarray([1.0, 0.5, 0.25], jnp.float32)
  out = _fit(p, eta0, CONFIG)
  want = np.where(np.asarray(p.agent_mask), np.asarray(eta0), 1.0)
  np.testing.assert_array_equal(np.asarray(out.eta), want)
  assert np.all(np.isfinite(np.asarray(out.trace)))


def test_planner_tuned_competency():
  # The shapes and settings of tests/test_planner.py (one 14x12 scenario,
  # 3 agents), so the stages after the fit reuse its compiled programs.
  fast = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=8, population=2, children=2),
                       max_waypoints=64, tune_steps=20)
  tuned_config = dataclasses.replace(fast, tuned_competency=True)
  for seed in range(2):
    s = scenario_lib.random_scenario(np.random.default_rng(seed), height=14,
                                     width=12, num_agents=3, num_obstacles=3,
                                     fov_cells_range=(3, 5))
    key = jax.random.key(seed)
    tuned = planner.plan(s, key, tuned_config)
    eta = np.asarray(tuned.eta)
    assert np.all(eta > 0) and eta.max() == pytest.approx(1.0)
    # The fitted weights are what the clustering used.
    again = planner.plan(s, key, fast, eta=eta)
    np.testing.assert_array_equal(np.asarray(again.assignment), np.asarray(tuned.assignment))
    np.testing.assert_array_equal(np.asarray(again.routes), np.asarray(tuned.routes))
    # An explicit eta still takes precedence over the fit.
    paper_eta = np.asarray(clustering.competency(s.speed_mps, s.fov_m, s.agent_mask))
    forced = planner.plan(s, key, tuned_config, eta=paper_eta)
    np.testing.assert_allclose(np.asarray(forced.eta), paper_eta)
