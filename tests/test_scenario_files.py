"""Scenario files in, plan files out: parsing, errors, prior, export round trips."""
import csv
import json
import math
import os
import re
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from kctss_jax import durable
from kctss_jax.formats import grid, movingai, pgm, plan_export, plan_read, scenario_file

# 6 x 10 picture at 0.5 m, top row first; a wall with a gap in the middle.
PICTURE = np.full((6, 10), 254)
PICTURE[1:5, 5] = 0
PICTURE[2, 5] = 254
PICTURE[0, 0] = 205  # unknown
ORIGIN = (-3.0, 2.0)

SCENARIO = """
[map]
file = "room.yaml"
frame_id = "odom"

[[team]]
name = "fast"
position = [-2.75, 2.25]
speed_mps = 2.0
fov_m = 1.0

[[team]]
name = "slow"
position = [1.75, 4.75]
speed_mps = 1.0
fov_m = 1.0

[mission]
seed = 3
"""


def _ros_room(folder):
  pgm.write_pgm(os.path.join(folder, "room.pgm"), PICTURE, 255)
  with open(os.path.join(folder, "room.yaml"), "w") as f:
    f.write(f"image: room.pgm\nresolution: 0.5\norigin: [{ORIGIN[0]}, {ORIGIN[1]}, 0.0]\n"
            "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")


def _scenario_file(folder, text=SCENARIO, name="s.toml"):
  path = os.path.join(folder, name)
  with open(path, "w") as f:
    f.write(text)
  return path


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
  folder = str(tmp_path_factory.mktemp("scenario"))
  _ros_room(folder)
  spec = scenario_file.load_scenario(_scenario_file(folder))
  scenario, plan_, config = scenario_file.plan_scenario(spec)
  out = os.path.join(folder, "out")
  written = plan_export.write_plan(out, spec, scenario, plan_, config=config)
  return dict(folder=folder, spec=spec, scenario=scenario, plan=plan_,
              written=written, out=out)


# ---------------------------------------------------------------- reading


def test_scenario_file_fields(tmp_path):
  _ros_room(str(tmp_path))
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path)))
  assert spec.names == ["fast", "slow"] and spec.seed == 3
  assert spec.frame_id == "odom" and spec.grid_map.origin == (-3.0, 2.0, 0.0)
  s = spec.to_scenario()
  # World (-2.75, 2.25) is local (0.25, 0.25): cell (0, 0), the bottom-left pixel.
  np.testing.assert_allclose(np.asarray(s.agents_xy), [[0.25, 0.25], [4.75, 2.75]])
  np.testing.assert_array_equal(np.asarray(s.free), (PICTURE == 254)[::-1])
  assert float(s.prior[0, 0]) == 0.5 and float(s.cell_size) == 0.5
  assert spec.planner_config().use_competency


def test_movingai_and_polygon_scenarios(tmp_path):
  movingai.save_movingai(tmp_path / "g.map", grid.GridMap(free=np.ones((4, 5), bool), cell_size=1))
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path), """
[map]
file = "g.map"
cell_size = 2.0
[[team]]
position = [9.0, 7.0]
speed_mps = 1
fov_m = 2
[mission]
use_competency = false
tsp_objective = "cycle"
routing = "minmax"
"""))
  assert spec.grid_map.cell_size == 2.0 and spec.names == ["agent-0"]
  config = spec.planner_config()
  assert not config.use_competency and config.tsp_objective == "cycle"
  assert config.routing == "minmax"
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path), """
[map]
boundary = [[0, 0], [8, 0], [8, 6], [0, 6]]
holes = [[[2, 2], [4, 2], [4, 4], [2, 4]]]
cell_size = 1.0
[[team]]
position = [0.5, 0.5]
speed_mps = 1
fov_m = 2
"""))
  assert int(spec.grid_map.free.sum()) == 48 - 4
  # No [mission] routing: the planner's default, minmax, plans and re-plans.
  assert spec.planner_config().routing == "minmax"
  assert spec.mission_config().planner.routing == "minmax"


