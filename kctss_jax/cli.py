"""The `kctss` command (one concept in one file: its parsers and commands).

With no command it plans a batch of random scenarios and prints a summary:
  kctss                      # 16 random 48x48 scenarios, 6 agents each
  kctss --batch 64 --agents 10 --size 80 --seed 3 --json results/plan.json

Commands:
  kctss plan --scenario FILE --out DIR       # a TOML scenario file
  kctss plan --map FILE --team FILE --out DIR  # a .map / ROS .yaml + a team
  kctss plan ... --set per_agent_tiling=true --set tsp.steps=64  # any setting
  kctss plan ... --scen FILE.scen --scen-index 10  # starts from MovingAI .scen
  kctss sweep --agents 3 6 --sizes 32 64 --seeds 20 --out results/sweep.csv
  kctss sweep --config sweep.toml            # the same from a TOML/YAML file
  kctss --routing paper; kctss plan ... --routing paper  # the paper's planner
  kctss reproduce waf --out results [--quick]  # one of the paper's studies
  kctss cache info | clear                   # the compilation cache; --version

Errors are one line on stderr. Exit codes: 0 done; 1 bad data or an I/O
error (a file that does not validate, an output that cannot be written);
2 a command line that does not parse; 130 interrupted (Ctrl-C). Output for
programs (JSON) goes to stdout only with `--json`; everything else on
stdout is for people, and progress goes to stderr.
"""
from __future__ import annotations

import argparse
import atexit
import gc
import importlib
import json
import os
import sys
import time

import jax
import numpy as np

import kctss_jax
from kctss_jax import cache, durable, programs
from kctss_jax import scenario as scenario_lib
from kctss_jax.types import PlannerConfig

# The commands' own modules (the planner, files, sweeps, devices) are
# imported by the command that needs them: `kctss` alone, the first command
# a user runs, does not wait for the others, and imports the planner while
# its stored programs are read (`run_batch`).

EXIT_DATA = 1  # bad input data or an I/O error
EXIT_USAGE = 2  # argparse's code for a command line that does not parse
EXIT_INTERRUPTED = 130  # 128 + SIGINT

# The random batch's flags (kctss without a command): dest -> default.
_BATCH_DEFAULTS = dict(batch=16, agents=6, size=48, obstacles=6, seed=0,
                       no_competency=False, routing=PlannerConfig().routing,
                       json=None)


def _positive(kind):
  def parse(text):
    value = kind(text)
    if value <= 0:
      raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value
  return parse


def _seed(text):
  value = int(text)
  if not 0 <= value < 2 ** 32:
    raise argparse.ArgumentTypeError(f"must be in 0 .. 2**32 - 1, got {text}")
  return value


def _setting(text):
  """`--set KEY=VALUE`: (section, name, value), checked by the field's type."""
  from kctss_jax.formats import config_fields  # pylint: disable=g-import-not-at-top
  try:
    key, value = config_fields.parse_assignment(text)
    found = config_fields.find_setting(key)
    if found is None:
      raise argparse.ArgumentTypeError(
          f"unknown setting {key!r}; {config_fields.known_keys()}")
    section, name, setting = found
    return section, name, config_fields.check_value(key, setting, value)
  except ValueError as e:
    raise argparse.ArgumentTypeError(str(e)) from None


def _add_batch_flags(parser):
  """The random batch's flags; defaults None so that use with a command shows."""
  parser.add_argument("--batch", type=_positive(int), help="scenarios in the batch (16)")
  parser.add_argument("--agents", type=_positive(int), help="agents per scenario (6)")
  parser.add_argument("--size", type=_positive(int), help="map side in cells (48)")
  parser.add_argument("--obstacles", type=int, help="rectangular obstacles per map (6)")
  parser.add_argument("--seed", type=_seed, help="random seed (0)")
  parser.add_argument("--no-competency", action="store_const", const=True,
                      help="cluster with eta = 1 (the paper's baseline)")
  parser.add_argument("--routing", choices=("minmax", "paper"),
                      help="the min-max team routing core (minmax, the default) "
                      "or the paper's clusters + one TSP each (paper)")
  parser.add_argument("--json", metavar="PATH",
                      help="also write the per-scenario results as JSON")


