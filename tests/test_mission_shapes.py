"""The mission shape ladder: re-plans share the planner's programs, same missions.

With `MissionConfig.replan_ladder` re-plans go in pieces of one size (the
first plan: a coarse ladder of sizes) and every planner call reuses the largest static sizes
so far (waypoint capacity, route width, selection window, path sizes, whole
TSP chunks). All of it is padding, so the missions must be the same as with
every call's own sizes.
"""
import dataclasses

import jax
import numpy as np
import pytest

import kctss_jax
from kctss_jax import mission, sensing, timeloop
from kctss_jax import scenario as scenario_lib
from kctss_jax.tracing import count_traces
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig

# max_waypoints=None: the waypoint capacity follows the data, as in a study.
PLANNER = PlannerConfig(tsp=TSPConfig(steps=8, population=2, children=2, chunk=8),
                        routing="paper")
CONFIG = MissionConfig(planner=PLANNER, max_time_s=300.0, replan_batch="pow2",
                       replan_check_s=2.0)


def _batch(num, size=14, seed=0):
  rng = np.random.default_rng(seed)
  return kctss_jax.stack([scenario_lib.random_scenario(
      rng, height=size, width=size, num_agents=3, num_obstacles=3,
      fov_cells_range=(5, 5)) for _ in range(num)])


def test_replan_size_ladder():
  ladder = CONFIG
  plain = dataclasses.replace(CONFIG, replan_ladder=False)
  full = dataclasses.replace(CONFIG, replan_batch="full")
  assert [mission.replan_size(n, 32, ladder) for n in (1, 3, 4, 5, 9, 17, 32)] == \
      [4, 4, 4, 8, 16, 32, 32]
  assert [mission.replan_size(n, 32, plain) for n in (1, 3, 5, 32)] == [1, 4, 8, 32]
  assert [mission.replan_size(n, 20, ladder) for n in (1, 4, 5, 17)] == [4, 4, 8, 20]
  assert mission.replan_size(1, 1, ladder) == 1
  assert mission.replan_size(3, 32, full) == 32
  # Every size of a 256-mission batch's ladder: 32, 64, 128, 256.
  assert sorted({mission.replan_size(n, 256, ladder) for n in range(1, 257)}) == \
      [32, 64, 128, 256]


def test_replan_pieces():
  rows = np.arange(3, 40)
  pieces = mission.replan_pieces(rows, 256, CONFIG)
  assert [len(p) for p in pieces] == [32, 5]
  np.testing.assert_array_equal(np.concatenate(pieces), rows)
  assert [len(p) for p in mission.replan_pieces(rows[:3], 256, CONFIG)] == [3]
  for other in (dataclasses.replace(CONFIG, replan_ladder=False),
                dataclasses.replace(CONFIG, replan_batch="full")):
    assert [len(p) for p in mission.replan_pieces(rows, 256, other)] == [37]


def _start(batch, config):
  """The mission state at time 0 and what `_replan` needs (as simulate_core)."""
  b = np.shape(batch.free)[0]
  keys = jax.random.split(jax.random.key(3), b)
  split = jax.vmap(lambda kk: jax.random.split(kk, 3))(keys)
  fail = np.full(np.shape(batch.agent_mask), np.inf, np.float32)
  sx = mission._static_inputs(batch, fail, None, None, split[:, 0], split[:, 1])
  mask = np.asarray(batch.agent_mask)
  fov_cells = np.asarray(batch.fov_m) / np.asarray(batch.cell_size)[:, None]
  window = sensing.fov_window_side(float(np.max(fov_cells[mask])), 1.0)
  st = timeloop.initial_sense(mission._initial_state(batch), sx, config, window)
  radius = int(np.ceil(np.max(fov_cells[mask]) / 2.0))
  floors = {"plan": kctss_jax.planner.ShapeFloors(radius=radius, full_chunks=True),
            "detours": 8}
  stats = dict(mission.MissionStats()._asdict())
  replans = np.zeros(b, np.int32)

  def replan(st, rows, now_s):
    return mission._replan(st, sx, np.asarray(rows), now_s, split[:, 2], replans,
                           config, b, stats, 1, floors)

  return st, replan, floors


def test_second_replan_of_another_size_compiles_nothing():
  batch = _batch(16)
  st, replan, floors = _start(batch, CONFIG)
  st = replan(st, np.arange(16), 0.0)                 # the first plan
  first_floors = floors["plan"]
  # Explored maps: the re-plans have fewer waypoints than the first plan.
  belief = np.asarray(st.belief).copy()
  belief[:, :7] = 0.0
  st = st.replace(belief=jax.device_put(belief))
  st = replan(st, [3], 10.0)                           # 1 row -> rung 2
  with count_traces() as again:
    st = replan(st, [5, 6], 20.0)                      # 2 rows -> rung 2
  assert not again, dict(again)
  assert floors["plan"] == first_floors
  assert np.asarray(st.path_len)[[3, 5, 6]].max() > 0


def test_missions_identical_with_and_without_the_ladder():
  batch = _batch(10, seed=1)
  b, k = np.shape(batch.agent_mask)
  rng = np.random.default_rng(4)
  failures = np.full((b, k), np.inf)
  failures[np.arange(b), rng.integers(0, k, b)] = rng.uniform(0.0, 30.0, b)
  out = {}
  for ladder in (True, False):
    config = dataclasses.replace(CONFIG, replan_ladder=ladder)
    out[ladder] = kctss_jax.simulate_batch(batch, jax.random.key(5), config, failures,
                                           return_stats=True)
  (on, on_stats), (off, off_stats) = out[True], out[False]
  # Re-plans of more rows than the ladder's smallest size go in pieces.
  assert on_stats.planner_calls >= off_stats.planner_calls > 2
  assert on_stats.scenarios_planned == off_stats.scenarios_planned
  assert on_stats.scenarios_planned_padded > off_stats.scenarios_planned_padded
  for name in on.keys():
    np.testing.assert_array_equal(np.asarray(on[name]), np.asarray(off[name]),
                                  err_msg=name)


@pytest.mark.parametrize("bad", [1, "yes", None])
def test_replan_ladder_must_be_a_bool(bad):
  config = dataclasses.replace(CONFIG, replan_ladder=bad)
  with pytest.raises(ValueError, match="^config.replan_ladder"):
    kctss_jax.simulate_batch(_batch(1), jax.random.key(0), config)
