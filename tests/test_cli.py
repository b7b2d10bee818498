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
  from kctss_jax import maps
  picture = np.full((6, 10), 254)
  picture[1:5, 5] = 0
  picture[2, 5] = 254
  maps.write_pgm(folder / "room.pgm", picture, 255)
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
  assert cli.main(["plan", "--scenario", str(tmp_path / "s.toml"), "--out", str(out),
                   "--no-png"]) == 0
  text = capsys.readouterr().out
  assert "fast" in text and "slow" in text and "makespan" in text
  assert sorted(p.name for p in out.iterdir()) == [
      "path_fast.yaml", "path_slow.yaml", "plan.csv", "plan.json"]
  first = json.loads((out / "plan.json").read_text())
  assert first["frame_id"] == "map" and len(first["agents"]) == 2
  assert all(len(a["waypoints"]) > 0 for a in first["agents"])
  out2 = tmp_path / "out2"
  assert cli.main(["plan", "--map", str(tmp_path / "room.yaml"), "--team",
                   str(tmp_path / "team.toml"), "--out", str(out2), "--no-png"]) == 0
  second = json.loads((out2 / "plan.json").read_text())
  # Same map, team and seed: the same routes either way.
  assert [a["waypoints"] for a in second["agents"]] == [a["waypoints"] for a in first["agents"]]


def test_plan_subcommand_errors(tmp_path, capsys):
  import pytest
  _room(tmp_path)
  bad = tmp_path / "bad.toml"
  bad.write_text((tmp_path / "s.toml").read_text().replace("speed_mps = 1.0", "speed_mps = 0"))
  out = tmp_path / "out"
  assert cli.main(["plan", "--scenario", str(bad), "--out", str(out)]) == 2
  err = capsys.readouterr().err
  assert "bad.toml" in err and "`team[1].speed_mps`: must be > 0, got 0" in err
  assert not out.exists()
  with pytest.raises(SystemExit):
    cli.main(["plan", "--out", str(out)])
  assert "--scenario FILE, or --map FILE and --team FILE" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    cli.main(["plan", "--scenario", str(bad), "--map", "m.map", "--team", "t.toml",
              "--out", str(out)])
  assert "not both" in capsys.readouterr().err
