"""Missions with failures end to end: while one agent lives, coverage completes.

A 12 x 12 map of three rooms joined by one-cell doors, three agents (one per
room), a perfect sensor and a time limit well above what a lone survivor
needs. Hypothesis draws the failure times (at least one agent never fails)
and the speeds; every mission must end complete, with full coverage, before
the limit and not stopped by it. The shapes and configs are fixed, so the
planner and the time loop compile once for the file.
"""
import jax
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import kctss_jax
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig

# The mission's failure machinery on the paper routing, whose small TSP
# effort keeps the compiles short (minmax missions: tests/test_mission.py).
FAST = PlannerConfig(tsp=TSPConfig(steps=8, population=2, children=2),
                     max_waypoints=64, routing="paper")
CONFIG = MissionConfig(planner=FAST, max_time_s=600.0, p_detect=1.0,
                       p_false_alarm=0.0, replan_batch="full")


def _rooms():
  """Three rooms: a wall at column 6 (door at row 2) and one at row 7 on the
  right (door at column 9)."""
  free = np.ones((12, 12), bool)
  free[:, 6] = False
  free[2, 6] = True
  free[7, 7:] = False
  free[7, 9] = True
  return free


STARTS = np.array([[1.5, 10.5], [10.5, 1.5], [10.5, 10.5]])   # (x, y) m


@settings(max_examples=4, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(fails=st.lists(st.one_of(st.just(np.inf), st.floats(0.0, 60.0)),
                      min_size=3, max_size=3),
       survivor=st.integers(0, 2),
       speeds=st.lists(st.floats(0.5, 2.0), min_size=3, max_size=3),
       seed=st.integers(0, 2 ** 16))
def test_coverage_completes_while_one_agent_lives(fails, survivor, speeds, seed):
  fails = np.array(fails)
  fails[survivor] = np.inf
  free = _rooms()
  scenario = kctss_jax.Scenario.from_grid(free, STARTS, speeds, [3.0] * 3)
  r = kctss_jax.simulate(scenario, jax.random.key(seed), CONFIG, failures=fails)
  assert bool(r.complete), (fails, speeds)
  assert not bool(r.timed_out)
  assert float(r.coverage_curve[-1]) == 1.0
  assert float(r.completion_time_s) < CONFIG.max_time_s
  # The agents that failed before the end stopped where they were.
  stop = float(r.completion_time_s)
  for k in np.flatnonzero(fails < stop):
    assert float(r.distance_m[k]) <= speeds[k] * fails[k] + 1e-3
