"""The studies package: registry, outputs, the stand-in maps, one quick study."""
import csv
import json
import os

import numpy as np
import pytest

from kctss_jax import studies
from kctss_jax.scenario import largest_region
from kctss_jax.studies import common, maps as maps_study, table1, table2, waf



def test_names_match_modules():
  assert studies.NAMES == ("table1", "table2", "waf", "scaling", "resilience", "maps")
  for name in studies.NAMES:
    module = __import__(f"kctss_jax.studies.{name}", fromlist=["run"])
    assert module.NAME == name and callable(module.run)


def test_unknown_study_is_rejected(tmp_path):
  with pytest.raises(ValueError, match="name: unknown study 'table3'"):
    studies.run("table3", str(tmp_path), quick=True)
  assert not os.listdir(tmp_path)


def test_write_outputs_round_trip(tmp_path):
  fig, axes = common.new_figure(1, 1)
  axes[0, 0].plot([0, 1], [1, 0])
  path = common.study_dir(str(tmp_path), "demo")
  rows = [(1, 0.25, True), (2, float("nan"), False)]
  out = common.write_outputs(
      path, "demo", md_header=("a", "b"), md_rows=[(1, 0.123456), ("x", None)],
      csv_header=("k", "v", "ok"), csv_rows=rows,
      summary=dict(title="Demo", value=np.float32(1.5), arr=np.arange(3)),
      notes="a note", figure=fig)
  md = open(out["files"]["markdown"]).read()
  assert md.startswith("# Demo\n") and "| 1 | 0.12 |" in md and "| x | - |" in md
  assert md.rstrip().endswith("a note")
  with open(out["files"]["csv"]) as f:
    got = list(csv.reader(f))
  assert got == [["k", "v", "ok"], ["1", "0.25", "True"], ["2", "", "False"]]
  assert os.path.getsize(out["files"]["figure"]) > 1000
  saved = json.load(open(os.path.join(path, "summary.json")))
  assert saved["value"] == 1.5 and saved["arr"] == [0, 1, 2]


def test_pm_and_fmt():
  assert common.pm(180.224, 21.23, 2) == "180.22 +- 21.23"
  assert common.fmt(float("inf")) == "-" and common.fmt(3) == "3"


@pytest.mark.parametrize("name,shape,cell", [("apartment", (20, 40), 0.5),
                                             ("home_outdoor", (40, 50), 1.0),
                                             ("disaster_town", (50, 50), 2.0)])
def test_stand_in_maps(name, shape, cell):
  free, cs, prior, buildings = table2.build_map(name)
  assert free.shape == shape and cs == cell
  # One connected free region with obstacles in it.
  assert (largest_region(free) == free).all() and 0.6 < free.mean() < 0.95
  if name == "disaster_town":
    assert len(buildings) == 9
    # The prior is highest beside the buildings: cells within 6 m of one have
    # a larger mean than the cells farther away.
    ys, xs = (np.mgrid[0:shape[0], 0:shape[1]] + 0.5) * cs
    near = np.zeros(shape, bool)
    for x0, y0, x1, y1 in buildings:
      dx = np.maximum(np.maximum(x0 - xs, xs - x1), 0)
      dy = np.maximum(np.maximum(y0 - ys, ys - y1), 0)
      near |= np.hypot(dx, dy) <= 6.0
    assert prior[free & near].mean() > 1.5 * prior[free & ~near].mean()
    assert prior.max() == pytest.approx(0.5) and (prior[~free] == 0).all()
  else:
    assert prior is None


@pytest.mark.parametrize("name", table2.MAP_NAMES)
def test_teams_differ_in_one_skill(name):
  speed, fov = table2.team(name, "speed")
  assert len(set(fov)) == 1 and len(set(speed)) == len(speed)
  speed, fov = table2.team(name, "fov")
  assert len(set(speed)) == 1 and len(set(fov)) > 1
  assert len(speed) == table2.SETUP[name]["agents"]


def test_trials_start_on_free_cells_and_targets_on_the_map():
  group, targets, (free, cell, _) = table2.scenarios("apartment", 3, seed=1)
  assert len(group) == 6 and targets.shape == (6, 2)
  for s in group:
    xy = np.asarray(s.agents_xy)
    rc = np.floor(xy[:, ::-1] / cell).astype(int)
    assert free[rc[:, 0], rc[:, 1]].all()
    assert len({tuple(r) for r in rc}) == len(rc)
  rc = np.floor(targets[:, ::-1] / cell).astype(int)
  assert free[rc[:, 0], rc[:, 1]].all()


