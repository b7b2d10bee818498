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
