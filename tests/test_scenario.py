"""Scenario building, validation, padding and stacking."""
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import kctss_jax
from kctss_jax import data, geodesic
from kctss_jax import scenario as scenario_lib


def _ok_inputs():
  free = np.ones((6, 8), bool)
  free[2, 3] = False
  xy = np.array([[0.5, 0.5], [7.5, 5.5]])
  return free, xy, np.array([1.0, 2.0]), np.array([3.0, 5.0])


def test_from_grid_defaults():
  free, xy, speed, fov = _ok_inputs()
  s = kctss_jax.Scenario.from_grid(free, xy, speed, fov)
  assert s.free.shape == (6, 8) and s.agents_xy.shape == (2, 2)
  assert float(s.prior[0, 0]) == 0.5 and float(s.prior[2, 3]) == 0.0
  assert bool(s.agent_mask.all()) and float(s.cell_size) == 1.0


@pytest.mark.parametrize("change, field, fragment", [
    (dict(free=np.ones((3, 3, 3), bool)), "free", "2-D"),
    (dict(free=np.zeros((6, 8), bool)), "free", "no free cell"),
    (dict(free=np.full((6, 8), 0.5)), "free", "dtype"),
    (dict(free=np.full((6, 8), 2)), "free", "only 0 and 1"),
    (dict(agents_xy=np.zeros((0, 2))), "agents_xy", "empty"),
    (dict(agents_xy=np.array([[0.5, 0.5, 0.5]])), "agents_xy", "shape"),
    (dict(agents_xy=np.array([[0.5, np.nan], [1.5, 1.5]])), "agents_xy", "finite"),
    (dict(agents_xy=np.array([[0.5, 0.5], [8.5, 0.5]])), "agents_xy", "outside"),
    (dict(agents_xy=np.array([[0.5, 0.5], [-0.1, 0.5]])), "agents_xy", "outside"),
    (dict(agents_xy=np.array([[0.5, 0.5], [3.5, 2.5]])), "agents_xy", "blocked"),
    (dict(speed_mps=np.array([1.0, 0.0])), "speed_mps", "> 0"),
    (dict(speed_mps=np.array([1.0, -2.0])), "speed_mps", "-2"),
    (dict(speed_mps=np.array([1.0, np.inf])), "speed_mps", "finite"),
    (dict(speed_mps=np.array([1.0])), "speed_mps", "shape"),
    (dict(fov_m=np.array([0.0, 1.0])), "fov_m", "> 0"),
    (dict(fov_m=np.array(["a", "b"])), "fov_m", "dtype"),
    (dict(prior=np.full((6, 8), 1.5)), "prior", "[0, 1]"),
    (dict(prior=np.full((6, 8), np.nan)), "prior", "finite"),
    (dict(prior=np.full((5, 8), 0.5)), "prior", "shape"),
    (dict(cell_size=0.0), "cell_size", "> 0"),
    (dict(cell_size=np.nan), "cell_size", "finite"),
    # Values that are 0 or inf once in float32, as the kernels hold them.
    (dict(speed_mps=np.array([1.0, 1e-50])), "speed_mps", "1e-50 for agent 1 is 0 in float32"),
    (dict(speed_mps=np.array([1e39, 1.0])), "speed_mps", "1e+39 for agent 0 is inf"),
    (dict(fov_m=np.array([1e-46, 1.0])), "fov_m", "1e-46 for agent 0 is 0"),
    (dict(fov_m=np.array([1.0, 1e39])), "fov_m", "1e+39 for agent 1 is inf"),
    (dict(cell_size=1e39), "cell_size", "1e+39 is inf in float32"),
    (dict(cell_size=1e-46), "cell_size", "1e-46 is 0 in float32"),
    (dict(cell_size=1e38), "cell_size", "width (8 cells) inf in float32"),
    (dict(speed_mps=np.array([1e-30, 1.0]), fov_m=np.array([1e-20, 1.0])),
     "speed_mps", "sweep rate"),
    (dict(speed_mps=np.array([1e-19, 1e19]), fov_m=np.array([1e-19, 1e19])),
     "speed_mps", "differ too much"),
    (dict(fov_m=np.array([1.0, 65.0])), "fov_m", "65.0 m for agent 1 is 65 cells"),
    (dict(agents_xy=np.array([[0.5, 0.5], [np.nextafter(8.0, 0), 0.5]])),
     "agents_xy", "on its edge: in float32 it falls in cell row 0, col 8"),
])
def test_bad_input_names_field_and_value(change, field, fragment):
  free, xy, speed, fov = _ok_inputs()
  kwargs = dict(free=free, agents_xy=xy, speed_mps=speed, fov_m=fov)
  kwargs.update(change)
  with pytest.raises(ValueError) as info:
    kctss_jax.Scenario.from_grid(kwargs.pop("free"), kwargs.pop("agents_xy"),
                                 kwargs.pop("speed_mps"), kwargs.pop("fov_m"),
                                 **kwargs)
  message = str(info.value)
  assert message.startswith(field + ":"), message
  assert fragment in message, message


