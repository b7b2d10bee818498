"""Scores of a plan or a mission: WAF, makespan.

WAF (Waypoint Allocation Factor). The paper writes `std(lambda * A_i / eta_i)`
with `eta_i = SR_min / SR_i`. Read literally, `A_i / eta_i` is proportional to
`A_i * SR_i`, which is *not* constant when the area is split in proportion to
ability (`A_i ~ SR_i`), so a perfect split would score badly. We use the
quantity the paper describes in words -- area per unit of competency -- which
is `A_i / SR_i`, proportional to `A_i * eta_i`, and take `lambda` as one over
its mean so the metric has no unit:

    WAF = std_i(A_i * eta_i) / mean_i(A_i * eta_i)     over live agents.

It is 0 exactly when every agent's area is proportional to its sweep rate, and
it is the coefficient of variation of the agents' sweep times `A_i / SR_i`.
"""
from __future__ import annotations

import chex
import jax.numpy as jnp

from kctss_jax.ordered import ordered_sum


def waf(area_m2: chex.Array, eta: chex.Array, agent_mask: chex.Array) -> chex.Array:
  """Waypoint Allocation Factor (see the module docstring).

  Args:
    area_m2: (K,) area allocated to (or swept by) each agent.
    eta: (K,) the paper's coverage competency `SR_min / SR_i`.
    agent_mask: (K,) bool, agents that count.

  Returns:
    () float32, 0 for a single agent or when no area was allocated.
  """
  load = jnp.where(agent_mask, area_m2 * eta, 0.0)
  n = jnp.maximum(jnp.sum(agent_mask), 1)
  mean = ordered_sum(load) / n
  var = ordered_sum(jnp.where(agent_mask, (load - mean) ** 2, 0.0)) / n
  return jnp.where(mean > 0, jnp.sqrt(var) / jnp.maximum(mean, 1e-30), 0.0)


def makespan(route_length_m: chex.Array, speed_mps: chex.Array,
             agent_mask: chex.Array) -> chex.Array:
  """Largest travel time over the live agents.

  Args:
    route_length_m: (K,) route lengths.
    speed_mps: (K,) speeds.
    agent_mask: (K,) bool.

  Returns:
    () float32 seconds.
  """
  return jnp.max(jnp.where(agent_mask, route_length_m / speed_mps, 0.0))