def test_map_and_team_files(tmp_path):
  _ros_room(str(tmp_path))
  team = SCENARIO.split("\n[[team]]", 1)[1]
  path = _scenario_file(str(tmp_path), "[map]\nunknown = \"free\"\n[[team]]" + team,
                        "team.toml")
  spec = scenario_file.load_map_and_team(tmp_path / "room.yaml", path)
  assert spec.names == ["fast", "slow"]
  assert spec.grid_map.free[5, 0]  # the unknown pixel, let through


def test_mixture_prior_hand_computed():
  gm = grid.GridMap(free=np.ones((5, 7), bool), cell_size=1.0, origin=(10.0, 0.0, 0.0))
  comps = [scenario_file.PriorComponent(mean=(13.5, 2.5), sigma=(1.0, 2.0), weight=1.0)]
  prior = scenario_file.mixture_prior(gm, comps, peak=0.5, floor=0.1)
  assert prior[2, 3] == pytest.approx(0.5)
  # One cell right (dx = 1 sigma_x) and two up (dy = 1 sigma_y).
  assert prior[2, 4] == pytest.approx(0.1 + 0.4 * math.exp(-0.5))
  assert prior[4, 3] == pytest.approx(0.1 + 0.4 * math.exp(-0.5))
  assert prior[4, 4] == pytest.approx(0.1 + 0.4 * math.exp(-1.0))
  # Two components: weights normalised, densities divided by their spread.
  comps.append(scenario_file.PriorComponent(mean=(10.5, 0.5), sigma=(0.5, 0.5), weight=3.0))
  prior = scenario_file.mixture_prior(gm, comps)
  g = lambda dx, dy, sx, sy: math.exp(-0.5 * ((dx / sx) ** 2 + (dy / sy) ** 2)) / (sx * sy)
  at = lambda r, c: 0.25 * g(c - 3, r - 2, 1, 2) + 0.75 * g(c, r, 0.5, 0.5)
  assert prior[0, 0] == pytest.approx(0.5)
  assert prior[2, 3] == pytest.approx(0.5 * at(2, 3) / at(0, 0))


def test_prior_from_file_and_blocked_cells(tmp_path):
  _ros_room(str(tmp_path))
  text = SCENARIO + """
[prior]
peak = 0.4
[[prior.components]]
mean = [-0.25, 3.75]
sigma = [1.0, 1.0]
"""
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path), text))
  prior = np.asarray(spec.to_scenario().prior)
  # World (-0.25, 3.75) is the centre of local cell (3, 5): the gap in the
  # wall (picture row 2 of 6, counted from the top).
  assert prior[3, 5] == pytest.approx(0.4)
  assert prior[2, 5] == 0.0 and prior[4, 5] == 0.0  # the wall
  assert prior[3, 6] == pytest.approx(0.4 * math.exp(-0.5 * 0.25))


