"""The paper's studies (Section IV) reproduced: one module per study.

`run(name, out_dir, quick=...)` runs one study and writes, under
``out_dir/NAME/``, its table as Markdown (NAME.md) and CSV (NAME.csv), its
figure (NAME.png) and a summary.json; it returns the summary dict.

  table1      completion time on SCoPP's 13-robot map (the paper's Table I)
  table2      search time and WAF without / with coverage competency (Table II)
  waf         WAF against the number of agents, 3 to 100 (Fig. 7)
  scaling     planning time against agents and map size
  resilience  coverage with agent failures (Fig. 6, and 1..K-1 failures)
  maps        planner and mission on every MovingAI map shipped in kctss_jax/data

table1 and maps read the data shipped with the package (`kctss_jax.data`).

table1, table2, waf and maps pin the paper's planner
(`PlannerConfig(routing="paper")`) for the rows that reproduce the paper and
run the same trials with `routing="minmax"` (the planner's default) beside
them (`routings=`); scaling and resilience run the paper's planner alone
(pinned), as the paper's figures they reproduce.
"""
from __future__ import annotations

import importlib

NAMES = ("table1", "table2", "waf", "scaling", "resilience", "maps")


def run(name: str, out_dir: str = "results", *, quick: bool = False,
        **options) -> dict:
  """Runs one study and writes its outputs under out_dir/NAME/.

  Args:
    name: one of `NAMES`.
    out_dir: parent folder of the study's folder.
    quick: tiny sizes (seconds, for tests) instead of the full study.
    **options: the study's own keyword arguments (its `run`), e.g.
      `routings=("minmax",)`.

  Returns:
    The study's summary dict (also written as out_dir/NAME/summary.json);
    "files" names the written table, CSV and figure.

  Raises:
    ValueError: for an unknown name.
  """
  if name not in NAMES:
    raise ValueError(f"name: unknown study {name!r}; expected one of {', '.join(NAMES)}")
  module = importlib.import_module(f"kctss_jax.studies.{name}")
  return module.run(out_dir, quick=quick, **options)


__all__ = ["NAMES", "run"]
