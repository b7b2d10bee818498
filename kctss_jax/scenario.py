"""The numpy edge: build, validate, pad and stack scenarios; random generators.

Validation happens here, once, before anything is traced: a bad input raises a
`ValueError` that names the field and the bad value. Kernels assume valid input.
"""
from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import numpy as np

from kctss_jax.types import Scenario


def _fail(field: str, message: str):
  raise ValueError(f"{field}: {message}")


def _as_float_array(value, field: str, shape: tuple[int | None, ...]) -> np.ndarray:
  """Converts to a finite float32 array of the given shape (None = any length)."""
  try:
    arr = np.asarray(value)
  except Exception as e:  # pylint: disable=broad-except
    _fail(field, f"cannot be read as an array ({e})")
  if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.floating) or
                               np.issubdtype(arr.dtype, np.integer)):
    _fail(field, f"must be a real-valued array, got dtype {arr.dtype}")
  if arr.ndim != len(shape) or any(
      want is not None and got != want for got, want in zip(arr.shape, shape)):
    want = tuple("n" if s is None else s for s in shape)
    _fail(field, f"must have shape {want}, got {arr.shape}")
  arr = arr.astype(np.float64)
  bad = ~np.isfinite(arr)
  if bad.any():
    index = tuple(int(i) for i in np.argwhere(bad)[0])
    _fail(field, f"must be finite, got {arr[index]} at index {index}")
  return arr


def _as_free_grid(free) -> np.ndarray:
  arr = np.asarray(free)
  if arr.ndim != 2:
    _fail("free", f"must be a 2-D (H, W) array, got shape {arr.shape}")
  if arr.shape[0] < 1 or arr.shape[1] < 1:
    _fail("free", f"must have at least one row and column, got shape {arr.shape}")
  if arr.dtype != bool:
    if not np.issubdtype(arr.dtype, np.integer):
      _fail("free", f"must be bool (or 0/1 integers), got dtype {arr.dtype}")
    values = np.unique(arr)
    if not np.isin(values, (0, 1)).all():
      _fail("free", f"integer grids may hold only 0 and 1, got values {values[:5]}")
    arr = arr.astype(bool)
  if not arr.any():
    _fail("free", "has no free cell")
  return arr


def from_grid(free, agents_xy, speed_mps, fov_m, *, cell_size=1.0,
              prior=None) -> Scenario:
  """Builds and validates one scenario; see `Scenario.from_grid`."""
  free = _as_free_grid(free)
  height, width = free.shape
  cs = _as_float_array(cell_size, "cell_size", ())
  if cs <= 0:
    _fail("cell_size", f"must be > 0, got {float(cs)}")
  xy = _as_float_array(agents_xy, "agents_xy", (None, 2))
  num_agents = xy.shape[0]
  if num_agents == 0:
    _fail("agents_xy", "the team is empty (0 agents)")
  speed = _as_float_array(speed_mps, "speed_mps", (num_agents,))
  fov = _as_float_array(fov_m, "fov_m", (num_agents,))
  for field, arr in (("speed_mps", speed), ("fov_m", fov)):
    if (arr <= 0).any():
      k = int(np.argmax(arr <= 0))
      _fail(field, f"must be > 0, got {arr[k]} for agent {k}")
  cols = np.floor(xy[:, 0] / cs).astype(np.int64)
  rows = np.floor(xy[:, 1] / cs).astype(np.int64)
  for k in range(num_agents):
    if not (0 <= rows[k] < height and 0 <= cols[k] < width):
      _fail("agents_xy", f"agent {k} at {tuple(xy[k])} m is outside the "
            f"{width * float(cs)} x {height * float(cs)} m map")
    if not free[rows[k], cols[k]]:
      _fail("agents_xy", f"agent {k} at {tuple(xy[k])} m is on blocked cell "
            f"(row {rows[k]}, col {cols[k]})")
  if prior is None:
    prior_arr = np.where(free, 0.5, 0.0)
  else:
    prior_arr = _as_float_array(prior, "prior", (height, width))
    bad = (prior_arr < 0) | (prior_arr > 1)
    if bad.any():
      index = tuple(int(i) for i in np.argwhere(bad)[0])
      _fail("prior", f"must lie in [0, 1], got {prior_arr[index]} at {index}")
    prior_arr = np.where(free, prior_arr, 0.0)
  return Scenario(
      free=jnp.asarray(free),
      prior=jnp.asarray(prior_arr, jnp.float32),
      agents_xy=jnp.asarray(xy, jnp.float32),
      speed_mps=jnp.asarray(speed, jnp.float32),
      fov_m=jnp.asarray(fov, jnp.float32),
      agent_mask=jnp.ones((num_agents,), bool),
      cell_size=jnp.asarray(cs, jnp.float32),
  )


def is_batched(scenario: Scenario) -> bool:
  """True when the scenario carries a leading batch axis."""
  return np.ndim(scenario.free) == 3