@pytest.mark.parametrize("edit, fragment", [
    (("speed_mps = 2.0", "speed_mps = -2.0"), "`team[0].speed_mps`: must be > 0, got -2.0"),
    (("speed_mps = 2.0", "speed_mps = \"fast\""), "`team[0].speed_mps`: must be a finite number, got 'fast'"),
    (("fov_m = 1.0\n\n[[team]]", "\n[[team]]"), "`team[0].fov_m`: is required"),
    (("position = [-2.75, 2.25]", "position = [-2.75]"), "`team[0].position`: must be a pair of finite numbers, got [-2.75]"),
    (("position = [-2.75, 2.25]", "position = [-20.0, 2.25]"), "`team[0].position`: [-20.0, 2.25] lies outside the map"),
    (("position = [1.75, 4.75]", "position = [-0.25, 4.25]"), "`team[1].position`: [-0.25, 4.25] lies on a blocked cell (row 4, col 5"),
    (("position = [1.75, 4.75]", "position = [1.7e308, 4.75]"), "`team[1].position`: [1.7e+308, 4.75] lies outside the map"),
    (("speed_mps = 1.0", "speed_mps = 1e-50"), "`team[1].speed_mps`: 1e-50 is 0 or inf in float32"),
    (("fov_m = 1.0\n\n[[team]]", "fov_m = 1e39\n\n[[team]]"), "`team[0].fov_m`: 1e+39 is 0 or inf in float32"),
    (("name = \"slow\"", "name = \"" + "r" * 65 + "\""), "`team[1].name`: must be at most 64 characters"),
    (("seed = 3", "seed = 4294967296"), "`mission.seed`: must be <= 4294967295"),
    (("seed = 3", "seed = 18446744073709551616"), "`mission.seed`: must be <= 4294967295"),
    (("seed = 3", "seed = -1"), "`mission.seed`: must be >= 0"),
    (("seed = 3", "horizon_waypoints = 1000000000"), "`mission.horizon_waypoints`: must be <= 256"),
    (("seed = 3", "per_agent_tiling = 1"), "`mission.per_agent_tiling`: must be true or false"),
    (("seed = 3", "competency_exponent = -1"), "`mission.competency_exponent`: must be >= 0.0"),
    (("position = [-2.75, 2.25]", "position = [-2.75, 4.75]"), "`team[0].position`: [-2.75, 4.75] lies on a blocked cell"),
    (("name = \"slow\"", "name = \"fast\""), "`team[1].name`: 'fast' is already the name of team[0]"),
    (("name = \"slow\"", "name = \"a/b\""), "`team[1].name`: may hold only"),
    (("speed_mps = 1.0", "speed_mps = 1.0\nspeed = 3"), "`team[1].speed`: unknown key"),
    (("seed = 3", "seed = 1.5"), "`mission.seed`: must be a finite integer, got 1.5"),
    (("seed = 3", "entropy_threshold = 0.9"), "`mission.entropy_threshold`: must be < ln 2"),
    (("seed = 3", "tsp_objective = \"tour\""), "`mission.tsp_objective`: must be one of 'path', 'cycle', got 'tour'"),
    (("seed = 3", "routing = \"fast\""), "`mission.routing`: must be one of 'minmax', 'paper', got 'fast'"),
    (("seed = 3", "use_competency = 1"), "`mission.use_competency`: must be true or false, got 1"),
    (("file = \"room.yaml\"", "file = \"none.yaml\""), "`map.file`: file 'none.yaml' not found"),
    (("file = \"room.yaml\"", "file = \"room.png\""), "`map.format`: must be 'movingai' or 'ros'"),
    (("frame_id = \"odom\"", "cell_size = 1.0"), "`map.cell_size`: a ROS map carries its own resolution"),
    (("frame_id = \"odom\"", "rule = \"inside\""), "`map.rule`: applies to polygons only"),
    (("file = \"room.yaml\"", "unknown = \"free\""), "`map`: give exactly one of `file`"),
    (("[mission]", "[missions]"), "`missions`: unknown key"),
    (("[[team]]\nname = \"fast\"", "[[teem]]\nname = \"fast\""), "`teem`: unknown key"),
    (("frame_id = \"odom\"", "unknown = \"maybe\""), "`map.unknown`: must be one of 'blocked', 'free', got 'maybe'"),
    (("seed = 3", "seed = 3\n[prior]\npeak = 0.5"), "`prior.components`: needs at least one"),
    (("seed = 3", "seed = 3\n[prior]\n[[prior.components]]\nmean = [0, 3]\nsigma = 0"), "`prior.components[0].sigma`: must be > 0, got 0"),
    (("seed = 3", "seed = 3\n[prior]\n[[prior.components]]\nmean = [0, 3]\nsigma = [1, -1]"), "`prior.components[0].sigma`: must be > 0, got [1, -1]"),
    (("seed = 3", "seed = 3\n[prior]\npeak = 1.5\n[[prior.components]]\nmean = [0, 3]\nsigma = 1"), "`prior.peak`: must be <= 1, got 1.5"),
    (("seed = 3", "seed = 3\n[prior]\n[[prior.components]]\nmean_latlon = [0, 3]\nsigma = 1"), "`prior.components[0].mean_latlon`: needs a map with crs"),
    (("seed = 3", "seed = 3\n[prior]\n[[prior.components]]\nmean = [0, 3]\nsigma = 1\nweight = 0"), "`prior.components[0].weight`: must be > 0, got 0"),
])
def test_bad_scenario_files_name_key_and_value(tmp_path, edit, fragment):
  _ros_room(str(tmp_path))
  assert edit[0] in SCENARIO
  path = _scenario_file(str(tmp_path), SCENARIO.replace(edit[0], edit[1], 1))
  with pytest.raises(ValueError) as info:
    scenario_file.load_scenario(path)
  assert str(info.value).startswith(path + ": "), str(info.value)
  assert fragment in str(info.value), str(info.value)


