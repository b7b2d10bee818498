"""WAF against the number of agents (the paper's Fig. 7, six team sizes).

For each team size, random heterogeneous scenarios (rectangular obstacles,
random start cells, speeds uniform in 0.5-2 m/s, FoV sides of 3, 5 or 7 cells
with the first agent at 3) on a square map whose side grows with the team so
that each agent has a comparable share. The WAF is the planner's, over the
allocated area of the first plan (`Plan.waf`); all the scenarios of one size
are planned in one `plan_batch` call. The paper reports WAF below 0.4 in all
six cases.

Each size is planned with the paper's clustering weights (`eta`) and with
`eta ** 0.5` (`PlannerConfig.competency_exponent`), on the same scenarios and
keys; both are scored with the paper's eta. The paper's weights give an agent
an area that grows like the square of its sweep rate (a multiplicatively
weighted Voronoi cell), so its WAF is about the spread of the sweep rates;
`experiments/waf_analysis.py` measures that exponent.

These rows pin the paper's planner (`PlannerConfig(routing="paper")`).
Beside them the same scenarios and keys are planned with
`routing="minmax"` (the routing core splits the waypoints on the team's
finishing time, starting from the clustering with the paper's weights);
its WAF is scored the same way on the allocation it returns.
"""
from __future__ import annotations

import csv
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
EXPONENTS = (1.0, 0.5)
# The clustering weights' exponents planned with routing="minmax".
MINMAX_EXPONENTS = (1.0,)


def variants(routings, exponents, minmax_exponents):
  """(routing, exponent) pairs in table order: the paper's routing with each
  of `exponents`, then "minmax" with each of `minmax_exponents`."""
  return [(r, float(e)) for r in common.check_routings(routings)
          for e in (exponents if r == "paper" else minmax_exponents)]


def variant_label(routing: str, exponent: float) -> str:
  weights = "paper's weights eta" if exponent == 1.0 else f"weights eta ** {exponent:g}"
  return f"{common.routing_label(routing)}, {weights}"


def scenarios(num_agents: int, side: int, count: int, seed: int):
  """`count` random heterogeneous scenarios of one size."""
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(count):
    free = common.obstacle_map(rng, side)
    out.append(common.hetero_scenario(rng, free, num_agents))
  return out


def _figure(stats, pairs, agents, count):
  """Box plots of the WAF per team size, one colour per (routing, weighting)."""
  fig, axes = common.new_figure(1, 1, size=(7.5, 4.5))
  ax = axes[0, 0]
  width = 0.8 / len(pairs)
  for n, (r, e) in enumerate(pairs):
    mine = [s for s in stats if s["exponent"] == e and s["routing"] == r]
    pos = np.arange(len(mine)) + (n - (len(pairs) - 1) / 2) * width
    colour = f"C{n}"
    ax.boxplot([s["values"] for s in mine], positions=pos, widths=0.8 * width,
               whis=(5, 95), showfliers=True, patch_artist=True,
               boxprops=dict(facecolor=colour, alpha=0.35),
               medianprops=dict(color=colour), flierprops=dict(markersize=2))
    ax.plot(pos, [s["mean"] for s in mine], "o-", color=colour,
            label=f"{variant_label(r, e)}: mean")
  ax.axhline(PAPER_BOUND, color="k", ls="--", lw=1, label="paper's bound 0.4")
  ax.set_xticks(range(len(agents)), [str(k) for k in agents])
  ax.set_xlabel("number of agents")
  ax.set_ylabel("WAF of the first plan")
  ax.set_title(f"WAF vs team size ({count} random scenarios each)")
  ax.legend(fontsize=8)
  return fig


def read_csv_values(path: str) -> dict:
  """An earlier run's waf.csv: (agents, routing, exponent) -> {scenario:
  (waf, planned makespan s)}; rows without a routing column are the paper
  routing's (written before the column existed)."""
  out = {}
  with open(path) as f:
    for row in csv.DictReader(f):
      key = (int(row["agents"]), row.get("routing", "paper"),
             float(row["competency_exponent"]))
      out.setdefault(key, {})[int(row["scenario"])] = (
          float(row["waf"]), float(row["planned_makespan_s"]))
  return out


def _stat(k, side, r, e, w, makespan, secs, source):
  q = np.quantile(w, (0.05, 0.25, 0.5, 0.75, 0.95))
  return dict(agents=k, side=side, routing=r, exponent=e, scenarios=len(w),
              source=source, mean=w.mean(), std=w.std(), q05=q[0], q25=q[1],
              median=q[2], q75=q[3], q95=q[4], max=w.max(),
              share_below_bound=float(np.mean(w < PAPER_BOUND)),
              makespan_s_mean=makespan.mean(), plan_s=secs, values=w)


