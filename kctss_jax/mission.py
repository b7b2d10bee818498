"""Time-stepped missions: plan, move, sense, fail, re-plan, finish.

`simulate_batch` runs whole missions for a batch of scenarios. The time loop
is a jitted `lax.while_loop` over steps of `config.dt_s`, each step vmapped
over the batch with done masks: every live agent moves along its path
(`kctss_jax.motion`), the predict step runs when the target model moves
(`belief.predict`), and every live agent's square FoV updates the search map
by Bayes' rule (one binary reading per agent and seen cell).

The planner never runs inside that loop (under `vmap` a conditional branch
runs for every element). Instead the loop returns to the host at a planning
check -- every `config.replan_check_s` -- where some scenario needs a re-plan
(the paper's Section III.I: a failure noticed after `failure_timeout_s`, a
share `replan_share` of the working team finished, the prior changed). The
host plans only those scenarios, with `planner.plan_core` on a sub-batch
padded with blank rows to the whole batch size (or to a power of two,
`config.replan_batch`; the planner compiles once per size): the
current belief is the prior, the agents not known to have failed are live, at
their current positions. Then the loop resumes (`kctss_jax.timeloop`).

The shape ladder (`config.replan_ladder`) keeps a study's planner calls on a
few shapes: re-plans in pieces of an eighth of the batch, each padded to it
(`replan_pieces`, `replan_size`), the largest waypoint capacity, route width and path sizes
of the calls so far (a re-plan of a partly explored map fits in the first
plan's), the selection window of the batch's largest FoV and whole TSP
chunks (`planner.ShapeFloors`). The host work between the stages runs as
two jitted programs per sub-batch size (`_take_rows`, `_install`), not as
eager operations that compile one program per row count. It is all
padding: the missions are the same without it.
`simulate_batch(..., return_stats=True)` also returns the planner calls and
times (`MissionStats`).

`simulate_core` is one batch on one device; `simulate_batch` checks the input
and spreads `simulate_core` over devices and chunks (`kctss_jax.parallel`).

Randomness: each scenario's key is split into target, sensing and planning
keys; the sensing draw of step t is `fold_in(sense_key, t)` and re-plan r uses
`fold_in(plan_key, r)`, so a scenario gives the same mission alone and inside
any padded batch.
"""
from __future__ import annotations

import functools
import math
import time
from typing import NamedTuple, Sequence

import chex
import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import buckets
from kctss_jax import clustering
from kctss_jax import metrics
from kctss_jax import motion
from kctss_jax import parallel
from kctss_jax import planner
from kctss_jax import programs
from kctss_jax import sensing
from kctss_jax import timeloop
from kctss_jax.scenario import is_batched, stack
from kctss_jax.types import (MissionConfig, MissionResult, Scenario,
                             check_mission_config)


class MissionStats(NamedTuple):
  """Counters of one `simulate_batch` call, summed over shards and chunks.

  Shards and chunks run their padding rows (copies of the last row) too, so
  on several devices or in chunks the counts include those rows' work.
  """
  planner_calls: int = 0            # batched planner calls
  scenarios_planned: int = 0        # scenarios planned, without padding
  scenarios_planned_padded: int = 0  # scenarios planned, with padding rows
  segments: int = 0                 # host round trips of the time loop
  plan_s: float = 0.0               # seconds planning
  paths_s: float = 0.0              # seconds building paths
  loop_s: float = 0.0               # seconds in the time loop

  @classmethod
  def total(cls, parts: Sequence["MissionStats"]) -> "MissionStats":
    """The field-wise sum of `parts`."""
    return cls(*(sum(p[i] for p in parts) for i in range(len(cls._fields))))


# ---------------------------------------------------------------- validation


def _check_failures(failures, b, k, agent_mask) -> np.ndarray:
  if failures is None:
    return np.full((b, k), np.inf, np.float32)
  try:
    arr = np.asarray(failures, dtype=np.float64)
  except (TypeError, ValueError) as e:
    raise ValueError(f"failures: cannot be read as an array of times ({e})") from None
  if arr.shape != (b, k):
    raise ValueError(f"failures: expected shape ({b}, {k}) (failure time in s "
                     f"per agent, inf = never), got {arr.shape}")
  bad = np.isnan(arr) | (arr < 0)
  if bad.any():
    i = tuple(int(v) for v in np.argwhere(bad)[0])
    raise ValueError(f"failures: times must be >= 0 or inf, got {arr[i]} at {i}")
  return np.where(agent_mask, arr, -np.inf).astype(np.float32)