def _add_plan_parser(sub):
  plan = sub.add_parser(
      "plan", help="plan one scenario from files and write the plan",
      description="Plan one scenario (a TOML scenario file, or a map file and "
      "a TOML team file) and write plan.json, plan.csv, route.csv (the dense "
      "collision-free route), one ROS nav_msgs/Path YAML per agent, "
      "plan.geojson (plans from latitude/longitude) and plan.png to --out, "
      "as one folder: an older plan there is replaced whole, a folder "
      "holding other files is refused.")
  plan.add_argument("--scenario", metavar="FILE",
                    help="TOML scenario file (map, team, prior, mission)")
  plan.add_argument("--map", metavar="FILE",
                    help="MovingAI .map or ROS map_server .yaml (with --team)")
  plan.add_argument("--team", metavar="FILE",
                    help="TOML file with [[team]] tables (with --map)")
  plan.add_argument("--out", metavar="DIR", required=True, help="output folder")
  plan.add_argument("--seed", dest="plan_seed", type=_seed, default=None,
                    help="PRNG seed (default: the file's mission.seed)")
  plan.add_argument("--routing", dest="plan_routing", choices=("minmax", "paper"),
                    default=None, help="overrides [mission] routing of the file "
                    "(default minmax: the min-max team routing core; paper: the "
                    "paper's clusters + one TSP each)")
  plan.add_argument("--no-png", action="store_true", help="skip the figure")
  plan.add_argument("--ros", type=int, choices=(1, 2), default=2,
                    help="ROS version of path_<name>.yaml: 2 (default; "
                    "header.stamp.sec/nanosec) or 1 (seq, secs/nsecs)")
  plan.add_argument("--json", dest="plan_json", action="store_true",
                    help="print a JSON summary on stdout instead of the table")
  plan.add_argument("--scen", metavar="FILE",
                    help="MovingAI .scen file: the team's starts from its "
                    "problems (from --scen-index on, one per agent)")
  plan.add_argument("--scen-index", type=int, metavar="I", default=None,
                    help="first .scen problem used (0 = the line after "
                    "`version`; default: the file's team.scen_index or 0)")
  plan.add_argument("--set", dest="plan_set", action="append", default=[],
                    type=_setting, metavar="KEY=VALUE",
                    help="a planner setting as in the file's [mission] table "
                    "(any PlannerConfig field, e.g. per_agent_tiling=true, "
                    "competency_exponent=0.5; tsp.steps=64 for TSPConfig) or "
                    "simulation.FIELD=VALUE for a MissionConfig field; "
                    "repeatable; overrides the file")
  plan.add_argument("--animate", metavar="GIF", default=None,
                    help="also write a GIF of the team driving the plan "
                    "(needs the image extra)")


def _add_other_parsers(sub):
  rep = sub.add_parser(
      "reproduce", help="run one of the paper's studies",
      description="Run one of the paper's studies (table1, table2, waf, "
      "scaling, resilience, maps; or all) and write its table (Markdown and "
      "CSV) and figure (PNG) under OUT/NAME/.")
  rep.add_argument("name", metavar="NAME", help="the study, or `all`")
  rep.add_argument("--out", metavar="DIR", default="results",
                   help="parent folder of the study's folder (default results)")
  rep.add_argument("--quick", action="store_true",
                   help="tiny sizes (a check that the study runs), not the study")
  rep.add_argument("--json", dest="rep_json", action="store_true",
                   help="print the studies' summaries as one JSON object on stdout")
  cache_parser = sub.add_parser(
      "cache", help="the persistent compilation cache: info or clear",
      description="Show (info) or empty (clear) the folder where compiled "
      "programs are kept between processes (KCTSS_CACHE_DIR; KCTSS_CACHE=0 "
      "turns it off).")
  cache_parser.add_argument("action", choices=("info", "clear"))
  cache_parser.add_argument("--json", dest="cache_json", action="store_true",
                            help="print the result as JSON on stdout")


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="kctss", description="Plan a batch of random heterogeneous KC-TSS "
      "scenarios in one batched call and print a summary table; or run one of "
      "the commands below. Exit codes: 0 done, 1 bad data or I/O error, 2 bad "
      "command line, 130 interrupted.")
  parser.add_argument("--version", action="version",
                      version=f"kctss {kctss_jax.__version__}")
  _add_batch_flags(parser)
  sub = parser.add_subparsers(dest="command", metavar="[COMMAND]",
                              help="optional; without one, plan a random batch")
  _add_plan_parser(sub)
  _add_sweep_parser(sub)
  _add_other_parsers(sub)
  return parser


