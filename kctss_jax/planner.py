"""KC-TSS planning of a whole batch of scenarios.

`plan_batch` runs the paper's Algorithm 1 on every scenario of a batch, as
the stages of `kctss_jax.stages`:

1. distance fields from every agent start (geodesic, around blocked cells),
   reachability, the uncertain cells and the waypoints (Algorithm 2);
2. competency-weighted clustering (Algorithm 3) and the area split;
3. one TSP per agent, all clusters of the batch solved together, grouped into
   buckets of similar size so a 10-waypoint cluster is not padded to the
   largest one (the local search costs N^2 per move);
4. path selection (both traversal directions, team information gain) and the
   scores (makespan, WAF).

Each stage is one jitted, vmapped call over the batch. Between stages the host
reads two small integers -- the largest waypoint count and the cluster sizes --
to pick the static capacities; each distinct capacity compiles once.

With ``PlannerConfig(routing="minmax")`` (the default) stage 3 is
`kctss_jax.minmax_stage` instead: one geodesic travel matrix per scenario over every start and
waypoint, and the min-max routing core (`kctss_jax.routing`) splits and
orders the waypoints on the team's finishing time; the areas (and so the
WAF) follow that split, and with per-agent tiling each agent's part of it is
re-tiled and ordered by the TSP stage. ``routing="paper"`` is the
composition above, unchanged (the paper-reproducing studies pin it).

`plan_core` is that composition on one device; `plan_batch` checks the input
and spreads `plan_core` over devices and chunks (`kctss_jax.parallel`).
"""
from __future__ import annotations

import functools
import os
from concurrent import futures
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import buckets
from kctss_jax import minmax_stage
from kctss_jax import parallel
from kctss_jax import programs
from kctss_jax import stages
from kctss_jax.parallel import batch_keys
from kctss_jax.scenario import is_batched, stack
from kctss_jax.types import Plan, PlannerConfig, Scenario, check_planner_config

# Padding values of the plan fields whose trailing sizes differ between
# shards or chunks (the waypoint capacity and the route length follow the
# data); every other field pads with 0 / False.
PAD_VALUES = {"assignment": -1, "routes": -1}


class ShapeFloors(NamedTuple):
  """Lower bounds of `plan_core`'s static sizes, so that its calls share programs.

  A mission study plans a batch, then re-plans sub-batches of it; each call
  would pick its own capacities from its data and compile every stage again.
  With the floors of the largest call so far every later call that fits in
  them meets the same shapes. Each size is only padding (masks, -1 routes):
  the plans are the same.

  Attributes:
    waypoints: waypoint capacity Wp (0: the call's own
      `stages.waypoint_capacity`).
    route: route width R (0: the call's own).
    radius: the selection window's radius in cells (0: the call's own, from
      its live agents' FoVs).
    full_chunks: TSP chunks padded to the solver's whole chunk
      (`stages.route`).
  """
  waypoints: int = 0
  route: int = 0
  radius: int = 0
  full_chunks: bool = False

  def grown(self, plan_: Plan) -> "ShapeFloors":
    """These floors raised to the sizes of `plan_` (a batched `Plan`)."""
    return self._replace(waypoints=max(self.waypoints, plan_.waypoints.shape[1]),
                         route=max(self.route, plan_.routes.shape[2]))


def selection_radius(batch: Scenario, live) -> int:
  """Radius in cells of path selection's window: half the largest FoV of the
  (B, K) numpy bool ``live`` agents of a batched `Scenario`, rounded up."""
  fov_cells = np.asarray(batch.fov_m) / np.asarray(batch.cell_size)[:, None]
  return int(np.ceil(np.max(np.where(live, fov_cells, 0.0)) / 2.0))


def default_tsp_workers() -> int:
  """Threads that compile and run the TSP buckets side by side: up to 4."""
  return max(1, min(4, os.cpu_count() or 1))


