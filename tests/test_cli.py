"""The `kctss` command's main job on a tiny batch."""
import json

from kctss_jax import cli


def test_cli_prints_a_summary_and_writes_json(tmp_path, capsys):
  out = tmp_path / "plan.json"
  assert cli.main(["--batch", "2", "--agents", "2", "--size", "12",
                   "--obstacles", "1", "--json", str(out)]) == 0
  text = capsys.readouterr().out
  assert "makespan_s" in text and "mean" in text
  data = json.loads(out.read_text())
  assert len(data["scenarios"]) == 2
  assert all(r["waypoints"] > 0 and r["makespan_s"] > 0 for r in data["scenarios"])


def test_cli_rejects_bad_sizes(capsys):
  import pytest
  with pytest.raises(SystemExit):
    cli.main(["--batch", "0"])
  assert "must be > 0" in capsys.readouterr().err


def _room(folder):
  """A 6 x 10 ROS map at 0.5 m with a walled gap, and a two-agent team file."""
  import numpy as np
  from kctss_jax.formats import pgm
  picture = np.full((6, 10), 254)
  picture[1:5, 5] = 0
  picture[2, 5] = 254
  pgm.write_pgm(folder / "room.pgm", picture, 255)
  (folder / "room.yaml").write_text(
      "image: room.pgm\nresolution: 0.5\norigin: [-3.0, 2.0, 0.0]\nnegate: 0\n"
      "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
  team = ("[[team]]\nname = \"fast\"\nposition = [-2.75, 2.25]\nspeed_mps = 2.0\n"
          "fov_m = 1.0\n\n[[team]]\nname = \"slow\"\nposition = [1.75, 4.75]\n"
          "speed_mps = 1.0\nfov_m = 1.0\n")
  (folder / "team.toml").write_text(team)
  (folder / "s.toml").write_text("[map]\nfile = \"room.yaml\"\n\n" + team)


def test_plan_subcommand_from_scenario_and_from_map_and_team(tmp_path, capsys):
  _room(tmp_path)
  out = tmp_path / "out"
  out.mkdir()
  (out / "path_old-robot.yaml").write_text("an older plan")
  (out / "plan.png").write_text("an older figure")
  assert cli.main(["plan", "--scenario", str(tmp_path / "s.toml"), "--out", str(out),
                   "--no-png"]) == 0
  text = capsys.readouterr().out
  assert "fast" in text and "slow" in text and "makespan" in text
  assert sorted(p.name for p in out.iterdir()) == [
      "path_fast.yaml", "path_slow.yaml", "plan.csv", "plan.json", "route.csv"]
  first = json.loads((out / "plan.json").read_text())
  assert first["frame_id"] == "map" and len(first["agents"]) == 2
  assert all(len(a["waypoints"]) > 0 for a in first["agents"])
  out2 = tmp_path / "out2"
  assert cli.main(["plan", "--map", str(tmp_path / "room.yaml"), "--team",
                   str(tmp_path / "team.toml"), "--out", str(out2), "--no-png"]) == 0
  second = json.loads((out2 / "plan.json").read_text())
  # Same map, team and seed: the same routes either way.
  assert [a["waypoints"] for a in second["agents"]] == [a["waypoints"] for a in first["agents"]]
  # --json: only JSON on stdout; --ros 1: ROS 1 path files; --seed after `plan`.
  capsys.readouterr()
  assert cli.main(["plan", "--scenario", str(tmp_path / "s.toml"), "--out", str(out2),
                   "--no-png", "--json", "--ros", "1", "--seed", "0"]) == 0
  summary = json.loads(capsys.readouterr().out)
  assert [a["name"] for a in summary["agents"]] == ["fast", "slow"]
  assert summary["files"] == ["path_fast.yaml", "path_slow.yaml", "plan.csv", "plan.json",
                              "route.csv"]
  assert "  seq: 0\n  stamp:\n    secs: 0" in (out2 / "path_fast.yaml").read_text()


def _spy_routing(monkeypatch):
  """Records the routing of every `plan_batch` call (`plan` makes one); the
  real planner runs."""
  from kctss_jax import planner
  seen, real = [], planner.plan_batch

  def spy(batch, key, config=planner.PlannerConfig(), *args, **kw):
    seen.append(config.routing)
    return real(batch, key, config, *args, **kw)
  monkeypatch.setattr(planner, "plan_batch", spy)
  return seen


def test_commands_plan_with_minmax_unless_told_paper(tmp_path, capsys, monkeypatch):
  from kctss_jax.types import MissionConfig, PlannerConfig
  assert PlannerConfig().routing == "minmax" == MissionConfig().planner.routing
  args = cli.build_parser().parse_args([])
  cli._batch_flags_with_command(args, cli.build_parser())  # pylint: disable=protected-access
  assert args.routing == "minmax"
  seen = _spy_routing(monkeypatch)
  small = ["--batch", "2", "--agents", "2", "--size", "12", "--obstacles", "1"]
  assert cli.main(small + ["--json", str(tmp_path / "a.json")]) == 0
  assert seen == ["minmax"]
  assert cli.main(small + ["--routing", "paper", "--json", str(tmp_path / "b.json")]) == 0
  assert seen == ["minmax", "paper"]
  minmax, paper = (json.loads((tmp_path / f"{n}.json").read_text())["scenarios"]
                   for n in "ab")
  assert [r["waypoints"] for r in minmax] == [r["waypoints"] for r in paper]
  # `kctss plan`: a file without `routing` plans with minmax; the flag and
  # the file's [mission] routing override it.
  _room(tmp_path)
  seen.clear()
  for n, extra in enumerate(([], ["--routing", "paper"])):
    assert cli.main(["plan", "--scenario", str(tmp_path / "s.toml"), "--out",
                     str(tmp_path / f"plan{n}"), "--no-png"] + extra) == 0
  (tmp_path / "p.toml").write_text((tmp_path / "s.toml").read_text()
                                   + "\n[mission]\nrouting = \"paper\"\n")
  assert cli.main(["plan", "--scenario", str(tmp_path / "p.toml"), "--out",
                   str(tmp_path / "plan2"), "--no-png"]) == 0
  assert cli.main(["plan", "--scenario", str(tmp_path / "p.toml"), "--out",
                   str(tmp_path / "plan3"), "--no-png", "--routing", "minmax"]) == 0
  assert seen == ["minmax", "paper", "paper", "minmax"]
  capsys.readouterr()
  help_text = cli.build_parser().format_help()
  assert "minmax, the default" in " ".join(help_text.split())


def test_plan_subcommand_errors(tmp_path, capsys):
  import pytest
  _room(tmp_path)
  bad = tmp_path / "bad.toml"
  bad.write_text((tmp_path / "s.toml").read_text().replace("speed_mps = 1.0", "speed_mps = 0"))
  out = tmp_path / "out"
  assert cli.main(["plan", "--scenario", str(bad), "--out", str(out)]) == 1
  err = capsys.readouterr().err
  assert "bad.toml" in err and "`team[1].speed_mps`: must be > 0, got 0" in err
  assert not out.exists() and len(err.strip().splitlines()) == 1
  # An --out that is a file, or a folder of other files: refused before planning.
  a_file = tmp_path / "f.txt"
  a_file.write_text("x")
  good = str(tmp_path / "s.toml")
  assert cli.main(["plan", "--scenario", good, "--out", str(a_file)]) == 1
  err = capsys.readouterr().err
  assert err.startswith("kctss plan: error: ") and "is a file, not a folder" in err
  assert len(err.strip().splitlines()) == 1 and a_file.read_text() == "x"
  assert cli.main(["plan", "--scenario", good, "--out", str(tmp_path)]) == 1
  assert "holds files that are not a plan's" in capsys.readouterr().err
  assert cli.main(["plan", "--scenario", good, "--out", str(a_file / "sub")]) == 1
  assert "kctss plan: error: " in capsys.readouterr().err
  with pytest.raises(SystemExit):
    cli.main(["plan", "--out", str(out)])
  assert "--scenario FILE, or --map FILE and --team FILE" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    cli.main(["plan", "--scenario", str(bad), "--map", "m.map", "--team", "t.toml",
              "--out", str(out)])
  assert "not both" in capsys.readouterr().err


def _fake_studies(monkeypatch, calls, fail=None):
  """Puts a stand-in `kctss_jax.studies` (NAMES, run) in place."""
  import os
  import sys
  import types
  fake = types.ModuleType("kctss_jax.studies")
  fake.NAMES = ("table1", "waf")

  def run(name, out_dir, *, quick=False):
    calls.append((name, out_dir, quick))
    if name == fail:
      raise FileNotFoundError(f"{name} needs data/missing.json")
    folder = os.path.join(out_dir, name)
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, f"{name}.md"), "w") as f:
      f.write("| a |\n")
    return {"files": [f"{name}.md"], "rows": len(calls)}

  fake.run = run
  monkeypatch.setitem(sys.modules, "kctss_jax.studies", fake)


