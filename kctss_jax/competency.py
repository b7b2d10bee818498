"""Clustering weights fitted to the team's completion time by gradient descent.

The paper's weights `eta_j = SR_min / SR_j` are a heuristic: weighted k-means
scales an agent's region linearly with `1 / eta_j`, so its area grows about
with `SR_j^2`, and with unit tiles a wider FoV does not make an agent sweep
any faster. Here the weights are fitted per scenario to a differentiable
surrogate of the team's completion time:

- soft assignment: a few unrolled soft k-means iterations seeded at the
  starts, waypoint w going to agent k with probability
  `softmax_k(-eta_k |x_w - c_k| / tau)` among the agents that reach it;
- agent k's work: its share of the area over its sweep rate
  `speed_k * width_k` (the FoV side it sweeps with: its own under per-agent
  tiling, the unit FoV otherwise), plus its travel to the region (a soft
  minimum of the geodesic start distances of its waypoints) over its speed;
- the team's time: a smooth maximum (log-sum-exp) over the agents.

`fit` runs Adam with a cosine schedule on `log eta` from the paper's weights,
one scenario per `vmap` lane. Every `eval_every` steps the candidate weights
are scored with the planner's own (hard) clustering and the hard surrogate
(largest `area / sweep rate + distance to the nearest own waypoint / speed`);
the best candidate so far is returned, the paper's weights included, so a fit
never scores worse than its start on that measure.
"""
from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import optax

from kctss_jax import clustering


@dataclasses.dataclass(frozen=True)
class FitConfig:
  """Static settings of `fit` (hashable, jit-static).

  Attributes:
    steps: Adam steps per scenario (rounded up to whole `eval_every` blocks).
    learning_rate: peak step size on `log eta` (cosine decay to 0).
    eval_every: steps between two scorings with the hard clustering.
    soft_iters: unrolled soft k-means iterations of the surrogate.
    assign_temperature: softmax temperature of the soft assignment, in units
      of the unit-FoV pitch (weighted cells).
    max_temperature: temperature of the smooth maximum over the agents,
      relative to the hard surrogate at the paper's weights.
    travel_temperature: temperature of the soft minimum start distance, in
      metres per unit-FoV pitch.
    cluster_iters: iterations of the hard clustering used for scoring.
  """
  steps: int = 120
  learning_rate: float = 0.05
  eval_every: int = 10
  soft_iters: int = 8
  assign_temperature: float = 0.5
  max_temperature: float = 0.02
  travel_temperature: float = 1.0
  cluster_iters: int = 50


@chex.dataclass
class Problem:
  """One scenario's inputs to the surrogate."""
  rc: chex.Array          # (Wp, 2) int32 waypoint cells (row, col)
  mask: chex.Array        # (Wp,) bool
  area_m2: chex.Array     # (Wp,) float32 area allocated to each waypoint
  start_dist: chex.Array  # (K, Wp) float32 geodesic start -> waypoint, inf unreachable
  start_rc: chex.Array    # (K, 2) float32 starts in cell units (row, col)
  speed_mps: chex.Array   # (K,) float32
  width_m: chex.Array     # (K,) float32 swept width (FoV side used for sweeping)
  agent_mask: chex.Array  # (K,) bool
  pitch_cells: chex.Array  # () float32 unit-FoV pitch in cells
  cell_size: chex.Array   # () float32 metres per cell


@chex.dataclass
class Fit:
  """The fitted weights of one scenario and their scores."""
  eta: chex.Array          # (K,) float32 fitted weights, max 1 over live agents; 1 for padding
  paper_score: chex.Array  # () float32 hard surrogate at the starting weights, s
  score: chex.Array        # () float32 hard surrogate at the fitted weights, s
  trace: chex.Array        # (E,) float32 smooth surrogate at each scoring, s


def _reach(p: Problem) -> chex.Array:
  """(Wp, K) bool, live agent k reaches valid waypoint w."""
  return jnp.isfinite(p.start_dist).T & p.mask[:, None] & p.agent_mask[None, :]


def _normalise(theta: chex.Array, agent_mask: chex.Array) -> chex.Array:
  """Weights from log-weights, geometric mean 1 over the live agents."""
  n = jnp.maximum(jnp.sum(agent_mask), 1)
  mean = jnp.sum(jnp.where(agent_mask, theta, 0.0)) / n
  return jnp.where(agent_mask, jnp.exp(theta - mean), 1.0)


def soft_assignment(p: Problem, eta: chex.Array, temperature: float,
                    iters: int) -> chex.Array:
  """Soft weighted k-means seeded at the starts.

  Args:
    p: the scenario.
    eta: (K,) positive weights.
    temperature: softmax temperature in unit-FoV pitches.
    iters: static number of centroid updates.

  Returns:
    (Wp, K) float32 assignment probabilities; rows of padding are 0.
  """
  reach = _reach(p)
  any_reach = jnp.any(reach, axis=1, keepdims=True)
  x = p.rc.astype(jnp.float32)
  tau = temperature * p.pitch_cells

  def probs(centroids):
    diff = x[:, None, :] - centroids[None, :, :]
    d = jnp.sqrt(jnp.sum(diff * diff, axis=-1) + 1e-6)
    logits = jnp.where(reach, -eta[None, :] * d / tau, -jnp.inf)
    logits = jnp.where(any_reach, logits, 0.0)
    return jnp.where(any_reach, jax.nn.softmax(logits, axis=1), 0.0)

  def update(centroids, _):
    w = probs(centroids)
    total = jnp.sum(w, axis=0)
    means = (w.T @ x) / jnp.maximum(total, 1e-6)[:, None]
    return jnp.where(total[:, None] > 1e-3, means, centroids), None

  centroids, _ = jax.lax.scan(update, p.start_rc, None, length=iters)
  return probs(centroids)


