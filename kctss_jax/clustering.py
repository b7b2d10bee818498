"""Heterogeneous clustering (the paper's Algorithm 3) as a fixed-shape kernel.

K-means seeded at the robots, where the distance from a waypoint to agent j's
centroid is weighted by the agent's coverage competency
`eta_j = SR_min / SR_j` (`SR_j = speed_j * fov_j`): a faster or wider-seeing
agent has a smaller weight, so it wins more waypoints. A waypoint can only go
to a live agent that can reach it. An agent left with fewer than `min_points`
waypoints gets a fresh centroid (the paper's rule for robots that start close
together): the waypoint that is worst served by the current clustering among
those the agent can reach.

Centroids are means of cell indices computed with integer sums, so the result
does not depend on how much padding the waypoint list carries.
"""
from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from kctss_jax.ordered import ordered_sum


def competency(speed_mps: chex.Array, fov_m: chex.Array,
               agent_mask: chex.Array) -> chex.Array:
  """The paper's coverage competency `eta_j = SR_min / SR_j`.

  Args:
    speed_mps: (K,) speeds.
    fov_m: (K,) FoV sides.
    agent_mask: (K,) bool, live agents.

  Returns:
    (K,) float32 in (0, 1]; 1 for padded agents.
  """
  rate = speed_mps * fov_m
  rate_min = jnp.min(jnp.where(agent_mask, rate, jnp.inf))
  return jnp.where(agent_mask, rate_min / rate, 1.0)


@chex.dataclass
class Clustering:
  """The partition of the waypoints among the agents (one scenario)."""
  assignment: chex.Array  # (Wp,) int32 agent per waypoint, -1 for padding
  centroids: chex.Array   # (K, 2) float32 final centroids, in cells (row, col)
  iterations: chex.Array  # () int32 k-means iterations run
  cost: chex.Array        # () float32 final weighted cost, in cells


def _assign(rc_f, reach, eta, centroids):
  """Nearest weighted centroid among the agents that reach each waypoint.

  Ties go to the lowest agent index (as `argmin`). The index is found with
  two plain reductions (the minimum, then the lowest index attaining it):
  XLA's CPU `argmin` over a short axis ran about 8x slower.
  """
  diff = rc_f[:, None, :] - centroids[None, :, :]
  d = jnp.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)
  weighted = jnp.where(reach, eta[None, :] * d, jnp.inf)
  best = jnp.min(weighted, axis=1)
  num_agents = weighted.shape[1]
  agents = jnp.arange(num_agents, dtype=jnp.int32)
  assignment = jnp.min(jnp.where(weighted == best[:, None], agents, num_agents),
                       axis=1)
  # A row with no reachable agent (all inf) matches every column.
  return jnp.minimum(assignment, num_agents - 1).astype(jnp.int32), best


def _means(rc, wp_mask, assignment, centroids, num_agents):
  """Exact (integer-sum) mean cell of each cluster; empty clusters keep theirs."""
  one_hot = (assignment[:, None] == jnp.arange(num_agents)[None, :]) & wp_mask[:, None]
  counts = jnp.sum(one_hot, axis=0, dtype=jnp.int32)
  sums = jnp.einsum("wk,wd->kd", one_hot.astype(jnp.int32), rc,
                    preferred_element_type=jnp.int32)
  means = sums.astype(jnp.float32) / jnp.maximum(counts, 1)[:, None].astype(jnp.float32)
  return jnp.where(counts[:, None] > 0, means, centroids), counts


def _reseed(rc_f, wp_mask, reach, agent_mask, counts, best, centroids, min_points):
  """Fresh centroids for live agents holding fewer than `min_points` waypoints.

  Agents are handled in index order; each takes the reachable waypoint with the
  largest current weighted distance that no earlier agent took. The loop runs
  once per starving agent (usually none), not once per agent: under `vmap` it
  runs as long as the batch's most starving scenario needs.
  """
  num_agents = centroids.shape[0]
  enough = jnp.sum(wp_mask) >= min_points * jnp.sum(agent_mask)
  starving = agent_mask & (counts < min_points) & enough
  agents = jnp.arange(num_agents)

  def body(carry):
    centroids, taken, pending = carry
    k = jnp.argmax(pending)  # the first agent still waiting for a centroid
    score = jnp.where(reach[:, k] & wp_mask & ~taken, best, -jnp.inf)
    pick = jnp.argmax(score)
    ok = jnp.isfinite(score[pick])
    centroids = jnp.where((agents == k)[:, None] & ok, rc_f[pick][None, :], centroids)
    taken = taken.at[pick].set(taken[pick] | ok)
    return centroids, taken, pending & (agents != k)

  centroids, _, _ = jax.lax.while_loop(
      lambda carry: jnp.any(carry[2]), body,
      (centroids, jnp.zeros(wp_mask.shape, bool), starving))
  return centroids


def cluster(rc: chex.Array, wp_mask: chex.Array, reach: chex.Array,
            start_rc: chex.Array, agent_mask: chex.Array, eta: chex.Array, *,
            max_iters: int, tol: float, min_points: int) -> Clustering:
  """Competency-weighted k-means seeded at the robots.

  Args:
    rc: (Wp, 2) int32 waypoint cells (row, col).
    wp_mask: (Wp,) bool.
    reach: (Wp, K) bool, agent k can reach waypoint w; every valid waypoint
      must be reachable by at least one live agent.
    start_rc: (K, 2) float32 agent start positions in cell units (row, col).
    agent_mask: (K,) bool, live agents.
    eta: (K,) float32 distance weights (the competency; ones for the
      paper's "without coverage competency" baseline).
    max_iters: the paper's MAXLOOP (static).
    tol: stop when the weighted cost changes by less than this (cells).
    min_points: waypoints below which an agent gets a fresh centroid.

  Returns:
    A `Clustering`.
  """
  num_agents = start_rc.shape[0]
  rc_f = rc.astype(jnp.float32)
  reach = reach & agent_mask[None, :] & wp_mask[:, None]
  # Padding rows reach agent 0 so that argmin stays well defined.
  reach = reach | (~wp_mask[:, None] & (jnp.arange(num_agents) == 0)[None, :])

  def cost_of(best):
    return ordered_sum(jnp.where(wp_mask, best, 0.0))

  def step(state):
    centroids, _, prev_cost, it, _ = state
    assignment, best = _assign(rc_f, reach, eta, centroids)
    means, counts = _means(rc, wp_mask, assignment, centroids, num_agents)
    means = _reseed(rc_f, wp_mask, reach, agent_mask, counts, best, means,
                    min_points)
    cost = cost_of(best)
    done = jnp.abs(cost - prev_cost) < tol
    return means, assignment, cost, it + 1, done

  def running(state):
    *_, it, done = state
    return (it < max_iters) & ~done

  init_assign, init_best = _assign(rc_f, reach, eta, start_rc)
  init = (start_rc, init_assign, jnp.float32(jnp.inf), jnp.int32(0), jnp.bool_(False))
  centroids, _, _, iterations, _ = jax.lax.while_loop(running, step, init)
  assignment, best = _assign(rc_f, reach, eta, centroids)
  del init_best
  return Clustering(assignment=jnp.where(wp_mask, assignment, -1),
                    centroids=centroids, iterations=iterations,
                    cost=cost_of(best))