def test_bad_toml_and_polygon_errors(tmp_path):
  path = _scenario_file(str(tmp_path), "[map\nfile = 1")
  with pytest.raises(ValueError, match=re.escape(path) + ": not valid TOML"):
    scenario_file.load_scenario(path)
  path = _scenario_file(str(tmp_path), """
[map]
boundary = [[0, 0], [4, 4], [4, 0], [0, 4]]
cell_size = 1.0
[[team]]
position = [0.5, 0.5]
speed_mps = 1
fov_m = 2
""")
  with pytest.raises(ValueError, match=re.escape(path) + r": `map`: polygon is not simple"):
    scenario_file.load_scenario(path)
  with pytest.raises(ValueError, match="cannot read"):
    scenario_file.load_scenario(tmp_path / "missing.toml")


# ---------------------------------------------------------------- writing


def test_written_files(planned):
  assert sorted(planned["written"]) == ["path_fast.yaml", "path_slow.yaml", "plan.csv",
                                        "plan.json", "plan.png", "route.csv"]
  with open(planned["written"]["plan.png"], "rb") as f:
    assert f.read(8) == b"\x89PNG\r\n\x1a\n"
  # No temporary file is left behind.
  assert sorted(os.listdir(planned["out"])) == sorted(planned["written"])


def _expected_routes(planned):
  plan_ = planned["plan"]
  routes = np.asarray(plan_.routes)
  wps = np.asarray(plan_.waypoints, np.float64)
  return [wps[r[r >= 0]] + np.array(ORIGIN) for r in routes]


def test_json_round_trip_gives_the_same_routes(planned):
  loaded = plan_read.load_plan(planned["written"]["plan.json"])
  assert loaded["frame_id"] == "odom"
  expected = _expected_routes(planned)
  assert [a["name"] for a in loaded["agents"]] == ["fast", "slow"]
  assert sum(len(e) for e in expected) == int(np.asarray(planned["plan"].waypoint_mask).sum())
  for k, (a, want) in enumerate(zip(loaded["agents"], expected)):
    np.testing.assert_array_equal(a["waypoints"], want)
    np.testing.assert_array_equal(a["start"], planned["spec"].team[k].position)
    assert a["route_length_m"] == float(planned["plan"].route_length_m[k])
    # Arrival times: increasing, and the last one is the route at the speed.
    t = a["arrival_s"]
    assert len(t) == len(want) and np.all(np.diff(t) > 0)
    speed = planned["spec"].team[k].speed_mps
    assert t[-1] * speed == pytest.approx(a["route_length_m"], rel=1e-5)
    # Every hop is at least the straight-line distance.
    pts = np.concatenate([a["start"][None], a["waypoints"]])
    straight = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.all(np.diff(np.concatenate([[0.0], t])) * speed >= straight - 1e-4)