# Sweep flags: dest -> (flags, argparse keywords). Every default is None, so
# that a flag left out takes the config file's value (or the spec default).
_SWEEP_FLAGS = {
    "maps": (("--maps",), dict(nargs="+", metavar="FILE",
                               help="map files (MovingAI .map, ROS .yaml) or "
                               "random-HxW")),
    "sizes": (("--sizes",), dict(nargs="+", type=_positive(int), metavar="N",
                                 help="random N x N maps (default 32)")),
    "agents": (("--agents",), dict(nargs="+", type=_positive(int), metavar="K",
                                   help="team sizes (default 3)")),
    "teams": (("--teams",), dict(nargs="+", metavar="MAKEUP",
                                 help="homogeneous, speed, fov, both (default "
                                 "both)")),
    "competency": (("--competency",), dict(
        nargs="+", metavar="with|without",
        help="plan with and/or without coverage competency (default with)")),
    "failure_rates": (("--failure-rates",), dict(
        nargs="+", type=float, metavar="P",
        help="chance each agent fails during the mission (needs --mission)")),
    "seeds": (("--seeds",), dict(type=_positive(int), metavar="N",
                                 help="Monte Carlo scenarios per setting "
                                 "(default 8)")),
    "first_seed": (("--first-seed",), dict(type=int, metavar="S",
                                           help="first seed (default 0)")),
    "batch": (("--batch",), dict(type=_positive(int), metavar="B",
                                 help="scenarios per batched call (default 8)")),
    "mission": (("--mission",), dict(
        choices=("coverage", "search"),
        help="simulate missions (mission metrics) instead of planning only")),
    "obstacles": (("--obstacles",), dict(type=int, metavar="N",
                                         help="rectangles per random map "
                                         "(default 4)")),
    "speed_range": (("--speed-range",), dict(nargs=2, type=float,
                                             metavar=("LOW", "HIGH"),
                                             help="m/s (default 0.5 2)")),
    "fov_cells_range": (("--fov-cells-range",), dict(
        nargs=2, type=int, metavar=("LOW", "HIGH"),
        help="FoV side in cells (default 3 7)")),
    "dt_s": (("--dt-s",), dict(type=float, metavar="S", help="mission time step (0.5)")),
    "max_time_s": (("--max-time-s",), dict(type=float, metavar="S",
                                           help="mission time limit (3600)")),
    "set": (("--set",), dict(
        nargs="+", metavar="KEY=VALUE",
        help="further PlannerConfig fields (e.g. per_agent_tiling=true) and "
        "simulation.FIELD=VALUE for MissionConfig fields, as `kctss plan --set`")),
    "tsp_steps": (("--tsp-steps",), dict(type=int, metavar="N", help="TSP search steps "
                                         "(default: per cluster size)")),
    "tsp_population": (("--tsp-population",), dict(type=int, metavar="N",
                                                   help="with --tsp-steps (6)")),
    "tsp_children": (("--tsp-children",), dict(type=int, metavar="N",
                                               help="with --tsp-steps (4)")),
    "max_waypoints": (("--max-waypoints",), dict(
        type=int, metavar="N", help="fixed waypoint capacity (default: per batch)")),
    "competency_exponent": (("--competency-exponent",), dict(
        type=float, metavar="Q", help="clustering weights eta ** Q (default 1, the "
        "paper's; 0.5 splits the area in proportion to the sweep rate)")),
    "routing": (("--routing",), dict(
        choices=("minmax", "paper"), help="split and order the waypoints by the "
        "min-max team routing core (minmax, the default) or by the paper's "
        "clusters + one TSP each (paper; results files written before minmax "
        "became the default hold paper rows)")),
}


