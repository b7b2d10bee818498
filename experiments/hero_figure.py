"""The README's first figure: a heterogeneous team's plan on a MovingAI map.

A team of five robots (three speeds, three FoVs) on the shipped
room-64-64-8 map: the walls, each robot's region (the unit-FoV squares of its
waypoints, in its colour), its route as the collision-free path the mission
drives (`motion.build_paths`: every turn of the grid path around a wall) and
its start.

  python experiments/hero_figure.py                # writes docs/hero.png
  python experiments/hero_figure.py --map room-32-32-4 --out /tmp/hero.png
"""
from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np

import kctss_jax
from kctss_jax import animation, data, viz

# (x, y) start wishes as fractions of the map, speed m/s, FoV in cells.
TEAM = (((0.06, 0.06), 1.0, 3), ((0.94, 0.06), 2.0, 3), ((0.50, 0.50), 1.0, 7),
        ((0.06, 0.94), 0.5, 5), ((0.94, 0.94), 1.5, 5))
NAMES = ("ugv-1", "ugv-2", "uav-1", "ugv-3", "uav-2")


def nearest_free(free: np.ndarray, rc) -> tuple[int, int]:
  """The free cell nearest to (row, col) (ties: the first in row order)."""
  rows, cols = np.nonzero(free)
  i = int(np.argmin((rows - rc[0]) ** 2 + (cols - rc[1]) ** 2))
  return int(rows[i]), int(cols[i])


def team_scenario(grid, cell_size: float) -> kctss_jax.Scenario:
  h, w = grid.free.shape
  starts, speeds, fovs = [], [], []
  for (fx, fy), speed, fov_cells in TEAM:
    r, c = nearest_free(grid.free, (fy * (h - 1), fx * (w - 1)))
    starts.append([(c + 0.5) * cell_size, (r + 0.5) * cell_size])
    speeds.append(speed)
    fovs.append(fov_cells * cell_size)
  return kctss_jax.Scenario.from_grid(grid.free, agents_xy=starts, speed_mps=speeds,
                                      fov_m=fovs, cell_size=cell_size)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--map", default="room-64-64-8", help="a shipped MovingAI map")
  parser.add_argument("--seed", type=int, default=0, help="the planner's PRNG key")
  parser.add_argument("--dpi", type=int, default=80)
  parser.add_argument("--out", default="docs/hero.png")
  args = parser.parse_args(argv)

  grid = data.load_map(args.map)
  scenario = team_scenario(grid, 1.0)
  config = kctss_jax.PlannerConfig(routing="paper")  # the paper's planner
  t0 = time.perf_counter()
  plan = jax.block_until_ready(kctss_jax.plan(scenario, jax.random.key(args.seed), config))
  paths = animation.dense_paths(scenario, plan, config)
  took = time.perf_counter() - t0

  fig = viz.new_figure((6.4, 6.4))
  ax = fig.add_axes((0.0, 0.0, 1.0, 0.93))
  colours = animation.team_colours(len(paths))
  animation.draw_plan_background(ax, scenario, plan, paths, colours)
  xy = np.asarray(scenario.agents_xy)
  for k, name in enumerate(NAMES):
    ax.plot(xy[k, 0], xy[k, 1], "*", color=colours[k], ms=15, mec="k", mew=0.8)
    sp, fov = float(scenario.speed_mps[k]), float(scenario.fov_m[k])
    right = xy[k, 0] > 0.7 * grid.free.shape[1]
    ax.annotate(f"{name}: {sp:g} m/s, FoV {fov:g} m", xy[k], xytext=(-8 if right else 8, 8),
                textcoords="offset points", fontsize=7, ha="right" if right else "left",
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
  ax.set_xticks([])
  ax.set_yticks([])
  ax.set_title(f"KC-TSS on MovingAI {args.map}: 5 robots, planned makespan "
               f"{float(plan.makespan_s):.0f} s, WAF {float(plan.waf):.2f}", fontsize=9)
  folder = os.path.dirname(args.out)
  if folder:
    os.makedirs(folder, exist_ok=True)
  png = viz.png_bytes(fig, dpi=args.dpi)
  with open(args.out, "wb") as f:
    f.write(png)
  turns = sum(len(p) for p in paths)
  print(f"{args.out}: {len(png) / 1024:.0f} kB; {int(plan.waypoint_mask.sum())} waypoints, "
        f"{turns} path points, makespan {float(plan.makespan_s):.1f} s, "
        f"WAF {float(plan.waf):.3f}; plan + paths {took:.1f} s (compilation included)")


if __name__ == "__main__":
  main()
