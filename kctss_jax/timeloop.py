"""The jitted time loop of a mission batch: move, predict, sense, check.

`run_segment` steps every scenario of the batch (vmapped, with done masks)
until a planning check where some scenario wants a re-plan, or the end;
`kctss_jax.mission` drives it from the host. `State` is what changes along a
mission, `Static` what stays fixed.
"""
from __future__ import annotations

import functools
import math

import chex
import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from kctss_jax import belief as belief_lib
from kctss_jax import footprint
from kctss_jax import geodesic
from kctss_jax import motion
from kctss_jax import programs
from kctss_jax import sensing as sensing_lib
from kctss_jax.types import MissionConfig

@chex.dataclass
class Static:
  """Per-scenario inputs that stay fixed during a mission."""
  free: chex.Array         # (B, H, W) bool
  reachable: chex.Array    # (B, H, W) bool, reachable from some start
  num_reachable: chex.Array  # (B,) int32
  target_rc: chex.Array    # (B, 2) int32 target cell
  fail_time: chex.Array    # (B, K) float32, inf = never (padded agents: -inf)
  speed: chex.Array        # (B, K) float32
  fov: chex.Array          # (B, K) float32
  agent_mask: chex.Array   # (B, K) bool
  cell_size: chex.Array    # (B,) float32
  sense_key: chex.Array    # (B,) PRNG keys
  prior_time: chex.Array   # (B,) float32 time of the prior change (inf = none)
  prior_old: chex.Array    # (B, H, W) float32 prior the mission started with
  prior_new: chex.Array    # (B, H, W) float32 prior after the change


@chex.dataclass
class State:
  """Mission state, batch axis first."""
  pos: chex.Array          # (B, K, 2) float32 metres
  heading: chex.Array      # (B, K) float32 radians
  path: chex.Array         # (B, K, L, 2) float32 path points
  path_len: chex.Array     # (B, K) int32
  path_idx: chex.Array     # (B, K) int32 next path point
  working: chex.Array      # (B, K) bool, got waypoints in the last plan
  excluded: chex.Array     # (B, K) bool, left out of the last plan (known failed)
  belief: chex.Array       # (B, H, W) float32
  swept: chex.Array        # (B, K, H, W) bool, cells inside each agent's FoV so far
  distance: chex.Array     # (B, K) float32
  done: chex.Array         # (B,) bool
  complete: chex.Array     # (B,) bool
  found: chex.Array        # (B,) bool
  stop_time: chex.Array    # (B,) float32
  pending: chex.Array      # (B,) bool, a re-plan is due at the next check
  coverage: chex.Array     # (B,) float32 current covered share


def sense(state_belief, swept, sx, xy, sensing, key, config: MissionConfig,
           window: int):
  """One sensing round of one scenario: Bayes update, swept cells, detection.

  `xy` (K, P, 2) and `sensing` (K, P): the positions each agent reads from in
  this round; a cell seen from several of them gets one reading.
  """
  shape = state_belief.shape
  k = xy.shape[0]
  rows, cols, valid = footprint.sensed_cells(xy, sensing, sx.fov, sx.cell_size,
                                             sx.free, window)
  readings = jnp.zeros(shape, jnp.int32).at[rows, cols].add(
      valid.astype(jnp.int32), mode="drop")                      # (H, W)
  agent = jnp.broadcast_to(jnp.arange(k)[:, None, None, None], rows.shape)
  swept = swept.at[agent, rows, cols].set(True, mode="drop")
  tr, tc = sx.target_rc[0], sx.target_rc[1]
  n_target = readings[tr, tc]
  if config.p_false_alarm == 0.0:
    # Only the target cell can give a detection: one draw per step.
    u = jax.random.uniform(key)
    d_target = sensing_lib.draw_detections(u, n_target, jnp.bool_(True), config.p_detect,
                               0.0, k)
    detections = jnp.zeros(shape, jnp.int32).at[tr, tc].set(d_target)
  else:
    u = jax.random.uniform(key, shape)
    present = jnp.zeros(shape, bool).at[tr, tc].set(True)
    detections = sensing_lib.draw_detections(u, readings, present, config.p_detect,
                                 config.p_false_alarm, k)
    d_target = detections[tr, tc]
  new_belief = belief_lib.bayes_update_counts(
      state_belief, readings, detections, config.p_detect, config.p_false_alarm,
      max_readings=k)
  return new_belief, swept, d_target > 0