def run(out_dir: str = "results", *, quick: bool = False, count: int | None = None,
        agents=None, exponents=EXPONENTS, routings=common.ROUTINGS,
        minmax_exponents=MINMAX_EXPONENTS, first: int | None = None,
        keep_from: str | None = None) -> dict:
  """Runs the study and writes waf.md, waf.csv, waf.png.

  Args:
    out_dir: parent folder; outputs go to out_dir/waf/.
    quick: team sizes 3 and 5 on 24x24 maps, 4 scenarios each (for tests).
    count: scenarios drawn per team size (default 100, quick 4).
    agents: team sizes (default `AGENTS`).
    exponents: `PlannerConfig.competency_exponent` values, the first is the
      one the bound is checked on (default: the paper's 1, then 0.5), with
      the paper's routing.
    routings: `PlannerConfig.routing` values, on the same scenarios and keys.
    minmax_exponents: the exponents planned with routing="minmax".
    first: plan only the first `first` of the `count` scenarios (the same
      scenarios and keys as in the full run); default all.
    keep_from: an earlier run's waf.csv: its values of the variants not
      planned here are kept (all its scenarios); a variant both planned here
      and in the CSV must match it on every scenario planned (ValueError
      otherwise), which is how the kept values are checked.

  Returns:
    Summary dict: per team size, routing and exponent the mean, std,
    quantiles and max of the WAF, and whether the means are below 0.4 per
    exponent (paper routing) and per variant.
  """
  t_start = time.perf_counter()
  agents = tuple(agents or ((3, 5) if quick else AGENTS))
  count = count or (4 if quick else 100)
  first = count if first is None else int(first)
  if not 1 <= first <= count:
    raise ValueError(f"first: expected 1..{count}, got {first}")
  md_rows, csv_rows, stats = [], [], []
  exponents = tuple(float(e) for e in exponents)
  pairs = variants(routings, exponents, minmax_exponents)
  kept = read_csv_values(keep_from) if keep_from else {}
  def rank(p):
    listed = exponents if p[0] == "paper" else tuple(float(e) for e in minmax_exponents)
    return (common.ROUTINGS.index(p[0]), listed.index(p[1]) if p[1] in listed else 99, -p[1])
  all_pairs = sorted(set(pairs) | {(r, e) for (_, r, e) in kept}, key=rank)
  checks = []
  for k in agents:
    side = 24 if quick else SIDES.get(k, 200)
    batch = stack(scenarios(k, side, count, seed=1000 + k)[:first])
    keys = jax.random.split(jax.random.key(k), count)[:first]
    for r, e in all_pairs:
      old = kept.get((k, r, e), {})
      fresh = None
      if (r, e) in pairs:
        secs, plan = common.timed(plan_batch, batch, keys,
                                  PlannerConfig(competency_exponent=e, routing=r))
        fresh = (np.asarray(plan.waf, np.float64), np.asarray(plan.makespan_s, np.float64),
                 secs)
        if old:
          got = np.stack(fresh[:2], 1)
          want = np.array([old.get(j, (np.nan, np.nan)) for j in range(first)])
          diff = float(np.max(np.abs(got - want)))
          if not np.allclose(got, want, rtol=1e-6, atol=1e-6):
            raise ValueError(f"keep_from: {r} routing, q = {e:g}, {k} agents no longer "
                             f"matches {keep_from!r} (largest difference {diff:.3g})")
          checks.append(dict(agents=k, routing=r, exponent=e, scenarios=first,
                             largest_difference=diff))
      elif len(old) != count:
        raise ValueError(f"keep_from: {keep_from!r} has {len(old)} scenarios of "
                         f"{r} routing, q = {e:g}, {k} agents; expected {count}")
      series = []
      if old and (fresh is None or len(old) > first):
        vals = np.array([old[j] for j in range(count)])
        series.append((vals[:, 0], vals[:, 1], float("nan"), "kept"))
        if fresh is None and first < count:
          # the kept values on the scenarios planned here, to pair with them
          series.append((vals[:first, 0], vals[:first, 1], float("nan"),
                         f"kept, first {first}"))
      if fresh is not None:
        series.append(fresh + ("this run",))
      w_csv, m_csv = series[0][:2]
      for j, v in enumerate(w_csv):
        csv_rows.append((k, side, r, e, j, v, m_csv[j]))
      for w, makespan, secs, source in series:
        stats.append(_stat(k, side, r, e, w, makespan, secs, source))
  for st in stats:
    w = st["values"]
    md_rows.append((st["agents"], f"{st['side']}x{st['side']}", st["routing"],
                    common.fmt(st["exponent"], 1),
                    f"{st['scenarios']}" + ("" if st["source"] == "this run"
                                            else f" ({st['source']})"),
                    common.pm(w.mean(), w.std(), 3), common.fmt(st["median"], 3),
                    f"{st['q05']:.3f} - {st['q95']:.3f}", common.fmt(st["max"], 3),
                    f"{100 * st['share_below_bound']:.0f}%",
                    common.fmt(st["makespan_s_mean"], 1), common.fmt(st["plan_s"], 1)))
  # One series per variant over its most scenarios.
  full = [s for s in stats if s["source"] in ("this run", "kept")
          and not any(t is not s and (t["agents"], t["routing"], t["exponent"])
                      == (s["agents"], s["routing"], s["exponent"])
                      and t["scenarios"] > s["scenarios"] for t in stats)]
  of = lambda r, e: [s for s in full if s["routing"] == r and s["exponent"] == e]
  below = {p: bool(all(s["mean"] < PAPER_BOUND for s in of(*p))) for p in all_pairs}
  fig = _figure(full, all_pairs, agents, count)
  worst = {p: max(s["mean"] for s in of(*p)) for p in all_pairs}
  makespan_ratio = {}
  if ("minmax", 1.0) in all_pairs and ("paper", 1.0) in all_pairs:
    # on the same scenarios: the minmax rows' count
    for k in agents:
      mm = [s for s in stats if (s["agents"], s["routing"], s["exponent"])
            == (k, "minmax", 1.0)][0]
      pp = [s for s in stats if (s["agents"], s["routing"], s["exponent"])
            == (k, "paper", 1.0) and s["scenarios"] == mm["scenarios"]][0]
      makespan_ratio[str(k)] = float(mm["makespan_s_mean"] / pp["makespan_s_mean"])
  notes = (
      f"{count} random scenarios per team size, the same scenarios and keys for "
      "every weighting; box: quartiles, whiskers: 5-95%. WAF = std / mean of "
      "A_i * eta_i over the agents (A_i: allocated area of agent i, eta_i its "
      "competency; 0 = area split in exact proportion to sweep rate), always "
      "with the paper's eta; see the README's WAF section. Weights: the "
      "clustering's distance weights eta ** q (q = 1 is the paper's). Routing "
      "paper: the paper's planner; minmax: the routing core's split of the same "
      "waypoints, started from the clustering. " + " ".join(
          f"{r}, q = {e:g}: mean WAF {'below' if below[(r, e)] else 'not below'} "
          f"{PAPER_BOUND} at every size (largest mean {worst[(r, e)]:.3f}, "
          f"{of(r, e)[0]['scenarios']} scenarios)."
          for r, e in all_pairs) + ("" if not makespan_ratio else
          " Planned makespan, minmax / paper routing (q = 1, same scenarios): " + ", ".join(
              f"{v:.2f} ({k} agents)" for k, v in makespan_ratio.items()) + "."))
  if first < count:
    notes += (f" Planned here: the first {first} of the {count} scenarios of each size "
              "(the same scenarios and keys as in the full run).")
  if keep_from:
    notes += (f" Rows marked kept: values read from {keep_from}, the earlier run; "
              + (f"this run planned the same first {first} scenarios with " + ", ".join(
                  sorted({f"{c['routing']} routing q = {c['exponent']:g}" for c in checks}))
                 + " and every WAF and planned makespan matched the kept values "
                 f"(largest difference {max(c['largest_difference'] for c in checks):.2g})."
                 if checks else "not checked here."))
  paper_pairs = [p for p in all_pairs if p[0] == "paper"]
  summary = dict(title="WAF against the number of agents", study=NAME, quick=quick,
                 count=count, first=first,
                 stats=[{k: v for k, v in s.items() if k != "values"} for s in stats],
                 all_means_below_bound=below[paper_pairs[0]] if paper_pairs else None,
                 all_means_below_bound_per_exponent={
                     f"{e:g}": below[(r, e)] for r, e in paper_pairs},
                 all_means_below_bound_per_variant={
                     f"{r}, q={e:g}": b for (r, e), b in below.items()},
                 minmax_over_paper_makespan=makespan_ratio, kept_checks=checks,
                 run_s=time.perf_counter() - t_start)
  return common.write_outputs(
      common.study_dir(out_dir, NAME), NAME,
      md_header=("agents", "map (cells)", "routing", "weights eta ** q, q", "scenarios",
                 "WAF mean +- std", "median", "5% - 95%", "max", "below 0.4",
                 "planned makespan (s)", "plan_batch (s)"),
      md_rows=md_rows, csv_header=("agents", "side_cells", "routing", "competency_exponent",
                                   "scenario", "waf", "planned_makespan_s"),
      csv_rows=csv_rows, summary=summary, notes=notes, figure=fig)
