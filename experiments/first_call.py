"""First `plan_batch` call of a fresh process against its warm call.

Each run is a new Python process (the compilation cache and the stored
programs in ``--cache-dir``; the first run of an empty folder compiles):
it draws the `kctss` batch (``--batch`` random maps of ``--size`` cells,
``--agents`` agents, ``--obstacles`` rectangles, seed ``--seed``), calls
`plan_batch` three times and reports wall and CPU seconds (user + system)
of the import, of the first call and of the third. CPU seconds are the
steadier figure on a shared machine. Each call's XLA compilations are
counted (`compile_count.py`: JAX's monitoring events): programs compiled, seconds tracing,
lowering and compiling (summed over threads), compilation-cache hits;
``--programs N`` lists the first call's N costliest programs by name (a
stored program compiles as ``call``; ``KCTSS_PROGRAMS=0`` in the
environment compiles each under its function's name).

  PYTHONPATH=. python experiments/first_call.py --cache-dir /tmp/kc --runs 3
      [--routing paper|minmax] [--programs 10] [--out results/first_call.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time


def _cpu() -> float:
  use = resource.getrusage(resource.RUSAGE_SELF)
  return use.ru_utime + use.ru_stime


def child(args) -> dict:
  """One process: import, the batch, three calls."""
  w0, c0 = time.perf_counter(), _cpu()
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  from kctss_jax import planner, programs  # pylint: disable=g-import-not-at-top
  from kctss_jax import scenario as scenario_lib  # pylint: disable=g-import-not-at-top
  from kctss_jax.types import PlannerConfig  # pylint: disable=g-import-not-at-top
  w1, c1 = time.perf_counter(), _cpu()
  import compile_count  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(args.seed)
  batch = scenario_lib.stack([scenario_lib.random_scenario(
      rng, height=args.size, width=args.size, num_agents=args.agents,
      num_obstacles=args.obstacles) for _ in range(args.batch)])
  config = PlannerConfig() if args.routing is None else PlannerConfig(
      routing=args.routing)
  calls, compiled = [], []
  for _ in range(3):
    before = compile_count.snapshot()
    w, c = time.perf_counter(), _cpu()
    jax.block_until_ready(planner.plan_batch(batch, jax.random.key(args.seed), config))
    calls.append((time.perf_counter() - w, _cpu() - c))
    compiled.append(compile_count.since(before))
  compiled[0]["programs"] = compiled[0]["programs"][:args.programs]
  for entry in compiled[1:]:
    entry.pop("programs")
  return dict(import_wall_s=w1 - w0, import_cpu_s=c1 - c0,
              first_wall_s=calls[0][0], first_cpu_s=calls[0][1],
              warm_wall_s=calls[2][0], warm_cpu_s=calls[2][1],
              first_over_warm_wall=calls[0][0] / calls[2][0],
              first_over_warm_cpu=calls[0][1] / calls[2][1],
              load=os.getloadavg()[0], routing=config.routing,
              programs=programs.counts(),
              first_compiles=compiled[0], warm_compiles=compiled[2])


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--cache-dir", required=True,
                      help="KCTSS_CACHE_DIR of every run (a new folder: the "
                      "first run compiles)")
  parser.add_argument("--runs", type=int, default=3, help="fresh processes")
  parser.add_argument("--batch", type=int, default=16)
  parser.add_argument("--size", type=int, default=48)
  parser.add_argument("--agents", type=int, default=6)
  parser.add_argument("--obstacles", type=int, default=6)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--routing", choices=("paper", "minmax"), default=None,
                      help="the planner's routing (default: PlannerConfig's)")
  parser.add_argument("--programs", type=int, default=0,
                      help="list the first call's N costliest programs")
  parser.add_argument("--out", default=None, help="JSON file written")
  parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.child:
    print(json.dumps(child(args)))
    return
  env = dict(os.environ, KCTSS_CACHE_DIR=args.cache_dir)
  rows = []
  for i in range(args.runs):
    out = subprocess.run([sys.executable, __file__, "--child", *sys.argv[1:]],
                         env=env, check=True, capture_output=True, text=True)
    row = json.loads(out.stdout.strip().splitlines()[-1])
    rows.append(row)
    first = row["first_compiles"]
    print(f"run {i + 1}: first {row['first_wall_s']:.2f} s wall "
          f"{row['first_cpu_s']:.2f} s cpu, warm {row['warm_wall_s']:.2f} s wall "
          f"{row['warm_cpu_s']:.2f} s cpu, first/warm cpu "
          f"{row['first_over_warm_cpu']:.2f}, load {row['load']:.1f}, "
          f"{row['programs']}; first call: {first['compiles']} compiled "
          f"(trace {first['trace_s']:.1f} s, lower {first['lower_s']:.1f} s, "
          f"XLA {first['compile_s']:.1f} s), {first['cache_hits']} cache hits; "
          f"warm call: {row['warm_compiles']['compiles']} compiled", flush=True)
    for name, cost in first["programs"]:
      print(f"  {cost.get('compile_s', 0):7.2f} s XLA {cost.get('trace_s', 0):6.2f} s trace "
            f"{cost.get('lower_s', 0):6.2f} s lower x{int(cost.get('compiles', 0))}  {name}")
  warm_runs = rows[1:] or rows
  summary = dict(
      args=vars(args), runs=rows,
      median_first_over_warm_cpu=statistics.median(
          r["first_over_warm_cpu"] for r in warm_runs),
      median_first_over_warm_wall=statistics.median(
          r["first_over_warm_wall"] for r in warm_runs))
  print(json.dumps({k: v for k, v in summary.items() if k != "runs"}, indent=1))
  if args.out:
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    with open(args.out, "w") as f:
      json.dump(summary, f, indent=1)


if __name__ == "__main__":
  main()