def test_paired_difference():
  d, se = table2._paired([10.0, 20.0, 30.0], [8.0, 18.0, 31.0])  # pylint: disable=protected-access
  assert d == pytest.approx(-1.0) and se == pytest.approx(np.std([-2, -2, 1], ddof=1) / np.sqrt(3))


def test_unit_fov_grows_with_the_map():
  assert maps_study.unit_fov_cells(32, 32) == 3
  assert maps_study.unit_fov_cells(256, 256) == 7
  assert all(maps_study.unit_fov_cells(n, n) % 2 == 1 for n in range(8, 400, 7))


def test_table1_scenario_is_scopps_map():
  s = table1.load_scenario()
  assert int(np.sum(np.asarray(s.prior) > 0)) == 1686
  assert np.asarray(s.speed_mps).tolist() == [4.0] * 13
  assert np.asarray(s.fov_m).tolist() == [2.0] * 13
  assert np.ptp(np.asarray(s.agents_xy), axis=0).tolist() == [0.0, 0.0]
  small = table1.load_scenario(crop=16, robots=3)
  assert np.shape(small.free) == (16, 16) and np.shape(small.speed_mps) == (3,)
  assert np.asarray(small.prior).max() == 0.5


@pytest.mark.slow
def test_waf_study_quick(tmp_path):
  out = waf.run(str(tmp_path), quick=True, count=2, agents=(3,))
  files = out["files"]
  assert {os.path.basename(p) for p in files.values()} == {"waf.md", "waf.csv", "waf.png"}
  with open(files["csv"]) as f:
    rows = list(csv.DictReader(f))
  assert [int(r["agents"]) for r in rows] == [3] * 6
  assert [(r["routing"], float(r["competency_exponent"])) for r in rows] == [
      ("paper", 1.0), ("paper", 1.0), ("paper", 0.5), ("paper", 0.5),
      ("minmax", 1.0), ("minmax", 1.0)]
  assert [int(r["scenario"]) for r in rows] == [0, 1] * 3
  values = np.array([float(r["waf"]) for r in rows])
  assert (values >= 0).all() and np.isfinite(values).all()
  for n, stat in enumerate(out["stats"]):
    assert stat["mean"] == pytest.approx(values[2 * n:2 * n + 2].mean())
    assert stat["scenarios"] == 2
    assert (stat["routing"], stat["exponent"]) == (rows[2 * n]["routing"],
                                                    float(rows[2 * n]["competency_exponent"]))
  assert out["all_means_below_bound"] == bool(values[:2].mean() < 0.4)
  assert out["all_means_below_bound_per_exponent"]["0.5"] == bool(values[2:4].mean() < 0.4)
  assert out["all_means_below_bound_per_variant"]["minmax, q=1"] == bool(
      values[4:].mean() < 0.4)
  makespan = np.array([float(r["planned_makespan_s"]) for r in rows])
  assert out["minmax_over_paper_makespan"]["3"] == pytest.approx(
      makespan[4:].mean() / makespan[:2].mean())
  text = open(files["markdown"]).read()
  assert "| 3 | 24x24 | paper | 1.0 | 2 |" in text and "| 3 | 24x24 | paper | 0.5 | 2 |" in text
  assert "| 3 | 24x24 | minmax | 1.0 | 2 |" in text

def test_routings_are_checked():
  assert common.check_routings(["paper", "minmax"]) == ("paper", "minmax")
  assert common.check_routings(("minmax",)) == ("minmax",)
  for bad in ((), ("paper", "paper"), ("fast",)):
    with pytest.raises(ValueError, match="routings: expected distinct values"):
      common.check_routings(bad)
  assert common.routing_label("minmax") == "minmax routing"


def test_waf_variants_pin_the_paper_routing_first():
  assert waf.variants(("paper", "minmax"), (1.0, 0.5), (1.0,)) == [
      ("paper", 1.0), ("paper", 0.5), ("minmax", 1.0)]
  assert waf.variants(("minmax",), (1.0, 0.5), (1.0, 0.5)) == [
      ("minmax", 1.0), ("minmax", 0.5)]
  assert waf.variant_label("paper", 1.0) == "paper routing, paper's weights eta"


def test_map_figures_are_named_per_routing():
  assert maps_study.figure_name("den520d", "paper") == "den520d.png"
  assert maps_study.figure_name("den520d", "minmax") == "den520d_minmax.png"


