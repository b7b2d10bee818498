"""Stage 3 of the planner: one TSP per agent's cluster, the batch at once.

`route` gathers every live agent's cluster (its start, then its waypoints),
groups the clusters of the whole batch into node buckets (powers of two, at
least 16), and solves each bucket in chunks: travel matrices
(`geodesic.travel_matrix`), then `tsp.solve`. Chunks of a bucket have the
chunk's shapes only, so each bucket compiles once for every batch size.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
from jax import lax
import numpy as np

from kctss_jax import buckets
from kctss_jax import geodesic
from kctss_jax import programs
from kctss_jax import tsp
from kctss_jax.ordered import ordered_sum
from kctss_jax.types import PlannerConfig

# Cluster sizes (nodes, start included) are padded up to a power of two, at
# least 16. Each bucket compiles its own TSP program (about 8-10 s each on a
# 2-core CPU); steps of 1.5x instead of 2x ran 12-17% faster on 64 scenarios
# x 50 agents x 200x200 but compiled twice as many programs (10 against 5),
# about 70 s more. The search effort follows each cluster's own size
# (`TSPConfig.steps_per_node`), so padding costs only the wider arrays.
_MIN_NODE_BUCKET = 16


def _node_bucket(n: int) -> int:
  """Smallest node bucket >= n: a power of two, at least `_MIN_NODE_BUCKET`."""
  return buckets.pow2_at_least(n, _MIN_NODE_BUCKET)


def _cluster_nodes(alloc, b: chex.Array, agent: chex.Array,
                   start_xy: chex.Array, num_nodes: int):
  """Nodes of one agent's TSP: its start, then its waypoints in index order.

  `alloc` is the whole batch's allocation; only the cluster's own entries are
  gathered (a per-cluster copy of the scenario's tables would cost more than
  the small TSPs themselves).

  Args:
    alloc: batched `stages.Allocation` (B, ...).
    b: () int32 scenario index.
    agent: () int32 agent index.
    start_xy: (2,) the agent's start.
    num_nodes: static node count N (start included).

  Returns:
    idx (N - 1,) waypoint indices (0 where padding), points (N, 2),
    node_mask (N,), start_dist (N,) geodesic from the start.
  """
  capacity = alloc.mask.shape[1]
  j = jnp.arange(num_nodes - 1)
  valid = j < alloc.sizes[b, agent]
  pos = jnp.clip(alloc.offset[b, agent] + j, 0, capacity - 1)
  idx = jnp.where(valid, alloc.order[b, pos], 0)
  points = jnp.concatenate([start_xy[None], alloc.xy[b, idx]], axis=0)
  start_dist = jnp.concatenate(
      [jnp.zeros((1,)), jnp.where(valid, alloc.start_dist[b, agent, idx], 0.0)])
  node_mask = jnp.concatenate([jnp.ones((1,), bool), valid])
  return idx, points, node_mask, start_dist


def _route_lengths(dist, tour, node_mask):
  """Open-path length of the tour and of its reverse traversal from node 0."""
  n_valid = jnp.sum(node_mask)
  pos = jnp.arange(tour.shape[0])
  safe = jnp.where(tour >= 0, tour, 0)
  nxt = jnp.roll(safe, -1)
  hop = jnp.where(pos + 1 < n_valid, dist[safe, nxt], 0.0)
  forward = ordered_sum(hop)
  first = safe[1]
  last = safe[jnp.maximum(n_valid - 1, 0)]
  has = n_valid > 1
  reverse = forward - dist[0, first] + dist[0, last]
  return jnp.where(has, forward, 0.0), jnp.where(has, reverse, 0.0)


@chex.dataclass
class _ClusterInputs:
  """What the travel matrices of a chunk of clusters read, gathered per cluster."""
  idx: chex.Array         # (C, N - 1) int32 waypoint indices (0 where padding)
  points: chex.Array      # (C, N, 2) float32 start then waypoints, metres
  node_mask: chex.Array   # (C, N) bool
  start_dist: chex.Array  # (C, N) float32 geodesic from the start
  free: chex.Array        # (C, H, W) bool
  cell_size: chex.Array   # (C,) float32
  los_tables: chex.Array  # (C, 2, n + 1, n) int32
  key: chex.Array         # (C,) PRNG keys, fold_in(scenario key, agent)


@functools.partial(programs.stored_jit, static_argnames="num_nodes")
def _stage_gather(batch, alloc, pairs, keys, num_nodes):
  """Per-cluster inputs of the clusters `pairs` (C, 2) = (scenario, agent).

  The only part of the TSP stage that reads the batch (so the only one that
  compiles per batch size; it is a gather). Padding pairs are (-1, -1).
  """

  def one_cluster(pair):
    b = jnp.maximum(pair[0], 0)
    agent = jnp.maximum(pair[1], 0)
    idx, points, node_mask, start_dist = _cluster_nodes(
        alloc, b, agent, batch.agents_xy[b, agent], num_nodes)
    node_mask = (node_mask & (pair[1] >= 0)).at[0].set(True)
    return _ClusterInputs(
        idx=idx, points=points, node_mask=node_mask, start_dist=start_dist,
        free=batch.free[b], cell_size=batch.cell_size[b],
        los_tables=alloc.los_tables[b], key=jax.random.fold_in(keys[b], agent))

  return jax.vmap(one_cluster)(pairs)


@functools.partial(programs.stored_jit, static_argnames="max_los_cells")
def _stage_travel(inputs: _ClusterInputs, max_los_cells: int):
  """Travel matrices (C, N, N) of a chunk of clusters (any batch size)."""

  def one(c):
    # With the tables given, the map itself only lends its shape.
    return geodesic.travel_matrix(c.points, c.node_mask, c.start_dist, c.free,
                                  c.cell_size, max_los_cells,
                                  los_tables=c.los_tables)

  num_nodes = inputs.node_mask.shape[1]
  if num_nodes < 64:
    return jax.vmap(one)(inputs)
  # Large matrices (all-pairs shortest paths cost N^3) go one cluster at a
  # time, so padding clusters of a short chunk are skipped, not computed.
  blank = jnp.zeros((num_nodes, num_nodes), jnp.float32)
  return lax.map(lambda c: lax.cond(jnp.sum(c.node_mask) > 1, one,
                                    lambda _: blank, c), inputs)


@functools.partial(programs.stored_jit, static_argnames=("config",))
def _stage_tsp(idx, node_mask, dist, cluster_keys, config):
  """TSPs of one chunk of clusters, independent of the batch they came from.

  Its shapes are the chunk's only, so each node bucket compiles once for
  every batch size (a re-plan of a few scenarios reuses the program).

  Returns the routes (C, N - 1) as waypoint indices with -1 padding, and the
  forward and reverse open-path lengths (C,).
  """
  num_nodes = dist.shape[1]
  tours, _ = tsp.solve(dist, node_mask, cluster_keys, _tsp_config(num_nodes, config))
  fwd, rev = jax.vmap(_route_lengths)(dist, tours, node_mask)
  # Tour node j >= 1 is the cluster's waypoint idx[j - 1].
  node_to_wp = jnp.concatenate([jnp.full((idx.shape[0], 1), -1, idx.dtype), idx], axis=1)
  route = jnp.take_along_axis(node_to_wp, jnp.maximum(tours, 0), axis=1)
  route = jnp.where(tours > 0, route, -1)[:, 1:]
  return route, fwd, rev


def _tsp_config(num_nodes: int, config: PlannerConfig) -> tsp.TSPConfig:
  tsp_config = config.tsp or tsp.config_for(num_nodes, config.tsp_objective)
  return dataclasses.replace(tsp_config, objective=config.tsp_objective)


def _solve_bucket(batch, alloc, keys, pairs, num_nodes, config,
                  full_chunks: bool = False):
  """All clusters `pairs` (P, 2) of one node bucket, in chunks (each padded
  to the solver's chunk rows with ``full_chunks``, see `route`)."""
  size = _tsp_config(num_nodes, config).chunk
  out = []
  for start, stop in _chunks(len(pairs), size):
    rows = size if full_chunks else _chunk_size(stop - start, size)
    chunk = np.full((rows, 2), -1, np.int32)
    chunk[:stop - start] = pairs[start:stop]
    inputs = _stage_gather(batch, alloc, jax.device_put(chunk), keys, num_nodes)
    dist = _stage_travel(inputs, config.max_los_cells)
    out.append(_stage_tsp(inputs.idx, inputs.node_mask, dist, inputs.key, config))
  # Chunks are dispatched asynchronously; read them back once all are queued.
  # Returns routes (P, num_nodes - 1), forward and reverse lengths (P,).
  return tuple(np.concatenate([np.asarray(res[i]) for res in out])[:len(pairs)]
               for i in range(3))


def route(batch, alloc, keys, sizes, live, config, workers: int = 1,
          full_chunks: bool = False):
  """Routes and open-path lengths of every live agent's cluster.

  Buckets run on worker threads, largest first: XLA compiles and runs one
  bucket while another is being compiled, and the small vectorised programs
  of different node_buckets share the cores. Each cluster's result depends only on
  its own inputs and key, so the schedule never changes a route.
  With ``full_chunks`` every chunk of a node bucket is padded to the
  solver's whole chunk (`TSPConfig.chunk` rows), not a short last chunk to
  a power of two: the TSP programs then have one shape per node bucket
  whatever the number of clusters, so the calls of a mission study (a
  first plan, then re-plans of a few scenarios) compile each bucket once.
  Padding clusters are blank (pairs (-1, -1)): the routes are the same.

  Args:
    batch: the batched `Scenario`.
    alloc: its `stages.Allocation`.
    keys: (B,) PRNG keys, one per scenario.
    sizes: (B, K) numpy waypoints per agent (`alloc.sizes`).
    live: (B, K) numpy bool, the agents to route.
    config: planner settings.
    workers: threads running node buckets side by side (1: in turn).
    full_chunks: pad every chunk to the solver's chunk rows.

  Returns:
    routes (B, K, R) int32 with -1 padding, forward and reverse open-path
    lengths (B, K) float32.
  """
  b, num_agents = sizes.shape
  node_buckets = np.where(live, np.vectorize(_node_bucket)(sizes + 1), 0)
  route_len = max(int(node_buckets.max()) - 1, 1)
  routes = np.full((b, num_agents, route_len), -1, np.int32)
  fwd = np.zeros((b, num_agents), np.float32)
  rev = np.zeros((b, num_agents), np.float32)
  jobs = []
  for num_nodes in sorted(set(node_buckets[live].tolist()), reverse=True):
    pairs = np.argwhere((node_buckets == num_nodes) & live).astype(np.int32)  # (P, 2)
    # Largest clusters first: a chunk's search runs as long as its largest
    # instance, so chunks of similar sizes idle least.
    pairs = pairs[np.argsort(-sizes[pairs[:, 0], pairs[:, 1]], kind="stable")]
    jobs.append((num_nodes, pairs))
  workers = min(len(jobs), workers)
  run = lambda job: _solve_bucket(batch, alloc, keys, job[1], job[0], config,
                                  full_chunks)
  if workers > 1:
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
      results = list(pool.map(run, jobs))
  else:
    results = [run(job) for job in jobs]
  for (num_nodes, pairs), (r, f, v) in zip(jobs, results):
    bi, ki = pairs[:, 0], pairs[:, 1]
    routes[bi, ki, :num_nodes - 1] = r
    fwd[bi, ki] = f
    rev[bi, ki] = v
  return routes, fwd, rev


def _chunk_size(num: int, size: int) -> int:
  """Padded size of a chunk of `num` <= `size` clusters: `size`, or for a short
  last chunk the next power of two (at least 4), so a re-plan of a few
  scenarios does not pay for a whole chunk of padding while the sizes that
  compile stay few (4, 8, ..., size)."""
  return min(size, buckets.pow2_at_least(num, 4))


def _chunks(num: int, size: int):
  """Yields (start, stop) chunks of `size` covering range(num).

  Clusters of one node bucket go through the TSP stage in chunks of the
  solver's own chunk size, the last one padded to `_chunk_size`, so each bucket
  compiles a few programs whatever the number of clusters, and padding wastes
  less than half of the last chunk.
  """
  for start in range(0, num, size):
    yield start, min(start + size, num)


__all__ = ["route"]
