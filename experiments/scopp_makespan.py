"""Planned makespan on SCoPP's 13-robot baseline map over 10 keys.

The cells are `kctss_jax/data/scopp/scopp_baseline_cells.json`: 2 m cells, 13 UAVs
all at the start point, 4 m/s, FoV 2 m. The UAVs fly over everything (free
everywhere); only the survey cells carry prior 0.5. Completion time is SCoPP's
measure: the last robot passing its last cell, no return leg (our open-path
makespan). The public SCoPP code gives about 143 s on these cells (mean of 20
runs measured on this project's machines, range 126-169 s); the KC-TSS paper's
Table I reports 180.22 +- 21.23 s for KC-TSS and 196.53 +- 14.53 s for SCoPP
on its own simulator.

  python experiments/scopp_makespan.py [--keys 10] [--figure results/scopp_plan.png]
"""
from __future__ import annotations

import argparse
import json
import os
import time

import jax
import numpy as np

import kctss_jax
import kctss_jax.data
from kctss_jax.types import PlannerConfig

DATA = kctss_jax.data.path("scopp/scopp_baseline_cells.json")
SCOPP_MEASURED_S = 143.0


def load_scenario(path: str = DATA) -> kctss_jax.Scenario:
  with open(path) as f:
    data = json.load(f)
  grid = np.array([list(row) for row in data["grid"]])
  survey = grid == "."
  n = data["robots"]
  xy = np.repeat(np.asarray(data["start_xy_m"], float)[None], n, axis=0)
  return kctss_jax.Scenario.from_grid(
      np.ones(survey.shape, bool), xy, np.full(n, float(data["speed_mps"])),
      np.full(n, float(data["fov_m"])), cell_size=float(data["cell_size_m"]),
      prior=np.where(survey, 0.5, 0.0))


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--keys", type=int, default=10)
  parser.add_argument("--routing", choices=("paper", "minmax"), default="paper",
                      help="PlannerConfig.routing (default paper, the paper's planner)")
  parser.add_argument("--data", default=DATA)
  parser.add_argument("--figure", default="results/scopp_plan.png")
  parser.add_argument("--out", default="results/scopp_makespan.json")
  args = parser.parse_args()
  s = load_scenario(args.data)
  batch = kctss_jax.stack([s] * args.keys)
  keys = jax.random.split(jax.random.key(0), args.keys)
  config = PlannerConfig(routing=args.routing)
  t0 = time.perf_counter()
  plan = kctss_jax.plan_batch(batch, keys, config)
  jax.block_until_ready(plan)
  elapsed = time.perf_counter() - t0
  makespan = np.asarray(plan.makespan_s)
  waf = np.asarray(plan.waf)
  result = dict(keys=args.keys, routing=args.routing, makespan_s=makespan.tolist(),
                makespan_mean_s=float(makespan.mean()), makespan_std_s=float(makespan.std()),
                makespan_min_s=float(makespan.min()), makespan_max_s=float(makespan.max()),
                waf_mean=float(waf.mean()), waypoints=int(np.asarray(plan.waypoint_mask[0]).sum()),
                scopp_measured_s=SCOPP_MEASURED_S,
                ratio_vs_scopp=float(makespan.mean() / SCOPP_MEASURED_S),
                planning_s_incl_compile=elapsed)
  print(json.dumps(result, indent=1))
  os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
  with open(args.out, "w") as f:
    json.dump(result, f, indent=1)
  if args.figure:
    import matplotlib
    matplotlib.use("Agg")
    from kctss_jax import viz
    best = int(np.argmin(makespan))
    ax = viz.plot_plan(s, jax.tree_util.tree_map(lambda x: x[best], plan),
                       title=f"SCoPP baseline map, 13 UAVs: makespan {makespan[best]:.1f} s")
    ax.figure.savefig(args.figure, dpi=120, bbox_inches="tight")
    print("figure:", args.figure)


if __name__ == "__main__":
  main()