def _check_targets(targets_xy, batch, b):
  arr = np.asarray(targets_xy, dtype=np.float64)
  if arr.shape != (b, 2) or not np.isfinite(arr).all():
    raise ValueError(f"targets_xy: expected ({b}, 2) finite positions, got "
                     f"shape {arr.shape}")
  cs = np.asarray(batch.cell_size, np.float64)[:, None]
  rc = np.floor(arr[:, ::-1] / cs).astype(np.int64)
  free = np.asarray(batch.free)
  h, w = free.shape[1:]
  for i in range(b):
    if not (0 <= rc[i, 0] < h and 0 <= rc[i, 1] < w) or not free[i, rc[i, 0], rc[i, 1]]:
      raise ValueError(f"targets_xy: target {i} at {tuple(arr[i])} m is not on a "
                       "free cell of its map")
  return jnp.asarray(rc, jnp.int32)


def _check_prior_updates(prior_updates, batch, b):
  if prior_updates is None:
    return None
  try:
    times, priors = prior_updates
  except (TypeError, ValueError):
    raise ValueError("prior_updates: expected (times_s (B,), priors (B, H, W))") from None
  times = np.asarray(times, np.float64)
  priors = np.asarray(priors, np.float64)
  shape = np.shape(batch.free)
  if times.shape != (b,) or np.isnan(times).any() or (times < 0).any():
    raise ValueError(f"prior_updates: times must be ({b},) values >= 0 or inf, "
                     f"got {times}")
  if priors.shape != shape or not np.isfinite(priors).all() or \
      (priors < 0).any() or (priors > 1).any():
    raise ValueError(f"prior_updates: priors must be {shape} values in [0, 1]")
  priors = np.where(np.asarray(batch.free), priors, 0.0)
  return jnp.asarray(times, jnp.float32), jnp.asarray(priors, jnp.float32)


# ---------------------------------------------------------------- host loop