def _add_sweep_parser(sub):
  sweep = sub.add_parser(
      "sweep", help="a resumable grid of settings x Monte Carlo scenarios",
      description="A grid of settings (maps, team sizes and make-ups, "
      "competency, failure rates) times N Monte Carlo scenarios, one batched "
      "call per batch, each appended to the results file (.csv or .jsonl); "
      "the same command resumes. Flags override the config file.")
  sweep.add_argument("--config", metavar="FILE",
                     help="TOML or flat YAML file of sweep settings")
  sweep.add_argument("--out", metavar="PATH", dest="sweep_out",
                     help="results file, .csv or .jsonl (default "
                     "results/sweep.csv)")
  for dest, (flags, kwargs) in _SWEEP_FLAGS.items():
    sweep.add_argument(*flags, dest="sweep_" + dest, default=None, **kwargs)
  sweep.add_argument("--list", action="store_true",
                     help="print the work items and how many are done; run nothing")
  sweep.add_argument("--no-progress", action="store_true",
                     help="no progress bar on stderr")
  dist = sweep.add_argument_group(
      "devices and processes",
      "Each batch is sharded over the local devices. For several processes, "
      "give each the same flags plus the coordinator, the process count and "
      "its id (or KCTSS_COORDINATOR, KCTSS_NUM_PROCESSES, KCTSS_PROCESS_ID; "
      "SLURM's srun sets them); the results file must be on a shared "
      "filesystem; process 0 merges the part files.")
  dist.add_argument("--devices", type=_positive(int), metavar="N",
                    help="shard each batch over the first N local devices "
                    "(default: all)")
  dist.add_argument("--coordinator", metavar="HOST:PORT",
                    help="address of process 0's coordinator")
  dist.add_argument("--num-processes", type=_positive(int), metavar="N",
                    help="processes in the job")
  dist.add_argument("--process-id", type=int, metavar="I",
                    help="this process, 0 to N-1")


def summary_rows(batch, plan_) -> list[dict]:
  # Read each field back once (indexing a device array per row would compile
  # a slicing program per shape).
  agent_mask, free = np.asarray(batch.agent_mask), np.asarray(batch.free)
  waypoints = np.asarray(plan_.waypoint_mask).sum(axis=1)
  makespan, waf = np.asarray(plan_.makespan_s), np.asarray(plan_.waf)
  length, rev = np.asarray(plan_.route_length_m), np.asarray(plan_.reversed_route)
  rows = []
  for i in range(free.shape[0]):
    live = agent_mask[i]
    rows.append(dict(
        scenario=i, agents=int(live.sum()), free_cells=int(free[i].sum()),
        waypoints=int(waypoints[i]), makespan_s=float(makespan[i]),
        waf=float(waf[i]), longest_route_m=float(np.max(length[i][live])),
        reversed=int(rev[i].sum())))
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


def _plan_summary(record: dict, elapsed: float, written: dict, out: str) -> dict:
  agents = [dict(name=a["name"], waypoints=len(a["waypoints"]),
                 route_length_m=a["route_length_m"],
                 finish_s=a.get("return_s", a["arrival_s"][-1] if a["arrival_s"]
                                else 0.0))
            for a in record["agents"]]
  return dict(makespan_s=record["makespan_s"], waf=record["waf"], agents=agents,
              planning_s=elapsed, out=out, files=sorted(written))


def _print_plan(summary: dict) -> None:
  print(f"{'agent':>12} {'waypts':>6} {'route_m':>9} {'finish_s':>9}")
  for a in summary["agents"]:
    print(f"{a['name']:>12} {a['waypoints']:>6} {a['route_length_m']:>9.1f} "
          f"{a['finish_s']:>9.1f}")
  print(f"\nmakespan {summary['makespan_s']:.1f} s, WAF {summary['waf']:.3f}; "
        f"planned in {summary['planning_s']:.1f} s; wrote "
        f"{', '.join(summary['files'])} to {summary['out']}")