def agent_times(p: Problem, weights: chex.Array, travel_temperature_m: chex.Array):
  """Each agent's sweep and travel time under a (soft or hard) assignment.

  Args:
    p: the scenario.
    weights: (Wp, K) assignment weights in [0, 1] (one-hot for a hard one).
    travel_temperature_m: () soft-minimum temperature in metres; 0 gives the
      plain minimum over the agent's waypoints.

  Returns:
    (K,) float32 seconds, 0 for padded agents.
  """
  area = jnp.sum(weights * p.area_m2[:, None], axis=0)               # (K,)
  sweep = area / (p.speed_mps * p.width_m)
  reach = _reach(p).T                                                 # (K, Wp)
  dist = jnp.where(reach, p.start_dist, 0.0)
  w = weights.T                                                       # (K, Wp)
  if isinstance(travel_temperature_m, (int, float)) and travel_temperature_m == 0:
    travel = jnp.min(jnp.where(w > 0.5, dist, jnp.inf), axis=1)
    travel = jnp.where(jnp.isfinite(travel), travel, 0.0)
    present = jnp.any(w > 0.5, axis=1).astype(jnp.float32)
  else:
    near = jnp.min(jnp.where(reach, dist, jnp.inf), axis=1, keepdims=True)
    near = jax.lax.stop_gradient(jnp.where(jnp.isfinite(near), near, 0.0))
    q = w * jnp.exp(-(dist - near) / travel_temperature_m)
    travel = jnp.sum(q * dist, axis=1) / jnp.maximum(jnp.sum(q, axis=1), 1e-12)
    # An agent with (almost) no waypoints does not travel.
    present = 1.0 - jnp.exp(-jnp.sum(w, axis=1))
  times = sweep + present * travel / p.speed_mps
  return jnp.where(p.agent_mask, times, 0.0)


def smooth_max(values: chex.Array, mask: chex.Array, temperature) -> chex.Array:
  """Log-sum-exp maximum over `mask`, >= the plain maximum."""
  z = jnp.where(mask, values / temperature, -jnp.inf)
  return temperature * jax.nn.logsumexp(z)


def surrogate(theta: chex.Array, p: Problem, scale: chex.Array,
              config: FitConfig) -> chex.Array:
  """Smooth team completion time (s) at log-weights `theta` (K,)."""
  eta = _normalise(theta, p.agent_mask)
  weights = soft_assignment(p, eta, config.assign_temperature, config.soft_iters)
  times = agent_times(p, weights, config.travel_temperature * p.pitch_cells * p.cell_size)
  return smooth_max(times, p.agent_mask, config.max_temperature * scale)


def hard_score(p: Problem, eta: chex.Array, config: FitConfig) -> chex.Array:
  """Hard surrogate (s): the planner's clustering at weights `eta` (K,)."""
  result = clustering.cluster(
      p.rc, p.mask, _reach(p), p.start_rc, p.agent_mask, eta,
      max_iters=config.cluster_iters, tol=1e-3, min_points=1)
  onehot = (result.assignment[:, None] == jnp.arange(eta.shape[0])[None, :]) & \
      p.mask[:, None]
  times = agent_times(p, onehot.astype(jnp.float32), 0)
  return jnp.max(jnp.where(p.agent_mask, times, 0.0))


def fit(p: Problem, eta0: chex.Array, config: FitConfig = FitConfig()) -> Fit:
  """Fits the clustering weights of one scenario (vmap it over a batch).

  Args:
    p: the scenario.
    eta0: (K,) positive starting weights (the paper's competency).
    config: optimiser settings.

  Returns:
    A `Fit`; with no waypoints the weights stay at `eta0`.
  """
  blocks = max(1, -(-config.steps // config.eval_every))
  schedule = optax.cosine_decay_schedule(config.learning_rate,
                                         blocks * config.eval_every)
  opt = optax.adam(schedule)
  theta0 = jnp.where(p.agent_mask, jnp.log(eta0), 0.0)
  paper = hard_score(p, _normalise(theta0, p.agent_mask), config)
  scale = jax.lax.stop_gradient(jnp.maximum(paper, 1e-3))
  grad_fn = jax.value_and_grad(surrogate)

  def step(carry, _):
    theta, state = carry
    value, g = grad_fn(theta, p, scale, config)
    g = jnp.where(p.agent_mask & jnp.isfinite(g), g, 0.0)
    updates, state = opt.update(g, state, theta)
    return (optax.apply_updates(theta, updates), state), value

  def block(carry, _):
    theta, state, best_theta, best = carry
    (theta, state), values = jax.lax.scan(step, (theta, state), None,
                                          length=config.eval_every)
    score = hard_score(p, _normalise(theta, p.agent_mask), config)
    better = score < best
    best_theta = jnp.where(better, theta, best_theta)
    return (theta, state, best_theta, jnp.minimum(score, best)), values[-1]

  init = (theta0, opt.init(theta0), theta0, paper)
  (_, _, best_theta, best), trace = jax.lax.scan(block, init, None, length=blocks)
  has_work = jnp.any(p.mask)
  eta = _normalise(best_theta, p.agent_mask)
  eta = eta / jnp.max(jnp.where(p.agent_mask, eta, 0.0))
  eta = jnp.where(has_work & (best < paper), eta, eta0)
  return Fit(eta=jnp.where(p.agent_mask, eta, 1.0), paper_score=paper,
             score=jnp.where(has_work, best, paper), trace=trace)


fit_batch = jax.jit(jax.vmap(fit, in_axes=(0, 0, None)), static_argnums=2)