def _arrivals_match_lengths(record):
  for a in record["agents"]:
    if len(a["arrival_s"]):
      assert a["arrival_s"][-1] * a["speed_mps"] == pytest.approx(
          a["route_length_m"], rel=1e-5), a["name"]
      assert np.all(np.diff(a["arrival_s"]) >= 0), a["name"]


@pytest.mark.parametrize("objective", ["path", "cycle"])
def test_minmax_arrival_times_match_the_route_length(tmp_path, objective):
  # The minmax stage's travel runs through every waypoint and start; the
  # export reads its hops off the same matrix, not a path over the route's
  # own points (which was longer: 10.56 m against 9.94 m planned here).
  _ros_room(str(tmp_path))
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path)))
  spec.mission["tsp_objective"] = objective
  assert spec.planner_config().routing == "minmax"
  scenario, plan_, config = scenario_file.plan_scenario(spec)
  written = plan_export.write_plan(str(tmp_path / "out"), spec, scenario, plan_,
                                   config=config, png=False)
  with open(written["plan.json"]) as f:
    record = json.load(f)
  _arrivals_match_lengths(record)
  if objective == "cycle":
    assert all(a["return_s"] >= a["arrival_s"][-1] for a in record["agents"]
               if len(a["arrival_s"]))


@pytest.mark.slow
def test_minmax_arrival_times_of_a_plan_made_in_a_larger_batch(tmp_path):
  # Planned beside a larger scenario (more waypoints, a larger map): the
  # stage's matrix had more padding than the export's; the hops are the same.
  # Slow: a batch of its own shapes, compiled for this test alone.
  import kctss_jax
  _ros_room(str(tmp_path))
  spec = scenario_file.load_scenario(_scenario_file(str(tmp_path)))
  scenario, config = spec.to_scenario(), spec.planner_config()
  rng = np.random.default_rng(4)
  other = kctss_jax.random_scenario(rng, height=24, width=24,
                                    num_agents=scenario.speed_mps.shape[0],
                                    num_obstacles=4)
  batch = kctss_jax.stack([scenario, other])
  plans = kctss_jax.plan_batch(batch, jax.random.key(spec.seed), config)
  plan0 = jax.tree_util.tree_map(lambda x: x[0], plans)
  assert int(np.asarray(plans.waypoint_mask[1]).sum()) > int(
      np.asarray(plan0.waypoint_mask).sum())
  record = plan_export.plan_record(spec, scenario, plan0, config)
  _arrivals_match_lengths(record)


def test_csv_round_trip(planned):
  from_csv = plan_read.load_plan(planned["written"]["plan.csv"])
  from_json = plan_read.load_plan(planned["written"]["plan.json"])
  for a, b in zip(from_csv["agents"], from_json["agents"]):
    assert a["name"] == b["name"] and a["route_length_m"] == b["route_length_m"]
    for key in ("start", "waypoints", "arrival_s"):
      np.testing.assert_array_equal(a[key], b[key])
  with open(planned["written"]["plan.csv"]) as f:
    rows = list(csv.DictReader(f))
  assert len(rows) == sum(len(a["waypoints"]) + 1 for a in from_json["agents"])


