"""Beyond the paper: per-agent FoV tiling and fitted competency, in missions.

Random heterogeneous scenarios (speeds 0.5-2 m/s, FoVs of 3-9 cells with a
3 and a 9 in every team, random starts, rectangular obstacles), whole
coverage-mode missions with `kctss_jax.simulate_batch`, planner variants on
the same scenarios and keys in one run (default: the first four):

- paper: unit tiles, the paper's competency `eta = SR_min / SR`;
- tiling: per-agent FoV tiling (`PlannerConfig.per_agent_tiling`);
- tuned: weights fitted to the completion-time surrogate
  (`PlannerConfig.tuned_competency`);
- both;
- root: weights `eta ** 0.5` (`PlannerConfig.competency_exponent`), areas in
  proportion to the sweep rate; root_tiling: that with the tiling
  (`--variants paper,root,root_tiling`).

The variants are planner config switches, so re-plans during a mission use
them too. Reports completion time and WAF (mean, std, quartiles), the paired
ratio of each variant's completion time to the paper's per scenario (mean,
median, share of scenarios slower, the worst), the planned makespan, and the
wall time per variant; writes JSON and a figure.

  python experiments/beyond.py [--batch 256 --agents 6 --size 32]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import numpy as np

import common_args
import kctss_jax
from kctss_jax.types import MissionConfig, PlannerConfig, TSPConfig

VARIANTS = {
    "paper": dict(),
    "tiling": dict(per_agent_tiling=True),
    "tuned": dict(tuned_competency=True),
    "both": dict(per_agent_tiling=True, tuned_competency=True),
    "root": dict(competency_exponent=0.5),
    "root_tiling": dict(competency_exponent=0.5, per_agent_tiling=True),
}


def make_scenario(rng, size, num_agents, fovs=(3, 5, 7, 9)):
  """Map with size // 8 rectangles; speeds 0.5-2 m/s; FoVs 3-9 cells.

  Two random agents get the smallest and the largest FoV, so every team
  spans the whole factor of 3.
  """
  return kctss_jax.random_scenario(
      rng, height=size, width=size, num_agents=num_agents,
      num_obstacles=size // 8, max_obstacle_side=max(3, size // 6),
      fov_cells=fovs, unit_fov="span")


def summary(values):
  v = np.asarray(values, np.float64)
  q1, med, q3 = np.percentile(v, [25, 50, 75])
  return dict(mean=float(v.mean()), std=float(v.std()), median=float(med),
              q1=float(q1), q3=float(q3), min=float(v.min()), max=float(v.max()))


def paired(times, base):
  ratio = np.asarray(times, np.float64) / np.asarray(base, np.float64)
  worst = int(np.argmax(ratio))
  return dict(mean_ratio=float(ratio.mean()), median_ratio=float(np.median(ratio)),
              ratio_of_means=float(np.mean(times) / np.mean(base)),
              share_slower=float(np.mean(ratio > 1.0)),
              worst=dict(index=worst, ratio=float(ratio[worst]),
                         time_s=float(times[worst]), paper_s=float(base[worst])))


def figure(path, results, names):
  import matplotlib  # pylint: disable=g-import-not-at-top
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
  base = np.asarray(results["paper"]["completion_time_s"])
  axes[0].boxplot([results[n]["completion_time_s"] for n in names],
                  tick_labels=names, showmeans=True)
  axes[0].set_ylabel("mission completion time (s)")
  axes[0].set_title("completion time")
  for n in names[1:]:
    ratio = np.sort(np.asarray(results[n]["completion_time_s"]) / base)
    axes[1].plot(ratio, np.linspace(0, 1, len(ratio)), label=n)
  axes[1].axvline(1.0, color="k", lw=0.8)
  axes[1].axvline(0.8, color="k", lw=0.8, ls=":")
  axes[1].set_xlabel("completion time / paper's (same scenario)")
  axes[1].set_ylabel("share of scenarios")
  axes[1].set_title("paired ratio, CDF")
  axes[1].legend()
  axes[2].boxplot([results[n]["waf"] for n in names], tick_labels=names,
                  showmeans=True)
  axes[2].set_ylabel("WAF of swept areas")
  axes[2].set_title("WAF")
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def write_report(args, names, results):
  """Summaries of the variants run so far, written to `args.out`."""
  names = [n for n in names if n in results]
  base = np.asarray(results["paper"]["completion_time_s"])
  base_plan = np.asarray(results["paper"]["planned_makespan_s"])
  report = dict(
      batch=args.batch, agents=args.agents, size=args.size, seed=args.seed,
      speeds_mps=[0.5, 2.0], fov_cells=[3, 5, 7, 9],
      config=dict(tsp_steps=args.tsp_steps, replan_check_s=args.check_s,
                  max_time_s=args.max_time_s, dt_s=MissionConfig().dt_s,
                  p_detect=MissionConfig().p_detect,
                  replan_share=MissionConfig().replan_share),
      cpu_count=os.cpu_count(), variants={})
  for name in names:
    r = results[name]
    t = np.asarray(r["completion_time_s"])
    report["variants"][name] = dict(
        completion_time_s=summary(t), waf=summary(r["waf"]),
        planned_makespan_s=summary(r["planned_makespan_s"]),
        planned_waypoints=summary(r["planned_waypoints"]),
        paired_vs_paper=paired(t, base),
        planned_paired_vs_paper=paired(np.asarray(r["planned_makespan_s"]), base_plan),
        incomplete=int(len(t) - np.sum(r["complete"])),
        replans_mean=float(np.mean(r["replans"])),
        mission_wall_s=r["mission_wall_s"], plan_wall_s=r["plan_wall_s"],
        stats=r["stats"])
  if "both" in results:
    report["bar"] = dict(
        target="both cuts mean completion time by >= 20% vs paper",
        cut=1.0 - report["variants"]["both"]["paired_vs_paper"]["ratio_of_means"])
  report["per_scenario"] = {n: dict(completion_time_s=results[n]["completion_time_s"],
                                    planned_makespan_s=results[n]["planned_makespan_s"],
                                    waf=results[n]["waf"]) for n in names}
  os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
  with open(args.out, "w") as f:
    json.dump(report, f, indent=1)
  return report


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  common_args.workload(parser, batch=256, agents=6, size=32)
  common_args.tsp_steps(parser)
  parser.add_argument("--check-s", type=float, default=5.0)
  parser.add_argument("--max-time-s", type=float, default=1800.0)
  parser.add_argument("--variants", default="paper,tiling,tuned,both")
  common_args.runs(parser)
  common_args.output(parser, "results/beyond/beyond.json")
  parser.add_argument("--figure", default="results/beyond/beyond.png")
  args = parser.parse_args()
  names = args.variants.split(",")
  if names[0] != "paper" or any(n not in VARIANTS for n in names):
    parser.error(f"--variants: paper first, then any of {list(VARIANTS)}")

  rng = np.random.default_rng(args.seed)
  batch = kctss_jax.stack([make_scenario(rng, args.size, args.agents)
                           for _ in range(args.batch)])
  key = jax.random.key(args.seed)
  # Every variant is an option of the paper's planner.
  base_planner = PlannerConfig(tsp=TSPConfig(steps=args.tsp_steps, population=4,
                                             children=2, chunk=16), routing="paper")
  results = {}
  for name in names:
    config = MissionConfig(
        mode="coverage", replan_check_s=args.check_s, max_time_s=args.max_time_s,
        planner=dataclasses.replace(base_planner, **VARIANTS[name]))
    t0 = time.perf_counter()
    first = jax.block_until_ready(
        kctss_jax.plan_batch(batch, jax.random.key(args.seed + 1), config.planner))
    plan_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    out, stats = kctss_jax.simulate_batch(batch, key, config,
                                          return_stats=True)
    jax.block_until_ready(out)
    wall = time.perf_counter() - t0
    stats = stats._asdict()
    times = np.asarray(out.completion_time_s)
    results[name] = dict(
        completion_time_s=times.tolist(), waf=np.asarray(out.waf).tolist(),
        complete=np.asarray(out.complete).tolist(),
        replans=np.asarray(out.replans).tolist(),
        planned_makespan_s=np.asarray(first.makespan_s).tolist(),
        planned_waypoints=np.asarray(first.waypoint_mask).sum(1).tolist(),
        mission_wall_s=wall, plan_wall_s=plan_s, stats=stats)
    print(f"{name:7s} completion {times.mean():7.1f} s (sd {times.std():.1f})  "
          f"WAF {np.mean(out.waf):.3f}  planned {np.mean(first.makespan_s):.1f} s  "
          f"incomplete {int((~np.asarray(out.complete)).sum())}  "
          f"mission {wall:.0f} s  plan {plan_s:.0f} s", flush=True)
    report = write_report(args, names, results)

  print(json.dumps({n: dict(mean_s=v["completion_time_s"]["mean"],
                            waf=v["waf"]["mean"],
                            **{k: v["paired_vs_paper"][k] for k in
                               ("mean_ratio", "ratio_of_means", "share_slower")},
                            worst=v["paired_vs_paper"]["worst"])
                    for n, v in report["variants"].items()}, indent=1))
  if "bar" in report:
    print(f"bar: cut {100 * report['bar']['cut']:.1f}% (target >= 20%)")
  if args.figure:
    os.makedirs(os.path.dirname(args.figure) or ".", exist_ok=True)
    figure(args.figure, results, names)


if __name__ == "__main__":
  main()
