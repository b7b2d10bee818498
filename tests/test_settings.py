"""Every config field reachable from scenario files and the shell; .scen starts."""
import dataclasses
import json

import numpy as np
import pytest

from kctss_jax import cli, types
from kctss_jax.formats import config_fields, movingai, scenario_file

MAP = "type octile\nheight 4\nwidth 6\nmap\n......\n..@@..\n......\n@.....\n"


def _files(tmp_path, mission="", simulation="", team=None):
  (tmp_path / "m.map").write_text(MAP)
  team = team or ('[[team]]\nname = "a"\nposition = [0.5, 0.5]\nspeed_mps = 1.0\n'
                  'fov_m = 1.0\n')
  text = f'[map]\nfile = "m.map"\n\n{team}\n[mission]\n{mission}\n'
  if simulation:
    text += f"[simulation]\n{simulation}\n"
  (tmp_path / "s.toml").write_text(text)
  return tmp_path / "s.toml"


def _fields():
  """(section, name, field, default) of every field, from dataclasses.fields."""
  out = []
  for f in dataclasses.fields(types.PlannerConfig):
    if f.name == "tsp":
      out += [("mission", "tsp." + g.name, g, g.default)
              for g in dataclasses.fields(types.TSPConfig)]
    else:
      out.append(("mission", f.name, f, f.default))
  for f in dataclasses.fields(types.MissionConfig):
    if f.name != "planner":  # the planner settings above
      out.append(("simulation", f.name, f, f.default))
  return out


def _other_value(name, default):
  """A valid value different from the default, by the setting's kind."""
  setting = {**config_fields.planner_settings(),
             **config_fields.mission_settings()}[name]
  if setting.kind == "bool":
    return not default
  if setting.kind == "choice":
    return setting.choices[1]
  if setting.kind == "optional_int":
    return 7
  if setting.kind == "pair":
    return (0.25, -0.5)
  if setting.kind == "int":
    return default + 1
  return default / 2 if default else 0.25


def _toml(value):
  if isinstance(value, tuple):
    return "[" + ", ".join(repr(float(v)) for v in value) + "]"
  return json.dumps(value)


def _config_value(planner, mission, section, name):
  if section == "simulation":
    return getattr(mission, name)
  if name.startswith("tsp."):
    return getattr(planner.tsp, name[4:])
  return getattr(planner, name)


def test_every_field_is_a_setting():
  names = {n for _, n, _, _ in _fields()}
  settings = set(config_fields.planner_settings()) | set(config_fields.mission_settings())
  assert names <= settings and settings - names == {"seed"}


def test_every_field_from_a_scenario_file(tmp_path):
  fields = _fields()
  values = {(s, n): _other_value(n, d) for s, n, _, d in fields}
  mission = "\n".join(f"{n} = {_toml(v)}" for (s, n), v in values.items()
                      if s == "mission" and not n.startswith("tsp."))
  mission += "\n[mission.tsp]\n" + "\n".join(
      f"{n[4:]} = {_toml(v)}" for (s, n), v in values.items() if n.startswith("tsp."))
  simulation = "\n".join(f"{n} = {_toml(v)}" for (s, n), v in values.items()
                         if s == "simulation")
  spec = scenario_file.load_scenario(_files(tmp_path, mission, simulation))
  planner, replay = spec.planner_config(), spec.mission_config()
  assert replay.planner == planner
  for (section, name), want in values.items():
    got = _config_value(planner, replay, section, name)
    assert got == want and got != dict(((s, n), d) for s, n, _, d in fields)[(section, name)], name


def test_every_field_from_the_shell(tmp_path, monkeypatch):
  fields = _fields()
  values = {(s, n): _other_value(n, d) for s, n, _, d in fields}
  seen = {}

  def stop(spec, key=None):
    seen["planner"], seen["mission"] = spec.planner_config(), spec.mission_config()
    raise ValueError("stopped before planning")

  monkeypatch.setattr(scenario_file, "plan_scenario", stop)
  argv = ["plan", "--scenario", str(_files(tmp_path)), "--out", str(tmp_path / "o")]
  for (section, name), v in values.items():
    text = _toml(v).replace('"', "") if isinstance(v, str) else _toml(v)
    argv += ["--set", (f"simulation.{name}" if section == "simulation" else name)
             + "=" + text]
  assert cli.main(argv) == 1 and seen
  for (section, name), want in values.items():
    assert _config_value(seen["planner"], seen["mission"], section, name) == want, name