def test_from_grid_takes_float32_numbers_and_refuses_bools():
  free, xy, speed, fov = _ok_inputs()
  s = kctss_jax.Scenario.from_grid(free, xy, speed.astype(np.float32),
                                   fov, cell_size=np.float32(1.0))
  assert float(s.cell_size) == 1.0
  with pytest.raises(ValueError, match="^cell_size: .*dtype bool"):
    kctss_jax.Scenario.from_grid(free, xy, speed, fov, cell_size=True)


def test_start_on_a_cell_edge_at_01_m_cells_is_judged_in_float32():
  # 0.3 / 0.1 is 2.9999999999999996 in float64 (cell 2, free) but 3.0 in
  # float32 (cell 3, blocked): the planner's cell decides.
  free = np.array([[True, True, True, False, True]])
  with pytest.raises(ValueError, match=r"^agents_xy: agent 0 at \(0\.3, 0\.05\) "
                     r"m is on blocked cell \(row 0, col 3, as the planner"):
    kctss_jax.Scenario.from_grid(free, [[0.3, 0.05]], [1.0], [0.3], cell_size=0.1)
  free[0, 3], free[0, 2] = True, False
  s = kctss_jax.Scenario.from_grid(free, [[0.3, 0.05]], [1.0], [0.3], cell_size=0.1)
  assert tuple(np.asarray(geodesic.cell_of(s.agents_xy, s.cell_size))[0]) == (0, 3)


_CELL_SIZES = st.one_of(
    st.sampled_from([0.1, 0.05, 0.2, 0.3, 1 / 3, 0.7, 2.5, 1e-3, 123.456]),
    st.floats(1e-4, 1e3, allow_nan=False, allow_infinity=False))


@settings(max_examples=50, deadline=None)
# XLA's float32 61 / 61 is 0.99999994 on a CPU (numpy's is 1.0): the start
# one float64 step below the top edge of a 61 m cell is in row 0 for the
# kernels, so it must be accepted there.
@example(cs=61.0, h=1, w=1, blocked=0, r=1, c=0, nudge=-1, axis_edge="y")
@given(cs=_CELL_SIZES, h=st.integers(1, 5), w=st.integers(1, 5),
       blocked=st.integers(0, 2 ** 25 - 1), r=st.integers(0, 5),
       c=st.integers(0, 5), nudge=st.sampled_from([-1, 0, 1]),
       axis_edge=st.sampled_from(["x", "y", "both"]))
def test_starts_on_cell_edges_are_accepted_exactly_where_the_kernel_cell_is_free(
    cs, h, w, blocked, r, c, nudge, axis_edge):
  free = ((blocked >> np.arange(h * w)) & 1).astype(bool).reshape(h, w)
  free[0, 0] = True
  # A start on a cell edge (or one float64 step beside it), in metres.
  x = c * cs if axis_edge != "y" else (c + 0.5) * cs
  y = r * cs if axis_edge != "x" else (r + 0.5) * cs
  x, y = (float(np.nextafter(v, np.inf * nudge)) if nudge else v for v in (x, y))
  cell = tuple(int(v) for v in np.asarray(geodesic.cell_of(
      np.float32([[x, y]]), np.float32(cs)))[0])
  ok = 0 <= cell[0] < h and 0 <= cell[1] < w and free[cell]
  try:
    s = kctss_jax.Scenario.from_grid(free, [[x, y]], [1.0], [cs], cell_size=cs)
  except ValueError as e:
    assert not ok, e
    assert str(e).startswith("agents_xy: agent 0 at "), e
    return
  assert ok, (x, y, cell)
  got = tuple(int(v) for v in np.asarray(geodesic.cell_of(s.agents_xy, s.cell_size))[0])
  assert got == cell and free[got]


def test_stack_pads_cells_and_agents():
  a = kctss_jax.Scenario.from_grid(np.ones((4, 5), bool), [[0.5, 0.5]], [1.0], [1.0])
  free, xy, speed, fov = _ok_inputs()
  b = kctss_jax.Scenario.from_grid(free, xy, speed, fov)
  batch = kctss_jax.stack([a, b])
  assert batch.free.shape == (2, 6, 8)
  assert batch.agents_xy.shape == (2, 2, 2)
  np.testing.assert_array_equal(np.asarray(batch.agent_mask), [[1, 0], [1, 1]])
  assert not np.asarray(batch.free)[0, 4:, :].any()
  assert not np.asarray(batch.free)[0, :, 5:].any()
  assert float(np.asarray(batch.prior)[0, 5, 7]) == 0.0
  bucket = kctss_jax.stack([a, b], pad_to=(8, 8, 4))
  assert bucket.free.shape == (2, 8, 8) and bucket.speed_mps.shape == (2, 4)
  with pytest.raises(ValueError, match="pad_to"):
    kctss_jax.stack([a, b], pad_to=(5, 8, 4))
  with pytest.raises(ValueError, match="scenarios"):
    kctss_jax.stack([])
  rows = kctss_jax.unstack(bucket)
  assert len(rows) == 2 and rows[1].free.shape == (8, 8)


