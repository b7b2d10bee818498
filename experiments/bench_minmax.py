"""Makespan and planning time of PlannerConfig(routing="minmax") against "paper".

Both plan the same batch in the same process; each is called once to compile,
then timed warm (the median of --repeats calls is reported, the compile apart).

  python experiments/bench_minmax.py kctss      # the `kctss` default batch
  python experiments/bench_minmax.py scopp      # SCoPP's 13-robot map
  python experiments/bench_minmax.py room       # room-32-32-4, 4 agents

Cases:
  kctss: 16 random 48x48 scenarios of 6 agents (rng seed 0, key 0), as `kctss`.
  scopp: SCoPP's cells (`scopp_makespan.load_scenario`), --keys copies with
    keys split from key 0.
  room: the shipped MovingAI room-32-32-4 map, --keys random teams of 4.

  --travel neighbours all_pairs   also plans "minmax" with the all-pairs
                                  travel matrix, in the same process
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import jax
import numpy as np

import common_args
import compile_count
import scopp_makespan
from kctss_jax import data, minmax_stage, planner
from kctss_jax.tracing import count_traces
from kctss_jax import scenario as scenario_lib
from kctss_jax.types import PlannerConfig


def _kctss_batch(_keys: int):
  rng = np.random.default_rng(0)
  scenarios = [scenario_lib.random_scenario(rng, height=48, width=48, num_agents=6,
                                            num_obstacles=6) for _ in range(16)]
  return scenario_lib.stack(scenarios), jax.random.key(0)


def _scopp_batch(keys: int):
  s = scopp_makespan.load_scenario()
  return scenario_lib.stack([s] * keys), jax.random.split(jax.random.key(0), keys)


def _room_batch(keys: int):
  free = data.load_map("room-32-32-4").free
  rng = np.random.default_rng(1)
  scenarios = [scenario_lib.random_scenario(rng, free=free, num_agents=4)
               for _ in range(keys)]
  return scenario_lib.stack(scenarios), jax.random.split(jax.random.key(0), keys)


CASES = {"kctss": _kctss_batch, "scopp": _scopp_batch, "room": _room_batch}


def _timed(batch, key, config):
  t = time.perf_counter()
  plan = planner.plan_batch(batch, key, config)
  jax.block_until_ready(plan)
  return time.perf_counter() - t, plan


def run(case: str, keys: int, repeats: int, travel=("neighbours",)) -> dict:
  """Plans the case with both routings; returns makespans and times.

  ``travel`` lists the `minmax_stage` travel methods to plan "minmax" with:
  the first is reported as "minmax", the others as "minmax_<method>".
  """
  batch, key = CASES[case](keys)
  out = {"case": case}
  runs = [("paper", "paper", None)] + [
      ("minmax" if i == 0 else f"minmax_{m}", "minmax", m)
      for i, m in enumerate(travel)]
  for name, routing, method in runs:
    config = PlannerConfig(routing=routing)
    if method is not None:
      minmax_stage.TRAVEL_METHOD = method
    with count_traces() as traces, compile_count.counting() as compiled:
      first, plan = _timed(batch, key, config)
    warm = [_timed(batch, key, config)[0] for _ in range(repeats)]
    makespan = np.asarray(plan.makespan_s)
    out[name] = dict(
        warm_s=statistics.median(warm), compile_s=first - statistics.median(warm),
        makespan_s=makespan.round(2).tolist(), makespan_mean_s=float(makespan.mean()),
        waf_mean=float(np.asarray(plan.waf).mean()),
        waypoints=np.asarray(plan.waypoint_mask).sum(1).tolist(),
        programs_traced=sum(traces.values()), first_call_compiled=compiled)
    print(name, json.dumps(out[name]), file=sys.stderr, flush=True)
  minmax_stage.TRAVEL_METHOD = travel[0]
  out["makespan_ratio_mean"] = float(np.mean(
      np.asarray(out["minmax"]["makespan_s"]) / np.asarray(out["paper"]["makespan_s"])))
  out["warm_time_ratio"] = out["minmax"]["warm_s"] / out["paper"]["warm_s"]
  for m in travel[1:]:
    out[f"warm_time_ratio_{m}"] = out[f"minmax_{m}"]["warm_s"] / out["paper"]["warm_s"]
  return out


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("case", choices=sorted(CASES))
  parser.add_argument("--keys", type=int, default=4,
                      help="scenarios of the scopp and room cases")
  parser.add_argument("--repeats", type=int, default=1,
                      help="warm runs timed (the median is reported)")
  parser.add_argument("--travel", nargs="+", default=["neighbours"],
                      choices=minmax_stage.METHODS,
                      help="travel methods of the minmax stage to plan with "
                      "(the first is reported as minmax)")
  common_args.output(parser, None, "also write the result as JSON here")
  args = parser.parse_args(argv)
  out = run(args.case, args.keys, args.repeats, tuple(args.travel))
  text = json.dumps(out, indent=1)
  print(text)
  if args.out:
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
      f.write(text + "\n")


if __name__ == "__main__":
  main()