def run_plan(args, parser) -> int:
  """`kctss plan`: one scenario from files, plan files out (one folder)."""
  from kctss_jax.formats import plan_export, scenario_file  # pylint: disable=g-import-not-at-top
  if args.scenario and (args.map or args.team):
    parser.error("plan: give either --scenario or --map with --team, not both")
  if not args.scenario and not (args.map and args.team):
    parser.error("plan: give --scenario FILE, or --map FILE and --team FILE")
  if args.scen_index is not None and not args.scen:
    parser.error("plan: --scen-index needs --scen FILE")
  if args.scen_index is not None and args.scen_index < 0:
    parser.error(f"plan: --scen-index must be >= 0, got {args.scen_index}")
  scen = (os.path.abspath(args.scen), args.scen_index) if args.scen else None
  spec = (scenario_file.load_scenario(args.scenario, scen=scen) if args.scenario
          else scenario_file.load_map_and_team(args.map, args.team, scen=scen))
  for section, name, value in args.plan_set:
    getattr(spec, section)[name] = value
  if args.plan_seed is not None:
    spec.mission["seed"] = args.plan_seed
  if args.plan_routing is not None:
    spec.mission["routing"] = args.plan_routing
  spec.mission_config()  # the settings together, before the long part
  out = plan_export.check_out_dir(args.out)  # before the long part
  if args.animate:
    from kctss_jax import animation  # pylint: disable=g-import-not-at-top
    animation.check_gif_path(args.animate)
  h, w = spec.grid_map.shape
  print(f"kctss plan: {len(spec.team)} agents on a {h}x{w} map "
        f"({int(spec.grid_map.free.sum())} free cells) ...", file=sys.stderr,
        flush=True)
  t0 = time.perf_counter()
  scenario, plan_, config = scenario_file.plan_scenario(
      spec, jax.random.key(spec.seed))
  jax.block_until_ready(plan_)
  elapsed = time.perf_counter() - t0
  if not int(np.asarray(plan_.waypoint_mask).sum()):
    raise ValueError(f"{spec.source}: the plan has no waypoints: no free cell's "
                     "entropy exceeds mission.entropy_threshold (check [prior])")
  files = plan_export.plan_files(spec, scenario, plan_, config=config,
                                 png=not args.no_png, ros=args.ros)
  written = plan_export.write_folder(out, files)
  if args.animate:
    animation.animate_mission(scenario, plan_, args.animate, config=config)
  summary = _plan_summary(json.loads(files["plan.json"]), elapsed, written,
                          args.out)
  if args.plan_json:
    print(json.dumps(summary, indent=1))
  else:
    _print_plan(summary)
  return 0


def sweep_options(args) -> tuple[dict, str]:
  """The sweep's settings (config file, then flags) and the results path."""
  from kctss_jax import sweep as sweep_lib  # pylint: disable=g-import-not-at-top
  options = sweep_lib.read_config(args.config) if args.config else {}
  flags = {dest: getattr(args, "sweep_" + dest) for dest in _SWEEP_FLAGS}
  if flags["maps"] is not None or flags["sizes"] is not None:
    options.pop("maps", None)
    options.pop("sizes", None)
  options.update({k: v for k, v in flags.items() if v is not None})
  out = args.sweep_out or options.pop("out", None) or "results/sweep.csv"
  options.pop("out", None)
  return options, out


def format_summary(entries: list[dict]) -> str:
  """Per-setting means and stds (from `sweep.summarize`) as a text table."""
  if not entries:
    return "(no rows)"
  names = [k for k in entries[0] if k.endswith("_mean")]
  head = ["map", "agents", "team", "competency", "failure_rate", "n"]
  cells = [[str(e[h]) for h in head] + [
      f"{e[m]:.3f} +- {e[m[:-5] + '_std']:.3f}" for m in names] for e in entries]
  titles = head + [m[:-5] for m in names]
  widths = [max(len(t), *(len(c[i]) for c in cells)) for i, t in enumerate(titles)]
  lines = ["  ".join(t.rjust(w) for t, w in zip(titles, widths))]
  lines.append("-" * len(lines[0]))
  lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
  return "\n".join(lines)