def covered_share(b, sx, threshold):
  ok = sx.reachable & (belief_lib.entropy(b) <= threshold)
  count = jnp.sum(ok, dtype=jnp.int32)
  share = count.astype(jnp.float32) / jnp.maximum(sx.num_reachable, 1).astype(jnp.float32)
  return share, count >= sx.num_reachable


def reweight(b, old, new):
  """Bayes' rule under a changed prior: the odds of each cell are multiplied by
  the new prior's odds over the old one's (the readings' evidence is kept)."""
  eps = 1e-6
  logit = lambda p: jnp.log(jnp.clip(p, eps, 1 - eps)) - jnp.log1p(-jnp.clip(p, eps, 1 - eps))
  out = jax.nn.sigmoid(logit(b) + logit(new) - logit(old))
  return jnp.where((old > 0) & (new > 0), out, jnp.where(new > 0, new, 0.0))


def step_one(st: State, sx: Static, step, config: MissionConfig,
              substeps: int, kernels, window: int):
  """Advances one scenario by one step (vmapped over the batch)."""
  dt = config.dt_s
  t0 = step.astype(jnp.float32) * dt
  t1 = (step + 1).astype(jnp.float32) * dt
  active = ~st.done
  budget = jnp.where(active & sx.agent_mask,
                     jnp.clip(sx.fail_time - t0, 0.0, dt), 0.0)
  turn = (config.max_turn_rate_rps if config.motion == "unicycle" else math.inf)
  pos, heading, idx, dist = jax.vmap(functools.partial(
      motion.follow_path, turn_rate_rps=turn, substeps=substeps))(
          st.pos, st.heading, st.path, st.path_len, st.path_idx, sx.speed,
          budget)

  b = st.belief
  if kernels is not None:
    kern = (kernels[0], np.asarray(kernels[1], np.float32), kernels[2],
            np.asarray(kernels[3], np.float32))
    b = jnp.where(active, belief_lib.predict(b, sx.free, kern), b)
  prior_event = active & (sx.prior_time > t0) & (sx.prior_time <= t1)
  b = jnp.where(prior_event, reweight(b, sx.prior_old, sx.prior_new), b)

  sensing = active & sx.agent_mask & (sx.fail_time > t1)
  points, point_mask = jax.vmap(functools.partial(
      motion.step_points, num_points=substeps))(st.path, st.path_idx, idx, pos)
  b, swept, detected = sense(b, st.swept, sx, points,
                             point_mask & sensing[:, None],
                             jax.random.fold_in(sx.sense_key, step + 1), config,
                             window)
  share, all_covered = covered_share(b, sx, config.planner.entropy_threshold)
  found_now = active & detected
  done_cover = all_covered if config.mode == "coverage" else st.found | found_now
  all_failed = ~jnp.any(sx.agent_mask & (sx.fail_time > t1))
  last_fail = jnp.max(jnp.where(sx.agent_mask, sx.fail_time, -jnp.inf))
  finish = active & (done_cover | all_failed)
  stop = jnp.where(done_cover, t1, jnp.minimum(last_fail, t1))

  known_failed = sx.agent_mask & (sx.fail_time + config.failure_timeout_s <= t1)
  new_fail = jnp.any(known_failed & ~st.excluded)
  finished = st.working & (idx >= st.path_len) & ~known_failed
  n_fin = jnp.sum(finished)
  n_work = jnp.sum(st.working & ~known_failed)
  share_event = (n_fin >= 1) & (n_fin.astype(jnp.float32) >=
                                config.replan_share * n_work.astype(jnp.float32) - 1e-6)
  pending = st.pending | (active & (new_fail | share_event | prior_event))
  return st.replace(
      pos=pos, heading=heading, path_idx=idx, distance=st.distance + dist,
      belief=b, swept=swept, done=st.done | finish,
      complete=st.complete | (finish & done_cover),
      found=st.found | found_now,
      stop_time=jnp.where(finish, stop, st.stop_time),
      pending=pending & ~(st.done | finish),
      coverage=jnp.where(active, share, st.coverage))