def replan_size(n: int, batch_size: int, config: MissionConfig) -> int:
  """Rows of the planner call that re-plans `n` of `batch_size` scenarios.

  "full": the whole batch; "pow2": a power of two >= n (at most the batch),
  with `config.replan_ladder` at least an eighth of the batch (rounded up to
  a power of two), so a study's re-plans meet at most four sizes.
  """
  if config.replan_batch == "full":
    return batch_size
  size = buckets.pow2_capped(n, batch_size)
  if config.replan_ladder:
    size = max(size, min(batch_size, buckets.pow2(-(-batch_size // 8))))
  return size


def replan_pieces(rows: np.ndarray, batch_size: int, config: MissionConfig):
  """The planner calls of the re-plans of `rows` at one check.

  With `config.replan_ladder` and "pow2" a re-plan of more rows than the
  ladder's smallest size (`replan_size(1, ...)`) is split into pieces of
  that size, so every re-plan meets the same shapes (each scenario's plan
  depends only on its own inputs and key); otherwise one call.
  """
  if not config.replan_ladder or config.replan_batch == "full":
    return [rows]
  size = replan_size(1, batch_size, config)
  return [rows[i:i + size] for i in range(0, len(rows), size)]


@programs.stored_jit
def _take_rows(free, belief, pos, speed, fov, cell_size, plan_keys, idx, real,
               known, replans):
  """The planner's inputs of the scenarios `idx` (S,), one program per S.

  Args:
    free, belief, pos, speed, fov, cell_size, plan_keys: the batch's
      (`Static`, `State` fields and the planning keys), B rows.
    idx: (S,) int32 rows to plan; real: (S,) bool, False for padding rows;
    known: (S, K) bool agents to plan for; replans: (S,) int32 re-plan counts.

  Returns:
    (the `Scenario` sub-batch, its (S,) planning keys): padding rows have a
    certain map (prior 0), so almost no planner work.
  """
  sub_free = free[idx]
  prior = jnp.where(sub_free & real[:, None, None], jnp.clip(belief[idx], 0, 1), 0.0)
  sub = Scenario(free=sub_free, prior=prior, agents_xy=pos[idx], speed_mps=speed[idx],
                 fov_m=fov[idx], agent_mask=known, cell_size=cell_size[idx])
  return sub, jax.vmap(jax.random.fold_in)(plan_keys[idx], replans)


def _replan_batch(st: timeloop.State, sx: timeloop.Static, rows: np.ndarray, now_s: float,
                  plan_keys, replans: np.ndarray, config: MissionConfig,
                  batch_size: int):
  """The sub-batch of scenarios `rows` to re-plan, padded to a bucket size.

  Returns:
    (sub, keys, known, padded): the `Scenario` sub-batch (size rows; padding
    rows are blank copies of the first row: a certain map, so almost no
    planner work, and its first live agent), its planning keys, (size, K)
    numpy bool agents not known to have failed, and the (size,) rows.
  """
  n = len(rows)
  size = replan_size(n, batch_size, config)
  padded = np.concatenate([rows, np.full(size - n, rows[0], rows.dtype)]).astype(np.int32)
  real = np.arange(size) < n
  known = np.asarray(sx.agent_mask)[padded] & ~(
      np.asarray(sx.fail_time)[padded] + config.failure_timeout_s <= now_s)
  blank_agents = np.zeros_like(known)
  blank_agents[np.arange(size), np.argmax(known, axis=1)] = True
  known = np.where(real[:, None], known, blank_agents & known)
  # Host arrays go to the device as they are (jnp.asarray compiles a copy);
  # the gathers run as one program per size, not as eager ops per row count.
  sub, keys = _take_rows(sx.free, st.belief, st.pos, sx.speed, sx.fov, sx.cell_size,
                         plan_keys, *jax.device_put(
                             (padded, real, known, replans[padded].astype(np.int32))))
  return sub, keys, known, padded


@programs.stored_jit
def _install(st: timeloop.State, idx, real, known, paths, lengths, now_s):
  """The new paths of the scenarios `idx` (S,) put into the state.

  Args:
    st: the batch's state (B rows, path capacity L0 <= L).
    idx: (S,) int32 rows; real: (S,) bool, False for padding rows (dropped).
    known: (S, K) bool agents planned for.
    paths: (S, K, L, 2) float32; lengths: (S, K) int32.
    now_s: () float32 the time of the plan.

  Returns:
    The state with path capacity L, those rows' paths installed.
  """
  grow = paths.shape[2] - st.path.shape[2]
  path = st.path if grow == 0 else jnp.pad(st.path, ((0, 0), (0, 0), (0, grow), (0, 0)))
  rows = jnp.where(real, idx, st.done.shape[0])   # out of range: dropped
  put = lambda x, v: x.at[rows].set(v, mode="drop")
  working = (lengths > 0) & known
  done = st.done[idx]
  # Nothing left to plan for the live agents: the mission cannot progress.
  stalled = ~jnp.any(working, axis=1) & ~done
  return st.replace(
      path=put(path, paths), path_len=put(st.path_len, lengths),
      path_idx=put(st.path_idx, jnp.zeros_like(lengths)),
      working=put(st.working, working), excluded=put(st.excluded, ~known),
      pending=put(st.pending, jnp.zeros_like(done)),
      done=put(st.done, done | stalled),
      stop_time=put(st.stop_time, jnp.where(stalled, now_s, st.stop_time[idx])))


def _replan(st: timeloop.State, sx: timeloop.Static, rows: np.ndarray, now_s: float,
            plan_keys, replans: np.ndarray, config: MissionConfig,
            batch_size: int, stats: dict, tsp_workers: int,
            floors: dict) -> timeloop.State:
  """Plans scenarios `rows` on their current state and installs the paths.

  Adds the planner call's counts and times to `stats` (this call's own).
  `floors` holds the static sizes the calls share (``"plan"``: the
  planner's `ShapeFloors`, ``"detours"``: the path builder's detour count);
  with `config.replan_ladder` they grow to each call's sizes.
  """
  n = len(rows)
  sub, keys, known, padded = _replan_batch(st, sx, rows, now_s, plan_keys, replans,
                                           config, batch_size)
  ladder = config.replan_ladder
  t0 = time.perf_counter()
  plan = jax.block_until_ready(planner.plan_core(
      sub, keys, config=config.planner, tsp_workers=tsp_workers,
      floors=floors["plan"], num_real=n if ladder else None))
  t1 = time.perf_counter()
  stats["planner_calls"] += 1
  stats["scenarios_planned"] += n
  stats["scenarios_planned_padded"] += known.shape[0]
  paths, lengths, detours = motion.build_paths(
      sub.free, sub.cell_size, sub.agents_xy, plan.waypoints, plan.routes,
      max_los_cells=config.planner.max_los_cells, min_capacity=st.path.shape[2],
      min_detours=floors["detours"], return_detours=True)
  stats["plan_s"] += t1 - t0
  stats["paths_s"] += time.perf_counter() - t1
  if ladder:
    floors["plan"] = floors["plan"].grown(plan)
    floors["detours"] = max(floors["detours"], detours)
  real = np.arange(len(padded)) < n
  return _install(st, *jax.device_put((padded, real, known)), paths, lengths,
                  jax.device_put(np.float32(now_s)))


def _static_inputs(batch: Scenario, fail, target_rc, updates, target_keys,
                   sense_keys) -> timeloop.Static:
  """The fixed inputs of the missions; targets drawn where not given."""
  b = np.shape(batch.free)[0]
  reachable = timeloop.reachable_cells(batch.free, batch.agents_xy, batch.agent_mask,
                         batch.cell_size)
  if target_rc is None:
    target_rc = timeloop.draw_targets(target_keys, batch.prior, reachable)
  return timeloop.Static(
      free=batch.free, reachable=reachable,
      num_reachable=jnp.sum(reachable, axis=(1, 2), dtype=jnp.int32),
      target_rc=target_rc, fail_time=jnp.asarray(fail), speed=batch.speed_mps,
      fov=batch.fov_m, agent_mask=batch.agent_mask, cell_size=batch.cell_size,
      sense_key=sense_keys,
      prior_time=(jnp.full((b,), jnp.inf) if updates is None else updates[0]),
      prior_old=batch.prior,
      prior_new=(batch.prior if updates is None else updates[1]))


def _initial_state(batch: Scenario) -> timeloop.State:
  b, h, w = np.shape(batch.free)
  k = np.shape(batch.speed_mps)[1]
  capacity = 16
  return timeloop.State(
      pos=batch.agents_xy, heading=jnp.zeros((b, k), jnp.float32),
      path=jnp.zeros((b, k, capacity, 2), jnp.float32),
      path_len=jnp.zeros((b, k), jnp.int32),
      path_idx=jnp.zeros((b, k), jnp.int32),
      working=jnp.zeros((b, k), bool), excluded=~batch.agent_mask,
      belief=batch.prior, swept=jnp.zeros((b, k, h, w), bool),
      distance=jnp.zeros((b, k), jnp.float32), done=jnp.zeros((b,), bool),
      complete=jnp.zeros((b,), bool), found=jnp.zeros((b,), bool),
      stop_time=jnp.zeros((b,), jnp.float32), pending=jnp.zeros((b,), bool),
      coverage=jnp.zeros((b,), jnp.float32))


def _result(batch: Scenario, st: timeloop.State, sx: timeloop.Static, curve, s: int,
            replans: np.ndarray, config: MissionConfig) -> MissionResult:
  """The batched `MissionResult` of the state after `s` steps."""
  num_steps = curve.shape[1]
  # Still running at the time limit: stopped there, incomplete.
  running = ~st.done
  stop_time = jnp.where(running, s * config.dt_s, st.stop_time)
  # A stopped mission's coverage stays frozen; steps after the loop ended
  # repeat it.
  curve = jnp.where(jnp.arange(num_steps)[None, :] >= s,
                    st.coverage[:, None], curve)
  cs2 = (batch.cell_size ** 2)[:, None]
  swept_area = jnp.sum(st.swept, axis=(2, 3)).astype(jnp.float32) * cs2
  survivors = batch.agent_mask & (sx.fail_time > stop_time[:, None])
  count_mask = jnp.where(jnp.any(survivors, axis=1, keepdims=True), survivors,
                         batch.agent_mask)
  eta = jax.vmap(clustering.competency)(batch.speed_mps, batch.fov_m,
                                        batch.agent_mask)
  waf = jax.vmap(metrics.waf)(swept_area, eta, count_mask)
  target_xy = ((sx.target_rc[:, ::-1].astype(jnp.float32) + 0.5)
               * batch.cell_size[:, None])
  return MissionResult(
      completion_time_s=stop_time.astype(jnp.float32), complete=st.complete,
      found=st.found, coverage_curve=curve,
      distance_m=jnp.where(batch.agent_mask, st.distance, 0.0),
      swept_area_m2=jnp.where(batch.agent_mask, swept_area, 0.0), waf=waf,
      replans=jnp.asarray(replans), target_xy=target_xy,
      timed_out=running & ~st.complete)


def simulate_core(batch: Scenario, keys, fail, target_rc=None, updates=None,
                  *, config: MissionConfig = MissionConfig(),
                  tsp_workers: int = 1) -> tuple[MissionResult, MissionStats]:
  """`simulate_batch` on the current device, inputs already checked.

  Args:
    batch: a batched `Scenario`, every scenario with an agent.
    keys: (B,) PRNG keys.
    fail: (B, K) float32 failure times (inf = never, padded agents -inf).
    target_rc: None (drawn from the priors) or (B, 2) int32 target cells.
    updates: None or (times_s (B,), priors (B, H, W)) float32 prior changes.
    config: checked mission settings.
    tsp_workers: threads of the planner's TSP stage.

  Returns:
    (the batched `MissionResult`, this call's `MissionStats`).
  """
  b = np.shape(batch.free)[0]
  mask_np = np.asarray(batch.agent_mask)
  split = jax.vmap(lambda kk: jax.random.split(kk, 3))(keys)
  kernels = None
  if timeloop.has_predict(config):
    cs = np.unique(np.asarray(batch.cell_size))
    if len(cs) != 1:
      raise ValueError("batch: a predict step needs one cell size for the "
                       f"batch, got {cs}")
    kernels = timeloop.predict_kernels(config, float(cs[0]))
  sx = _static_inputs(batch, fail, target_rc, updates, split[:, 0],
                      split[:, 1])
  plan_keys = split[:, 2]
  stats = dict(MissionStats()._asdict())
  # Sensing looks at an S x S window around each agent (S static, for the
  # batch's largest FoV in cells), not at the whole map.
  fov_cells = np.asarray(batch.fov_m) / np.asarray(batch.cell_size)[:, None]
  window = sensing.fov_window_side(float(np.max(np.where(mask_np, fov_cells, 0.0))),
                           1.0)
  st = timeloop.initial_sense(_initial_state(batch), sx, config, window)
  replans = np.zeros(b, np.int32)
  # Static sizes the planner calls share (see `_replan`): the selection
  # window of the batch's largest FoV, whole TSP chunks.
  floors = {"plan": planner.ShapeFloors(), "detours": 8}
  if config.replan_ladder:
    floors["plan"] = planner.ShapeFloors(
        radius=planner.selection_radius(batch, mask_np), full_chunks=True)
  replan = functools.partial(_replan, sx=sx, plan_keys=plan_keys,
                             replans=replans, config=config, batch_size=b,
                             stats=stats, tsp_workers=tsp_workers, floors=floors)
  rows = np.flatnonzero(~np.asarray(st.done))
  if len(rows):
    st = replan(st, rows=rows, now_s=0.0)

  num_steps = int(math.ceil(config.max_time_s / config.dt_s - 1e-9))
  check_every = max(1, int(round(config.replan_check_s / config.dt_s)))
  max_speed = float(np.max(np.where(mask_np, np.asarray(batch.speed_mps), 0)))
  substeps = motion.substeps_for(max_speed, config.dt_s,
                                 float(np.min(np.asarray(batch.cell_size))))
  curve = jnp.zeros((b, num_steps), jnp.float32)
  step = jnp.int32(0)
  while True:
    t0 = time.perf_counter()
    st, curve, step = timeloop.run_segment(st, sx, curve, step, config, substeps, num_steps,
                           check_every, kernels, window)
    s = int(step)
    stats["segments"] += 1
    stats["loop_s"] += time.perf_counter() - t0
    done = np.asarray(st.done)
    if s >= num_steps or done.all():
      break
    rows = np.flatnonzero(np.asarray(st.pending) & ~done)
    replans[rows] += 1
    for piece in replan_pieces(rows, b, config):
      st = replan(st, rows=piece, now_s=s * config.dt_s)
  return (_result(batch, st, sx, curve, int(step), replans, config),
          MissionStats(**stats))


def simulate_batch(batch: Scenario, key: chex.Array,
                   config: MissionConfig = MissionConfig(), failures=None, *,
                   targets_xy=None, prior_updates=None, devices=None,
                   chunk_size: int | None = None,
                   tsp_workers: int | None = None, return_stats: bool = False):
  """Simulates the missions of a batch of scenarios.

  The batch axis is sharded over the local devices and optionally chunked,
  as in `planner.plan_batch` (`kctss_jax.parallel`); each shard runs its
  own missions and re-plans (`simulate_core`), and the results are the same
  as on one device.

  Args:
    batch: a batched `Scenario` (from `kctss_jax.stack`).
    key: one PRNG key (split into one per scenario) or an array of B keys.
    config: mission settings.
    failures: optional (B, K) failure time of each agent in seconds from the
      start (inf = never; entries of padded agents are ignored).
    targets_xy: optional (B, 2) target positions in metres (on free cells);
      by default each target is drawn from its scenario's prior over the
      reachable cells.
    prior_updates: optional (times_s (B,), priors (B, H, W)): at that time
      (inf = never) the prediction model changes to the new prior -- each
      cell's odds are multiplied by new over old prior odds -- and the team
      re-plans.
    devices: None (every local device), a count, or a sequence of local
      devices to shard the batch over.
    chunk_size: simulate at most this many missions at a time; None all.
    tsp_workers: threads of the planner's TSP stage (see `plan_batch`).
    return_stats: also return the `MissionStats` of this call.

  Returns:
    A batched `MissionResult` (see its fields); with `return_stats`, the
    tuple (result, `MissionStats` summed over shards and chunks).

  Raises:
    ValueError: naming the argument (or `config.<field>`) and the bad value.
  """
  if not isinstance(batch, Scenario) or not is_batched(batch):
    raise ValueError("batch: expected a batched Scenario (use kctss_jax.stack)")
  check_mission_config(config)
  b = np.shape(batch.free)[0]
  k = np.shape(batch.speed_mps)[1]
  mask_np = np.asarray(batch.agent_mask)
  if not mask_np.any(axis=1).all():
    raise ValueError("batch: every scenario needs at least one agent")
  fail = _check_failures(failures, b, k, mask_np)
  keys = parallel.batch_keys(key, b)
  target_rc = (None if targets_xy is None
               else _check_targets(targets_xy, batch, b))
  updates = _check_prior_updates(prior_updates, batch, b)
  devs = parallel.resolve_devices(devices)
  if tsp_workers is None:
    tsp_workers = planner.default_tsp_workers() if len(devs) == 1 else 1
  collected = []

  def core(*args):
    out, stats = simulate_core(*args, config=config, tsp_workers=tsp_workers)
    collected.append(stats)
    return out

  out = parallel.map_batch(core, (batch, keys, fail, target_rc, updates),
                           devices=devs, chunk_size=chunk_size)
  return (out, MissionStats.total(collected)) if return_stats else out


def simulate(scenario: Scenario, key: chex.Array,
             config: MissionConfig = MissionConfig(), failures=None, *,
             target_xy=None, prior_update=None) -> MissionResult:
  """Simulates one mission; the same as its row of any padded batch.

  Args:
    scenario: an unbatched `Scenario`.
    key: one PRNG key.
    config: mission settings.
    failures: optional (K,) failure time per agent in seconds (inf = never).
    target_xy: optional (2,) target position in metres.
    prior_update: optional (time_s, prior (H, W)), see `simulate_batch`.

  Returns:
    An unbatched `MissionResult`.
  """
  if not isinstance(scenario, Scenario) or is_batched(scenario):
    raise ValueError("scenario: expected an unbatched Scenario")
  key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
  if failures is not None:
    arr = np.asarray(failures)
    k = np.shape(scenario.speed_mps)[0]
    if arr.shape != (k,):
      raise ValueError(f"failures: expected shape ({k},) (failure time in s per "
                       f"agent, inf = never), got {arr.shape}")
    failures = arr[None]
  out = simulate_batch(
      stack([scenario]), key[None], config, failures,
      targets_xy=None if target_xy is None else np.asarray(target_xy)[None],
      prior_updates=None if prior_update is None else
      (np.asarray([prior_update[0]]), np.asarray(prior_update[1])[None]))
  return jax.tree_util.tree_map(lambda x: x[0], out)
