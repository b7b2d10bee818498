"""Shared types: scenarios, plans and configs.

Every other module imports this one; this one imports nothing of ours.
Array fields carry their shape in a trailing comment. A batched value has the
batch axis ``B`` first on every field.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Literal, NoReturn

import chex
import jax
import jax.numpy as jnp
import numpy as np


def _refuse(field: str, message: str) -> NoReturn:
  # The same refusal as `kctss_jax.errors.fail`, which this module may not
  # import (it imports nothing of the package).
  raise ValueError(f"{field}: {message}")


def _as_float_array(value, field: str,
                    shape: tuple[int | None, ...]) -> np.ndarray:
  """Converts to a finite float64 array of the given shape (None = any)."""
  try:
    arr = np.asarray(value)
  except Exception as e:  # pylint: disable=broad-except
    _refuse(field, f"cannot be read as an array ({e})")
  if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.floating) or
                               np.issubdtype(arr.dtype, np.integer)):
    _refuse(field, f"must be a real-valued array, got dtype {arr.dtype}")
  if arr.ndim != len(shape) or any(
      want is not None and got != want for got, want in zip(arr.shape, shape)):
    want = tuple("n" if s is None else s for s in shape)
    _refuse(field, f"must have shape {want}, got {arr.shape}")
  arr = arr.astype(np.float64)
  bad = ~np.isfinite(arr)
  if bad.any():
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    _refuse(field, f"must be finite, got {arr[index]} at index {index}")
  return arr


def _as_free_grid(free) -> np.ndarray:
  arr = np.asarray(free)
  if arr.ndim != 2:
    _refuse("free", f"must be a 2-D (H, W) array, got shape {arr.shape}")
  if arr.shape[0] < 1 or arr.shape[1] < 1:
    _refuse("free", "must have at least one row and column, got shape "
            f"{arr.shape}")
  if arr.dtype != bool:
    if not np.issubdtype(arr.dtype, np.integer):
      _refuse("free", f"must be bool (or 0/1 integers), got dtype {arr.dtype}")
    values = np.unique(arr)
    if not np.isin(values, (0, 1)).all():
      _refuse("free", "integer grids may hold only 0 and 1, got values "
              f"{values[:5]}")
    arr = arr.astype(bool)
  if not arr.any():
    _refuse("free", "has no free cell")
  return arr


def _f32(arr) -> np.ndarray:
  """The float32 values the kernels get (overflow to inf is not an error here)."""
  with np.errstate(over="ignore", under="ignore"):
    return np.asarray(arr, np.float64).astype(np.float32)


def _check_f32_positive(arr: np.ndarray, field: str, what: str = "agent") -> np.ndarray:
  """Refuses values that are 0 or inf in float32 (the kernels' precision)."""
  as32 = _f32(arr)
  bad = ~(np.isfinite(as32) & (as32 > 0))
  if bad.any():
    k = int(np.argmax(bad.ravel()))
    value = float(np.ravel(arr)[k])
    where = f" for {what} {k}" if np.ndim(arr) else ""
    if value <= 0:
      _refuse(field, f"must be > 0, got {value}{where}")
    _refuse(field, f"{value!r}{where} is {'inf' if value > 1 else '0'} in "
            "float32, the planner's precision")
  return as32


# A FoV wider than twice the map's longer side sees the whole map from
# anywhere on it; wider ones would only grow the kernels' windows (S x S cells
# per agent and waypoint), so FoVs are bounded by MAX_FOV_MAP_SIDES map sides
# or MAX_FOV_MIN_CELLS cells, whichever is larger.
MAX_FOV_MAP_SIDES = 2
MAX_FOV_MIN_CELLS = 64


def _check_team(speed: np.ndarray, fov: np.ndarray, cs32, free) -> None:
  """Speeds and FoVs as the kernels use them: sweep rates and FoV cells."""
  speed32 = _check_f32_positive(speed, "speed_mps")
  fov32 = _check_f32_positive(fov, "fov_m")
  with np.errstate(over="ignore", under="ignore"):
    rate = speed32 * fov32                     # SR_j, in float32
    cells = fov32 / cs32
  bad = ~(np.isfinite(rate) & (rate > 0))
  if bad.any():
    k = int(np.argmax(bad))
    _refuse("speed_mps", f"{float(speed[k])} m/s with fov_m {float(fov[k])} for agent {k}: "
            "the sweep rate speed x FoV is 0 or inf in float32")
  with np.errstate(over="ignore", divide="ignore"):
    spread = np.float32(rate.max()) / np.float32(rate.min())
  if not (np.isfinite(spread) and np.float32(1) / spread > 0):
    _refuse("speed_mps", f"sweep rates (speed x FoV) from {float(rate.min())} "
            f"to {float(rate.max())} m^2/s differ too much for float32 "
            "competency weights")
  limit = max(MAX_FOV_MAP_SIDES * max(free.shape), MAX_FOV_MIN_CELLS)
  wide = ~(cells <= limit)
  if wide.any():
    k = int(np.argmax(wide))
    _refuse("fov_m", f"{float(fov[k])} m for agent {k} is {float(cells[k]):.4g} cells, "
            f"wider than the {limit} cells a FoV may have on this map "
            f"({MAX_FOV_MAP_SIDES} map sides, at least {MAX_FOV_MIN_CELLS}; "
            f"cell_size {float(cs32)} m)")


def _check_starts(xy: np.ndarray, free: np.ndarray, cs) -> None:
  """Every start on the map and on a free cell, as the kernels compute it.

  The kernels hold positions and the cell size in float32 and take the cell
  as floor(x / cell_size) there (`geodesic.cell_of`), so the check does the
  same, with the same jax operations: XLA's float32 division is not always
  numpy's (61 / 61 gives 0.99999994 on a CPU), so a start on a cell edge is
  judged by the cell the planner will use, not by numpy's.
  """
  height, width = free.shape
  xy32 = _f32(xy)
  xy = [tuple(float(v) for v in p) for p in xy]
  q = np.asarray(jnp.asarray(xy32, jnp.float32)
                 / jnp.asarray(cs, jnp.float32))
  for k in range(len(xy)):
    if not np.isfinite(xy32[k]).all() or not np.isfinite(q[k]).all():
      _refuse("agents_xy", f"agent {k} at {xy[k]} m is outside the "
              f"{width * float(cs)} x {height * float(cs)} m map (inf in float32)")
  cols = np.floor(q[:, 0]).astype(np.int64)
  rows = np.floor(q[:, 1]).astype(np.int64)
  for k in range(len(xy)):
    if not (0 <= rows[k] < height and 0 <= cols[k] < width):
      inside = (0 <= xy[k][0] < width * float(cs)) and (0 <= xy[k][1] < height * float(cs))
      edge = (" (on its edge: in float32 it falls in cell row "
              f"{rows[k]}, col {cols[k]})" if inside else "")
      _refuse("agents_xy", f"agent {k} at {xy[k]} m is outside the "
              f"{width * float(cs)} x {height * float(cs)} m map{edge}")
    if not free[rows[k], cols[k]]:
      _refuse("agents_xy", f"agent {k} at {xy[k]} m is on blocked "
              f"cell (row {rows[k]}, col {cols[k]}, as the planner computes "
              "it in float32)")


def _as_prior(prior, free: np.ndarray) -> np.ndarray:
  """The prior in [0, 1] (0.5 on free cells by default), 0 on blocked ones."""
  if prior is None:
    return np.where(free, 0.5, 0.0)
  prior_arr = _as_float_array(prior, "prior", free.shape)
  bad = (prior_arr < 0) | (prior_arr > 1)
  if bad.any():
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    _refuse("prior", f"must lie in [0, 1], got {prior_arr[index]} at {index}")
  return np.where(free, prior_arr, 0.0)


@chex.dataclass
class Scenario:
  """One search scenario (or a batch of them, batch axis first).

  Padding is explicit: padded agents have ``agent_mask`` False, padded cells
  are blocked (``free`` False) and carry prior 0.
  """
  free: chex.Array        # (H, W) bool, True where robots may go and the target may be
  prior: chex.Array       # (H, W) float32, target probability per cell, in [0, 1]
  agents_xy: chex.Array   # (K, 2) float32, start positions (x, y) in metres
  speed_mps: chex.Array   # (K,) float32, > 0
  fov_m: chex.Array       # (K,) float32, side of the square FoV, > 0
  agent_mask: chex.Array  # (K,) bool, True for real (live) agents
  cell_size: chex.Array   # () float32, metres per cell

  @classmethod
  def from_grid(cls, free, agents_xy, speed_mps, fov_m, *, cell_size=1.0,
                prior=None) -> "Scenario":
    """Builds and validates one scenario from numpy arrays.

    Args:
      free: (H, W) bool, True where robots may go and the target may be.
      agents_xy: (K, 2) agent start positions (x, y) in metres.
      speed_mps: (K,) agent speeds in m/s, > 0.
      fov_m: (K,) side of each agent's square FoV in metres, > 0.
      cell_size: metres per grid cell, > 0.
      prior: (H, W) target probability in [0, 1]; default 0.5 on free cells.

    Returns:
      A validated `Scenario`.

    Raises:
      ValueError: naming the field and the bad value.
    """
    free = _as_free_grid(free)
    height, width = free.shape
    cs = _as_float_array(cell_size, "cell_size", ())
    cs32 = _check_f32_positive(cs, "cell_size")
    for side, n in (("width", width), ("height", height)):
      with np.errstate(over="ignore"):
        extent = np.float32(n) * cs32
      if not np.isfinite(extent):
        _refuse("cell_size", f"{float(cs)} m makes the map's {side} ({n} cells) "
                "inf in float32")
    xy = _as_float_array(agents_xy, "agents_xy", (None, 2))
    num_agents = xy.shape[0]
    if num_agents == 0:
      _refuse("agents_xy", "the team is empty (0 agents)")
    speed = _as_float_array(speed_mps, "speed_mps", (num_agents,))
    fov = _as_float_array(fov_m, "fov_m", (num_agents,))
    _check_team(speed, fov, cs32, free)
    _check_starts(xy, free, cs)
    prior_arr = _as_prior(prior, free)
    return cls(
        # Converted on the host and put on the device as they are: jnp.asarray
        # and device-side conversions compile a small program each.
        free=jax.device_put(np.asarray(free, bool)),
        prior=jax.device_put(np.asarray(prior_arr, np.float32)),
        agents_xy=jax.device_put(np.asarray(xy, np.float32)),
        speed_mps=jax.device_put(np.asarray(speed, np.float32)),
        fov_m=jax.device_put(np.asarray(fov, np.float32)),
        agent_mask=jax.device_put(np.ones((num_agents,), bool)),
        cell_size=jax.device_put(np.asarray(cs, np.float32)),
    )


@chex.dataclass
class Plan:
  """The output of the planner, batch axis first when batched."""
  waypoints: chex.Array        # (W, 2) float32 metres (x, y); padding 0
  waypoint_mask: chex.Array    # (W,) bool
  assignment: chex.Array       # (W,) int32 agent index, -1 for padding
  routes: chex.Array           # (K, R) int32 waypoint indices in visiting order, -1 padding
  route_length_m: chex.Array   # (K,) float32 open-path length from the start, geodesic
  makespan_s: chex.Array       # () float32 max over agents of route_length_m / speed_mps
  waf: chex.Array              # () float32 waypoint allocation factor (allocated area)
  allocated_area_m2: chex.Array  # (K,) float32 area of uncertain cells allocated to each agent
  eta: chex.Array              # (K,) float32 competency weights used by the clustering
  reversed_route: chex.Array   # (K,) bool, True where path selection chose the reverse traversal


# --- TSPConfig begin
@dataclasses.dataclass(frozen=True)
class TSPConfig:
  """Static settings of the memetic GA TSP solver (hashable, jit-static).

  Attributes:
    objective: "path" minimises the open path from node 0 (no return edge);
      "cycle" the closed tour back to node 0.
    population: distinct local optima kept per instance (the GA population).
    children: tours under local search at once per instance; each one that
      reaches a local optimum is offered to the population and replaced by a
      new child.
    steps: local-search steps per child slot, the main effort knob; a step
      examines one node's candidate moves (don't-look bits).
    steps_per_node: further steps per valid node of the instance, so that
      the effort follows each instance's own size, not its padded size; an
      instance runs ``steps + steps_per_node * n`` steps.
    moves_per_round: moves between two population updates; a slot whose
      search ends inside a round idles until the round ends.
    tournament_size: members drawn per parent selection.
    crossover_rate: chance that a child is an order crossover of two parents
      (otherwise it is a kicked copy of one).
    mutation_rate: chance that a crossover child is also kicked.
    kick_span: longest segment swapped by the double-bridge kick.
    init_noise: relative distance noise of the nearest-neighbour seeds
      (slot 0 starts from the plain nearest-neighbour tour).
    chunk: instances solved together by one vectorised program; small chunks
      keep the move scans in cache.
    neighbours: candidate list length K: moves are only tried where a new
      edge joins a node to one of its K nearest neighbours (or the path end).
  """
  objective: Literal["path", "cycle"] = "path"
  population: int = 6
  children: int = 4
  steps: int = 128
  steps_per_node: int = 0
  moves_per_round: int = 2
  tournament_size: int = 2
  crossover_rate: float = 0.3
  mutation_rate: float = 0.3
  kick_span: int = 16
  init_noise: float = 0.3
  chunk: int = 16
  neighbours: int = 8
# --- TSPConfig end


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
  """Static settings of the planner (hashable, jit-static).

  Attributes:
    entropy_threshold: a cell is uncertain (needs a waypoint) when its entropy
      in nats is above this.
    cluster_iters: maximum k-means iterations (the paper's MAXLOOP).
    cluster_tol: stop when the clustering cost changes by less than this.
    min_points: an agent with fewer assigned waypoints than this gets a fresh
      centroid (the paper's rule for robots that start close together).
    use_competency: False gives eta = 1 for every agent (the paper's
      "without coverage competency" baseline).
    competency_exponent: the clustering weighs agent j's distances by
      `eta_j ** competency_exponent`. 1 is the paper's rule; it gives an
      agent an area that grows like the square of its sweep rate (a
      multiplicatively weighted Voronoi cell), so the WAF is the spread of the
      sweep rates. 0.5 gives areas in proportion to the sweep rate. The WAF is
      always scored with the paper's eta.
    max_los_cells: longest straight segment, in cells, tested for line of
      sight between two waypoints; longer hops go through other waypoints.
    horizon_waypoints: waypoints at the start of each candidate path whose
      FoV is scored by the information gain.
    travel_cost_per_s: weight of travel time (s) against information gain
      (nats) in the team utility.
    exhaustive_max_agents: teams up to this size choose directions
      exhaustively; larger teams use coordinate ascent.
    ascent_sweeps: coordinate-ascent sweeps over the agents.
    max_waypoints: static waypoint capacity; None picks it from the batch.
    tsp_objective: "path" (open path from the start, what completion time
      counts) or "cycle" (the paper's closed tour) for the TSP per agent.
    tsp: settings of the TSP solver for every cluster size; None sizes them
      per cluster bucket with `kctss_jax.tsp.config_for`.
    per_agent_tiling: after the clustering, every agent re-tiles its region
      with its own FoV and its TSP runs over those waypoints
      (`kctss_jax.tiling`); False keeps the paper's unit tiles.
    tuned_competency: clustering weights fitted per scenario to a completion
      time surrogate (`kctss_jax.competency`) instead of the paper's
      competency; an `eta` given to `plan_batch` still takes precedence.
    tune_steps: optimiser steps of the fit.
    tune_learning_rate: peak Adam step size of the fit, on log-weights.
    routing: "minmax" (the default: the waypoints split and ordered by the
      min-max routing core, `kctss_jax.routing`, on the team's finishing
      time with per-agent speeds and geodesic travel; per-agent tiling
      re-tiles the regions of that split and orders each with the TSP) or
      "paper" (the paper's planner: its clustering, then one TSP per
      cluster; what the studies that reproduce the paper pin). Path
      selection applies to both.
  """
  entropy_threshold: float = 0.1
  cluster_iters: int = 50
  cluster_tol: float = 1e-3
  min_points: int = 1
  use_competency: bool = True
  competency_exponent: float = 1.0
  max_los_cells: int = 24
  horizon_waypoints: int = 8
  travel_cost_per_s: float = 1.0
  exhaustive_max_agents: int = 8
  ascent_sweeps: int = 3
  max_waypoints: int | None = None
  tsp_objective: Literal["path", "cycle"] = "path"
  tsp: TSPConfig | None = None
  per_agent_tiling: bool = False
  tuned_competency: bool = False
  tune_steps: int = 120
  tune_learning_rate: float = 0.05
  routing: Literal["minmax", "paper"] = "minmax"


@dataclasses.dataclass(frozen=True)
class MissionConfig:
  """Static settings of a mission simulation (hashable, jit-static).

  Attributes:
    mode: "coverage" ends when every reachable free cell's entropy is at most
      `planner.entropy_threshold`; "search" ends when the target is detected.
    dt_s: time step in seconds.
    max_time_s: a mission still running at this time stops, incomplete.
    motion: "holonomic" point or "unicycle" (turns in place at most at
      `max_turn_rate_rps` before it drives along the next path segment).
    max_turn_rate_rps: unicycle turn-rate limit in rad/s.
    p_detect: P(detection | target in a seen cell).
    p_false_alarm: P(detection | no target in a seen cell), < p_detect.
    predict: the target's motion model for the predict step: "static" or
      "constant_velocity" (at `target_velocity_mps`).
    predict_noise_mps: std. dev. of the target's displacement noise per
      second of a step (the displacement per step has std `noise * dt_s`);
      0 with "static" skips the predict step.
    target_velocity_mps: (vx, vy) of the constant-velocity model.
    failure_timeout_s: the team notices a failed agent this long after it
      stops, and then re-plans without it.
    replan_share: the team re-plans when this share of the agents that got
      waypoints in the last plan (and are not known to have failed) has
      finished them; in (0, 1].
    replan_check_s: the planning server checks the re-planning conditions
      every this many seconds (rounded to whole steps); re-plans of all the
      scenarios that need one at a check run as one batched planner call.
    replan_batch: "full" pads the scenarios re-planned together to the whole
      batch with blank rows (no waypoints), so the planner compiles for one
      batch size; "pow2" pads to a power of two (less padding work, one set
      of compilations per size).
    replan_ladder: the planner calls of a mission study share a few shapes:
      with "pow2" the scenarios re-planned at a check are planned in pieces
      of an eighth of the batch (a power of two), each padded to it (the
      first plan: a power of two of at least that); every call keeps the
      largest waypoint capacity, route width, selection window and path
      sizes so far, and the TSP chunks are whole. All of it is padding (the
      missions are the same); False: every call's own sizes (more programs
      to compile).
    planner: settings of the planner used for the first plan and re-plans.
  """
  mode: Literal["coverage", "search"] = "coverage"
  dt_s: float = 0.5
  max_time_s: float = 3600.0
  motion: Literal["holonomic", "unicycle"] = "holonomic"
  max_turn_rate_rps: float = 1.5707963267948966
  p_detect: float = 0.9
  p_false_alarm: float = 0.0
  predict: Literal["static", "constant_velocity"] = "static"
  predict_noise_mps: float = 0.0
  target_velocity_mps: tuple[float, float] = (0.0, 0.0)
  failure_timeout_s: float = 5.0
  replan_share: float = 0.5
  replan_check_s: float = 1.0
  replan_batch: Literal["pow2", "full"] = "full"
  replan_ladder: bool = True
  planner: PlannerConfig = PlannerConfig()


@chex.dataclass
class MissionResult:
  """The outcome of simulated missions, batch axis B first when batched.

  T is the number of steps, ceil(max_time_s / dt_s); step t ends at time
  (t + 1) * dt_s.
  """
  completion_time_s: chex.Array  # (B,) float32 time the mission stopped
  complete: chex.Array           # (B,) bool, coverage reached / target found
  found: chex.Array              # (B,) bool, the target was detected
  coverage_curve: chex.Array     # (B, T) float32 share of reachable cells at or below the
  #                                entropy threshold
  distance_m: chex.Array         # (B, K) float32 path length travelled per agent
  swept_area_m2: chex.Array      # (B, K) float32 area of the cells each agent's FoV covered
  waf: chex.Array                # (B,) float32 WAF of the swept areas over the surviving agents
  replans: chex.Array            # (B,) int32 re-plans after the first plan
  target_xy: chex.Array          # (B, 2) float32 the target's (initial) position
  timed_out: chex.Array          # (B,) bool, still running at max_time_s: stopped by the
  #                                time limit, not by completion or a stall


# ---------------------------------------------------------------- validation


def _finite(v) -> bool:
  return isinstance(v, (int, float)) and math.isfinite(v)


def _refuse_failed(config, checks) -> None:
  for field, ok in checks:
    if not ok:
      _refuse(f"config.{field}", f"invalid value {getattr(config, field)!r}")


# Integer planner settings that size arrays or loops: (low, high), inclusive.
# A value outside cannot give a program that fits in memory or time, so it is
# refused before anything is traced (the scenario files use the same bounds).
PLANNER_INT_BOUNDS = {
    "cluster_iters": (1, 10_000),
    "min_points": (0, 1 << 20),
    "max_los_cells": (1, 4096),
    "horizon_waypoints": (1, 256),
    "exhaustive_max_agents": (0, 12),
    "ascent_sweeps": (1, 100),
    "max_waypoints": (1, 1 << 20),
    "tune_steps": (1, 10_000),
}


def _is_int(v) -> bool:
  return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def check_planner_config(config: PlannerConfig) -> None:
  """Raises ValueError naming `config.<field>` and its value if it is bad."""
  if not isinstance(config, PlannerConfig):
    _refuse("config", f"expected a PlannerConfig, got {type(config).__name__}")
  for field, (low, high) in PLANNER_INT_BOUNDS.items():
    v = getattr(config, field)
    if v is None and field == "max_waypoints":
      continue
    if not _is_int(v) or not low <= v <= high:
      _refuse(f"config.{field}", f"must be an integer in [{low}, {high}], "
              f"got {v!r}")
  _refuse_failed(config, (
      ("cluster_iters", config.cluster_iters >= 1),
      ("cluster_tol", config.cluster_tol >= 0),
      ("min_points", config.min_points >= 0),
      ("max_los_cells", config.max_los_cells >= 1),
      ("horizon_waypoints", config.horizon_waypoints >= 1),
      ("travel_cost_per_s", config.travel_cost_per_s >= 0),
      ("ascent_sweeps", config.ascent_sweeps >= 1),
      ("entropy_threshold", 0 <= config.entropy_threshold < math.log(2)),
      ("competency_exponent", math.isfinite(config.competency_exponent)
       and config.competency_exponent >= 0),
      ("tune_steps", config.tune_steps >= 1),
      ("tune_learning_rate", math.isfinite(config.tune_learning_rate)
       and config.tune_learning_rate > 0),
      ("routing", config.routing in ("minmax", "paper"))))
  if config.max_waypoints is not None and config.max_waypoints < 1:
    _refuse("config.max_waypoints",
            f"must be >= 1, got {config.max_waypoints}")


def check_mission_config(config: MissionConfig) -> None:
  """Raises ValueError naming `config.<field>` and its value if it is bad.

  The planner settings inside are checked too (`check_planner_config`).
  """
  if not isinstance(config, MissionConfig):
    _refuse("config", f"expected a MissionConfig, got {type(config).__name__}")
  fin = _finite
  _refuse_failed(config, (
      ("mode", config.mode in ("coverage", "search")),
      ("dt_s", fin(config.dt_s) and config.dt_s > 0),
      ("max_time_s", fin(config.max_time_s)
       and config.max_time_s >= config.dt_s),
      ("motion", config.motion in ("holonomic", "unicycle")),
      ("max_turn_rate_rps", fin(config.max_turn_rate_rps)
       and config.max_turn_rate_rps > 0),
      ("p_detect", fin(config.p_detect) and 0 < config.p_detect <= 1),
      ("p_false_alarm", fin(config.p_false_alarm) and
       0 <= config.p_false_alarm < config.p_detect),
      ("predict", config.predict in ("static", "constant_velocity")),
      ("predict_noise_mps", fin(config.predict_noise_mps)
       and config.predict_noise_mps >= 0),
      ("target_velocity_mps", len(config.target_velocity_mps) == 2 and
       all(fin(v) for v in config.target_velocity_mps)),
      ("failure_timeout_s", fin(config.failure_timeout_s)
       and config.failure_timeout_s >= 0),
      ("replan_share", fin(config.replan_share)
       and 0 < config.replan_share <= 1),
      ("replan_check_s", fin(config.replan_check_s)
       and config.replan_check_s > 0),
      ("replan_batch", config.replan_batch in ("pow2", "full")),
      ("replan_ladder", isinstance(config.replan_ladder, bool)),
      ("planner", isinstance(config.planner, PlannerConfig))))
  if config.max_time_s / config.dt_s > 10_000_000:
    _refuse("config.max_time_s", f"{config.max_time_s} is more than 1e7 "
            f"steps of {config.dt_s} s")
  check_planner_config(config.planner)