def has_predict(config: MissionConfig) -> bool:
  return (config.predict == "constant_velocity" and any(config.target_velocity_mps)) \
      or config.predict_noise_mps > 0


def predict_kernels(config: MissionConfig, cell_size: float):
  """Static (hashable) predict kernels, or None when the map is static."""
  if not has_predict(config):
    return None
  shift = ((config.target_velocity_mps[0] * config.dt_s,
            config.target_velocity_mps[1] * config.dt_s)
           if config.predict == "constant_velocity" else (0.0, 0.0))
  ox, kx, oy, ky = belief_lib.predict_kernels(
      shift, config.predict_noise_mps * config.dt_s, cell_size)
  return (ox, tuple(float(v) for v in kx), oy, tuple(float(v) for v in ky))


@functools.partial(programs.stored_jit, static_argnames=("config", "substeps", "num_steps",
                                             "check_every", "kernels", "window"))
def run_segment(st: State, sx: Static, curve, step, config: MissionConfig,
         substeps: int, num_steps: int, check_every: int, kernels, window: int):
  """Steps the batch until a check with a pending re-plan, or the end."""
  def cond(carry):
    step, st, _ = carry
    running = jnp.any(~st.done)
    at_check = (step % check_every) == 0
    wants = jnp.any(st.pending & ~st.done)
    return (step < num_steps) & running & ~(at_check & wants)

  def body(carry):
    step, st, curve = carry
    st = jax.vmap(lambda s, x: step_one(s, x, step, config, substeps,
                                           kernels, window))(st, sx)
    curve = lax.dynamic_update_slice(curve, st.coverage[:, None], (0, step))
    return step + 1, st, curve

  step, st, curve = lax.while_loop(cond, body, (step, st, curve))
  return st, curve, step


@functools.partial(programs.stored_jit, static_argnames=("config", "window"))
def initial_sense(st: State, sx: Static, config: MissionConfig, window: int):
  """Readings at the start positions (time 0)."""
  def one(st, sx):
    sensing = sx.agent_mask & (sx.fail_time > 0)
    b, swept, detected = sense(st.belief, st.swept, sx, st.pos[:, None],
                               sensing[:, None],
                               jax.random.fold_in(sx.sense_key, 0), config,
                               window)
    share, all_covered = covered_share(b, sx, config.planner.entropy_threshold)
    done_cover = all_covered if config.mode == "coverage" else detected
    all_failed = ~jnp.any(sx.agent_mask & (sx.fail_time > 0))
    finish = done_cover | all_failed
    return st.replace(belief=b, swept=swept, found=detected, done=finish,
                      complete=done_cover, stop_time=jnp.zeros(()),
                      coverage=share)
  return jax.vmap(one)(st, sx)


@programs.stored_jit
def reachable_cells(free, agents_xy, agent_mask, cell_size):
  def one(f, xy, m, cs):
    fields = geodesic.distance_fields(f, geodesic.cell_of(xy, cs), m, cs)
    return jnp.any(jnp.isfinite(fields), axis=0) & f
  return lax.map(lambda a: one(*a), (free, agents_xy, agent_mask, cell_size))


@programs.stored_jit
def draw_targets(keys, prior, reachable):
  def one(key, p, r):
    w = jnp.where(r, p, 0.0)
    w = jnp.where(jnp.sum(w) > 0, w, r.astype(jnp.float32))
    flat = jax.random.categorical(key, jnp.log(jnp.maximum(w.reshape(-1), 1e-30))
                                  + jnp.where(w.reshape(-1) > 0, 0.0, -jnp.inf))
    return jnp.stack([flat // p.shape[1], flat % p.shape[1]]).astype(jnp.int32)
  return jax.vmap(one)(keys, prior, reachable)


__all__ = ["State", "Static", "covered_share", "draw_targets", "has_predict",
           "initial_sense", "predict_kernels", "reachable_cells", "reweight",
           "run_segment", "sense", "step_one"]