def test_reproduce_runs_a_study_and_names_its_outputs(tmp_path, capsys, monkeypatch):
  calls = []
  _fake_studies(monkeypatch, calls)
  assert cli.main(["reproduce", "waf", "--out", str(tmp_path), "--quick", "--json"]) == 0
  assert calls == [("waf", str(tmp_path), True)]
  captured = capsys.readouterr()
  assert json.loads(captured.out) == {"waf": {"files": ["waf.md"], "rows": 1}}
  assert str(tmp_path / "waf") in captured.err and (tmp_path / "waf" / "waf.md").exists()
  calls.clear()
  assert cli.main(["reproduce", "waf", "--out", str(tmp_path)]) == 0
  out = capsys.readouterr().out
  assert "{" not in out and out.startswith("waf: done in ")
  calls.clear()
  assert cli.main(["reproduce", "all", "--out", str(tmp_path)]) == 0
  assert calls == [("table1", str(tmp_path), False), ("waf", str(tmp_path), False)]


def test_reproduce_errors(tmp_path, capsys, monkeypatch):
  calls = []
  _fake_studies(monkeypatch, calls, fail="table1")
  assert cli.main(["reproduce", "table3", "--out", str(tmp_path)]) == 2
  err = capsys.readouterr().err
  assert "unknown study 'table3'" in err and "table1, waf" in err and not calls
  assert cli.main(["reproduce", "table1", "--out", str(tmp_path)]) == 1
  assert "table1: table1 needs data/missing.json" in capsys.readouterr().err


