"""Stage 3 of the planner with ``routing="minmax"``: the team's waypoints split
and ordered by the min-max routing core (`kctss_jax.routing`).

`travel` builds one geodesic travel matrix per scenario over the nodes the
core uses (every agent's start, then every waypoint slot):

* start -> waypoint: the grid geodesic of the coverage stage
  (`stages.Allocation.start_dist`, around blocked cells);
* waypoint -> waypoint: `geodesic.neighbour_travel_matrix`: the straight
  segment where a waypoint sees one of its `TRAVEL_NEIGHBOURS` nearest, the
  path through a landmark (the grid geodesics of `TRAVEL_PIVOTS` waypoints
  and of every start) where that is shorter, and paths that begin with a
  straight neighbour hop. ``method="all_pairs"`` is the former matrix:
  `geodesic.travel_matrix` with every pair tested for sight (W^2 / 2
  segments), closed through `ALL_PAIRS_PIVOTS` pivots and the starts.

Every entry is the length of a real obstacle-free path. `solve` runs the
core on it; `reassign` rebuilds the allocation (sizes, groups, areas) from
the core's split; `lengths` gives the forward and reverse open-path lengths
that path selection compares.
"""
from __future__ import annotations

import functools
import os

import chex
import jax
import jax.numpy as jnp

from kctss_jax import geodesic
from kctss_jax import parallel
from kctss_jax import programs
from kctss_jax import routing
from kctss_jax import waypoints
from kctss_jax.ordered import ordered_sum

# A waypoint that an agent cannot reach at all (another connected component)
# is priced at this length, so the core's moves take it off that agent.
UNREACHABLE_M = 1.0e7

# Travel between waypoints (`geodesic.neighbour_travel_matrix`): each
# waypoint tests line of sight to its TRAVEL_NEIGHBOURS nearest waypoints
# (the core's moves insert a point next to one of its 10 nearest nodes), the
# far pairs are joined through the grid geodesics of TRAVEL_PIVOTS waypoints
# and of every agent's start. TRAVEL_RELAX_ROUNDS rounds of paths through a
# straight neighbour edge would shorten the near pairs that a wall hides; on
# the bench_minmax cases they changed the makespan by under 1% for up to a
# third of the travel time, so none are run.
TRAVEL_NEIGHBOURS = 24
TRAVEL_PIVOTS = 32
TRAVEL_RELAX_ROUNDS = 0

# Scenarios whose travel is built side by side (vmapped): as many as keep
# one (V, V) matrix per scenario under this many entries in all; the rest
# of the batch follows in further such chunks, one call of the same
# program each, written in place into the batch's matrix. On bench_plan's
# 16 scenarios (V = 1842) calls of 4 scenarios took 0.47x the time of one
# `lax.map(batch_size=4)` over the batch, and calls of one scenario (this
# limit) 0.82-0.87x that of calls of 4 (1.59-1.70 s against 1.94-1.95 s),
# with the same matrices and a quarter of the temporaries.
TRAVEL_CHUNK_ENTRIES = 1 << 22

# The planner runs the stage (travel, core, lengths) on chunks of scenarios
# whose travel matrices hold at most this many entries in all (256 MiB of
# float32; the core holds a few such arrays at once), so its memory follows
# the chunk, not the batch.
STAGE_CHUNK_ENTRIES = 1 << 26

# Chunks of the stage run side by side in this many threads (at most the
# CPUs), each chunk 1 / STAGE_THREADS of the size above, so the chunks in
# flight hold what one chunk held. The core's rounds wait on the host
# between programs and its kicks run as loops of small steps: on 2 cores
# (warm, medians of 3, two runs each, alternating) bench_sequential's two
# groups took 0.441 / 0.437 s against 0.509 / 0.488 s (53 x 53 maps, 25
# agents) and 1.49 / 1.75 s against 2.04 / 1.89 s (99 x 99, 24 agents);
# the `kctss` batch 0.445 / 0.355 s against 0.434 / 0.456 s.
# Batches of fewer than STAGE_THREADS_FROM scenarios run their chunks one
# after another: their chunks would be small and each chunk's routes meet
# their own rungs of the route ordering, more programs to compile for
# little to overlap (with every batch of two or more split, the test
# suite, small batches nearly all, took 619 s against 393 s with this
# threshold on 2 cores).
STAGE_THREADS = 2
STAGE_THREADS_FROM = 8

