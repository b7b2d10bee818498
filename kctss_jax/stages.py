"""The planner's stages, one jitted, vmapped call over the batch each.

`kctss_jax.planner.plan_batch` composes them; research scripts may call them
one by one (e.g. to compare clustering weights on one coverage):

1. `coverage`: distance fields from every agent start (geodesic), the
   uncertain reachable cells and the waypoints (Algorithm 2) -> `Coverage`.
2. `waypoint_capacity` (host: the static waypoint capacity), then `allocate`:
   competency-weighted clustering (Algorithm 3) and the area split ->
   `Allocation`; options `tune` (fitted weights), `competency_weights`
   (`eta ** exponent`) and `retile` (per-agent tiles).
3. `route`: one TSP per agent, all clusters of the batch together, in buckets
   of similar size (host scheduling; `workers` threads run buckets side by
   side).
4. `select`: path selection (both traversal directions, team information
   gain) and the scores -> `Plan`.
"""
from __future__ import annotations

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp

from kctss_jax import belief
from kctss_jax import buckets
from kctss_jax import clustering
from kctss_jax import competency
from kctss_jax import geodesic
from kctss_jax import metrics
from kctss_jax import programs
from kctss_jax import selection
from kctss_jax import tiling
from kctss_jax import waypoints
from kctss_jax.tours import route
from kctss_jax.types import Plan, PlannerConfig, Scenario



def _start_cells(scenario: Scenario) -> chex.Array:
  return geodesic.cell_of(scenario.agents_xy, scenario.cell_size)


# ---------------------------------------------------------------- stage 1


@chex.dataclass
class Coverage:
  fields: chex.Array       # (K, H, W) float32 geodesic metres from each start
  targets: chex.Array      # (H, W) bool uncertain reachable free cells
  wp: waypoints.WaypointMap


def _coverage_one(scenario: Scenario, entropy_threshold: float) -> Coverage:
  fields = geodesic.distance_fields(scenario.free, _start_cells(scenario),
                                    scenario.agent_mask, scenario.cell_size)
  reachable = jnp.any(jnp.isfinite(fields), axis=0) & scenario.free
  targets = reachable & (belief.entropy(scenario.prior) > entropy_threshold)
  radius = waypoints.unit_radius_cells(scenario.fov_m, scenario.agent_mask,
                                       scenario.cell_size)
  wp = waypoints.generate(targets, reachable, radius)
  return Coverage(fields=fields, targets=targets, wp=wp)


@functools.partial(programs.stored_jit, static_argnames="entropy_threshold")
def coverage(batch: Scenario, entropy_threshold: float) -> Coverage:
  # One scenario at a time: a vmapped distance sweep walks B times the memory
  # per step and ran 2-4x slower per scenario on a CPU.
  return jax.lax.map(lambda s: _coverage_one(s, entropy_threshold), batch)


# ---------------------------------------------------------------- stage 2


@chex.dataclass
class Allocation:
  rc: chex.Array             # (Wp, 2) int32 waypoint cells
  xy: chex.Array             # (Wp, 2) float32 waypoint positions, metres
  mask: chex.Array           # (Wp,) bool
  start_dist: chex.Array     # (K, Wp) float32 geodesic start -> waypoint
  assignment: chex.Array     # (Wp,) int32, -1 padding
  sizes: chex.Array          # (K,) int32 waypoints per agent
  order: chex.Array          # (Wp,) int32 waypoints grouped by agent, index order within
  offset: chex.Array         # (K,) int32 where each agent's group starts in `order`
  los_tables: chex.Array     # (2, n + 1, n) int32 geodesic.line_of_sight_tables(free)
  area_m2: chex.Array        # (K,) float32 allocated area
  eta_used: chex.Array       # (K,) float32 weights used by the clustering
  eta_paper: chex.Array      # (K,) float32 the paper's competency (for WAF)
  iterations: chex.Array     # () int32 clustering iterations


def _start_dist(scenario: Scenario, fields: chex.Array, rc: chex.Array) -> chex.Array:
  """(K, Wp) geodesic distance from each start to each waypoint cell `rc`."""
  # Fields run from the start cell's centre; the agent may sit off-centre.
  start_cell_xy = (_start_cells(scenario)[:, ::-1].astype(jnp.float32) + 0.5) * scenario.cell_size
  to_centre = jnp.linalg.norm(scenario.agents_xy - start_cell_xy, axis=-1)
  return fields[:, rc[:, 0], rc[:, 1]] + to_centre[:, None]


