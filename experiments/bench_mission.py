"""Benchmark of `simulate_batch`: whole missions with a failure each, one call.

Default: 256 scenarios x 10 heterogeneous agents x 80x80 grids with
rectangular obstacles, coverage mode, one random agent failing at a random
time in each mission. The first call compiles (the planner once per rung of
the re-plans' sub-batch ladder, the time loop, the path builder:
`MissionConfig.replan_ladder`, off with ``--no-replan-ladder``); the warm
calls repeat it with the same inputs. Prints compile time (first call minus the median warm call),
warm run time (median), time per mission, planner calls and scenarios
planned, the split between planning, path building and the time loop,
completion times, re-plans, WAF, and every incomplete mission.

  python experiments/bench_mission.py [--batch 256 --agents 10 --size 80]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import time

import jax
import numpy as np

import common_args
import compile_count
import kctss_jax
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig


def make_scenario(rng, size, num_agents):
  """Map with size // 10 rectangles; speeds 0.5-2 m/s; FoVs 3, 5 or 7 cells,
  agent 0 the unit (smallest) one."""
  return kctss_jax.random_scenario(
      rng, height=size, width=size, num_agents=num_agents,
      num_obstacles=size // 10, max_obstacle_side=size // 8,
      fov_cells=(3, 5, 7), unit_fov="first")


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  common_args.workload(parser, batch=256, agents=10, size=80)
  common_args.runs(parser, repeats=2)
  common_args.tsp_steps(parser)
  parser.add_argument("--replan-share", type=float, default=0.5)
  parser.add_argument("--check-s", type=float, default=5.0)
  parser.add_argument("--replan-batch", choices=("pow2", "full"), default="pow2",
                      help="sub-batch padding of re-plans (MissionConfig.replan_batch)")
  parser.add_argument("--replan-ladder", action=argparse.BooleanOptionalAction,
                      default=True, help="re-plans share the planner's static sizes "
                      "(MissionConfig.replan_ladder)")
  common_args.output(parser, "results/bench_mission.json")
  args = parser.parse_args()

  rng = np.random.default_rng(args.seed)
  scenarios = [make_scenario(rng, args.size, args.agents) for _ in range(args.batch)]
  batch = kctss_jax.stack(scenarios)
  failures = np.full((args.batch, args.agents), np.inf)
  who = rng.integers(0, args.agents, args.batch)
  when = rng.uniform(0.0, 150.0, args.batch)
  failures[np.arange(args.batch), who] = when
  config = MissionConfig(
      replan_share=args.replan_share, replan_check_s=args.check_s,
      replan_batch=args.replan_batch, replan_ladder=args.replan_ladder,
      planner=PlannerConfig(tsp=TSPConfig(steps=args.tsp_steps, population=4,
                                          children=2, chunk=16), routing="paper"))
  key = jax.random.key(args.seed)

  def run():
    t0 = time.perf_counter()
    out, stats = kctss_jax.simulate_batch(batch, key, config, failures,
                                          return_stats=True)
    jax.block_until_ready(out)
    return time.perf_counter() - t0, out, stats._asdict()

  with compile_count.counting() as compiled:
    first, result, _ = run()
  print(f"  first call (with compilation): {first:.1f} s, programs {compiled}",
        flush=True)
  runs, stats = [], None
  for i in range(args.repeats):
    dt, result, stats = run()
    runs.append(dt)
    print(f"  warm run {i + 1}/{args.repeats}: {dt:.1f} s  {stats}", flush=True)
  run_s = statistics.median(runs)

  complete = np.asarray(result.complete)
  times = np.asarray(result.completion_time_s)
  incomplete = [dict(index=int(i), time_s=float(times[i]), failed_agent=int(who[i]),
                     failure_s=float(when[i]),
                     coverage=float(np.asarray(result.coverage_curve)[i, -1]))
                for i in np.flatnonzero(~complete)]
  out = dict(
      batch=args.batch, agents=args.agents, size=args.size,
      config=dict(tsp_steps=args.tsp_steps, replan_share=args.replan_share,
                  replan_check_s=args.check_s, replan_batch=args.replan_batch,
                  replan_ladder=args.replan_ladder,
                  dt_s=config.dt_s,
                  p_detect=config.p_detect, p_false_alarm=config.p_false_alarm,
                  failure_timeout_s=config.failure_timeout_s),
      first_call_s=first, compile_s=first - run_s, run_s=run_s, runs_s=runs,
      first_call_compiled=compiled,
      per_mission_s=run_s / args.batch,
      planner_calls=stats["planner_calls"],
      scenarios_planned=stats["scenarios_planned"],
      scenarios_planned_padded=stats["scenarios_planned_padded"],
      segments=stats["segments"],
      split_s=dict(plan=stats["plan_s"], paths=stats["paths_s"], loop=stats["loop_s"]),
      completion_time_s=dict(mean=float(times.mean()), median=float(np.median(times)),
                             max=float(times.max())),
      replans=dict(mean=float(np.mean(result.replans)), max=int(np.max(result.replans))),
      waf_mean=float(np.mean(result.waf)),
      incomplete=incomplete, num_incomplete=len(incomplete),
      peak_rss_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
      cpu_count=os.cpu_count())
  print(json.dumps(out, indent=1))
  os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
  with open(args.out, "w") as f:
    json.dump(out, f, indent=1)


if __name__ == "__main__":
  main()