def test_sweep_subcommand_reports_bad_settings(tmp_path, capsys):
  assert cli.main(["sweep", "--teams", "mixed", "--out", str(tmp_path / "r.csv")]) == 1
  assert "kctss sweep: error: teams: must be among" in capsys.readouterr().err
  assert cli.main(["sweep", "--failure-rates", "0.1", "--out", str(tmp_path / "r.csv")]) == 1
  assert "needs a mission" in capsys.readouterr().err
  assert not (tmp_path / "r.csv").exists()
  assert cli.main(["sweep", "--list", "--sizes", "16", "20", "--agents", "2", "--seeds",
                   "3", "--out", str(tmp_path / "r.jsonl")]) == 0
  out = capsys.readouterr().out.splitlines()
  assert len(out) == 7 and out[-1].startswith("6 work items, 0 done")
  assert out[0].startswith("todo  map=random-16x16  agents=2") and "seed=0" in out[0]
  assert "map=random-20x20" in out[3] and out[5].endswith("seed=2")


def test_version_and_usage_errors(capsys):
  import pytest
  import kctss_jax
  with pytest.raises(SystemExit) as info:
    cli.main(["--version"])
  out = capsys.readouterr().out.strip()
  assert info.value.code == 0 and out == f"kctss {kctss_jax.__version__}"
  # A top-level flag before a command would be lost: a usage error, exit 2.
  with pytest.raises(SystemExit) as info:
    cli.main(["--seed", "3", "plan", "--scenario", "s.toml", "--out", "o"])
  err = capsys.readouterr().err
  assert info.value.code == 2 and "--seed is an option of the random batch" in err
  assert "kctss plan --seed" in err
  with pytest.raises(SystemExit) as info:
    cli.main(["plan", "--scenario", "s.toml", "--out", "o", "--seed", str(2 ** 32)])
  assert info.value.code == 2 and "must be in 0 .. 2**32 - 1" in capsys.readouterr().err