# `travel(method="all_pairs")`, the former construction: line of sight for
# every waypoint pair, closed through this many pivots.
ALL_PAIRS_PIVOTS = 128

METHODS = ("neighbours", "all_pairs")

# The method `travel` uses when none is named (the planner names none).
TRAVEL_METHOD = "neighbours"


def _waypoint_travel_all_pairs(scenario, alloc, max_los_cells: int):
  """(Wp, Wp) waypoint travel: every pair tested, then start detours."""
  k = scenario.speed_mps.shape[0]
  first = jnp.argmax(scenario.agent_mask)
  start_dist = alloc.start_dist                                   # (K, Wp)
  node_xy = jnp.concatenate([scenario.agents_xy[first][None], alloc.xy])
  node_mask = jnp.concatenate([jnp.ones((1,), bool), alloc.mask])
  node_start = jnp.concatenate([jnp.zeros((1,)), start_dist[first]])
  ww = geodesic.travel_matrix(node_xy, node_mask,
                              jnp.where(node_mask, node_start, 0.0),
                              scenario.free, scenario.cell_size,
                              max_los_cells, los_tables=alloc.los_tables,
                              pivots=ALL_PAIRS_PIVOTS)[1:, 1:]
  valid_w = alloc.mask[:, None] & alloc.mask[None, :]
  ww = jnp.where(valid_w, ww, jnp.inf)
  # Detours through the other starts (a path start -> i and start -> j).
  sd = jnp.where(scenario.agent_mask[:, None], start_dist, jnp.inf)
  ww = jax.lax.fori_loop(
      0, k, lambda a, m: jnp.minimum(m, sd[a][:, None] + sd[a][None, :]), ww)
  return jnp.where(jnp.eye(ww.shape[0], dtype=bool), 0.0, ww)


def _waypoint_travel_neighbours(scenario, alloc, max_los_cells: int):
  """(Wp, Wp) waypoint travel from near neighbours and landmarks."""
  sd = jnp.where(scenario.agent_mask[:, None], alloc.start_dist, jnp.inf)
  ww = geodesic.neighbour_travel_matrix(
      alloc.xy, alloc.mask, scenario.free, scenario.cell_size, max_los_cells,
      TRAVEL_NEIGHBOURS, TRAVEL_PIVOTS, landmark_dist=sd,
      los_tables=alloc.los_tables, relax_rounds=TRAVEL_RELAX_ROUNDS)
  valid_w = alloc.mask[:, None] & alloc.mask[None, :]
  return jnp.where(valid_w, ww, jnp.inf)


def _travel_one(scenario, alloc, max_los_cells: int,
                method: str) -> chex.Array:
  """(K + Wp, K + Wp) float32 geodesic metres, starts first; masked rows 0."""
  k = scenario.speed_mps.shape[0]
  if method == "all_pairs":
    ww = _waypoint_travel_all_pairs(scenario, alloc, max_los_cells)
  else:
    ww = _waypoint_travel_neighbours(scenario, alloc, max_los_cells)
  sd = jnp.where(scenario.agent_mask[:, None], alloc.start_dist, jnp.inf)
  sw = jnp.minimum(sd, UNREACHABLE_M)
  ww = jnp.minimum(ww, UNREACHABLE_M)
  top = jnp.concatenate([jnp.zeros((k, k)), sw], axis=1)
  bottom = jnp.concatenate([sw.T, ww], axis=1)
  dist = jnp.concatenate([top, bottom], axis=0).astype(jnp.float32)
  nodes = jnp.concatenate([scenario.agent_mask, alloc.mask])
  return jnp.where(nodes[:, None] & nodes[None, :], dist, 0.0)


