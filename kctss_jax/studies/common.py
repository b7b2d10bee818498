"""Pieces the studies share: tables, figures, timing, scenarios."""
from __future__ import annotations

import csv
import io as _io
import json
import math
import os
import statistics
import time
from typing import Sequence

import numpy as np

from kctss_jax import durable
from kctss_jax.scenario import largest_region, random_scenario, rect_obstacles
from kctss_jax.types import Scenario


# `PlannerConfig.routing` values a study compares, the paper's first: the
# paper's rows pin "paper", the routing core's rows beside them "minmax".
ROUTINGS = ("paper", "minmax")


def check_routings(routings) -> tuple[str, ...]:
  """The routings as a tuple, each known and once; ValueError otherwise."""
  routings = tuple(routings)
  if not routings or len(set(routings)) != len(routings) or any(
      r not in ROUTINGS for r in routings):
    raise ValueError(f"routings: expected distinct values among {ROUTINGS}, "
                     f"got {routings!r}")
  return routings


def routing_label(routing: str) -> str:
  """'paper routing' / 'minmax routing': how tables and figures name a routing."""
  return f"{routing} routing"


def study_dir(out_dir: str, name: str) -> str:
  path = os.path.join(out_dir, name)
  os.makedirs(path, exist_ok=True)
  return path


def fmt(value, digits: int = 2) -> str:
  """A table cell: floats rounded, None and NaN as '-'."""
  if value is None:
    return "-"
  if isinstance(value, (float, np.floating)):
    if not math.isfinite(float(value)):
      return "-"
    return f"{float(value):.{digits}f}"
  return str(value)


def pm(mean, std, digits: int = 1) -> str:
  """'mean +- std' for a Markdown cell."""
  return f"{fmt(mean, digits)} +- {fmt(std, digits)}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
  """A GitHub Markdown table (cells formatted with `fmt`)."""
  lines = ["| " + " | ".join(header) + " |",
           "| " + " | ".join("---" for _ in header) + " |"]
  for row in rows:
    lines.append("| " + " | ".join(fmt(v) for v in row) + " |")
  return "\n".join(lines) + "\n"


def write_outputs(path: str, name: str, *, md_header: Sequence[str],
                  md_rows: Sequence[Sequence], csv_header: Sequence[str],
                  csv_rows: Sequence[Sequence], summary: dict,
                  notes: str = "", figure=None) -> dict:
  """Writes NAME.md (title, table, notes), NAME.csv, NAME.png and summary.json.

  Args:
    path: the study's folder (from `study_dir`).
    name: file stem.
    md_header: Markdown column names.
    md_rows: Markdown rows (already rounded where wanted).
    csv_header: CSV column names (the raw data, one row per measurement).
    csv_rows: CSV rows.
    summary: JSON-serialisable dict, also returned.
    notes: Markdown text placed under the table.
    figure: a matplotlib Figure saved as NAME.png (then closed).

  Returns:
    `summary` with the written file paths under "files" and the machine's
    load averages (1, 5, 15 min) when it was written.
  """
  files = {}
  md = os.path.join(path, f"{name}.md")
  text = f"# {summary.get('title', name)}\n\n" + markdown_table(md_header, md_rows)
  if notes:
    text += "\n" + notes.strip() + "\n"
  _write_text(md, text)
  files["markdown"] = md
  buf = _io.StringIO()
  writer = csv.writer(buf, lineterminator="\n")
  writer.writerow(csv_header)
  for row in csv_rows:
    writer.writerow([_csv_cell(v) for v in row])
  out_csv = os.path.join(path, f"{name}.csv")
  _write_text(out_csv, buf.getvalue())
  files["csv"] = out_csv
  if figure is not None:
    png = os.path.join(path, f"{name}.png")
    figure.savefig(png, dpi=110, bbox_inches="tight")
    files["figure"] = png
  summary = dict(summary, files=files, load_average_at_end=os.getloadavg())
  _write_text(os.path.join(path, "summary.json"),
              json.dumps(_jsonable(summary), indent=1) + "\n")
  return summary


def _csv_cell(v):
  if isinstance(v, (float, np.floating)):
    return repr(float(v)) if math.isfinite(float(v)) else ""
  if isinstance(v, (np.integer, np.bool_)):
    return v.item()
  return v


def _jsonable(obj):
  if isinstance(obj, dict):
    return {str(k): _jsonable(v) for k, v in obj.items()}
  if isinstance(obj, (list, tuple)):
    return [_jsonable(v) for v in obj]
  if isinstance(obj, np.ndarray):
    return _jsonable(obj.tolist())
  if isinstance(obj, (np.floating, float)):
    return float(obj) if math.isfinite(float(obj)) else None
  if isinstance(obj, (np.integer, np.bool_)):
    return obj.item()
  return obj


def _write_text(path: str, text: str) -> None:
  durable.atomic_write(path, text.encode())


def new_figure(ncols: int = 1, nrows: int = 1, size=(5.0, 4.0)):
  """A matplotlib `Figure` outside pyplot: no backend to choose, no display,
  nothing to close (it is freed with its last reference)."""
  from matplotlib.figure import Figure  # pylint: disable=g-import-not-at-top
  fig = Figure(figsize=(size[0] * ncols, size[1] * nrows))
  axes = fig.subplots(nrows, ncols, squeeze=False)
  return fig, axes


def timed(fn, *args, **kwargs):
  """Runs fn, blocks on its result; returns (seconds, result)."""
  import jax  # pylint: disable=g-import-not-at-top
  t0 = time.perf_counter()
  out = jax.block_until_ready(fn(*args, **kwargs))
  return time.perf_counter() - t0, out


def median(values) -> float:
  return float(statistics.median(values))


def mean_std(values) -> tuple[float, float]:
  """Mean and population std of the finite values (NaN, NaN when none)."""
  arr = np.asarray(values, np.float64)
  arr = arr[np.isfinite(arr)]
  if arr.size == 0:
    return float("nan"), float("nan")
  return float(arr.mean()), float(arr.std())


def obstacle_map(rng: np.random.Generator, size: int, *, num_rects: int | None = None,
                 max_side_frac: float = 0.12) -> np.ndarray:
  """The studies' square map: `scenario.rect_obstacles` with sides below
  max(3, size * max_side_frac), `size // 10` of them by default, reduced to
  its largest free region (one 4-connected region)."""
  n = size // 10 if num_rects is None else num_rects
  free = rect_obstacles(rng, size, size, n,
                        max_side=max(3, int(size * max_side_frac)))
  return free & largest_region(free)


def hetero_scenario(rng: np.random.Generator, free: np.ndarray, num_agents: int,
                    *, cell_size: float = 1.0, speed_range=(0.5, 2.0),
                    fov_cells=(3, 5, 7), prior=None) -> Scenario:
  """The studies' team on `free` (`scenario.random_scenario`): distinct
  random starts, speeds, FoVs among `fov_cells`, agent 0 the smallest."""
  return random_scenario(rng, num_agents=num_agents, free=free,
                         cell_size=cell_size, speed_range=speed_range,
                         fov_cells=fov_cells, unit_fov="first",
                         min_gap_cells=0, prior=prior)