def test_interrupt_and_io_errors_are_one_line(monkeypatch, capsys):
  def interrupted(args):
    raise KeyboardInterrupt

  def disk_full(args):
    raise OSError(28, "No space left on device")

  monkeypatch.setattr(cli, "run_batch", interrupted)
  assert cli.main([]) == 130
  assert capsys.readouterr().err == "kctss: interrupted\n"
  monkeypatch.setattr(cli, "run_batch", disk_full)
  assert cli.main([]) == 1
  assert capsys.readouterr().err == "kctss: error: [Errno 28] No space left on device\n"


def test_cache_info_and_clear(tmp_path, monkeypatch, capsys):
  from kctss_jax import cache
  folder = tmp_path / "xla"
  (folder / "sub").mkdir(parents=True)
  # Two stored programs ("-cache") and the access time JAX keeps beside one.
  (folder / "a-cache").write_bytes(b"12345")
  (folder / "a-atime").write_bytes(b"1")
  (folder / "sub" / "b-cache").write_bytes(b"678")
  (folder / "programs").mkdir()
  (folder / "programs" / "c.jaxprog").write_bytes(b"9")
  (folder / "programs" / "c.jaxexe").write_bytes(b"")
  real_info, real_clear = cache.info, cache.clear
  monkeypatch.setattr(cache, "info", lambda path=None: real_info(str(folder)))
  monkeypatch.setattr(cache, "clear", lambda path=None: real_clear(str(folder)))
  assert cli.main(["cache", "info", "--json"]) == 0
  info = json.loads(capsys.readouterr().out)
  assert info["dir"] == str(folder) and info["entries"] == 2 and info["bytes"] == 10
  assert info["programs"] == 1 and info["executables"] == 1
  assert cli.main(["cache", "info"]) == 0
  text = capsys.readouterr().out
  assert f"dir: {folder}" in text and "executables: 1" in text
  assert cli.main(["cache", "clear"]) == 0
  assert capsys.readouterr().out.strip() == f"removed 4 entries from {folder}"
  assert folder.is_dir() and not list(folder.iterdir())


def test_plan_without_waypoints_is_an_error(tmp_path, monkeypatch, capsys):
  import collections
  import numpy as np
  from kctss_jax.formats import scenario_file
  _room(tmp_path)
  empty = collections.namedtuple("EmptyPlan", "waypoint_mask")(np.zeros(8, bool))
  monkeypatch.setattr(scenario_file, "plan_scenario", lambda spec, key: (None, empty, None))
  out = tmp_path / "out"
  assert cli.main(["plan", "--scenario", str(tmp_path / "s.toml"), "--out", str(out)]) == 1
  assert "the plan has no waypoints" in capsys.readouterr().err and not out.exists()


