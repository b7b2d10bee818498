"""The `kctss` command.

With no subcommand it plans a batch of random scenarios and prints a summary:

  kctss                      # 16 random 48x48 scenarios, 6 agents each
  kctss --batch 64 --agents 10 --size 80 --seed 3 --json results/plan.json

Subcommands:

  kctss plan --scenario FILE --out DIR       # a TOML scenario file
  kctss plan --map FILE --team FILE --out DIR  # a .map / ROS .yaml + a team
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import numpy as np

from kctss_jax import planner
from kctss_jax import scenario as scenario_lib
from kctss_jax.types import PlannerConfig


def _positive(kind):
  def parse(text):
    value = kind(text)
    if value <= 0:
      raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value
  return parse


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="kctss", description="Plan a batch of random heterogeneous KC-TSS "
      "scenarios in one batched call and print a summary table.")
  parser.add_argument("--batch", type=_positive(int), default=16,
                      help="scenarios in the batch (default 16)")
  parser.add_argument("--agents", type=_positive(int), default=6,
                      help="agents per scenario (default 6)")
  parser.add_argument("--size", type=_positive(int), default=48,
                      help="map side in cells (default 48)")
  parser.add_argument("--obstacles", type=int, default=6,
                      help="rectangular obstacles per map (default 6)")
  parser.add_argument("--seed", type=int, default=0, help="random seed")
  parser.add_argument("--no-competency", action="store_true",
                      help="cluster with eta = 1 (the paper's baseline)")
  parser.add_argument("--json", metavar="PATH",
                      help="also write the per-scenario results as JSON")
  sub = parser.add_subparsers(dest="command", metavar="[COMMAND]",
                              help="optional; without one, plan a random batch")
  plan = sub.add_parser(
      "plan", help="plan one scenario from files and write the plan",
      description="Plan one scenario (a TOML scenario file, or a map file and "
      "a TOML team file) and write plan.json, plan.csv, one ROS nav_msgs/Path "
      "YAML per agent and plan.png to --out.")
  plan.add_argument("--scenario", metavar="FILE",
                    help="TOML scenario file (map, team, prior, mission)")
  plan.add_argument("--map", metavar="FILE",
                    help="MovingAI .map or ROS map_server .yaml (with --team)")
  plan.add_argument("--team", metavar="FILE",
                    help="TOML file with [[team]] tables (with --map)")
  plan.add_argument("--out", metavar="DIR", required=True,
                    help="output folder")
  plan.add_argument("--seed", type=int, default=None,
                    help="PRNG seed (default: the file's mission.seed)")
  plan.add_argument("--no-png", action="store_true", help="skip the figure")
  return parser


def summary_rows(batch, plan_) -> list[dict]:
  rows = []
  for i in range(np.shape(batch.free)[0]):
    live = np.asarray(batch.agent_mask[i])
    rows.append(dict(
        scenario=i, agents=int(live.sum()),
        free_cells=int(np.asarray(batch.free[i]).sum()),
        waypoints=int(np.asarray(plan_.waypoint_mask[i]).sum()),
        makespan_s=float(plan_.makespan_s[i]), waf=float(plan_.waf[i]),
        longest_route_m=float(np.max(np.asarray(plan_.route_length_m[i])[live])),
        reversed=int(np.asarray(plan_.reversed_route[i]).sum())))
  return rows


def format_table(rows: list[dict]) -> str:
  header = f"{'scenario':>8} {'agents':>6} {'free':>6} {'waypts':>6} " \
           f"{'makespan_s':>10} {'WAF':>6} {'longest_m':>9} {'rev':>4}"
  lines = [header, "-" * len(header)]
  for r in rows:
    lines.append(f"{r['scenario']:>8} {r['agents']:>6} {r['free_cells']:>6} "
                 f"{r['waypoints']:>6} {r['makespan_s']:>10.1f} {r['waf']:>6.3f} "
                 f"{r['longest_route_m']:>9.1f} {r['reversed']:>4}")
  ms = np.array([r["makespan_s"] for r in rows])
  wf = np.array([r["waf"] for r in rows])
  lines.append("-" * len(header))
  lines.append(f"{'mean':>8} {'':>6} {'':>6} {'':>6} {ms.mean():>10.1f} {wf.mean():>6.3f}")
  lines.append(f"{'std':>8} {'':>6} {'':>6} {'':>6} {ms.std():>10.1f} {wf.std():>6.3f}")
  return "\n".join(lines)


def run_plan(args, parser) -> int:
  """`kctss plan`: one scenario from files, plan files out."""
  from kctss_jax import io as io_lib  # pylint: disable=g-import-not-at-top
  if args.scenario and (args.map or args.team):
    parser.error("plan: give either --scenario or --map with --team, not both")
  if not args.scenario and not (args.map and args.team):
    parser.error("plan: give --scenario FILE, or --map FILE and --team FILE")
  try:
    spec = (io_lib.load_scenario(args.scenario) if args.scenario
            else io_lib.load_map_and_team(args.map, args.team))
    if args.seed is not None:
      spec.mission["seed"] = args.seed
    h, w = spec.grid_map.shape
    print(f"kctss plan: {len(spec.team)} agents on a {h}x{w} map "
          f"({int(spec.grid_map.free.sum())} free cells) ...", file=sys.stderr,
          flush=True)
    t0 = time.perf_counter()
    scenario, plan_, config = io_lib.plan_scenario(
        spec, jax.random.key(spec.seed))
    jax.block_until_ready(plan_)
    elapsed = time.perf_counter() - t0
    written = io_lib.write_plan(args.out, spec, scenario, plan_, config=config,
                                png=not args.no_png)
  except ValueError as e:
    print(f"kctss plan: error: {e}", file=sys.stderr)
    return 2
  record = io_lib.load_plan(written["plan.json"])
  print(f"{'agent':>12} {'waypts':>6} {'route_m':>9} {'finish_s':>9}")
  for a in record["agents"]:
    finish = a["arrival_s"][-1] if len(a["arrival_s"]) else 0.0
    print(f"{a['name']:>12} {len(a['waypoints']):>6} {a['route_length_m']:>9.1f} "
          f"{finish:>9.1f}")
  print(f"\nmakespan {float(plan_.makespan_s):.1f} s, WAF {float(plan_.waf):.3f}; "
        f"planned in {elapsed:.1f} s; wrote {', '.join(sorted(written))} to "
        f"{args.out}")
  return 0


def main(argv=None) -> int:
  parser = build_parser()
  args = parser.parse_args(argv)
  if args.command == "plan":
    return run_plan(args, parser)
  rng = np.random.default_rng(args.seed)
  print(f"kctss: planning {args.batch} scenarios of {args.size}x{args.size} "
        f"cells, {args.agents} agents each ...", file=sys.stderr, flush=True)
  scenarios = [scenario_lib.random_scenario(
      rng, height=args.size, width=args.size, num_agents=args.agents,
      num_obstacles=args.obstacles) for _ in range(args.batch)]
  batch = scenario_lib.stack(scenarios)
  config = PlannerConfig(use_competency=not args.no_competency)
  t0 = time.perf_counter()
  plan_ = planner.plan_batch(batch, jax.random.key(args.seed), config)
  jax.block_until_ready(plan_)
  elapsed = time.perf_counter() - t0
  rows = summary_rows(batch, plan_)
  print(format_table(rows))
  print(f"\nplanned {args.batch} scenarios in {elapsed:.1f} s (compilation "
        "included; a second call with the same sizes reuses it)")
  if args.json:
    os.makedirs(os.path.dirname(args.json) or ".", exist_ok=True)
    with open(args.json, "w") as f:
      json.dump(dict(args=vars(args), elapsed_s=elapsed, scenarios=rows), f, indent=1)
  return 0


if __name__ == "__main__":
  sys.exit(main())