def test_random_scenario_is_valid_and_connected():
  rng = np.random.default_rng(3)
  for _ in range(5):
    s = scenario_lib.random_scenario(rng, height=30, width=25, num_agents=6)
    free = np.asarray(s.free)
    region = scenario_lib.largest_region(free)
    cells = np.floor(np.asarray(s.agents_xy)[:, ::-1]).astype(int)
    assert all(region[r, c] for r, c in cells)


def _square_map_reference(rng, size, num_agents, unit):
  """The benchmarks' earlier builder, step by step (numpy reference)."""
  free = np.ones((size, size), bool)
  for _ in range(size // 10):
    h, w = rng.integers(2, size // 10, 2)
    r, c = rng.integers(0, size - h), rng.integers(0, size - w)
    free[r:r + h, c:c + w] = False
  free &= scenario_lib.largest_region(free)
  cells = np.argwhere(free)
  pick = cells[rng.choice(len(cells), num_agents, replace=False)]
  speed = rng.uniform(0.5, 2.0, num_agents)
  fov = rng.choice(np.arange(unit, 2 * unit + 2, 2), num_agents).astype(float)
  fov[0] = unit
  return free, pick[:, ::-1] + 0.5, speed, fov


def test_random_scenario_options_reproduce_the_square_map_builder():
  for seed in range(2):
    free, xy, speed, fov = _square_map_reference(np.random.default_rng(seed),
                                                 30, 6, 5)
    s = scenario_lib.random_scenario(
        np.random.default_rng(seed), height=30, width=30, num_agents=6,
        num_obstacles=3, max_obstacle_side=3, fov_cells=np.arange(5, 12, 2),
        unit_fov="first")
    np.testing.assert_array_equal(np.asarray(s.free), free)
    np.testing.assert_array_equal(np.asarray(s.agents_xy), xy.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(s.speed_mps), speed.astype(np.float32))
    np.testing.assert_array_equal(np.asarray(s.fov_m), fov.astype(np.float32))


def test_random_team_and_starts_options():
  rng = np.random.default_rng(4)
  for _ in range(5):
    speed, fov = scenario_lib.random_team(rng, 3, fov_cells=(3, 5, 7, 9),
                                          unit_fov="span")
    assert fov.min() == 3.0 and fov.max() == 9.0
    assert ((0.5 <= speed) & (speed <= 2.0)).all()
  free = np.ones((6, 6), bool)
  xy = scenario_lib.random_starts(rng, free, 4, 2.0, min_gap_cells=2)
  rc = np.floor(xy[:, ::-1] / 2.0).astype(int)
  assert len({tuple(c) for c in rc}) == 4
  with pytest.raises(ValueError, match="^unit_fov:"):
    scenario_lib.random_team(rng, 2, unit_fov="smallest")


@pytest.mark.parametrize("field, value", [
    ("horizon_waypoints", 1_000_000_000), ("horizon_waypoints", 0),
    ("cluster_iters", 10 ** 6), ("max_los_cells", 5000),
    ("exhaustive_max_agents", 30), ("max_waypoints", 1 << 21),
    ("ascent_sweeps", 2.5), ("tune_steps", True), ("min_points", -1),
])
def test_planner_settings_that_size_arrays_are_bounded(field, value):
  import dataclasses
  from kctss_jax.types import PlannerConfig, check_planner_config
  config = dataclasses.replace(PlannerConfig(), **{field: value})
  with pytest.raises(ValueError, match=rf"^config\.{field}: must be an integer "
                     rf"in \[\d+, \d+\], got {value!r}"):
    check_planner_config(config)
  check_planner_config(PlannerConfig(horizon_waypoints=256, max_waypoints=None))


def _largest_region_reference(free):
  """Flood fill from each unlabelled free cell in row-major order (reference)."""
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


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), h=st.integers(1, 24),
                  w=st.integers(1, 24), density=st.floats(0.0, 1.0))
def test_largest_region_matches_flood_fill(seed, h, w, density):
  free = np.random.default_rng(seed).random((h, w)) < density
  got = scenario_lib.largest_region(free)
  np.testing.assert_array_equal(got, _largest_region_reference(free))


def test_largest_region_ties_and_shipped_maps():
  # Two components of equal size: the one with the earlier first cell wins.
  free = np.array([[1, 0, 1], [1, 0, 1]], bool)
  np.testing.assert_array_equal(scenario_lib.largest_region(free),
                                [[1, 0, 0], [1, 0, 0]])
  # A spiral-like comb joined only at the bottom row.
  comb = np.zeros((5, 7), bool)
  comb[:, ::2] = True
  comb[4] = True
  assert scenario_lib.largest_region(comb).sum() == comb.sum()
  for name in ("maze-32-32-4", "room-64-64-8", "random-64-64-20"):
    grid = np.asarray(data.load_map(name).free, bool)
    np.testing.assert_array_equal(scenario_lib.largest_region(grid),
                                  _largest_region_reference(grid))