def plan_core(batch: Scenario, keys: chex.Array, eta=None, *,
              config: PlannerConfig = PlannerConfig(),
              tsp_workers: int = 1, floors: ShapeFloors = ShapeFloors(),
              num_real: int | None = None) -> Plan:
  """`plan_batch` on the current device, inputs already checked.

  Args:
    batch: a batched `Scenario`.
    keys: (B,) PRNG keys, one per scenario.
    eta: None or (B, K) float32 clustering weights replacing the competency.
    config: checked planner settings.
    tsp_workers: threads running TSP buckets side by side.
    floors: lower bounds of the static sizes (`ShapeFloors`).
    num_real: None, or the rows that matter: the rows past it are padding
      and get no routes (no TSP work; all -1, length 0).

  Returns:
    The batched `Plan` (see `plan_batch`).
  """
  cov = stages.coverage(batch, config.entropy_threshold)
  capacity = stages.waypoint_capacity(int(np.max(np.asarray(cov.wp.count))), config,
                                      "waypoints")
  if config.max_waypoints is None:
    capacity = max(capacity, floors.waypoints)
  if eta is None and config.tuned_competency:
    eta = stages.tune(batch, cov, capacity, config)
  elif (eta is None and config.use_competency
        and config.competency_exponent != 1.0):
    eta = stages.competency_weights(batch, config.competency_exponent)
  retile = config.per_agent_tiling
  minmax = config.routing == "minmax"
  # The later stages do not read the options: one compiled program serves
  # every variant.
  config = stages.without_options(config)
  alloc = stages.allocate(batch, cov, eta, capacity, config)
  live = np.asarray(batch.agent_mask)
  if num_real is not None:
    live = live & (np.arange(live.shape[0]) < num_real)[:, None]
  if minmax:
    alloc, routes, fwd, rev = _minmax_routes(batch, cov, alloc, keys, config)
  if retile:
    alloc = stages.retile(batch, cov, alloc, config)
  del cov
  if retile or not minmax:
    sizes = np.asarray(alloc.sizes)                     # (B, K)
    routes, fwd, rev = stages.route(batch, alloc, keys, sizes, live, config,
                                    workers=tsp_workers,
                                    full_chunks=floors.full_chunks)
  if routes.shape[2] < floors.route:
    routes = np.pad(np.asarray(routes),
                    ((0, 0), (0, 0), (0, floors.route - routes.shape[2])),
                    constant_values=-1)

  max_radius = max(selection_radius(batch, live), floors.radius)
  # Host arrays go to the device as they are (jnp.asarray compiles a copy).
  routes, fwd, rev = (jax.device_put(x) if isinstance(x, np.ndarray) else x
                      for x in (routes, fwd, rev))
  return stages.select(batch, alloc, routes, fwd, rev, max_radius, config)