@pytest.mark.parametrize("table, line, fragment", [
    ("mission", "per_agent_tiling = 1",
     "`mission.per_agent_tiling`: must be true or false, got 1"),
    ("mission", "tuned_competency = \"yes\"",
     "`mission.tuned_competency`: must be true or false"),
    ("mission", "max_waypoints = 0", "`mission.max_waypoints`: must be >= 1, got 0"),
    ("mission", "colour = 1", "`mission.colour`: unknown key (allowed: "),
    ("mission", "tsp = 3", "`mission.tsp`: must be a table"),
    ("tsp", "steps = -1", "`mission.tsp.steps`: must be >= 0, got -1"),
    ("tsp", "speed = 1", "`mission.tsp.speed`: unknown key"),
    ("simulation", "motion = \"car\"",
     "`simulation.motion`: must be one of 'holonomic', 'unicycle', got 'car'"),
    ("simulation", "target_velocity_mps = [1.0]",
     "`simulation.target_velocity_mps`: must be a pair"),
    ("simulation", "p_false_alarm = 0.95", "config.p_false_alarm: invalid value 0.95"),
    ("simulation", "dt_s = -1.0", "config.dt_s: invalid value -1.0"),
    ("simulation", "planner = 1", "`simulation.planner`: unknown key"),
])
def test_bad_settings_in_files_name_the_key_and_value(tmp_path, table, line, fragment):
  mission, simulation = "", ""
  if table == "mission":
    mission = line
  elif table == "tsp":
    mission = "[mission.tsp]\n" + line
  else:
    simulation = line
  with pytest.raises(ValueError) as info:
    scenario_file.load_scenario(_files(tmp_path, mission, simulation))
  assert fragment in str(info.value) and "s.toml" in str(info.value), str(info.value)


@pytest.mark.parametrize("arg, fragment", [
    ("routing=fast", "routing: must be one of 'minmax', 'paper', got 'fast'"),
    ("per_agent_tiling=maybe", "per_agent_tiling: must be true or false, got 'maybe'"),
    ("colour=1", "unknown setting 'colour'"),
    ("simulation.dt_s=x", "simulation.dt_s: must be a finite number, got 'x'"),
    ("tsp.steps=1.5", "tsp.steps: must be a finite integer, got 1.5"),
    ("noequals", "expected KEY=VALUE"),
])
def test_bad_settings_in_the_shell(tmp_path, capsys, arg, fragment):
  with pytest.raises(SystemExit) as info:
    cli.main(["plan", "--scenario", str(_files(tmp_path)), "--out", str(tmp_path / "o"),
              "--set", arg])
  assert info.value.code == 2
  err = capsys.readouterr().err
  assert fragment in err, err


# ---------------------------------------------------------------- .scen


SCEN = ("version 1\n"
        "0\tmaps/m.map\t6\t4\t0\t0\t5\t3\t7.5\n"
        "0\tmaps/m.map\t6\t4\t5\t2\t0\t0\t5.8\n"
        "1\tmaps/m.map\t6\t4\t1\t3\t4\t0\t4.2\n")