def _write_table2_csv(path, rows, with_routing):
  header = ["map", "team"] + (["routing"] if with_routing else []) + [
      "trial", "use_competency", "search_time_s", "found", "mission_waf",
      "planned_waf", "planned_makespan_s", "target_x_m", "target_y_m"]
  with open(path, "w", newline="") as f:
    writer = csv.writer(f)
    writer.writerow(header)
    for r in rows:
      writer.writerow(r if with_routing else r[:2] + r[3:])


@pytest.mark.parametrize("with_routing", [False, True])
def test_table2_reads_back_one_routings_trials(tmp_path, with_routing):
  index = {("apartment", "speed", 0): 0, ("apartment", "speed", 1): 1,
           ("apartment", "fov", 0): 2}
  rows = [["apartment", "speed", "paper", 1, "True", 12.5, "True", 0.1, 0.2, 30.0, 1.0, 2.0],
          ["apartment", "speed", "paper", 1, "False", 20.0, "False", 0.3, 0.4, 40.0, 1.0, 2.0],
          ["apartment", "fov", "minmax", 0, "True", 9.0, "True", 0.5, 0.6, 50.0, 3.0, 4.0],
          ["home_outdoor", "fov", "paper", 0, "True", 1.0, "True", 0.5, 0.6, 50.0, 3.0, 4.0]]
  path = str(tmp_path / "table2.csv")
  _write_table2_csv(path, rows, with_routing)
  got = table2.read_csv_trials(path, "paper", index)
  assert got[True]["time"][1] == 12.5 and got[False]["time"][1] == 20.0
  assert got[True]["found"][1] == 1.0 and got[False]["found"][1] == 0.0
  assert got[True]["makespan"][1] == 30.0 and got[False]["plan_waf"][1] == 0.4
  assert np.isnan(got[True]["time"][0])
  if with_routing:
    assert np.isnan(got[True]["time"][2])
    assert table2.read_csv_trials(path, "minmax", index)[True]["time"][2] == 9.0
  else:
    # Without the column every row is the paper routing's.
    assert got[True]["time"][2] == 9.0
    with pytest.raises(ValueError, match="paper_from: no 'minmax' rows"):
      table2.read_csv_trials(path, "minmax", index)


def test_table2_refuses_paper_twice_and_too_many_trials(tmp_path):
  with pytest.raises(ValueError, match="paper_from: the paper routing"):
    table2.run(str(tmp_path), quick=True, paper_from="x.csv")
  with pytest.raises(ValueError, match="trials: expected 1..2, got 3"):
    table2.run(str(tmp_path), quick=True, trials=3)


RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")


def _committed(name, file):
  path = os.path.join(RESULTS, name, file)
  if not os.path.exists(path):
    pytest.skip(f"no committed {name}/{file}")
  return path


def test_committed_table1_has_both_routings_on_the_same_trials():
  summary = json.load(open(_committed("table1", "summary.json")))
  parts = summary["routings"]
  assert set(parts) == {"paper", "minmax"}
  for part in parts.values():
    assert len(part["completion_time_s"]) == summary["trials"]
    times = np.array(part["completion_time_s"], float)[np.array(part["complete"])]
    assert part["mean_s"] == pytest.approx(times.mean())
  # The top-level figures are the paper routing's.
  assert summary["mean_s"] == parts["paper"]["mean_s"]
  with open(_committed("table1", "table1.csv")) as f:
    rows = list(csv.DictReader(f))
  for routing in ("paper", "minmax"):
    got = [float(r["completion_time_s"]) for r in rows if r["routing"] == routing]
    assert got == pytest.approx(parts[routing]["completion_time_s"])
  text = open(_committed("table1", "table1.md")).read()
  assert "(paper routing), mission simulation" in text
  assert "(minmax routing), mission simulation" in text


def test_committed_maps_have_every_map_with_the_paper_routing():
  summary = json.load(open(_committed("maps", "summary.json")))
  rows = summary["rows"]
  names = {os.path.splitext(os.path.basename(f))[0] for f in maps_study.map_files()}
  assert {r["map"] for r in rows if r["routing"] == "paper"} == names
  minmax = [r for r in rows if r["routing"] == "minmax"]
  assert minmax
  for r in minmax:
    assert os.path.exists(os.path.join(RESULTS, "maps", maps_study.figure_name(
        r["map"], "minmax")))
    paper = [p for p in rows if p["map"] == r["map"] and p["routing"] == "paper"][0]
    # the same map, team and waypoints' cells to cover
    assert (paper["region_cells"], paper["unit_fov"]) == (r["region_cells"], r["unit_fov"])