def _minmax_routes(batch, cov, alloc, keys, config):
  """The waypoints split and ordered by the min-max routing core.

  The travel matrix and the core see the waypoints up to the batch's
  largest count on a ladder finer than the waypoint capacity
  (`buckets.pow2_quarters`): the valid waypoints come first, every pair
  costs a line-of-sight test, and both are padding-invariant, so the
  routes are those of the full capacity. The batch runs in chunks of
  scenarios (`minmax_stage.chunk_size`; the last one padded with copies of
  the last scenario), each one call of the stage, `minmax_stage.
  stage_threads(B)` of them side by side; every scenario's routes depend
  only on its own inputs and key.

  Returns the allocation of the core's split and its routes (B, K, R), R
  the longest route's `buckets.pow2_or_half` rung, with their forward and
  reverse open-path lengths (B, K).
  """
  capacity = alloc.mask.shape[1]
  b, k = batch.agent_mask.shape
  count = int(np.max(np.sum(np.asarray(alloc.mask), axis=1)))
  width = min(capacity, buckets.pow2_quarters(max(count, 1)))
  part = alloc.replace(rc=_columns(alloc.rc, width), xy=_columns(alloc.xy, width),
                       mask=_columns(alloc.mask, width),
                       start_dist=_columns(alloc.start_dist, width, axis=2))
  core_config = minmax_stage.routing_config(config.tsp_objective)
  threads = minmax_stage.stage_threads(b)
  size = minmax_stage.chunk_size(b, k + width, threads)

  def piece(lo):
    sub_batch, sub_part, sub_keys = parallel.take_rows(
        (batch, part, keys), lo, min(lo + size, b), size)
    dist = minmax_stage.travel(sub_batch, sub_part, config.max_los_cells)
    out, _ = minmax_stage.solve(sub_batch, sub_part, dist, sub_keys, core_config)
    fwd, rev = minmax_stage.lengths(dist, out.routes, sub_batch.agent_mask)
    del dist
    return jax.block_until_ready((out.assignment, out.routes, fwd, rev))

  starts = range(0, b, size)
  if len(starts) == 1:
    pieces = [piece(0)]
  else:
    with futures.ThreadPoolExecutor(min(threads, len(starts))) as pool:
      pieces = list(pool.map(piece, starts))
  assignment, routes, fwd, rev = (
      np.concatenate([np.asarray(p[i]) for p in pieces])[:b] for i in range(4))
  longest = int(np.max(np.sum(routes >= 0, axis=-1)))
  routes = routes[:, :, :min(width, buckets.pow2_or_half(max(longest, 1)))]
  assignment = np.pad(assignment, ((0, 0), (0, capacity - width)),
                      constant_values=-1)
  alloc = minmax_stage.reassign(batch, cov, alloc, jax.device_put(assignment))
  return alloc, routes, fwd, rev


def _columns(x: jax.Array, width: int, axis: int = 1) -> jax.Array:
  """The first ``width`` entries of ``x`` along ``axis``, on the device.

  Sliced on the host (the stage before has finished: its mask was just
  read): an eager slice of a device array compiles a program per shape,
  tens of milliseconds each in a new process.
  """
  if x.shape[axis] == width:
    return x
  index = (slice(None),) * axis + (slice(0, width),)
  return jax.device_put(np.asarray(x)[index], getattr(x, "sharding", None))


def _check_eta(eta, b: int, num_agents: int):
  if eta is None:
    return None
  eta = np.asarray(eta, np.float32)
  if eta.shape != (b, num_agents) or not np.isfinite(eta).all() or (
      eta <= 0).any():
    raise ValueError(f"eta: expected ({b}, {num_agents}) positive finite "
                     f"weights, got shape {eta.shape}")
  return jnp.asarray(eta)


def plan_batch(batch: Scenario, key: chex.Array,
               config: PlannerConfig = PlannerConfig(), *, eta=None,
               devices=None, chunk_size: int | None = None,
               tsp_workers: int | None = None) -> Plan:
  """Plans every scenario of a batch.

  The batch axis is sharded over the local devices (`kctss_jax.parallel`):
  rows padded to a multiple of the device count, each device planning its
  shard with `plan_core`, padding rows dropped; the plans are the same, bit
  for bit, as on one device.

  Args:
    batch: a batched `Scenario` (from `kctss_jax.stack`).
    key: one PRNG key (split into one per scenario) or an array of B keys.
    config: planner settings.
    eta: optional (B, K) clustering weights replacing the competency.
    devices: None (every local device), a count, or a sequence of local
      devices to shard the batch over.
    chunk_size: plan at most this many scenarios at a time (working memory of
      one chunk); None plans the batch at once.
    tsp_workers: threads running the TSP buckets of one device side by side
      (None: `default_tsp_workers()` on one device, 1 per device on several).

  Returns:
    A batched `Plan`: waypoints (B, Wp, 2), waypoint_mask (B, Wp), assignment
    (B, Wp), routes (B, K, R), route_length_m (B, K), makespan_s (B,), waf (B,),
    allocated_area_m2 (B, K), eta (B, K), reversed_route (B, K).
  """
  if not isinstance(batch, Scenario) or not is_batched(batch):
    raise ValueError("batch: expected a batched Scenario (use kctss_jax.stack)")
  check_planner_config(config)
  b, _, _ = np.shape(batch.free)
  num_agents = np.shape(batch.speed_mps)[1]
  keys = batch_keys(key, b)
  eta = _check_eta(eta, b, num_agents)
  devs = parallel.resolve_devices(devices)
  if tsp_workers is None:
    tsp_workers = default_tsp_workers() if len(devs) == 1 else 1
  elif not isinstance(tsp_workers, int) or tsp_workers < 1:
    raise ValueError(f"tsp_workers: must be an integer >= 1, got {tsp_workers!r}")
  core = functools.partial(plan_core, config=config, tsp_workers=tsp_workers)
  with programs.expect(_call_tag(batch, keys, eta, config, devs, chunk_size,
                                 tsp_workers)):
    return parallel.map_batch(core, (batch, keys, eta), devices=devs,
                              chunk_size=chunk_size, pad_values=PAD_VALUES)


