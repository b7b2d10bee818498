"""WAF against the number of agents (the paper's Fig. 7, six team sizes).

For each team size, random heterogeneous scenarios (rectangular obstacles,
random start cells, speeds uniform in 0.5-2 m/s, FoV sides of 3, 5 or 7 cells
with the first agent at 3) on a square map whose side grows with the team so
that each agent has a comparable share. The WAF is the planner's, over the
allocated area of the first plan (`Plan.waf`); all the scenarios of one size
are planned in one `plan_batch` call. The paper reports WAF below 0.4 in all
six cases.
"""
from __future__ import annotations

import time

import jax
import numpy as np

from kctss_jax.planner import plan_batch
from kctss_jax.scenario import stack
from kctss_jax.studies import common
from kctss_jax.types import PlannerConfig

NAME = "waf"
AGENTS = (3, 5, 10, 20, 50, 100)
# Map side (cells, 1 m) per team size.
SIDES = {3: 40, 5: 48, 10: 64, 20: 96, 50: 160, 100: 200}
PAPER_BOUND = 0.4


def scenarios(num_agents: int, side: int, count: int, seed: int):
  """`count` random heterogeneous scenarios of one size."""
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(count):
    free = common.obstacle_map(rng, side)
    out.append(common.hetero_scenario(rng, free, num_agents))
  return out


def run(out_dir: str = "results", *, quick: bool = False, count: int | None = None,
        agents=None) -> dict:
  """Runs the study and writes waf.md, waf.csv, waf.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/waf/.
    quick: team sizes 3 and 5 on 24x24 maps, 4 scenarios each (for tests).
    count: scenarios per team size (default 100, quick 4).
    agents: team sizes (default `AGENTS`).

  Returns:
    Summary dict: per team size the mean, std, quantiles and max of the WAF.
  """
  t_start = time.perf_counter()
  agents = tuple(agents or ((3, 5) if quick else AGENTS))
  count = count or (4 if quick else 100)
  md_rows, csv_rows, stats = [], [], []
  for i, k in enumerate(agents):
    side = 24 if quick else SIDES.get(k, 200)
    batch = stack(scenarios(k, side, count, seed=1000 + k))
    keys = jax.random.split(jax.random.key(k), count)
    secs, plan = common.timed(plan_batch, batch, keys, PlannerConfig())
    w = np.asarray(plan.waf, np.float64)
    q = np.quantile(w, (0.05, 0.25, 0.5, 0.75, 0.95))
    stats.append(dict(agents=k, side=side, scenarios=count, mean=w.mean(), std=w.std(),
                      q05=q[0], q25=q[1], median=q[2], q75=q[3], q95=q[4],
                      max=w.max(), share_below_bound=float(np.mean(w < PAPER_BOUND)),
                      plan_s=secs, values=w))
    md_rows.append((k, f"{side}x{side}", count, common.pm(w.mean(), w.std(), 3),
                    common.fmt(q[2], 3), f"{q[0]:.3f} - {q[4]:.3f}", common.fmt(w.max(), 3),
                    f"{100 * np.mean(w < PAPER_BOUND):.0f}%", common.fmt(secs, 1)))
    for j, v in enumerate(w):
      csv_rows.append((k, side, j, v, float(plan.makespan_s[j])))
  means = np.array([s["mean"] for s in stats])
  below = bool(np.all(means < PAPER_BOUND))
  fig, axes = common.new_figure(1, 1, size=(6.0, 4.0))
  ax = axes[0, 0]
  ax.boxplot([s["values"] for s in stats], positions=range(len(stats)), widths=0.5,
             whis=(5, 95), showfliers=True, flierprops=dict(markersize=2))
  ax.plot(range(len(stats)), means, "o-", color="C1", label="mean")
  ax.axhline(PAPER_BOUND, color="k", ls="--", lw=1, label="paper's bound 0.4")
  ax.set_xticks(range(len(stats)), [str(s["agents"]) for s in stats])
  ax.set_xlabel("number of agents")
  ax.set_ylabel("WAF of the first plan")
  ax.set_title(f"WAF vs team size ({count} random scenarios each)")
  ax.legend()
  notes = (
      f"{count} random scenarios per team size; box: quartiles, whiskers: 5-95%. "
      "WAF = std / mean of A_i * eta_i over the agents (A_i: allocated area of "
      "agent i, eta_i its competency; 0 = area split in exact proportion to "
      "sweep rate); see the README's WAF section. "
      f"Mean WAF {'below' if below else 'not below'} {PAPER_BOUND} at every size "
      f"(largest mean {means.max():.3f}).")
  summary = dict(title="WAF against the number of agents", study=NAME, quick=quick,
                 stats=[{k: v for k, v in s.items() if k != "values"} for s in stats],
                 all_means_below_bound=below, run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("agents", "map (cells)", "scenarios", "WAF mean +- std", "median",
                 "5% - 95%", "max", "below 0.4", "plan_batch (s)"),
      md_rows=md_rows, csv_header=("agents", "side_cells", "scenario", "waf",
                                   "planned_makespan_s"),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