def _allocate_one(scenario: Scenario, cov: Coverage, eta_override,
                  capacity: int, config: PlannerConfig) -> Allocation:
  rc, mask = waypoints.compact(cov.wp.is_waypoint, capacity)
  start_dist = _start_dist(scenario, cov.fields, rc)
  reach = jnp.isfinite(start_dist).T & mask[:, None]
  eta_paper = clustering.competency(scenario.speed_mps, scenario.fov_m,
                                    scenario.agent_mask)
  if eta_override is not None:
    eta_used = jnp.where(scenario.agent_mask, eta_override, 1.0)
  elif config.use_competency:
    eta_used = eta_paper
  else:
    eta_used = jnp.ones_like(eta_paper)
  start_rc = scenario.agents_xy[:, ::-1] / scenario.cell_size - 0.5
  result = clustering.cluster(
      rc, mask, reach, start_rc, scenario.agent_mask, eta_used,
      max_iters=config.cluster_iters, tol=config.cluster_tol,
      min_points=config.min_points)
  num_agents = scenario.speed_mps.shape[0]
  area_w = waypoints.allocated_area(cov.wp.is_waypoint, cov.wp.covered,
                                    cov.wp.radius, rc, mask, scenario.cell_size)
  owner = jnp.where(mask, result.assignment, num_agents)
  area = jax.ops.segment_sum(area_w, owner, num_segments=num_agents + 1)[:-1]
  sizes = jax.ops.segment_sum(mask.astype(jnp.int32), owner,
                              num_segments=num_agents + 1)[:-1]
  # A stable sort keeps each agent's waypoints in index order, so its TSP
  # nodes are one contiguous slice of `order`.
  order = jnp.argsort(owner, stable=True).astype(jnp.int32)
  offset = (jnp.cumsum(sizes) - sizes).astype(jnp.int32)
  xy = (rc[:, ::-1].astype(jnp.float32) + 0.5) * scenario.cell_size
  return Allocation(rc=rc, xy=jnp.where(mask[:, None], xy, 0.0), mask=mask,
                     start_dist=start_dist, assignment=result.assignment,
                     sizes=sizes, order=order, offset=offset,
                     los_tables=geodesic.line_of_sight_tables(scenario.free),
                     area_m2=area, eta_used=eta_used,
                     eta_paper=eta_paper, iterations=result.iterations)


@functools.partial(programs.stored_jit, static_argnames=("capacity", "config"))
def allocate(batch, cov, eta, capacity, config):
  if eta is None:
    return jax.vmap(lambda s, c: _allocate_one(s, c, None, capacity, config))(batch, cov)
  return jax.vmap(lambda s, c, e: _allocate_one(s, c, e, capacity, config))(
      batch, cov, eta)


# ------------------------------------------- stage 2 options (default off)


def _fit_problem(scenario: Scenario, cov: Coverage, capacity: int,
                 config: PlannerConfig) -> competency.Problem:
  """The competency fit's inputs: the unit waypoints and their areas."""
  rc, mask = waypoints.compact(cov.wp.is_waypoint, capacity)
  cs = scenario.cell_size
  pitch = waypoints.pitch_cells(cov.wp.radius).astype(jnp.float32)
  if config.per_agent_tiling:
    width = waypoints.pitch_cells(tiling.radius_cells(scenario.fov_m, cs)).astype(
        jnp.float32) * cs
  else:
    width = jnp.full(scenario.fov_m.shape, pitch * cs)
  return competency.Problem(
      rc=rc, mask=mask,
      area_m2=waypoints.allocated_area(cov.wp.is_waypoint, cov.wp.covered,
                                       cov.wp.radius, rc, mask, cs),
      start_dist=_start_dist(scenario, cov.fields, rc),
      start_rc=scenario.agents_xy[:, ::-1] / cs - 0.5,
      speed_mps=scenario.speed_mps, width_m=width,
      agent_mask=scenario.agent_mask, pitch_cells=pitch, cell_size=cs)


@functools.partial(programs.stored_jit, static_argnames=("capacity", "config"))
def tune(batch, cov, capacity, config):
  """(B, K) clustering weights fitted to the completion-time surrogate."""
  fit_config = competency.FitConfig(steps=config.tune_steps,
                                    learning_rate=config.tune_learning_rate,
                                    cluster_iters=config.cluster_iters)

  def one(scenario, c):
    eta0 = clustering.competency(scenario.speed_mps, scenario.fov_m,
                                 scenario.agent_mask)
    return competency.fit(_fit_problem(scenario, c, capacity, config), eta0,
                          fit_config).eta

  return jax.vmap(one)(batch, cov)


@programs.stored_jit
def _stage_retile(batch, cov, alloc):
  """Each agent's region re-tiled with its own FoV (`kctss_jax.tiling`)."""

  def one(scenario, c, a):
    h, w = scenario.free.shape
    wp_agent = jnp.full((h * w,), -1, jnp.int32).at[
        a.rc[:, 0] * w + a.rc[:, 1]].max(jnp.where(a.mask, a.assignment, -1))
    reach = jnp.isfinite(c.fields) & scenario.free[None]
    owner = tiling.region_owner(c.wp.is_waypoint, wp_agent.reshape(h, w),
                                c.wp.covered, reach, scenario.agent_mask,
                                c.wp.radius)
    return tiling.retile(owner, reach, scenario.fov_m, scenario.agent_mask,
                         scenario.cell_size)

  return jax.vmap(one)(batch, cov, alloc)