def pad(scenario: Scenario, height: int, width: int, num_agents: int) -> Scenario:
  """Pads one scenario to (height, width) cells and num_agents agents.

  Padded cells are blocked with prior 0; padded agents are masked, sit on the
  first agent's start and copy its speed and FoV (they never take part).

  Args:
    scenario: an unbatched `Scenario`.
    height: rows after padding, >= the scenario's.
    width: columns after padding, >= the scenario's.
    num_agents: agents after padding, >= the scenario's.

  Returns:
    The padded `Scenario`.
  """
  h, w = np.shape(scenario.free)
  k = np.shape(scenario.speed_mps)[0]
  for field, have, want in (("height", h, height), ("width", w, width),
                            ("num_agents", k, num_agents)):
    if want < have:
      _fail("pad_to", f"{field} {want} is smaller than the scenario's {have}")
  dh, dw, dk = height - h, width - w, num_agents - k
  first = lambda a: jnp.concatenate([a, jnp.repeat(a[:1], dk, axis=0)], axis=0)
  return Scenario(
      free=jnp.pad(scenario.free, ((0, dh), (0, dw))),
      prior=jnp.pad(scenario.prior, ((0, dh), (0, dw))),
      agents_xy=first(scenario.agents_xy),
      speed_mps=first(scenario.speed_mps),
      fov_m=first(scenario.fov_m),
      agent_mask=jnp.concatenate([scenario.agent_mask, jnp.zeros((dk,), bool)]),
      cell_size=scenario.cell_size,
  )


def stack(scenarios: Sequence[Scenario], *,
          pad_to: tuple[int, int, int] | None = None) -> Scenario:
  """Pads scenarios to a common size and stacks them into one batch.

  Args:
    scenarios: unbatched scenarios (from `Scenario.from_grid`).
    pad_to: (height, width, num_agents) to pad to, e.g. a bucket size; by
      default the largest of each over the scenarios.

  Returns:
    A batched `Scenario`, batch axis first on every field.
  """
  scenarios = list(scenarios)
  if not scenarios:
    _fail("scenarios", "is empty: nothing to stack")
  for i, s in enumerate(scenarios):
    if not isinstance(s, Scenario) or is_batched(s):
      _fail("scenarios", f"item {i} is not an unbatched Scenario")
  sizes = np.array([(*np.shape(s.free), np.shape(s.speed_mps)[0])
                    for s in scenarios])
  target = tuple(int(v) for v in sizes.max(axis=0))
  if pad_to is not None:
    if len(pad_to) != 3:
      _fail("pad_to", f"must be (height, width, num_agents), got {pad_to}")
    target = tuple(int(v) for v in pad_to)
  padded = [pad(s, *target) for s in scenarios]
  return Scenario(**{
      name: jnp.stack([getattr(s, name) for s in padded])
      for name in ("free", "prior", "agents_xy", "speed_mps", "fov_m",
                   "agent_mask", "cell_size")
  })


def unstack(batch: Scenario) -> list[Scenario]:
  """Splits a batched scenario into its (still padded) members."""
  n = np.shape(batch.free)[0]
  return [Scenario(**{name: getattr(batch, name)[i] for name in (
      "free", "prior", "agents_xy", "speed_mps", "fov_m", "agent_mask",
      "cell_size")}) for i in range(n)]


def random_scenario(rng: np.random.Generator, *, height: int = 40,
                    width: int = 40, num_agents: int = 4,
                    num_obstacles: int = 4, max_obstacle_frac: float = 0.2,
                    speed_range=(0.5, 2.0), fov_cells_range=(3, 7),
                    cell_size: float = 1.0) -> Scenario:
  """Draws a random heterogeneous scenario with rectangular obstacles.

  Obstacles are axis-aligned rectangles; agents start on distinct free cells
  of the largest 4-connected free region so that every agent can reach every
  waypoint. FoVs are whole odd numbers of cells.

  Args:
    rng: numpy random generator.
    height: rows.
    width: columns.
    num_agents: team size.
    num_obstacles: rectangles to place.
    max_obstacle_frac: largest rectangle side as a share of the map side.
    speed_range: (low, high) speeds in m/s, drawn uniformly.
    fov_cells_range: (low, high) FoV side in cells, inclusive; drawn among
      the odd values of the range.
    cell_size: metres per cell.

  Returns:
    A validated `Scenario`.
  """
  free = np.ones((height, width), bool)
  for _ in range(num_obstacles):
    oh = rng.integers(1, max(2, int(height * max_obstacle_frac)) + 1)
    ow = rng.integers(1, max(2, int(width * max_obstacle_frac)) + 1)
    r0 = rng.integers(0, max(1, height - oh + 1))
    c0 = rng.integers(0, max(1, width - ow + 1))
    free[r0:r0 + oh, c0:c0 + ow] = False
  region = largest_region(free)
  if not region.any():
    region = np.ones_like(free)
    free = region.copy()
  cells = np.argwhere(region)
  pick = cells[rng.choice(len(cells), size=num_agents,
                          replace=len(cells) < num_agents)]
  xy = (pick[:, ::-1] + 0.5) * cell_size
  speed = rng.uniform(*speed_range, size=num_agents)
  odd = np.arange(fov_cells_range[0], fov_cells_range[1] + 1)
  odd = odd[odd % 2 == 1] if (odd % 2 == 1).any() else odd
  fov = rng.choice(odd, size=num_agents) * cell_size
  return from_grid(free, xy, speed, fov, cell_size=cell_size)


def largest_region(free: np.ndarray) -> np.ndarray:
  """The largest 4-connected component of free cells, as a bool mask."""
  labels = -np.ones(free.shape, np.int64)
  best, best_size, label = None, 0, 0
  for start in np.argwhere(free):
    if labels[tuple(start)] >= 0:
      continue
    stack_, size = [tuple(start)], 0
    labels[tuple(start)] = label
    while stack_:
      r, c = stack_.pop()
      size += 1
      for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
        if (0 <= nr < free.shape[0] and 0 <= nc < free.shape[1]
            and free[nr, nc] and labels[nr, nc] < 0):
          labels[nr, nc] = label
          stack_.append((nr, nc))
    if size > best_size:
      best, best_size = label, size
    label += 1
  return labels == best if best is not None else np.zeros_like(free)