def _call_tag(batch, keys, eta, config, devices, chunk_size, tsp_workers) -> str:
  """What a `plan_batch` call's programs follow from, bar the data: the
  settings, the devices and the inputs' structure, shapes and dtypes (for
  `programs.expect`, which reads ahead the programs of the last such call)."""
  leaves, tree = jax.tree_util.tree_flatten((batch, keys, eta))
  shapes = " ".join(f"{getattr(x, 'dtype', type(x).__name__)}{list(np.shape(x))}"
                    for x in leaves)
  return "\n".join(["plan_batch", repr(config), str(tree), shapes,
                    repr([str(d) for d in devices]), repr(chunk_size),
                    repr(tsp_workers)])


def plan(scenario: Scenario, key: chex.Array,
         config: PlannerConfig = PlannerConfig(), *, eta=None) -> Plan:
  """Plans one scenario; the same as its row in any padded batch.

  Args:
    scenario: an unbatched `Scenario`.
    key: one PRNG key.
    config: planner settings.
    eta: optional (K,) clustering weights replacing the competency.

  Returns:
    An unbatched `Plan` (see `plan_batch` for the fields, without the B axis).
  """
  if not isinstance(scenario, Scenario) or is_batched(scenario):
    raise ValueError("scenario: expected an unbatched Scenario")
  key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
  out = plan_batch(stack([scenario]), key[None],
                   config, eta=None if eta is None else np.asarray(eta)[None])
  return jax.tree_util.tree_map(lambda x: x[0], out)


def trim(plan_: Plan, num_agents: int | None = None) -> dict:
  """A plan as numpy arrays with the padding removed (for comparisons, IO).

  Args:
    plan_: an unbatched `Plan`.
    num_agents: keep only the first agents (drop padded ones).

  Returns:
    Dict of numpy arrays: waypoints (n, 2), assignment (n,), routes (list of
    int arrays per agent), route_length_m, makespan_s, waf, allocated_area_m2.
  """
  mask = np.asarray(plan_.waypoint_mask)
  n = int(mask.sum())
  k = num_agents if num_agents is not None else np.shape(plan_.routes)[0]
  routes = np.asarray(plan_.routes)[:k]
  return dict(
      waypoints=np.asarray(plan_.waypoints)[:n],
      assignment=np.asarray(plan_.assignment)[:n],
      routes=[r[r >= 0] for r in routes],
      route_length_m=np.asarray(plan_.route_length_m)[:k],
      makespan_s=float(plan_.makespan_s), waf=float(plan_.waf),
      allocated_area_m2=np.asarray(plan_.allocated_area_m2)[:k],
      reversed_route=np.asarray(plan_.reversed_route)[:k])