@functools.partial(programs.stored_jit, static_argnames="capacity")
def _stage_retile_compact(batch, cov, alloc, tiles, capacity):
  """The allocation over the per-agent waypoints, grouped by agent."""

  def one(scenario, c, a, t):
    rc, agent, mask = tiling.compact(t.is_waypoint, capacity)
    sizes = t.count.astype(jnp.int32)
    xy = (rc[:, ::-1].astype(jnp.float32) + 0.5) * scenario.cell_size
    area = jnp.sum(t.region, axis=(1, 2)).astype(jnp.float32) * scenario.cell_size ** 2
    return a.replace(
        rc=rc, xy=jnp.where(mask[:, None], xy, 0.0), mask=mask,
        start_dist=_start_dist(scenario, c.fields, rc), assignment=agent,
        sizes=sizes, order=jnp.arange(capacity, dtype=jnp.int32),
        offset=(jnp.cumsum(sizes) - sizes).astype(jnp.int32), area_m2=area)

  return jax.vmap(one)(batch, cov, alloc, tiles)


def without_options(config: PlannerConfig) -> PlannerConfig:
  """`config` with the stage-2 options at their defaults and the routing
  choice (read by the planner itself) at "paper"."""
  default = PlannerConfig()
  return dataclasses.replace(
      config, per_agent_tiling=False, tuned_competency=False, routing="paper",
      competency_exponent=default.competency_exponent,
      tune_steps=default.tune_steps,
      tune_learning_rate=default.tune_learning_rate)


@functools.partial(programs.stored_jit, static_argnames="exponent")
def competency_weights(batch: Scenario, exponent: float) -> chex.Array:
  """(B, K) clustering weights `eta ** exponent` from the paper's competency."""
  eta = jax.vmap(clustering.competency)(batch.speed_mps, batch.fov_m, batch.agent_mask)
  return eta ** exponent


def retile(batch, cov, alloc, config):
  """Re-tiles after the clustering; capacity chosen on the host."""
  tiles = _stage_retile(batch, cov, alloc)
  most = int(jnp.max(jnp.sum(tiles.count, axis=1)))
  capacity = waypoint_capacity(most, config, "per-agent waypoints")
  return _stage_retile_compact(batch, cov, alloc, tiles, capacity)


def waypoint_capacity(most: int, config: PlannerConfig, what: str) -> int:
  """Static waypoint capacity: `config.max_waypoints`, or a power of two >= 16."""
  if config.max_waypoints is None:
    return buckets.pow2_at_least(most, 16)
  if most > config.max_waypoints:
    raise ValueError(f"config.max_waypoints: {config.max_waypoints} is fewer "
                     f"than the {most} {what} a scenario needs")
  return config.max_waypoints


# ---------------------------------------------------------------- stage 4


@functools.partial(programs.stored_jit, static_argnames=("max_radius_cells", "config"))
def select(batch, alloc, routes, fwd, rev, max_radius_cells, config):

  def one(scenario, alloc, routes, fwd, rev):
    entropy = belief.entropy(scenario.prior)
    reverse, _ = selection.select_directions(
        entropy, scenario.cell_size, scenario.agents_xy, scenario.fov_m,
        scenario.speed_mps, scenario.agent_mask, alloc.xy, routes, fwd, rev,
        horizon_waypoints=config.horizon_waypoints,
        travel_cost_per_s=config.travel_cost_per_s,
        exhaustive_max_agents=config.exhaustive_max_agents,
        ascent_sweeps=config.ascent_sweeps, max_radius_cells=max_radius_cells)
    reverse = reverse & scenario.agent_mask
    chosen = jnp.where(reverse[:, None], selection.reverse_routes(routes), routes)
    length = jnp.where(reverse, rev, fwd)
    length = jnp.where(scenario.agent_mask, length, 0.0)
    return Plan(
        waypoints=alloc.xy, waypoint_mask=alloc.mask,
        assignment=alloc.assignment, routes=chosen, route_length_m=length,
        makespan_s=metrics.makespan(length, scenario.speed_mps, scenario.agent_mask),
        waf=metrics.waf(alloc.area_m2, alloc.eta_paper, scenario.agent_mask),
        allocated_area_m2=alloc.area_m2, eta=alloc.eta_used,
        reversed_route=reverse)

  return jax.vmap(one)(batch, alloc, routes, fwd, rev)


__all__ = ["Allocation", "Coverage", "allocate", "competency_weights",
           "coverage", "retile", "route", "select", "tune",
           "waypoint_capacity", "without_options"]
