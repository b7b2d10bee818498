"""Digests of plans, missions and sweep rows over fixed scenarios and keys.

Run it before and after a change that must not change behaviour, and compare
the two JSON files: every output array is hashed (sha256 of its bytes, with
its dtype and shape), and the sweep rows are kept as text.

  python experiments/check_identical.py --out /tmp/identical_before.json
  python experiments/check_identical.py --out /tmp/identical_after.json \
      --compare /tmp/identical_before.json

Cases: random batches of two sizes, one batch planned in chunks, one scenario
on a MovingAI map, a mission batch (whole and chunked, with failures, and
its planner-call counts), a stream of chunks, and a small planning and
mission sweep.
"""
from __future__ import annotations

import argparse
import functools
import hashlib
import json
import os
import sys
import tempfile

import jax
import numpy as np

import kctss_jax
from kctss_jax import scenario, sweep
from kctss_jax.formats import movingai
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig

HERE = os.path.dirname(os.path.abspath(__file__))
ROOM = os.path.join(HERE, "scenarios", "room-32-32-4.map")
FAST = PlannerConfig(tsp=TSPConfig(steps=16, population=4, children=2))


def digest(tree) -> dict:
  """sha256 of every leaf's bytes, keyed by field name."""
  flat, _ = jax.tree_util.tree_flatten_with_path(tree)
  out = {}
  for path, leaf in flat:
    arr = np.asarray(leaf)
    h = hashlib.sha256(arr.tobytes()).hexdigest()
    out[jax.tree_util.keystr(path)] = f"{arr.dtype}{list(arr.shape)}:{h}"
  return out


def random_batch(seed: int, num: int, size: int, agents: int):
  rng = np.random.default_rng(seed)
  return kctss_jax.stack([
      scenario.random_scenario(rng, height=size, width=size + 2,
                               num_agents=agents) for _ in range(num)])


def map_scenario():
  grid = movingai.load_movingai(ROOM)
  free = grid.free
  region = scenario.largest_region(free)
  cells = np.argwhere(region)
  rng = np.random.default_rng(5)
  pick = cells[rng.choice(len(cells), size=3, replace=False)]
  xy = (pick[:, ::-1] + 0.5) * grid.cell_size
  return scenario.from_grid(free, xy, [0.8, 1.2, 2.0], [3.0, 5.0, 3.0],
                            cell_size=grid.cell_size)


def simulate(batch, key, config, **kw):
  """simulate_batch's result, and its planner-call counts where it gives them."""
  try:
    out, stats = kctss_jax.simulate_batch(batch, key, config,
                                          return_stats=True, **kw)
    stats = dict(stats) if isinstance(stats, dict) else stats._asdict()
  except TypeError:
    from kctss_jax import mission  # pylint: disable=g-import-not-at-top
    out = kctss_jax.simulate_batch(batch, key, config, **kw)
    stats = dict(mission.STATS)
  counts = {k: stats[k] for k in ("planner_calls", "scenarios_planned",
                                  "scenarios_planned_padded", "segments")}
  return out, counts


def cases() -> dict:
  # One scenario shape (12 x 14 cells, 3 agents) and one solver effort
  # throughout, so that batches of 2 and 3 rows share compiled programs.
  res = {}
  key = jax.random.key(3)
  b3 = random_batch(0, 3, 12, 3)
  res["plan_b3"] = digest(kctss_jax.plan_batch(b3, key, FAST))
  res["plan_b3_chunk2"] = digest(kctss_jax.plan_batch(b3, key, FAST,
                                                      chunk_size=2))
  b2 = random_batch(1, 2, 12, 3)
  res["plan_b2_nocomp"] = digest(kctss_jax.plan_batch(
      b2, jax.random.key(7), PlannerConfig(use_competency=False, tsp=FAST.tsp)))
  res["plan_map"] = digest(kctss_jax.plan(map_scenario(), jax.random.key(11),
                                          FAST))

  mconf = MissionConfig(dt_s=1.0, max_time_s=120.0, planner=FAST)
  fails = np.array([[np.inf, 8.0, np.inf], [3.0, np.inf, np.inf],
                    [np.inf, np.inf, np.inf]])
  out, counts = simulate(b3, jax.random.key(5), mconf, failures=fails)
  res["mission_b3"] = digest(out)
  res["mission_b3_counts"] = counts
  out, _ = simulate(b3, jax.random.key(5), mconf, failures=fails,
                    chunk_size=2)
  res["mission_b3_chunk2"] = digest(out)

  try:
    from kctss_jax import parallel  # pylint: disable=g-import-not-at-top
    stream = functools.partial(parallel.stream, stack=kctss_jax.stack)
  except ImportError:  # before the parallel package
    from kctss_jax import distributed  # pylint: disable=g-import-not-at-top
    stream = distributed.stream
  parts = {}
  for start, stop, p in stream(kctss_jax.unstack(b3), jax.random.key(3),
                               lambda s, k: kctss_jax.plan_batch(s, k, FAST),
                               num=3, chunk_size=2):
    parts[f"{start}-{stop}"] = digest(p)
  res["stream_b3_chunk2"] = parts

  effort = dict(tsp_steps=16, tsp_population=4, tsp_children=2)
  with tempfile.TemporaryDirectory() as tmp:
    for name, spec in (
        ("sweep_plan", sweep.SweepSpec(
            maps=("random-12x14",), agents=(3,), teams=("both", "speed"),
            seeds=3, batch=2, **effort)),
        ("sweep_mission", sweep.SweepSpec(
            maps=("random-12x14",), agents=(3,), failure_rates=(0.0, 0.5),
            seeds=2, batch=2, mission="coverage", dt_s=1.0, max_time_s=120.0,
            **effort))):
      path = os.path.join(tmp, name + ".csv")
      run = getattr(sweep, "run_to_file", None) or sweep.run_sweep
      run(spec, path, progress=None)
      with open(path, encoding="utf-8") as f:
        res[name] = f.read().splitlines()
  return res


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", required=True, help="JSON file to write")
  parser.add_argument("--compare", help="an earlier JSON file to compare to")
  args = parser.parse_args(argv)
  res = cases()
  with open(args.out, "w", encoding="utf-8") as f:
    json.dump(res, f, indent=1, sort_keys=True)
  if args.compare:
    with open(args.compare, encoding="utf-8") as f:
      before = json.load(f)
    after = json.loads(json.dumps(res, sort_keys=True))
    diff = sorted(k for k in set(before) | set(after)
                  if before.get(k) != after.get(k))
    print("identical" if not diff else f"DIFFERENT: {diff}")
    return 1 if diff else 0
  print(f"wrote {args.out}: {len(res)} cases")
  return 0


if __name__ == "__main__":
  sys.exit(main())