def travel(batch, alloc, max_los_cells: int,
           method: str | None = None) -> chex.Array:
  """(B, K + Wp, K + Wp) geodesic travel between starts and waypoints.

  Scenarios in chunks of up to `TRAVEL_CHUNK_ENTRIES` matrix entries,
  vmapped within a chunk, one call per chunk; "all_pairs" one scenario at
  a time (`lax.map`), its W^2 / 2 line-of-sight tests being the largest
  arrays of the stage.

  Args:
    batch: batched `Scenario`.
    alloc: its batched `stages.Allocation`.
    max_los_cells: longest waypoint-to-waypoint segment tested for sight.
    method: "neighbours" (line of sight to the nearest waypoints, landmark
      geodesics for the rest) or "all_pairs" (every pair tested, closed
      through `ALL_PAIRS_PIVOTS` pivots; W^2 segment tests); None:
      `TRAVEL_METHOD`.

  Returns:
    (B, V, V) float32 metres, V = K + Wp, starts first; 0 on masked rows,
    columns and start-to-start entries.
  """
  method = TRAVEL_METHOD if method is None else method
  if method not in METHODS:
    raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
  b = alloc.mask.shape[0]
  v = batch.speed_mps.shape[1] + alloc.mask.shape[1]
  chunk = max(1, min(b, TRAVEL_CHUNK_ENTRIES // (v * v)))
  if method == "all_pairs" or chunk >= b:
    return _travel(batch, alloc, max_los_cells, method)
  # Each chunk goes into the batch's matrix in place (its buffer donated),
  # so the chunks are never held beside a concatenation of them; the last
  # chunk ends at the batch's end (rows it shares with the one before are
  # built twice, alike).
  out = None
  for lo in range(0, b, chunk):
    lo = min(lo, b - chunk)
    piece = _travel(*parallel.take_rows((batch, alloc), lo, lo + chunk),
                    max_los_cells, method)
    out = _first_rows(piece, b) if out is None else _put_rows(out, piece, lo)
  return out


@functools.partial(jax.jit, static_argnames=("rows",))
def _first_rows(piece, rows: int):
  """(rows, ...) zeros with ``piece`` (C, ...) in its first C rows."""
  out = jnp.zeros((rows,) + piece.shape[1:], piece.dtype)
  return jax.lax.dynamic_update_slice_in_dim(out, piece, 0, axis=0)


@functools.partial(jax.jit, donate_argnums=0)
def _put_rows(out, piece, lo):
  """``out`` with ``piece`` (C, ...) in rows lo .. lo + C - 1, in place."""
  return jax.lax.dynamic_update_slice_in_dim(out, piece, lo, axis=0)


@functools.partial(programs.stored_jit, static_argnames=("max_los_cells", "method"))
def _travel(batch, alloc, max_los_cells: int, method: str) -> chex.Array:
  """(B, V, V) travel of every scenario: vmapped ("neighbours") or one at a
  time ("all_pairs")."""
  one = lambda a: _travel_one(a[0], a[1], max_los_cells, method)
  if method == "all_pairs":
    return jax.lax.map(one, (batch, alloc), batch_size=1)
  return jax.vmap(one)((batch, alloc))


def stage_threads(batch: int) -> int:
  """Threads running the chunks of a batch of ``batch`` scenarios.

  `STAGE_THREADS`, at most the CPUs; 1 below `STAGE_THREADS_FROM` scenarios.
  """
  if batch < STAGE_THREADS_FROM:
    return 1
  return max(1, min(STAGE_THREADS, os.cpu_count() or 1))


def chunk_size(batch: int, nodes: int, threads: int = 1) -> int:
  """Scenarios per chunk of the stage: (B, V) -> at most B, at least 1.

  With ``threads`` chunks in flight, each is 1 / ``threads`` of the chunk
  of `STAGE_CHUNK_ENTRIES` (rounded up).
  """
  size = max(1, min(batch, STAGE_CHUNK_ENTRIES // (nodes * nodes)))
  return -(-size // max(1, threads))


def routing_config(objective: str) -> routing.RoutingConfig:
  """The core's settings for the planner's waypoints.

  The same for every waypoint capacity: the core sizes its route ordering
  from the routes themselves, so a scenario and its row in a padded batch
  route the same way. Moves priced by the pair of routes they change and
  ruins of 10 points (`routing.solve`'s defaults price by the whole team
  with ruins of 25): on the `kctss` batch the team's pricing ended plans
  about 6% later (makespan 111.5 s against 105.2 s). A fixed number of
  perturbations per round and no GA finish: the plans the studies report.
  """
  return routing.RoutingConfig(objective=objective, team_moves=False,
                               ruin_size=10, candidates=16, neighbours=10,
                               kick_work=0, ga_finish=0)


def solve(batch, alloc, dist, keys, config: routing.RoutingConfig):
  """The core's routes over every scenario's waypoints.

  Args:
    batch: batched `Scenario`.
    alloc: its `stages.Allocation`.
    dist: (B, K + Wp, K + Wp) from `travel` (equal to its transpose and 0
      on masked rows and columns, as the core is promised).
    keys: (B,) PRNG keys, one per scenario.
    config: `routing.RoutingConfig`.

  Returns:
    (routes, start): two batched `routing.Routes` (the result and the start
    it improved).
  """
  # `travel` is symmetric bit for bit (every entry is a sum of the same two
  # terms either way round, or the min of such) and 0 on masked rows.
  return routing.solve_arrays(
      alloc.xy, batch.agents_xy, batch.speed_mps, keys, alloc.mask,
      batch.agent_mask, dist, config, travel_ready=True)


def _reassign_one(scenario, cov, alloc, assignment):
  num_agents = scenario.speed_mps.shape[0]
  mask = alloc.mask
  area_w = waypoints.allocated_area(cov.wp.is_waypoint, cov.wp.covered,
                                    cov.wp.radius, alloc.rc, mask,
                                    scenario.cell_size)
  owner = jnp.where(mask & (assignment >= 0), assignment, num_agents)
  area = jax.ops.segment_sum(area_w, owner, num_segments=num_agents + 1)[:-1]
  sizes = jax.ops.segment_sum(mask.astype(jnp.int32), owner,
                              num_segments=num_agents + 1)[:-1]
  order = jnp.argsort(owner, stable=True).astype(jnp.int32)
  offset = (jnp.cumsum(sizes) - sizes).astype(jnp.int32)
  return alloc.replace(assignment=jnp.where(mask, assignment, -1),
                       sizes=sizes.astype(jnp.int32), order=order,
                       offset=offset, area_m2=area)


@programs.stored_jit
def reassign(batch, cov, alloc, assignment):
  """The allocation with the core's split: sizes, groups and areas.

  Args:
    batch: batched `Scenario`.
    cov: its `stages.Coverage`.
    alloc: its `stages.Allocation` (the clustering's).
    assignment: (B, Wp) int32 agent per waypoint, -1 for padding.

  Returns:
    The `stages.Allocation` of that split (areas from the unit waypoints).
  """
  return jax.vmap(_reassign_one)(batch, cov, alloc, assignment)


def _lengths_one(dist, routes, agent_mask):
  """Forward and reverse open-path lengths (K,) of routes (K, R)."""
  k = routes.shape[0]
  nodes = jnp.concatenate([jnp.arange(k)[:, None], k + routes], axis=1)
  on = jnp.concatenate([jnp.ones((k, 1), bool), routes >= 0], axis=1)
  safe = jnp.where(on, nodes, 0)
  hop = jnp.where(on[:, 1:], dist[safe[:, :-1], safe[:, 1:]], 0.0)
  fwd = ordered_sum(hop, axis=1)
  count = jnp.sum(routes >= 0, axis=1)
  first = safe[:, 1]
  last = safe[jnp.arange(k), count]
  starts = jnp.arange(k)
  rev = fwd - dist[starts, first] + dist[starts, last]
  has = (count > 0) & agent_mask
  return jnp.where(has, fwd, 0.0), jnp.where(has, rev, 0.0)


@programs.stored_jit
def lengths(dist, routes, agent_mask):
  """(B, K) forward and reverse open-path lengths of the core's routes.

  Args:
    dist: (B, V, V) from `travel`.
    routes: (B, K, R) int32 waypoint indices, -1 padded.
    agent_mask: (B, K) bool.

  Returns:
    fwd, rev: (B, K) float32 metres from each start.
  """
  return jax.vmap(_lengths_one)(dist, routes, agent_mask)


__all__ = ["UNREACHABLE_M", "chunk_size", "lengths", "reassign",
           "routing_config", "solve", "stage_threads", "travel"]