def test_scen_file_reads_and_places_starts(tmp_path):
  (tmp_path / "m.map").write_text(MAP)
  (tmp_path / "m.map.scen").write_text(SCEN)
  entries = movingai.load_scen(tmp_path / "m.map.scen")
  assert [e.line for e in entries] == [2, 3, 4]
  assert entries[1].start == (5, 2) and entries[1].goal == (0, 0)
  assert entries[2].optimal_length == 4.2 and entries[2].bucket == 1
  gm = movingai.load_movingai(tmp_path / "m.map", cell_size=2.0)
  np.testing.assert_array_equal(movingai.scen_starts(tmp_path / "m.map.scen", gm, 1, 2),
                                [[11.0, 5.0], [3.0, 7.0]])
  # A [team] table takes its starts from the file.
  team = ('[team]\nscen = "m.map.scen"\nscen_index = 1\ncount = 2\n'
          'speed_mps = [1.0, 2.0]\nfov_m = 1.0\nnames = ["x", "y"]\n')
  spec = scenario_file.load_scenario(_files(tmp_path, team=team))
  assert spec.names == ["x", "y"]
  assert [a.position for a in spec.team] == [(5.5, 2.5), (1.5, 3.5)]
  assert [a.speed_mps for a in spec.team] == [1.0, 2.0]
  # --scen replaces the listed agents' starts, from --scen-index on.
  spec = scenario_file.load_scenario(_files(tmp_path), scen=(tmp_path / "m.map.scen", 2))
  assert spec.team[0].position == (1.5, 3.5)


@pytest.mark.parametrize("text, fragment", [
    ("", "line 1: expected `version <v>`"),
    ("0\tm.map\t6\t4\t0\t0\t5\t3\t7.5\n", "line 1: expected `version <v>`"),
    ("version 1\n", "holds no problem lines"),
    ("version 1\n0\tm.map\t6\t4\t0\t0\t5\t3\n", "line 2: expected 9 fields"),
    ("version 1\n0\tm.map\t6\t4\t0\t0\t5\t3\t7.5\n0\tm.map\t6\t4\tx\t0\t5\t3\t7.5\n",
     "line 3: start x must be an integer, got 'x'"),
    ("version 1\n0\tm.map\t6\t4\t6\t0\t5\t3\t7.5\n",
     "line 2: start x 6 lies outside the 6 x 4 map"),
    ("version 1\n0\tm.map\t6\t4\t0\t0\t5\t3\tlong\n",
     "line 2: the optimal length must be a number"),
])
def test_bad_scen_lines_are_refused_by_number(tmp_path, text, fragment):
  path = tmp_path / "b.scen"
  path.write_text(text)
  with pytest.raises(ValueError) as info:
    movingai.load_scen(path)
  assert str(info.value).startswith(str(path) + ": ") and fragment in str(info.value)


def test_scen_must_match_the_map(tmp_path):
  (tmp_path / "m.map").write_text(MAP)
  gm = movingai.load_movingai(tmp_path / "m.map")
  other = tmp_path / "o.scen"
  other.write_text("version 1\n0\tother.map\t6\t4\t0\t0\t5\t3\t7.5\n")
  with pytest.raises(ValueError, match="line 2: the problem is on map 'other.map', not on 'm.map'"):
    movingai.scen_starts(other, gm)
  other.write_text("version 1\n0\tm.map\t8\t4\t0\t0\t5\t3\t7.5\n")
  with pytest.raises(ValueError, match="line 2: the problem's map is 8 x 4"):
    movingai.scen_starts(other, gm)
  other.write_text("version 1\n0\tm.map\t6\t4\t0\t3\t5\t3\t7.5\n")  # (x 0, y 3) is '@'
  with pytest.raises(ValueError, match="lies on a blocked cell"):
    scenario_file.load_scenario(_files(tmp_path), scen=(other, None))
  with pytest.raises(ValueError, match=r"problems 0 \.\. 1 asked for, but the file holds 1"):
    movingai.scen_starts(other, gm, 0, 2)


def test_plan_takes_scen_from_the_shell(tmp_path, monkeypatch, capsys):
  (tmp_path / "m.map.scen").write_text(SCEN)
  seen = {}

  def stop(spec, key=None):
    seen["team"] = spec.team
    raise ValueError("stopped before planning")

  monkeypatch.setattr(scenario_file, "plan_scenario", stop)
  path = _files(tmp_path)
  assert cli.main(["plan", "--scenario", str(path), "--out", str(tmp_path / "o"),
                   "--scen", str(tmp_path / "m.map.scen"), "--scen-index", "1"]) == 1
  assert seen["team"][0].position == (5.5, 2.5)
  with pytest.raises(SystemExit):
    cli.main(["plan", "--scenario", str(path), "--out", str(tmp_path / "o"),
              "--scen-index", "1"])
  assert "--scen-index needs --scen FILE" in capsys.readouterr().err
