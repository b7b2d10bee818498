"""Resilience to failure: coverage missions that lose agents on the way.

Part one is the paper's Fig. 6: six agents cover a map; agent E (index 4)
fails part-way; the team notices it `failure_timeout_s` later, re-plans over
the unexplored map with the five left and still covers everything. Part two
repeats it on random maps with 1 to K - 1 failures at random times (uniform
over the failure-free mission's duration, random agents): every mission
should still complete, at a time cost against the same scenario without a
failure. Coverage mode, perfect sensor (one look makes a cell certain).
The missions plan and re-plan with the paper's planner
(`PlannerConfig(routing="paper")`, pinned).
"""
from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from kctss_jax import viz
from kctss_jax.mission import simulate_batch
from kctss_jax.planner import plan_batch
from kctss_jax.scenario import from_grid, stack
from kctss_jax.studies import common
from kctss_jax.types import MissionConfig, PlannerConfig

NAME = "resilience"
NUM_AGENTS = 6


def fig6_scenario():
  """A 40x40 m map with four rooms' worth of walls; six agents in two groups."""
  free = np.ones((40, 40), bool)
  free[19:21, 0:16] = False
  free[19:21, 24:40] = False
  free[0:12, 19:21] = False
  free[28:40, 19:21] = False
  free[8:12, 6:12] = False
  free[28:33, 28:34] = False
  xy = np.array([[2.5, 2.5], [5.5, 2.5], [2.5, 5.5], [37.5, 37.5], [34.5, 37.5],
                 [37.5, 34.5]])
  speed = np.array([1.0, 1.5, 0.8, 1.2, 2.0, 1.0])
  fov = np.array([3.0, 3.0, 5.0, 3.0, 5.0, 3.0])
  return from_grid(free, xy, speed, fov)


def mission_config(max_time_s: float) -> MissionConfig:
  return MissionConfig(mode="coverage", dt_s=0.5, p_detect=1.0, max_time_s=max_time_s,
                       failure_timeout_s=5.0, replan_share=0.5, replan_check_s=1.0,
                       planner=PlannerConfig(routing="paper"))


def _failure_rows(rng, fig6, group, t0, who, fail_at, k):
  """The second call's rows: the Fig. 6 failure, then 1..K-1 failures.

  Returns:
    (scenarios, failure times per row, (m, scenario) per random row, the
    row of the first call each row's key comes from).
  """
  n = len(group)
  rows_s, rows_f, counts, row_keys = [fig6], [np.full(k, np.inf)], [], [0]
  rows_f[0][who] = fail_at
  for m in range(1, k):
    for i in range(n):
      f = np.full(k, np.inf)
      agents = rng.choice(k, m, replace=False)
      f[agents] = rng.uniform(0.0, t0[i], m)
      rows_s.append(group[i])
      rows_f.append(f)
      counts.append((m, i))
      row_keys.append(i + 1)
  return rows_s, rows_f, counts, row_keys


def _tables(base_n, res_f, rows_f, counts, t0, k):
  """Markdown rows, CSV rows and per failure count stats."""
  n = len(t0)
  t_f = np.asarray(res_f.completion_time_s, float)
  comp_f = np.asarray(res_f.complete)
  md_rows, csv_rows, per_m = [], [], []
  base_ok = np.asarray(base_n.complete)
  md_rows.append((0, n, f"{int(base_ok.sum())}/{n}", common.pm(t0.mean(), t0.std()),
                  "1.00", "-"))
  for i in range(n):
    csv_rows.append((0, i, "", bool(base_ok[i]), t0[i], 1.0, int(base_n.replans[i])))
  for m in range(1, k):
    idx = [j for j, (mm, _) in enumerate(counts) if mm == m]
    ratio = t_f[idx] / t0[[counts[j][1] for j in idx]]
    ok = comp_f[idx]
    per_m.append(dict(failures=m, complete=int(ok.sum()), total=len(idx),
                      time_mean_s=t_f[idx].mean(), ratio_mean=ratio.mean(),
                      ratio_max=ratio.max(),
                      replans_mean=float(np.asarray(res_f.replans)[idx].mean())))
    md_rows.append((m, len(idx), f"{int(ok.sum())}/{len(idx)}",
                    common.pm(t_f[idx].mean(), t_f[idx].std()),
                    f"{ratio.mean():.2f} (max {ratio.max():.2f})",
                    common.fmt(float(np.asarray(res_f.replans)[idx].mean()), 1)))
    for j in idx:
      finite = rows_f[j][np.isfinite(rows_f[j])]
      csv_rows.append((m, counts[j][1], " ".join(f"{v:.1f}" for v in finite),
                       bool(comp_f[j]), t_f[j], t_f[j] / t0[counts[j][1]],
                       int(res_f.replans[j])))

  return md_rows, csv_rows, per_m


