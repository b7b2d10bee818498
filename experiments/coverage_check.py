"""Plan against mission: one robot, perfect sensor, no failures.

For each case, plans one scenario and simulates its mission with a perfect
sensor (p_detect = 1, no false alarms) and no failures, and prints the planned
makespan, the mission's completion time and their ratio. Cases: the rooms map
of `experiments/scenarios/mission_stall.npz` (a 32 x 45 rooms map and a team
of six, with failure times; robot 5, 0.55 m/s, is the survivor) and a 24 x 24
open map, for FoVs of 2, 3, 4 and 5 m at 1 m cells and 2 m at 0.5 m cells.
With --team, also the whole team of that file with its failures (five robots
fail within 17 s), at time limits of 3600 s and 7200 s.

The plan is made on the prior; the mission plans again after its first
reading at the start, so the two can differ slightly.

Usage: PYTHONPATH=. python experiments/coverage_check.py [--npz PATH] [--team]
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

import kctss_jax
from kctss_jax import mission, planner
from kctss_jax.types import MissionConfig, PlannerConfig, Scenario


def _rooms(path):
  d = np.load(path)
  return d["free"].astype(bool), np.asarray(d["xy"][5]), float(d["sp"][5])


def _upsample(free, xy, factor):
  """The same map at 1/factor of the cell size (start kept in metres)."""
  return np.kron(free, np.ones((factor, factor), bool)), xy


def cases(npz):
  free_r, xy_r, sp_r = _rooms(npz)
  open_free = np.ones((24, 24), bool)
  open_xy = np.array([0.5, 0.5])
  out = []
  for fov in (2.0, 3.0, 4.0, 5.0):
    out.append(("rooms", free_r, xy_r, sp_r, fov, 1.0))
    out.append(("open", open_free, open_xy, 1.0, fov, 1.0))
  f2, xy2 = _upsample(free_r, xy_r, 2)
  out.append(("rooms", f2, xy2, sp_r, 2.0, 0.5))
  f2, xy2 = _upsample(open_free, open_xy, 2)
  out.append(("open", f2, xy2, 1.0, 2.0, 0.5))
  return out


def main():
  ap = argparse.ArgumentParser()
  ap.add_argument("--npz", default="experiments/scenarios/mission_stall.npz")
  ap.add_argument("--max-time", type=float, default=7200.0)
  ap.add_argument("--team", action="store_true")
  ap.add_argument("--map", choices=("rooms", "open"), default=None,
                  help="only the cases on this map")
  ap.add_argument("--cell", type=float, default=None,
                  help="only the cases at this cell size")
  args = ap.parse_args()
  print("kctss_jax", kctss_jax.__file__)
  config = MissionConfig(p_detect=1.0, p_false_alarm=0.0, max_time_s=args.max_time,
                         planner=PlannerConfig(routing="paper"))
  key = jax.random.PRNGKey(0)
  print(f"{'map':6s} {'cell':>5s} {'fov':>4s} {'wps':>5s} {'plan_s':>8s} "
        f"{'mission_s':>9s} {'ratio':>6s} {'replans':>7s} {'complete':>8s} {'secs':>5s}")
  for name, free, xy, sp, fov, cs in cases(args.npz):
    if (args.map not in (None, name)) or (args.cell not in (None, cs)):
      continue
    t0 = time.perf_counter()
    sc = Scenario.from_grid(free, xy[None], [sp], [fov], cell_size=cs)
    p = planner.plan(sc, key, config.planner)
    r = mission.simulate(sc, key, config)
    plan_s = float(p.makespan_s)
    done_s = float(r.completion_time_s)
    print(f"{name:6s} {cs:5.2f} {fov:4.1f} {int(np.sum(p.waypoint_mask)):5d} "
          f"{plan_s:8.1f} {done_s:9.1f} {done_s / plan_s:6.3f} "
          f"{int(r.replans):7d} {bool(r.complete)!s:>8s} "
          f"{time.perf_counter() - t0:5.0f}", flush=True)
  if args.team:
    d = np.load(args.npz)
    sc = Scenario.from_grid(d["free"].astype(bool), d["xy"], d["sp"], d["fv"])
    for limit in (3600.0, 7200.0):
      t0 = time.perf_counter()
      cfg = dataclasses.replace(config, max_time_s=limit)
      r = mission.simulate(sc, key, cfg, failures=d["f"])
      cov = float(np.asarray(r.coverage_curve)[-1])
      print(f"team of 6 with failures, limit {limit:.0f} s: stopped at "
            f"{float(r.completion_time_s):.1f} s, complete {bool(r.complete)}, "
            f"coverage {100 * cov:.2f}%, replans {int(r.replans)} "
            f"({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
  main()