def test_ros_path_yaml(planned):
  loaded = plan_read.load_plan(planned["written"]["plan.json"])
  for a in loaded["agents"]:
    with open(planned["written"][f"path_{a['name']}.yaml"]) as f:
      text = f.read()
    assert text.startswith("# nav_msgs Path of ") and "\nheader:\n" in text
    assert 'frame_id: "odom"' in text
    xs = [float(v) for v in re.findall(r"^        x: (\S+)$", text, re.M)]
    ys = [float(v) for v in re.findall(r"^        y: (\S+)$", text, re.M)]
    zs = [float(v) for v in re.findall(r"^        z: (\S+)$", text, re.M)]
    ws = [float(v) for v in re.findall(r"^        w: (\S+)$", text, re.M)]
    # Position and orientation lines alternate: x, y (position), x, y (quaternion).
    # The poses are the dense route: the start, turns around the wall, waypoints.
    pts = np.array(list(zip(xs[0::2], ys[0::2])))
    want = a["path"]
    np.testing.assert_array_equal(pts, want)
    np.testing.assert_array_equal(want[0], a["start"])
    np.testing.assert_array_equal(want[a["waypoint_index"]], a["waypoints"])
    marked = re.search(r"^# .*waypoints at poses: ([0-9, ]+)$", text, re.M).group(1)
    assert [int(v) for v in marked.split(",")] == a["waypoint_index"].tolist()
    quat_z, quat_w = np.array(zs[1::2]), np.array(ws)
    assert np.allclose(np.array(zs[0::2]), 0.0)
    np.testing.assert_allclose(quat_z ** 2 + quat_w ** 2, 1.0)
    yaw = 2 * np.arctan2(quat_z, quat_w)
    step = np.diff(want, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    # A waypoint on the start (or a repeated point) has no heading of its own:
    # its pose takes the next real one, which the other rows check.
    moves = np.hypot(step[:, 0], step[:, 1]) > 1e-9
    assert moves.any()
    np.testing.assert_allclose(np.cos(yaw[:-1] - heading)[moves], 1.0, atol=1e-9)
    for i in np.flatnonzero(~moves):
      assert np.cos(yaw[i] - yaw[i + 1]) == pytest.approx(1.0)
    assert yaw[-1] == pytest.approx(yaw[-2])
    # ROS 2 (nav_msgs/msg/Path): stamp.sec / nanosec, no seq.
    assert "seq:" not in text and "secs:" not in text
    secs = [int(v) for v in re.findall(r"^        sec: (\d+)$", text, re.M)]
    nanos = [int(v) for v in re.findall(r"^        nanosec: (\d+)$", text, re.M)]
    times = a["path_s"]
    assert secs == [int(t) for t in times]
    np.testing.assert_allclose(np.array(secs) + np.array(nanos) * 1e-9, times, atol=1e-9)


def test_ros1_path_yaml_keeps_seq_and_secs(planned):
  record = json.loads(open(planned["written"]["plan.json"]).read())
  text = plan_export.path_yaml(record, 0, ros=1)
  seqs = [int(v) for v in re.findall(r"^      seq: (\d+)$", text, re.M)]
  assert seqs == list(range(len(record["agents"][0]["path"])))
  assert text.split("\n", 1)[1].startswith(
      "header:\n  seq: 0\n  stamp:\n    secs: 0\n    nsecs: 0\n")
  with pytest.raises(ValueError, match="ros: must be 1 or 2"):
    plan_export.path_yaml(record, 0, ros=3)


def test_write_plan_is_all_or_nothing(planned, tmp_path, monkeypatch):
  out = tmp_path / "out"
  out.mkdir()
  (out / "plan.json").write_text("old")
  (out / "path_old-robot.yaml").write_text("old")

  def broken(staged, target):
    raise OSError("disk full")

  monkeypatch.setattr(durable, "replace_folder", broken)
  with pytest.raises(OSError, match="disk full"):
    plan_export.write_plan(out, planned["spec"], planned["scenario"], planned["plan"], png=False)
  # The old plan is intact and no staged folder is left behind.
  assert sorted(os.listdir(out)) == ["path_old-robot.yaml", "plan.json"]
  assert sorted(os.listdir(tmp_path)) == ["out"]
  monkeypatch.undo()
  written = plan_export.write_plan(out, planned["spec"], planned["scenario"],
                                   planned["plan"], png=False)
  # The new plan replaces the old one whole: no stale path_old-robot.yaml.
  assert sorted(os.listdir(out)) == sorted(written) == [
      "path_fast.yaml", "path_slow.yaml", "plan.csv", "plan.json", "route.csv"]
  assert sorted(os.listdir(tmp_path)) == ["out"]


def test_write_plan_refuses_folders_it_would_wipe(planned, tmp_path, monkeypatch):
  args = (planned["spec"], planned["scenario"], planned["plan"])
  keep = tmp_path / "notes"
  keep.mkdir()
  (keep / "thesis.tex").write_text("mine")
  with pytest.raises(ValueError, match="holds files that are not a plan's \\(thesis.tex\\)"):
    plan_export.write_plan(keep, *args, png=False)
  assert os.listdir(keep) == ["thesis.tex"]
  a_file = tmp_path / "f.txt"
  a_file.write_text("x")
  with pytest.raises(ValueError, match="is a file, not a folder"):
    plan_export.write_plan(a_file, *args, png=False)
  with pytest.raises(ValueError, match="cannot write in|is a file"):
    plan_export.write_plan(a_file / "sub", *args, png=False)
  monkeypatch.chdir(keep)
  for here in (".", str(tmp_path)):
    with pytest.raises(ValueError, match="is the current folder or one above it"):
      plan_export.check_out_dir(here)


def test_load_plan_errors(tmp_path):
  bad = tmp_path / "p.json"
  bad.write_text("{not json")
  with pytest.raises(ValueError, match="p.json: not valid JSON"):
    plan_read.load_plan(bad)
  bad.write_text(json.dumps({"format": "other"}))
  with pytest.raises(ValueError, match="`format`: expected 'kctss-plan', got 'other'"):
    plan_read.load_plan(bad)
  bad.write_text(json.dumps({"format": "kctss-plan", "agents": [{"name": "a"}]}))
  with pytest.raises(ValueError, match=r"`agents\[0\].start`: missing"):
    plan_read.load_plan(bad)


def test_example_scenarios_load():
  folder = os.path.join(os.path.dirname(__file__), "..", "experiments", "scenarios")
  paths = sorted(p for p in os.listdir(folder) if p.endswith(".toml"))
  assert paths
  for name in paths:
    spec = scenario_file.load_scenario(os.path.join(folder, name))
    s = spec.to_scenario()
    assert np.asarray(s.free).shape == spec.grid_map.shape
    assert len(spec.team) == np.asarray(s.speed_mps).shape[0]


def test_latlon_polygon_scenario(tmp_path):
  path = _scenario_file(str(tmp_path), """
[map]
crs = "latlon"
boundary = [[0.0, 0.0], [0.0, 0.001], [0.001, 0.001], [0.001, 0.0]]
cell_size = 10.0
[[team]]
position_latlon = [0.0005, 0.0005]
speed_mps = 1
fov_m = 20
[prior]
[[prior.components]]
mean_latlon = [0.0005, 0.0005]
sigma = 30.0
""")
  spec = scenario_file.load_scenario(path)
  a, f = 6378137.0, 1 / 298.257223563
  e2 = f * (2 - f)
  arc = math.radians(0.0005)
  # At the equator: east = a * dlon, north = a (1 - e^2) * dlat (meridian radius).
  np.testing.assert_allclose(spec.team[0].position, [a * arc, a * (1 - e2) * arc], rtol=1e-5)
  np.testing.assert_allclose(spec.prior[0].mean, spec.team[0].position)
  assert spec.grid_map.shape == (12, 12) and spec.grid_map.geo_origin == (0.0, 0.0)


def test_prior_far_from_the_map_is_refused_and_huge_sigma_is_flat():
  free = np.ones((4, 5), bool)
  gm = grid.GridMap(free=free, cell_size=1.0)
  comp = scenario_file.PriorComponent
  with pytest.raises(ValueError, match="prior.components: the mixture is below 1e-12"):
    scenario_file.mixture_prior(gm, [comp(mean=(1000.0, 1000.0), sigma=(2.0, 2.0), weight=1.0)])
  with pytest.raises(ValueError, match="prior.components: the mixture is below"):
    scenario_file.mixture_prior(gm, [comp(mean=(2.2, 2.2), sigma=(1e-300, 1e-300), weight=1.0)])
  flat = scenario_file.mixture_prior(gm, [comp(mean=(2.0, 2.0), sigma=(1e308, 1e308), weight=1.0)])
  np.testing.assert_allclose(flat, 0.5)
  # Near the map: the plain computation (numpy reference below), unchanged.
  near = scenario_file.mixture_prior(gm, [comp(mean=(1.0, 3.0), sigma=(2.0, 1.0), weight=1.0)],
                                     peak=0.5, floor=0.1)
  cx, cy = np.meshgrid(np.arange(5) + 0.5, np.arange(4) + 0.5)
  g = np.exp(-0.5 * (((cx - 1.0) / 2.0) ** 2 + ((cy - 3.0) / 1.0) ** 2))
  np.testing.assert_allclose(near, 0.1 + 0.4 * g / g.max(), rtol=1e-12)


@given(st.integers(0, 10), st.integers(0, 9), st.sampled_from([-1, 0, 1]),
       st.sampled_from([0.1, 0.3, 0.5, 1.0]))
@settings(max_examples=80, deadline=None)
def test_starts_are_checked_in_the_planners_float32(col, row, nudge, cell):
  """On cell edges, a start is accepted exactly when its float32 cell is free."""
  free = np.ones((10, 10), bool)
  free[:, 3] = free[4, :] = False
  x = float(np.nextafter(col * cell, np.inf * nudge)) if nudge else col * cell
  y = row * cell + cell / 2
  # The kernels' cell: floor(float32(x) / float32(cell)) in XLA's float32
  # arithmetic (its division can differ from numpy's in the last bit).
  c, r = np.asarray(jnp.floor(jnp.array([x, y], jnp.float32)
                              / jnp.float32(cell))).astype(int)
  want = bool(0 <= r < 10 and 0 <= c < 10 and free[r, c]) and 0 <= x < 10 * cell
  with tempfile.TemporaryDirectory() as folder:
    movingai.save_movingai(os.path.join(folder, "w.map"), grid.GridMap(free=free, cell_size=1.0))
    data = {"map": {"file": "w.map", "cell_size": cell},
            "team": [{"position": [x, y], "speed_mps": 1.0, "fov_m": 1.0}]}
    try:
      scenario_file.parse_scenario(data, source="s.toml", folder=folder)
      got = True
    except ValueError as e:
      assert str(e).startswith("s.toml: `team[0].position`:"), str(e)
      got = False
  assert got == want, (x, y, c, r)


def test_start_cell_follows_xla_division_not_numpys():
  """61 / 61 is 1.0 in numpy but 0.99999994 in XLA on a CPU: the start at the
  left edge of the free cell lands in the blocked cell to its left."""
  free = np.array([[False, True]])
  kernels_col = int(np.asarray(jax.jit(lambda x, c: jnp.floor(x / c))(
      jnp.array([61.0, 30.5], jnp.float32), jnp.float32(61.0)))[0])
  with tempfile.TemporaryDirectory() as folder:
    movingai.save_movingai(os.path.join(folder, "w.map"), grid.GridMap(free=free, cell_size=1.0))
    data = {"map": {"file": "w.map", "cell_size": 61.0},
            "team": [{"position": [61.0, 30.5], "speed_mps": 1.0, "fov_m": 61.0}]}
    if kernels_col == 0:
      with pytest.raises(ValueError, match="blocked cell"):
        scenario_file.parse_scenario(data, source="s.toml", folder=folder)
    else:
      scenario_file.parse_scenario(data, source="s.toml", folder=folder)
