"""Sharded and chunked planning: throughput per device count, peak memory.

Two measurements, scenarios from `bench_plan.make_scenario` (rectangles on
square maps, speeds 0.5-2 m/s, FoVs from the unit FoV up):

  throughput  `plan_batch` on one batch over 1, 2, ... local devices, in one
              process started with XLA_FLAGS=--xla_force_host_platform_
              device_count=max(devices) (set here before JAX starts). Every
              device count is warmed up first (compile excluded); the timed
              repeats alternate between device counts; medians. The plans of
              every device count are checked to be the same bytes.
  memory      peak resident memory (ru_maxrss) of a fresh process per
              scenario count that plans N scenarios in chunks of `--chunk`
              with `kctss_jax.parallel.stream`: scenarios generated on the
              fly chunk by chunk, each chunk reduced to its makespans and WAFs
              (as a sweep writes rows), so memory should not grow with N.

  python experiments/bench_shard.py throughput --devices 1 2 --batch 32
  python experiments/bench_shard.py memory --num 256 4096 --chunk 64
  (--agents 50 --size 200 for the 200x200, 50-agent benchmark)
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

import common_args

HERE = os.path.dirname(os.path.abspath(__file__))


def _scenarios(first: int, num: int, args):
  """Scenario i from its own generator, so any chunking sees the same set."""
  import numpy as np  # pylint: disable=g-import-not-at-top
  sys.path.insert(0, HERE)
  from bench_plan import make_scenario  # pylint: disable=g-import-not-at-top
  for i in range(first, first + num):
    rng = np.random.default_rng([args.seed, i])
    yield make_scenario(rng, args.size, args.agents, args.unit_fov)


def _current_rss_gib():
  """Resident memory now (Linux /proc), else NaN."""
  try:
    with open("/proc/self/statm") as f:
      return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**30
  except (OSError, ValueError):
    return float("nan")


def _load():
  return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def throughput(args) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  import kctss_jax  # pylint: disable=g-import-not-at-top
  from kctss_jax import planner  # pylint: disable=g-import-not-at-top
  paper = kctss_jax.PlannerConfig(routing="paper")  # the README's figures
  batch = kctss_jax.stack(list(_scenarios(0, args.batch, args)))
  key = jax.random.key(args.seed)
  compile_s, times, plans = {}, {d: [] for d in args.devices}, {}
  for d in args.devices:
    t0 = time.perf_counter()
    plans[d] = jax.block_until_ready(planner.plan_batch(batch, key, paper, devices=d))
    compile_s[d] = time.perf_counter() - t0
    print(f"  {d} device(s): first call {compile_s[d]:.1f} s", flush=True)
  for r in range(args.repeats):
    for d in args.devices:
      t0 = time.perf_counter()
      jax.block_until_ready(planner.plan_batch(batch, key, paper, devices=d))
      times[d].append(time.perf_counter() - t0)
      print(f"  repeat {r + 1}: {d} device(s) {times[d][-1]:.2f} s", flush=True)
  ref = plans[args.devices[0]]
  same = all(np.asarray(ref[f]).tobytes() == np.asarray(plans[d][f]).tobytes()
             for d in args.devices for f in ref)
  base = statistics.median(times[args.devices[0]])
  return dict(
      mode="throughput", batch=args.batch, agents=args.agents, size=args.size,
      local_devices=len(jax.local_devices()), cpu_count=os.cpu_count(),
      load_1min_end=_load(), identical_plans=same,
      per_devices={str(d): dict(
          first_call_s=compile_s[d], runs_s=times[d],
          median_s=statistics.median(times[d]),
          scenarios_per_s=args.batch / statistics.median(times[d]),
          speedup_vs_first=base / statistics.median(times[d]))
                   for d in args.devices})


def memory_child(args) -> dict:
  import jax  # pylint: disable=g-import-not-at-top
  import numpy as np  # pylint: disable=g-import-not-at-top
  import kctss_jax  # pylint: disable=g-import-not-at-top
  from kctss_jax import parallel, planner  # pylint: disable=g-import-not-at-top
  from kctss_jax.tracing import count_traces  # pylint: disable=g-import-not-at-top
  paper = kctss_jax.PlannerConfig(routing="paper")  # the README's figures
  rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
  n = args.num[0]
  makespan, waf, chunk_s, trail = [], [], [], []
  t0 = time.perf_counter()
  last = t0
  traced = count_traces()
  counts = traced.__enter__()
  for _, stop, plan in parallel.stream(
      _scenarios(0, n, args), jax.random.key(args.seed),
      lambda s, k: planner.plan_batch(s, k, paper),
      stack=kctss_jax.stack, num=n, chunk_size=args.chunk):
    makespan.append(np.asarray(plan.makespan_s))
    waf.append(np.asarray(plan.waf))
    now = time.perf_counter()
    chunk_s.append(now - last)
    last = now
    # Programs traced so far: a peak that rises with them is compiled code
    # (new waypoint / TSP buckets), not data kept from earlier chunks.
    traces = sum(counts.values())
    trail.append(dict(scenarios=stop, peak_gib=rss(), now_gib=_current_rss_gib(),
                      traces=traces))
    print(f"  {stop}/{n} scenarios, {chunk_s[-1]:.1f} s, peak {rss():.2f} GiB, "
          f"now {trail[-1]['now_gib']:.2f} GiB, {traces} programs traced",
          file=sys.stderr, flush=True)
  traced.__exit__(None, None, None)
  total = time.perf_counter() - t0
  warm = chunk_s[1:] or chunk_s
  return dict(num=n, chunk=args.chunk, agents=args.agents, size=args.size,
              peak_rss_gib=rss(), seconds=total, first_chunk_s=chunk_s[0],
              warm_chunk_median_s=statistics.median(warm),
              warm_scenarios_per_s=args.chunk / statistics.median(warm),
              makespan_s_mean=float(np.concatenate(makespan).mean()),
              waf_mean=float(np.concatenate(waf).mean()),
              local_devices=len(jax.local_devices()), load_1min_end=_load(),
              per_chunk=trail)


def memory(args) -> dict:
  out = []
  for n in args.num:
    cmd = [sys.executable, os.path.abspath(__file__), "_memory_child", "--num",
           str(n), "--chunk", str(args.chunk), "--agents", str(args.agents),
           "--size", str(args.size), "--unit-fov", str(args.unit_fov),
           "--seed", str(args.seed)]
    print(f"{n} scenarios in chunks of {args.chunk}:", flush=True)
    proc = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=True)
    out.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    print(json.dumps(out[-1]), flush=True)
  return dict(mode="memory", runs=out,
              peak_ratio_last_over_first=out[-1]["peak_rss_gib"] / out[0]["peak_rss_gib"])


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("mode", choices=("throughput", "memory", "_memory_child"))
  parser.add_argument("--devices", type=int, nargs="+", default=[1, 2])
  common_args.workload(parser, batch=32)
  parser.add_argument("--num", type=int, nargs="+", default=[256, 4096])
  parser.add_argument("--chunk", type=int, default=64)
  common_args.workload(parser, agents=50, size=200)
  parser.add_argument("--unit-fov", type=int, default=5)
  common_args.runs(parser, repeats=3)
  common_args.output(parser, None,
                     "JSON file (default results/bench_shard_<mode>.json)")
  args = parser.parse_args()
  if args.mode == "_memory_child":
    print(json.dumps(memory_child(args)))
    return
  flags = os.environ.get("XLA_FLAGS", "")
  if (args.mode == "throughput"
      and "xla_force_host_platform_device_count" not in flags):
    os.environ["XLA_FLAGS"] = (
        f"{flags} --xla_force_host_platform_device_count={max(args.devices)}"
        .strip())
  result = throughput(args) if args.mode == "throughput" else memory(args)
  result["command"] = " ".join(sys.argv)
  print(json.dumps(result, indent=1))
  out = args.out or os.path.join("results", f"bench_shard_{args.mode}.json")
  os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
  with open(out, "w") as f:
    json.dump(result, f, indent=1)


if __name__ == "__main__":
  main()
