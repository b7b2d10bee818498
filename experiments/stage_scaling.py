"""How each planner stage's time grows with the waypoints per agent.

Open maps with a few rectangles, `--agents` agents of 3-cell FoVs, the map side
chosen so that every agent gets about W waypoints (W from `--per-agent`).
Each size is planned once to compile, then `--repeats` warm calls are timed
stage by stage (the planner's own stage functions, wrapped); the exponent of
a stage is the slope of log(time) against log(waypoints per agent) between
consecutive sizes and over all of them (least squares). Sizes after one whose
warm call took longer than `--max-seconds` are skipped.

  python experiments/stage_scaling.py [--per-agent 32,128,512,2048]
      [--routing paper|minmax] [--agents 4] [--batch 2]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time

import jax
import numpy as np

import common_args
import kctss_jax
from kctss_jax import minmax_stage, planner, stages
from kctss_jax.types import PlannerConfig

_FOV_CELLS = 3
# Functions timed, where the planner looks them up (module, attribute).
_STAGES = {
    "coverage": (stages, "coverage"),
    "allocate": (stages, "allocate"),
    "route (paper)": (stages, "route"),
    "travel (minmax)": (minmax_stage, "travel"),
    "routing (minmax)": (minmax_stage, "solve"),
    "select": (stages, "select"),
}


def make_batch(rng, per_agent: int, agents: int, batch: int):
  """Scenarios whose open area gives about `per_agent` waypoints per agent."""
  side = int(math.ceil(_FOV_CELLS * math.sqrt(agents * per_agent) * 1.05))
  return kctss_jax.stack([kctss_jax.random_scenario(
      rng, height=side, width=side, num_agents=agents,
      num_obstacles=max(1, side // 40), max_obstacle_side=max(3, side // 20),
      fov_cells=np.array([_FOV_CELLS])) for _ in range(batch)]), side


def timed_stages(call):
  """Runs `call()` with every stage wrapped; returns (seconds per stage, total)."""
  spent = {name: 0.0 for name in _STAGES}
  originals = {name: getattr(mod, attr) for name, (mod, attr) in _STAGES.items()}

  def wrap(name):
    def inner(*a, **k):
      t0 = time.perf_counter()
      out = jax.block_until_ready(originals[name](*a, **k))
      spent[name] += time.perf_counter() - t0
      return out
    return inner

  for name, (mod, attr) in _STAGES.items():
    setattr(mod, attr, wrap(name))
  try:
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    total = time.perf_counter() - t0
  finally:
    for name, (mod, attr) in _STAGES.items():
      setattr(mod, attr, originals[name])
  return spent, total, out


def slopes(xs, ys):
  """Consecutive log-log slopes and the least-squares slope over all points."""
  lx, ly = np.log(xs), np.log(np.maximum(ys, 1e-6))
  steps = [float((ly[i + 1] - ly[i]) / (lx[i + 1] - lx[i])) for i in range(len(xs) - 1)]
  fit = float(np.polyfit(lx, ly, 1)[0]) if len(xs) > 1 else float("nan")
  return steps, fit


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--per-agent", default="32,128,512,2048",
                      help="waypoints per agent, comma separated")
  parser.add_argument("--routing", default="paper", choices=("paper", "minmax"))
  common_args.workload(parser, batch=2, agents=4)
  common_args.runs(parser, repeats=2)
  parser.add_argument("--max-seconds", type=float, default=300.0,
                      help="skip larger sizes once a warm call takes longer")
  common_args.output(parser, None)
  args = parser.parse_args()

  config = PlannerConfig(routing=args.routing)
  rows = []
  for per_agent in [int(v) for v in args.per_agent.split(",")]:
    rng = np.random.default_rng(args.seed)
    batch, side = make_batch(rng, per_agent, args.agents, args.batch)
    key = jax.random.key(args.seed)
    call = lambda batch=batch, key=key: planner.plan_batch(batch, key, config)
    t0 = time.perf_counter()
    out = jax.block_until_ready(call())
    first = time.perf_counter() - t0
    runs = [timed_stages(call) for _ in range(args.repeats)]
    total = statistics.median(r[1] for r in runs)
    stage_s = {name: statistics.median(r[0][name] for r in runs) for name in _STAGES}
    live = np.asarray(out.waypoint_mask).sum(1) / np.asarray(batch.agent_mask).sum(1)
    row = dict(per_agent_target=per_agent, side=side,
               per_agent=float(np.mean(live)), first_call_s=first,
               warm_s=total, per_scenario_s=total / args.batch,
               stage_s={k: round(v, 4) for k, v in stage_s.items() if v > 0})
    rows.append(row)
    print(json.dumps(row), flush=True)
    if total > args.max_seconds:
      print(f"warm call {total:.1f} s > --max-seconds: larger sizes skipped")
      break

  xs = [r["per_agent"] for r in rows]
  exponents = {}
  for name in list(_STAGES) + ["warm"]:
    ys = [r["warm_s"] if name == "warm" else r["stage_s"].get(name, 0.0) for r in rows]
    if all(y > 0 for y in ys) and len(ys) > 1:
      steps, fit = slopes(xs, ys)
      exponents[name] = dict(steps=[round(s, 2) for s in steps], fit=round(fit, 2))
  print("\nwaypoints per agent:", " ".join(f"{x:.0f}" for x in xs))
  print(f"{'stage':18s} {'seconds per size':40s} exponent (steps; fit)")
  for name, e in exponents.items():
    ys = [r["warm_s"] if name == "warm" else r["stage_s"].get(name, 0.0) for r in rows]
    print(f"{name:18s} {' '.join(f'{y:8.3f}' for y in ys):40s} "
          f"{', '.join(str(s) for s in e['steps'])}; {e['fit']}")
  result = dict(routing=args.routing, agents=args.agents, batch=args.batch,
                rows=rows, exponents=exponents, cpu_count=os.cpu_count())
  if args.out:
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
      json.dump(result, f, indent=1)


if __name__ == "__main__":
  main()