def test_sweep_set_reaches_every_other_config_field(tmp_path, capsys):
  import pytest
  from kctss_jax import sweep as sweep_lib
  from kctss_jax.formats import config_fields
  from kctss_jax.types import MissionConfig, PlannerConfig
  from kctss_jax.sweep import items as sweep_items
  spec = sweep_lib.spec_from_options({
      "mission": "coverage",
      "set": ["per_agent_tiling=true", "simulation.p_detect=0.8", "ascent_sweeps=3"]})
  assert spec.settings == (("ascent_sweeps", 3), ("per_agent_tiling", True),
                           ("simulation.p_detect", 0.8))
  assert "set:per_agent_tiling=true" in spec.options()
  config = sweep_items.mission_config(spec, True)
  assert config.planner.per_agent_tiling and config.planner.ascent_sweeps == 3
  assert config.p_detect == 0.8 and config.mode == "coverage"
  # Every field that the sweep does not set through a key of its own.
  own = set(sweep_lib.spec._OWN_SETTINGS)  # pylint: disable=protected-access
  names = [n for n in config_fields.planner_settings() if n not in own and "." not in n]
  names += ["simulation." + n for n in config_fields.mission_settings()
            if "simulation." + n not in own]
  assert "per_agent_tiling" in names and "simulation.motion" in names
  planner_default, mission_default = PlannerConfig(), MissionConfig()
  for name in names:
    field = name[len("simulation."):] if name.startswith("simulation.") else name
    value = getattr(mission_default if field != name else planner_default, field)
    if isinstance(value, tuple):
      value = list(value)
    one = sweep_lib.spec_from_options({"mission": "search", "set": {name: value}})
    got = sweep_items.mission_config(one, True)
    got = got if field != name else got.planner
    assert getattr(got, field) == getattr(
        mission_default if field != name else planner_default, field), name
  for bad, match in ((["no_such=1"], "unknown setting 'no_such'"),
                     (["routing=minmax"], "sweep setting of its own"),
                     (["per_agent_tiling=3"], "per_agent_tiling"),
                     (["a=1", "a=2"], "given twice")):
    with pytest.raises(ValueError, match=match):
      sweep_lib.spec_from_options({"set": bad})
  assert cli.main(["sweep", "--list", "--sizes", "16", "--seeds", "1", "--set",
                   "per_agent_tiling=true", "--out", str(tmp_path / "r.jsonl")]) == 0
  assert capsys.readouterr().out.splitlines()[-1].startswith("1 work items, 0 done")
  assert cli.main(["sweep", "--set", "nope=1", "--out", str(tmp_path / "r.csv")]) == 1
  assert "unknown setting 'nope'" in capsys.readouterr().err


def test_the_random_batch_does_not_import_the_other_commands_modules():
  import subprocess
  import sys
  code = ("import sys\nfrom kctss_jax import cli\n"
          "cli.build_parser().parse_args([])\n"
          "print(' '.join(sorted(m for m in sys.modules if m.startswith('kctss_jax'))))")
  out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                       text=True).stdout.split()
  assert "kctss_jax.cli" in out
  # The planner too is imported by the command, once its programs are being
  # read ahead (`run_batch`).
  for name in ("kctss_jax.planner", "kctss_jax.sweep", "kctss_jax.formats.plan_export",
               "kctss_jax.formats.scenario_file", "kctss_jax.formats.config_fields",
               "kctss_jax.studies"):
    assert name not in out, name


def test_the_command_ends_its_process_with_its_output_written(tmp_path):
  import subprocess
  import sys
  out = tmp_path / "plan.json"
  done = subprocess.run(
      [sys.executable, "-m", "kctss_jax", "--batch", "1", "--agents", "2", "--size",
       "12", "--obstacles", "1", "--json", str(out)],
      capture_output=True, text=True, check=False)
  assert done.returncode == 0, done.stderr
  assert "makespan_s" in done.stdout and "planned 1 scenarios" in done.stdout
  assert len(json.loads(out.read_text())["scenarios"]) == 1
  bad = subprocess.run([sys.executable, "-m", "kctss_jax", "plan", "--scenario",
                        str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, check=False)
  assert bad.returncode == 1 and "kctss plan: error:" in bad.stderr
