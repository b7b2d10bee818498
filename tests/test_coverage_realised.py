"""Missions realise their plans: what a waypoint is credited with is what the
robot passing it sees (one footprint rule on both sides).

One batched mission on a tiny two-room map with a door: lone robots with a
perfect sensor and no failures, for odd and even FoVs in cells and two cell
sizes (one robot crossing more than a cell per step), must finish within
1.05x the planned makespan (plus one step) without a re-plan; a pair of which
one fails early must still complete the coverage.
"""
import jax
import numpy as np

from kctss_jax import mission, planner
from kctss_jax.scenario import stack
from kctss_jax.types import MissionConfig, PlannerConfig, Scenario, TSPConfig

# A small TSP effort keeps the compiles short; the plan is what it is, the
# test is that the mission realises it. The paper routing honours that effort
# (the minmax core does not take it; its missions: tests/test_mission.py).
FAST = PlannerConfig(tsp=TSPConfig(steps=8, population=2, children=2),
                     max_waypoints=64, routing="paper")

# (cell size m, FoV m, speed m/s): FoV sides of 2, 3, 2 and 4 cells.
LONE = [(1.0, 2.0, 0.55), (1.0, 3.0, 1.0), (0.5, 1.0, 1.7), (0.5, 2.0, 0.8)]


def _rooms():
  """8 x 13 cells: two 8 x 6 rooms, a wall column with a one-cell door."""
  free = np.ones((8, 13), bool)
  free[:, 6] = False
  free[5, 6] = True
  return free


def test_lone_robot_mission_matches_plan_and_survivor_completes():
  free = _rooms()
  scenarios = [Scenario.from_grid(free, [[0.5 * cs, 0.5 * cs]], [speed], [fov],
                                  cell_size=cs) for cs, fov, speed in LONE]
  # Two robots with 2-cell FoVs; robot 0 fails after 3 s.
  scenarios.append(Scenario.from_grid(free, [[0.5, 0.5], [12.5, 7.5]], [1.0, 0.6],
                                      [2.0, 2.0], cell_size=1.0))
  batch = stack(scenarios)
  failures = np.full((len(scenarios), 2), np.inf)
  failures[-1, 0] = 3.0
  config = MissionConfig(p_detect=1.0, p_false_alarm=0.0, max_time_s=400.0,
                         planner=FAST)
  key = jax.random.key(0)
  plan = planner.plan_batch(batch, key, config.planner)
  result = mission.simulate_batch(batch, key, config, failures)
  planned = np.asarray(plan.makespan_s)
  done_s = np.asarray(result.completion_time_s)
  assert np.asarray(result.complete).all(), done_s
  lone = slice(0, len(LONE))
  assert (np.asarray(result.replans)[lone] == 0).all(), np.asarray(result.replans)
  assert (done_s[lone] <= 1.05 * planned[lone] + config.dt_s).all(), (done_s, planned)
  # Coverage is complete at the end: every reachable free cell was seen.
  assert np.allclose(np.asarray(result.coverage_curve)[:, -1], 1.0)
