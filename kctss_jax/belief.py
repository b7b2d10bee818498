"""The search map: entropy and the Bayes update of target probabilities.

Each cell holds `m`, the probability that the target is there (0.5 = unknown).
A sensor reading inside a FoV is binary per cell (detection or not) with a
detection probability `p_detect` (target present) and a false-alarm
probability `p_false_alarm` (target absent).
"""
from __future__ import annotations

import chex
import jax.numpy as jnp

_EPS = 1e-12


def entropy(belief: chex.Array) -> chex.Array:
  """Binary entropy per cell, in nats.

  Args:
    belief: (...) target probabilities in [0, 1].

  Returns:
    (...) float32 `-(m log m + (1 - m) log(1 - m))`, 0 where m is 0 or 1.
  """
  m = jnp.clip(belief, 0.0, 1.0)
  plogp = lambda p: jnp.where(p > 0, p * jnp.log(jnp.maximum(p, _EPS)), 0.0)
  return -(plogp(m) + plogp(1.0 - m))


def cell_centres(height: int, width: int, cell_size: chex.Array) -> chex.Array:
  """World coordinates of every cell centre.

  Args:
    height: rows (static).
    width: columns (static).
    cell_size: () metres per cell.

  Returns:
    (H, W, 2) float32 (x, y) in metres.
  """
  cols = (jnp.arange(width, dtype=jnp.float32) + 0.5) * cell_size
  rows = (jnp.arange(height, dtype=jnp.float32) + 0.5) * cell_size
  return jnp.stack(jnp.broadcast_arrays(cols[None, :], rows[:, None]), axis=-1)


def fov_mask(shape: tuple[int, int], xy: chex.Array, fov_m: chex.Array,
             cell_size: chex.Array) -> chex.Array:
  """Cells whose centre lies inside the closed square FoV centred at `xy`.

  Args:
    shape: (H, W) of the grid (static).
    xy: (2,) sensor position (x, y) in metres.
    fov_m: () side of the square FoV in metres.
    cell_size: () metres per cell.

  Returns:
    (H, W) bool.
  """
  centres = cell_centres(shape[0], shape[1], cell_size)
  half = 0.5 * fov_m + 1e-4 * cell_size  # boundary cells count as seen
  return jnp.all(jnp.abs(centres - xy) <= half, axis=-1)


def bayes_update(belief: chex.Array, seen: chex.Array, detected: chex.Array,
                 p_detect: float, p_false_alarm: float) -> chex.Array:
  """Bayes' rule for one binary reading per seen cell.

  Args:
    belief: (H, W) prior target probability.
    seen: (H, W) bool, cells inside the FoV.
    detected: (H, W) bool, the reading (True = detection) where seen.
    p_detect: P(detection | target in cell).
    p_false_alarm: P(detection | target not in cell).

  Returns:
    (H, W) posterior; unchanged outside `seen`.
  """
  like_target = jnp.where(detected, p_detect, 1.0 - p_detect)
  like_empty = jnp.where(detected, p_false_alarm, 1.0 - p_false_alarm)
  num = like_target * belief
  den = num + like_empty * (1.0 - belief)
  posterior = jnp.where(den > 0, num / jnp.maximum(den, _EPS), belief)
  return jnp.where(seen, posterior, belief)