def _figure(fig6, plan6, who, fail_at, fig6_curves, t_free, fig6_time_fail,
            config, counts, t_f, t0, k, n, side):
  """The first plan, the Fig. 6 coverage curves, the time ratios."""
  fig, axes = common.new_figure(3, 1, size=(4.6, 4.2))
  viz.plot_plan(fig6, jax.tree_util.tree_map(lambda x: x[0], plan6), ax=axes[0, 0],
                title=f"first plan; agent {chr(65 + who)} fails at {fail_at:.0f} s")
  xy = np.asarray(fig6.agents_xy)[who]
  axes[0, 0].plot(xy[0], xy[1], "x", color="r", ms=14, mew=3)
  ax = axes[0, 1]
  t = (np.arange(len(fig6_curves[0])) + 1) * config.dt_s
  ax.plot(t, fig6_curves[0], label=f"no failure: {t_free:.0f} s")
  ax.plot(t, fig6_curves[1], label=f"{chr(65 + who)} fails: {fig6_time_fail:.0f} s")
  ax.axvline(fail_at, color="r", ls=":", lw=1, label="failure")
  ax.axvline(fail_at + config.failure_timeout_s, color="k", ls=":", lw=1, label="noticed, re-plan")
  ax.set_xlim(0, 1.1 * max(t_free, fig6_time_fail))
  ax.set_xlabel("time (s)")
  ax.set_ylabel("share of cells covered")
  ax.set_title(f"Fig. 6 setting, {k} agents")
  ax.legend(fontsize=8)
  ax = axes[0, 2]
  ratios = [t_f[[j for j, (mm, _) in enumerate(counts) if mm == m]] /
            t0[[i for mm, i in counts if mm == m]] for m in range(1, k)]
  ax.boxplot(ratios, positions=range(1, k))
  ax.axhline(1.0, color="k", ls=":", lw=1)
  ax.set_xlabel("failed agents (random times)")
  ax.set_ylabel("completion time / failure-free")
  ax.set_title(f"{n} random {side}x{side} maps, {k} agents")
  return fig


def run(out_dir: str = "results", *, quick: bool = False, scenarios: int | None = None) -> dict:
  """Runs both parts and writes resilience.md, resilience.csv, resilience.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/resilience/.
    quick: 3 agents on 16x16 maps, 1 random scenario, 1..2 failures (for tests).
    scenarios: random scenarios in part two (default 12).

  Returns:
    Summary dict: the Fig. 6 mission with and without the failure, and per
    failure count the completed share and the time cost.
  """
  t_start = time.perf_counter()
  k = 3 if quick else NUM_AGENTS
  n = scenarios or (1 if quick else 12)
  side = 16 if quick else 40
  config = dataclasses.replace(mission_config(400.0 if quick else 1500.0), replan_batch="pow2",
                               replan_check_s=2.0)
  rng = np.random.default_rng(6)

  # Part one: Fig. 6, one failure of agent E at a third of the failure-free time.
  fig6 = (common.hetero_scenario(rng, common.obstacle_map(rng, side), k) if quick
          else fig6_scenario())
  who = min(4, k - 1)
  group = [common.hetero_scenario(rng, common.obstacle_map(rng, side, max_side_frac=0.2), k)
           for _ in range(n)]
  # Call one: every scenario without a failure (row 0 is the Fig. 6 setting).
  keys_n = jax.random.split(jax.random.key(60), n + 1)
  base_s, base_n = common.timed(simulate_batch, stack([fig6] + group), keys_n, config)
  t0_all = np.asarray(base_n.completion_time_s, float)
  t_free = float(t0_all[0])
  fail_at = float(round(t_free / 3.0))
  t0 = t0_all[1:]
  # Call two: the Fig. 6 failure, then 1..K-1 failures at random times.
  rows_s, rows_f, counts, row_keys = _failure_rows(rng, fig6, group, t0, who,
                                                  fail_at, k)
  keys_f = keys_n[np.asarray(row_keys)]
  fail_s, res_all = common.timed(simulate_batch, stack(rows_s), keys_f, config,
                                 np.asarray(rows_f))
  fig6_time_fail = float(res_all.completion_time_s[0])
  fig6_complete = bool(res_all.complete[0])
  fig6_replans = int(res_all.replans[0])
  fig6_curves = (np.asarray(base_n.coverage_curve[0]), np.asarray(res_all.coverage_curve[0]))
  res_f = jax.tree_util.tree_map(lambda x: x[1:], res_all)
  rows_f = rows_f[1:]
  plan6 = plan_batch(stack([fig6]), keys_n[:1], config.planner)
  base_n = jax.tree_util.tree_map(lambda x: x[1:], base_n)
  t_f = np.asarray(res_f.completion_time_s, float)
  comp_f = np.asarray(res_f.complete)
  md_rows, csv_rows, per_m = _tables(base_n, res_f, rows_f, counts, t0, k)

  fig = _figure(fig6, plan6, who, fail_at, fig6_curves, t_free, fig6_time_fail,
                config, counts, t_f, t0, k, n, side)
  complete_all = bool(comp_f.all() and np.asarray(base_n.complete).all()
                      and fig6_complete)
  notes = (
      f"Fig. 6 setting: {k} agents, agent {chr(65 + who)} fails at {fail_at:.0f} s "
      f"(a third of the failure-free {t_free:.1f} s); the mission "
      f"{'completes' if fig6_complete else 'does NOT complete'} at "
      f"{fig6_time_fail:.1f} s ({fig6_replans} re-plans). "
      f"Random part: {n} maps of {side}x{side} cells with rectangles, speeds 0.5-2 m/s, "
      "FoV 3/5/7 cells; for m failures, m distinct random agents fail at times "
      "uniform over the failure-free completion time. Coverage mode, perfect sensor, "
      "failure noticed after 5 s, re-plan also when half the working team is done. "
      f"Every mission complete: {complete_all}.")
  summary = dict(title="Resilience to failure (coverage missions)", study=NAME, quick=quick,
                 agents=k, fig6=dict(failure_time_s=fail_at, agent=who,
                                     time_no_failure_s=t_free,
                                     time_failure_s=fig6_time_fail,
                                     complete=fig6_complete, replans=fig6_replans),
                 per_failures=per_m, all_complete=complete_all,
                 simulate_s=dict(no_failure=base_s, failures=fail_s),
                 run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("failures", "missions", "complete", "completion time (s)",
                 "time / failure-free", "re-plans"),
      md_rows=md_rows, csv_header=("failures", "scenario", "failure_times_s", "complete",
                                   "completion_time_s", "ratio_to_failure_free", "replans"),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