def run_sweep(args) -> int:
  """`kctss sweep`: run or resume a sweep into its results file."""
  from kctss_jax import parallel  # pylint: disable=g-import-not-at-top
  from kctss_jax import sweep as sweep_lib  # pylint: disable=g-import-not-at-top
  try:
    options, out = sweep_options(args)
    spec = sweep_lib.spec_from_options(options)
    items = sweep_lib.work_items(spec)
    pid, count = (0, 1) if args.list else parallel.initialize(
        args.coordinator, args.num_processes, args.process_id)
    devices = parallel.resolve_devices(args.devices)
    if args.list:
      rows, _ = sweep_lib.read_results(out, spec.columns)
      done = {sweep_lib.row_key(r) for r in rows}
      for it in items:
        mark = "done" if sweep_lib.item_key(it) in done else "todo"
        print(f"{mark}  " + "  ".join(f"{k}={v}" for k, v in zip(
            sweep_lib.KEY_COLUMNS, sweep_lib.item_key(it))))
      print(f"{len(items)} work items, {sum(sweep_lib.item_key(it) in done for it in items)} "
            f"done in {out}")
      return 0
    where = f", process {pid} of {count}" if count > 1 else ""
    print(f"kctss sweep: {len(items)} scenarios ({len(items) // spec.seeds} "
          f"settings x {spec.seeds} seeds), mode {spec.mode}, batches of "
          f"{spec.batch} over {len(devices)} device(s){where} -> {out}",
          file=sys.stderr, flush=True)
    stats = sweep_lib.run_job(
        spec, out, progress=None if args.no_progress else sys.stderr,
        devices=args.devices)
    if pid != 0:
      print(f"process {pid}: {stats['ran']} scenarios run in "
            f"{stats['batches']} batches ({stats['seconds']:.1f} s); process 0 "
            f"merged them into {out}")
      return 0
    rows, _ = sweep_lib.read_results(out, spec.columns)
  except ValueError as e:
    print(f"kctss sweep: error: {e}", file=sys.stderr)
    return 1
  wanted = {sweep_lib.item_key(it) for it in items}
  print(format_summary(sweep_lib.summarize(
      [r for r in rows if sweep_lib.row_key(r) in wanted], spec)))
  by = f" by process 0 of {stats['process_count']}" if stats["process_count"] > 1 else ""
  print(f"\n{stats['ran']} scenarios run{by} in {stats['batches']} batches "
        f"({stats['seconds']:.1f} s), {stats['skipped']} already in {out}")
  return 0


