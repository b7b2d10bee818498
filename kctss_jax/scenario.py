"""The numpy edge: build, validate, pad and stack scenarios; random generators.

Validation happens here, once, before anything is traced: a bad input raises a
`ValueError` that names the field and the bad value. Kernels assume valid input.
"""
from __future__ import annotations

from typing import Sequence

import jax
import numpy as np

from kctss_jax.errors import fail
from kctss_jax.types import Scenario


def from_grid(free, agents_xy, speed_mps, fov_m, *, cell_size=1.0,
              prior=None) -> Scenario:
  """Builds and validates one scenario; see `Scenario.from_grid`."""
  return Scenario.from_grid(free, agents_xy, speed_mps, fov_m,
                            cell_size=cell_size, prior=prior)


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
  return Scenario(**{name: jax.device_put(v) for name, v in
                      _pad_arrays(scenario, height, width, num_agents).items()})


def _pad_arrays(scenario: Scenario, height: int, width: int,
                num_agents: int) -> dict:
  """`pad`'s fields as numpy arrays: copies on the host, where a device-side
  pad or concatenate would compile a small program per shape."""
  h, w = np.shape(scenario.free)
  k = np.shape(scenario.speed_mps)[0]
  for field, have, want in (("height", h, height), ("width", w, width),
                            ("num_agents", k, num_agents)):
    if want < have:
      fail("pad_to", f"{field} {want} is smaller than the scenario's {have}")
  dh, dw, dk = height - h, width - w, num_agents - k
  first = lambda a: np.concatenate([a, np.repeat(a[:1], dk, axis=0)], axis=0)
  grid = lambda a: np.pad(np.asarray(a), ((0, dh), (0, dw)))
  return dict(
      free=grid(scenario.free),
      prior=grid(scenario.prior),
      agents_xy=first(np.asarray(scenario.agents_xy)),
      speed_mps=first(np.asarray(scenario.speed_mps)),
      fov_m=first(np.asarray(scenario.fov_m)),
      agent_mask=np.concatenate([np.asarray(scenario.agent_mask),
                                 np.zeros((dk,), bool)]),
      cell_size=np.asarray(scenario.cell_size),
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
    fail("scenarios", "is empty: nothing to stack")
  for i, s in enumerate(scenarios):
    if not isinstance(s, Scenario) or is_batched(s):
      fail("scenarios", f"item {i} is not an unbatched Scenario")
  sizes = np.array([(*np.shape(s.free), np.shape(s.speed_mps)[0])
                    for s in scenarios])
  target = tuple(int(v) for v in sizes.max(axis=0))
  if pad_to is not None:
    if len(pad_to) != 3:
      fail("pad_to", f"must be (height, width, num_agents), got {pad_to}")
    target = tuple(int(v) for v in pad_to)
  padded = [_pad_arrays(s, *target) for s in scenarios]
  return Scenario(**{
      name: jax.device_put(np.stack([s[name] for s in padded]))
      for name in ("free", "prior", "agents_xy", "speed_mps", "fov_m",
                   "agent_mask", "cell_size")
  })


def unstack(batch: Scenario) -> list[Scenario]:
  """Splits a batched scenario into its (still padded) members."""
  n = np.shape(batch.free)[0]
  return [Scenario(**{name: getattr(batch, name)[i] for name in (
      "free", "prior", "agents_xy", "speed_mps", "fov_m", "agent_mask",
      "cell_size")}) for i in range(n)]


def rect_obstacles(rng: np.random.Generator, height: int, width: int,
                   num_obstacles: int, *, max_frac: float = 0.2,
                   max_side: int | None = None) -> np.ndarray:
  """A free grid with `num_obstacles` random axis-aligned rectangles.

  Two ways to draw a rectangle, kept because published studies use each:

  * `max_side` None: sides in [1, max(2, int(side * max_frac))] drawn one
    after the other, corners anywhere the rectangle fits;
  * `max_side` given (square maps): both sides at once in [2, max_side), the
    corner in [0, size - side).

  Args:
    rng: numpy generator.
    height: rows.
    width: columns.
    num_obstacles: rectangles.
    max_frac: largest side as a share of the map side (first way).
    max_side: exclusive bound of the sides (second way).

  Returns:
    (height, width) bool, True where free.
  """
  free = np.ones((height, width), bool)
  for _ in range(num_obstacles):
    if max_side is None:
      oh = rng.integers(1, max(2, int(height * max_frac)) + 1)
      ow = rng.integers(1, max(2, int(width * max_frac)) + 1)
      r0 = rng.integers(0, max(1, height - oh + 1))
      c0 = rng.integers(0, max(1, width - ow + 1))
    else:
      oh, ow = rng.integers(2, max_side, 2)
      r0, c0 = rng.integers(0, height - oh), rng.integers(0, width - ow)
    free[r0:r0 + oh, c0:c0 + ow] = False
  return free


def random_starts(rng: np.random.Generator, free: np.ndarray, num: int,
                  cell_size: float = 1.0, *, region: np.ndarray | None = None,
                  min_gap_cells: int | None = None) -> np.ndarray:
  """Random start positions (x, y) in metres on one connected region.

  Args:
    rng: numpy generator.
    free: (H, W) bool.
    num: how many starts.
    cell_size: metres per cell.
    region: (H, W) bool cells to draw from; default the largest free region.
    min_gap_cells: None draws `num` cells at once (distinct where they fit);
      an int draws distinct cells one by one, trying to keep them this many
      cells apart (Chebyshev).

  Returns:
    (num, 2) float64 cell centres.
  """
  region = largest_region(free) if region is None else region
  cells = np.argwhere(region)
  if min_gap_cells is None:
    pick = cells[rng.choice(len(cells), size=num, replace=len(cells) < num)]
    return (pick[:, ::-1] + 0.5) * cell_size
  if len(cells) < num:
    fail("num", f"{num} starts do not fit on {len(cells)} free cells")
  picked = []
  for _ in range(50 * num):
    c = cells[rng.integers(len(cells))]
    if all(np.max(np.abs(c - p)) >= min_gap_cells for p in picked) and \
        not any((c == p).all() for p in picked):
      picked.append(c)
    if len(picked) == num:
      break
  while len(picked) < num:  # gap could not be kept: any distinct cells
    c = cells[rng.integers(len(cells))]
    if not any((c == p).all() for p in picked):
      picked.append(c)
  rc = np.asarray(picked)
  return (rc[:, ::-1] + 0.5) * cell_size


def random_team(rng: np.random.Generator, num_agents: int, *,
                speed_range=(0.5, 2.0), fov_cells_range=(3, 7),
                fov_cells=None, unit_fov: str = "any"):
  """Speeds (K,) in m/s and FoV sides (K,) in cells, drawn in that order.

  Args:
    rng: numpy generator.
    num_agents: K.
    speed_range: (low, high), drawn uniformly.
    fov_cells_range: (low, high) inclusive; FoVs drawn among its odd values
      (all of them where none is odd). Ignored with `fov_cells`.
    fov_cells: the FoV sides to draw from, instead of the range.
    unit_fov: "any" (as drawn), "first" (agent 0 gets the smallest side) or
      "span" (two random agents get the smallest and the largest side).

  Returns:
    (speed (K,) float64, fov (K,) float64 cells).
  """
  speed = rng.uniform(*speed_range, size=num_agents)
  if fov_cells is None:
    odd = np.arange(fov_cells_range[0], fov_cells_range[1] + 1)
    choices = odd[odd % 2 == 1] if (odd % 2 == 1).any() else odd
  else:
    choices = np.asarray(fov_cells, float)
  fov = rng.choice(choices, size=num_agents).astype(np.float64)
  if unit_fov == "first":
    fov[0] = np.min(choices)
  elif unit_fov == "span":
    lo, hi = rng.choice(num_agents, 2, replace=False)
    fov[lo], fov[hi] = np.min(choices), np.max(choices)
  elif unit_fov != "any":
    fail("unit_fov", f"expected 'any', 'first' or 'span', got {unit_fov!r}")
  return speed, fov


def random_scenario(rng: np.random.Generator, *, height: int = 40,
                    width: int = 40, num_agents: int = 4,
                    num_obstacles: int = 4, max_obstacle_frac: float = 0.2,
                    speed_range=(0.5, 2.0), fov_cells_range=(3, 7),
                    cell_size: float = 1.0, max_obstacle_side: int | None = None,
                    free=None, fov_cells=None, unit_fov: str = "any",
                    min_gap_cells: int | None = None, prior=None) -> Scenario:
  """Draws a random heterogeneous scenario: the package's one generator.

  In order: the map (`rect_obstacles`, unless `free` is given), agents on
  cells of its largest 4-connected free region (`random_starts`; with
  `max_obstacle_side` the map is first cut down to that region), then the
  team (`random_team`). FoVs are whole numbers of cells.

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
    max_obstacle_side: see `rect_obstacles` (the square-map rectangles).
    free: (H, W) bool map to use instead of drawing one.
    fov_cells: FoV sides to draw from instead of the range.
    unit_fov: see `random_team`.
    min_gap_cells: see `random_starts`.
    prior: (H, W) target prior (default 0.5 on free cells).

  Returns:
    A validated `Scenario`.
  """
  if free is None:
    free = rect_obstacles(rng, height, width, num_obstacles,
                          max_frac=max_obstacle_frac, max_side=max_obstacle_side)
    if max_obstacle_side is not None:
      free = free & largest_region(free)
  free = np.asarray(free, bool)
  region = largest_region(free)
  if not region.any():
    region = np.ones_like(free)
    free = region.copy()
  xy = random_starts(rng, free, num_agents, cell_size, region=region,
                     min_gap_cells=min_gap_cells)
  speed, fov = random_team(rng, num_agents, speed_range=speed_range,
                           fov_cells_range=fov_cells_range, fov_cells=fov_cells,
                           unit_fov=unit_fov)
  return from_grid(free, xy, speed, fov * cell_size, cell_size=cell_size,
                   prior=prior)


def _root(parent: list[int], i: int) -> int:
  """Root of run ``i`` in the union-find forest ``parent`` (path halving)."""
  while parent[i] != i:
    parent[i] = parent[parent[i]]
    i = parent[i]
  return i


def largest_region(free: np.ndarray) -> np.ndarray:
  """The largest 4-connected component of free cells, as a bool mask.

  Free cells are grouped into row runs; runs overlapping in consecutive rows
  are joined (union-find over runs, whose count grows with the rows, not
  the cells). Ties go to the component whose first cell comes first in
  row-major order.

  Args:
    free: (H, W) bool free cells.

  Returns:
    (H, W) bool, the largest component (all False without free cells).
  """
  free = np.asarray(free, bool)
  if not free.any():
    return np.zeros_like(free)
  h, w = free.shape
  edges = np.diff(np.pad(free, ((0, 0), (1, 1))).astype(np.int8), axis=1)
  rows, first = np.nonzero(edges == 1)       # run starts, row-major order
  _, stop = np.nonzero(edges == -1)          # run ends (exclusive), same order
  length = stop - first
  run_of = np.full(h * w, -1, np.int64)
  cells = np.repeat(rows * w + first - np.cumsum(np.r_[0, length[:-1]]),
                    length) + np.arange(int(length.sum()))
  run_of[cells] = np.repeat(np.arange(len(length)), length)
  run_of = run_of.reshape(h, w)
  both = free[:-1] & free[1:]
  num = len(length)
  pairs = np.unique(run_of[:-1][both] * num + run_of[1:][both])
  parent = list(range(num))
  for a, b in zip((pairs // num).tolist(), (pairs % num).tolist()):
    ra, rb = _root(parent, a), _root(parent, b)
    if ra != rb:                             # the smaller id (earlier run) is the root
      parent[max(ra, rb)] = min(ra, rb)
  root = np.array([_root(parent, i) for i in range(num)])
  size = np.bincount(root, weights=length, minlength=num)
  best = int(np.argmax(size))                # first of equal sizes: earliest cell
  return free & (root[np.maximum(run_of, 0)] == best)