def run_reproduce(args) -> int:
  """`kctss reproduce NAME`: one study's table and figure under OUT/NAME/."""
  studies = importlib.import_module("kctss_jax.studies")
  names = list(studies.NAMES) if args.name == "all" else [args.name]
  for name in names:
    if name not in studies.NAMES:
      print(f"kctss reproduce: error: NAME: unknown study {name!r}; expected "
            f"one of {', '.join(studies.NAMES)} or all", file=sys.stderr)
      return EXIT_USAGE
  summaries = {}
  for name in names:
    print(f"kctss reproduce: {name}{' (quick)' if args.quick else ''} -> "
          f"{os.path.join(args.out, name)}", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    try:
      summaries[name] = studies.run(name, args.out, quick=args.quick)
    except (ValueError, OSError) as e:
      print(f"kctss reproduce: error: {name}: {e}", file=sys.stderr)
      return EXIT_DATA
    done = (f"{name}: done in {time.perf_counter() - t0:.1f} s; outputs in "
            f"{os.path.join(args.out, name)}")
    print(done, file=sys.stderr if args.rep_json else sys.stdout, flush=True)
  if args.rep_json:
    print(json.dumps(summaries, indent=1, default=str))
  return 0


def run_cache(args) -> int:
  """`kctss cache info|clear`."""
  if args.action == "clear":
    result = dict(cache.info(), removed=cache.clear())
    text = f"removed {result['removed']} entries from {result['dir']}"
  else:
    result = cache.info()
    text = (f"dir: {result['dir']}\nenabled: {'yes' if result['enabled'] else 'no'}"
            f"\nentries: {result['entries']}\nprograms: {result['programs']}"
            f"\nexecutables: {result['executables']}"
            f"\nsize: "
            f"{result['bytes'] / 2 ** 20:.1f} MiB")
  print(json.dumps(result, indent=1) if args.cache_json else text)
  return 0


def run_batch(args) -> int:
  """`kctss` alone: a random batch, planned in one call, as a table."""
  rng = np.random.default_rng(args.seed)
  print(f"kctss: planning {args.batch} scenarios of {args.size}x{args.size} "
        f"cells, {args.agents} agents each ...", file=sys.stderr, flush=True)
  # The last run with these flags names the programs planning will use:
  # they are read from the cache while the scenarios are drawn.
  tag = " ".join(f"{k}={getattr(args, k)!r}" for k in sorted(_BATCH_DEFAULTS)
                 if k != "json")
  with programs.expect("kctss " + tag):
    from kctss_jax import planner  # pylint: disable=g-import-not-at-top
    scenarios = [scenario_lib.random_scenario(
        rng, height=args.size, width=args.size, num_agents=args.agents,
        num_obstacles=args.obstacles) for _ in range(args.batch)]
    batch = scenario_lib.stack(scenarios)
    config = PlannerConfig(use_competency=not args.no_competency,
                           routing=args.routing)
    t0 = time.perf_counter()
    plan_ = planner.plan_batch(batch, jax.random.key(args.seed), config)
    jax.block_until_ready(plan_)
    elapsed = time.perf_counter() - t0
  rows = summary_rows(batch, plan_)
  print(format_table(rows))
  print(f"\nplanned {args.batch} scenarios in {elapsed:.1f} s (compilation "
        "included; a second call with the same sizes reuses it)")
  if args.json:
    text = json.dumps(dict(args=vars(args), elapsed_s=elapsed, scenarios=rows),
                      indent=1)
    durable.atomic_write(args.json, (text + "\n").encode())
  return 0


def _batch_flags_with_command(args, parser) -> None:
  """Refuses the random batch's flags before a command (they would be lost)."""
  given = [k for k in _BATCH_DEFAULTS if getattr(args, k) is not None]
  if args.command and given:
    flag = "--" + given[0].replace("_", "-")
    parser.error(f"{flag} is an option of the random batch (kctss without a "
                 f"command); for `{args.command}` put options after the "
                 f"command, e.g. kctss {args.command} {flag} ...")
  for k, v in _BATCH_DEFAULTS.items():
    if getattr(args, k) is None:
      setattr(args, k, v)


def _dispatch(args, parser) -> int:
  if args.command == "plan":
    return run_plan(args, parser)
  if args.command == "sweep":
    return run_sweep(args)
  if args.command == "reproduce":
    return run_reproduce(args)
  if args.command == "cache":
    return run_cache(args)
  return run_batch(args)


def main(argv=None) -> int:
  """Runs `kctss`; returns the exit code (argparse exits 2 by itself).

  With ``argv`` None the process is the command: it ends here, once the
  output is flushed and the exit handlers have run (`_end_process`).
  """
  parser = build_parser()
  args = parser.parse_args(argv)
  _batch_flags_with_command(args, parser)
  if argv is None:
    # The modules' objects (JAX's are many) live as long as the process:
    # kept out of the garbage collector's full passes (~0.1 s each). A
    # caller passing argv keeps its collector as it is.
    gc.freeze()
  name = "kctss" + (f" {args.command}" if args.command else "")
  try:
    code = _dispatch(args, parser)
  except KeyboardInterrupt:
    print(f"{name}: interrupted", file=sys.stderr)
    code = EXIT_INTERRUPTED
  except (ValueError, OSError) as e:
    message = " ".join(str(e).split())  # one line
    print(f"{name}: error: {message}", file=sys.stderr)
    code = EXIT_DATA
  if argv is None:
    _end_process(code)
  return code


def _end_process(code: int) -> None:
  """Exits with ``code`` without tearing the interpreter down.

  Output is flushed and the exit handlers run (JAX's, logging's, the stored
  programs' readers); what is skipped is freeing every module's objects one
  by one (the compiled programs' memory among them: ~0.5 s of a warm
  `kctss`), which the system reclaims at once.
  """
  for stream in (sys.stdout, sys.stderr):
    try:
      stream.flush()
    except (OSError, ValueError):  # a closed pipe or stream
      pass
  atexit._run_exitfuncs()  # pylint: disable=protected-access
  for stream in (sys.stdout, sys.stderr):
    try:
      stream.flush()
    except (OSError, ValueError):
      pass
  os._exit(code)


if __name__ == "__main__":
  sys.exit(main())
