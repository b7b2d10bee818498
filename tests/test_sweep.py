"""Sweeps: work items, pure scenarios, results files, resume after SIGKILL.

The runs that plan or simulate use 12 x 12 maps, 3 agents, batches of 2 and
the small solver effort of test_planner / test_mission (same shapes and
configs, so one pytest process compiles them once).
"""
import io
import json
import os
import signal
import subprocess
import sys
import time

import jax.numpy as jnp
import numpy as np
import pytest

from kctss_jax import cli, durable, progress, sweep
from kctss_jax.types import MissionResult

SMALL = dict(sizes=[12], agents=[3], batch=2, tsp_steps=8, tsp_population=2,
             tsp_children=2, max_waypoints=64, fov_cells_range=[3, 5],
             obstacles=3)
SMALL_FLAGS = ["--sizes", "12", "--agents", "3", "--batch", "2", "--tsp-steps",
               "8", "--tsp-population", "2", "--tsp-children", "2",
               "--max-waypoints", "64", "--fov-cells-range", "3", "5",
               "--obstacles", "3", "--no-progress"]


def _spec(**over):
  return sweep.spec_from_options(dict(SMALL, **over))


# ---------------------------------------------------------------- items


def test_work_items_cover_the_grid_in_a_fixed_order():
  spec = _spec(agents=[2, 3], teams=["speed", "both"], competency=[True, False],
               seeds=3, first_seed=5)
  items = sweep.work_items(spec)
  assert len(items) == 2 * 2 * 2 * 3
  assert items == sweep.work_items(_spec(agents=[2, 3], teams=["speed", "both"],
                                         competency=[True, False], seeds=3,
                                         first_seed=5))
  assert len({sweep.item_key(it) for it in items}) == len(items)
  # Seeds innermost, in order; then the last grid axis.
  assert [it.seed for it in items[:3]] == [5, 6, 7]
  assert items[0].settings == items[2].settings != items[3].settings
  assert items[3].settings.competency is False and items[0].settings.competency
  assert [it.settings.agents for it in items[::12]] == [2, 3]


def test_scenarios_are_pure_functions_of_settings_and_seed(tmp_path):
  spec = _spec(mission="coverage", teams=list(sweep.TEAMS))
  settings = {t: sweep.Settings("random-12x12", 3, t, True, 0.0) for t in sweep.TEAMS}
  a, _ = sweep.build_scenario(settings["both"], 4, spec)
  b, _ = sweep.build_scenario(settings["both"], 4, spec)
  c, _ = sweep.build_scenario(settings["both"], 5, spec)
  for name in ("free", "agents_xy", "speed_mps", "fov_m"):
    np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
  assert not np.array_equal(np.asarray(a.free), np.asarray(c.free)) or \
      not np.array_equal(np.asarray(a.agents_xy), np.asarray(c.agents_xy))
  made = {t: sweep.build_scenario(s, 4, spec)[0] for t, s in settings.items()}
  for s in made.values():  # paired: same map and starts for every make-up
    np.testing.assert_array_equal(np.asarray(s.free), np.asarray(a.free))
    np.testing.assert_array_equal(np.asarray(s.agents_xy), np.asarray(a.agents_xy))
  spread = {t: (np.ptp(np.asarray(s.speed_mps)), np.ptp(np.asarray(s.fov_m)))
            for t, s in made.items()}
  assert spread["homogeneous"] == (0, 0)
  assert spread["speed"][0] > 0 and spread["speed"][1] == 0
  assert spread["fov"][0] == 0 and spread["both"][0] > 0
  np.testing.assert_array_equal(np.asarray(made["speed"].speed_mps),
                                np.asarray(made["both"].speed_mps))
  np.testing.assert_array_equal(np.asarray(made["fov"].fov_m),
                                np.asarray(made["both"].fov_m))
  fovs = [np.asarray(sweep.build_scenario(settings["fov"], s, spec)[0].fov_m)
          for s in range(8)]
  assert any(np.ptp(f) > 0 for f in fovs) and all(set(f) <= {3.0, 5.0} for f in fovs)
  # Failures: none at rate 0; at rate 1 all but one, inside the horizon.
  _, none = sweep.build_scenario(settings["both"], 4, spec)
  assert np.isinf(none).all()
  everyone = sweep.Settings("random-12x12", 3, "both", True, 1.0)
  scen, fail = sweep.build_scenario(everyone, 4, spec)
  again = sweep.build_scenario(everyone, 4, spec)[1]
  np.testing.assert_array_equal(fail, again)
  assert np.isfinite(fail).sum() == 2 and (fail[np.isfinite(fail)] >= 0).all()
  free = np.asarray(scen.free)
  horizon = free.sum() / float(np.sum(np.asarray(scen.speed_mps) * np.asarray(scen.fov_m)))
  assert (fail[np.isfinite(fail)] < horizon + 1e-9).all()
  # A map file: agents start on its free cells.
  grid = np.ones((6, 9), bool)
  grid[:, 4] = False
  grid[2, 4] = True
  path = tmp_path / "m.map"
  path.write_text("type octile\nheight 6\nwidth 9\nmap\n" + "\n".join(
      "".join("." if v else "@" for v in row) for row in grid) + "\n")
  fspec = _spec(sizes=[], maps=[str(path)])
  s, _ = sweep.build_scenario(sweep.work_items(fspec)[0].settings, 0, fspec)
  np.testing.assert_array_equal(np.asarray(s.free), grid)
  rc = np.floor(np.asarray(s.agents_xy)[:, ::-1]).astype(int)
  assert grid[rc[:, 0], rc[:, 1]].all()


# ---------------------------------------------------------------- files


def _fake_rows(spec, n, first=0):
  rows = []
  for it in sweep.work_items(spec)[first:first + n]:
    row = dict(map=it.settings.map, height=12, width=12, cell_size=1.0,
               agents=it.settings.agents, team=it.settings.team,
               competency=it.settings.competency,
               failure_rate=it.settings.failure_rate, seed=it.seed,
               mode=spec.mode, options=spec.options())
    row.update({m: float(it.seed) + 0.25 for m in spec.columns if m not in row})
    rows.append(row)
  return rows


@pytest.mark.parametrize("ext", ["csv", "jsonl"])
def test_torn_last_line_is_dropped_and_rows_are_kept(tmp_path, ext):
  spec = _spec(seeds=5)
  path = str(tmp_path / f"r.{ext}")
  assert sweep.prepare_results(path, spec) == set()
  rows = _fake_rows(spec, 3)
  durable.append(path, sweep.encode_rows(rows, spec.columns, ext))
  whole = os.path.getsize(path)
  tail = sweep.encode_rows(_fake_rows(spec, 1, first=3), spec.columns, ext)
  with open(path, "ab") as f:
    f.write(tail[:len(tail) // 2])  # a kill in the middle of a write
  back, good = sweep.read_results(path, spec.columns)
  assert good == whole and len(back) == 3
  assert [sweep.row_key(r) for r in back] == [sweep.row_key(r) for r in rows]
  done = sweep.prepare_results(path, spec)
  assert os.path.getsize(path) == whole
  assert done == {sweep.item_key(it) for it in sweep.work_items(spec)[:3]}
  # A malformed line that is not the last one is an error, not a torn line.
  with open(path, "ab") as f:
    f.write(b"garbage,\n" + sweep.encode_rows(rows[:1], spec.columns, ext))
  with pytest.raises(ValueError, match="line 5: malformed row" if ext == "csv"
                     else "line 4: malformed row"):
    sweep.read_results(path, spec.columns)


def test_results_of_other_options_or_columns_are_refused(tmp_path):
  spec = _spec(seeds=2)
  path = str(tmp_path / "r.jsonl")
  sweep.prepare_results(path, spec)
  durable.append(path, sweep.encode_rows(_fake_rows(spec, 2), spec.columns, "jsonl"))
  with pytest.raises(ValueError, match="made with other options \\(obstacles: 3 in the file, 5"):
    sweep.prepare_results(path, _spec(seeds=2, obstacles=5))
  with pytest.raises(ValueError, match="keys"):
    sweep.prepare_results(path, _spec(seeds=2, mission="coverage"))
  csv_path = str(tmp_path / "r.csv")
  with open(csv_path, "w") as f:
    f.write("a,b\n")
  with pytest.raises(ValueError, match="line 1: columns"):
    sweep.prepare_results(csv_path, spec)
  with pytest.raises(ValueError, match="must end in .csv or .jsonl"):
    sweep.prepare_results(str(tmp_path / "r.txt"), spec)


# The options key of SMALL as sweeps wrote it before `routing` existed (every
# plan then was the paper's).
OLD_PAPER_OPTIONS = ("mode=plan;obstacles=3;speed=0.5-2.0;fov_cells=3-5;tsp=8/2/2;"
                     "max_waypoints=64")


def test_routing_default_and_the_resume_key_of_earlier_paper_sweeps(tmp_path, capsys):
  assert sweep.SweepSpec().routing == "minmax" == _spec().routing
  assert sweep.planner_config(_spec(), True).routing == "minmax"
  # "paper" keeps the key of files written before the option: they resume.
  paper = _spec(seeds=2, routing="paper")
  assert paper.options() == OLD_PAPER_OPTIONS
  assert _spec().options() == OLD_PAPER_OPTIONS + ";routing=minmax"
  old = tmp_path / "old.csv"
  sweep.prepare_results(str(old), paper)
  durable.append(str(old), sweep.encode_rows(_fake_rows(paper, 2), paper.columns, "csv"))
  assert {r["options"] for r in sweep.read_results(str(old), paper.columns)[0]} == {
      OLD_PAPER_OPTIONS}
  text = old.read_bytes()
  assert sweep.prepare_results(str(old), paper) == {
      sweep.item_key(it) for it in sweep.work_items(paper)}
  # No routing given now means minmax: the paper file is refused, not resumed.
  with pytest.raises(ValueError, match=r"routing: paper \(no `routing=` part\) in "
                     "the file, minmax in this sweep"):
    sweep.prepare_results(str(old), _spec(seeds=2))
  assert cli.main(["sweep", *SMALL_FLAGS, "--seeds", "2", "--out", str(old)]) == 1
  err = capsys.readouterr().err
  assert "routing: paper (no `routing=` part) in the file, minmax" in err, err
  assert old.read_bytes() == text
  assert cli.main(["sweep", *SMALL_FLAGS, "--seeds", "2", "--routing", "paper",
                   "--list", "--out", str(old)]) == 0
  assert capsys.readouterr().out.splitlines()[-1].startswith("2 work items, 2 done")
  # And a file of today's default is not taken by a paper sweep.
  new = tmp_path / "new.jsonl"
  spec = _spec(seeds=2)
  sweep.prepare_results(str(new), spec)
  durable.append(str(new), sweep.encode_rows(_fake_rows(spec, 2), spec.columns, "jsonl"))
  with pytest.raises(ValueError, match=r"routing: minmax in the file, paper \(no "
                     r"`routing=` part\) in this sweep"):
    sweep.prepare_results(str(new), paper)


def test_sweep_without_routing_plans_with_minmax(tmp_path, monkeypatch):
  fake = {}
  exec(FAKE_PLANNER, fake)  # pylint: disable=exec-used
  from kctss_jax import planner
  routings = []

  def plan_batch(batch, keys, config):
    routings.append(config.routing)
    return fake["plan_batch"](batch, keys, config)

  monkeypatch.setattr(planner, "plan_batch", plan_batch)
  assert cli.main(["sweep", *SMALL_FLAGS, "--seeds", "2", "--out",
                   str(tmp_path / "a.csv")]) == 0
  assert routings == ["minmax"]
  assert cli.main(["sweep", *SMALL_FLAGS, "--seeds", "2", "--routing", "paper",
                   "--out", str(tmp_path / "b.csv")]) == 0
  assert routings == ["minmax", "paper"]
  rows, _ = sweep.read_results(str(tmp_path / "a.csv"), _spec().columns)
  assert {r["options"] for r in rows} == {OLD_PAPER_OPTIONS + ";routing=minmax"}
  rows, _ = sweep.read_results(str(tmp_path / "b.csv"), _spec().columns)
  assert {r["options"] for r in rows} == {OLD_PAPER_OPTIONS}


def test_config_files_and_flags(tmp_path):
  (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
  (tmp_path / "s.toml").write_text(
      'maps = ["m.map", "random-12x16"]\nagents = [2, 4]\nteams = ["speed", "fov"]\n'
      'competency = [true, false]\nfailure_rates = [0.0, 0.5]\nseeds = 3\n'
      'mission = "coverage"\nout = "out/r.csv"\nspeed_range = [1.0, 2.0]\n')
  (tmp_path / "s.yaml").write_text(
      "maps:\n  - m.map\n  - random-12x16\nagents: [2, 4]\nteams: [speed, fov]\n"
      "competency: [true, false]\nfailure_rates: [0.0, 0.5]\nseeds: 3\n"
      "mission: coverage\nout: out/r.csv\nspeed_range: [1.0, 2.0]\n")
  specs = []
  for name in ("s.toml", "s.yaml"):
    args = cli.build_parser().parse_args(["sweep", "--config", str(tmp_path / name)])
    options, out = cli.sweep_options(args)
    assert out == str(tmp_path / "out" / "r.csv")
    specs.append(sweep.spec_from_options(options))
  assert specs[0] == specs[1]
  assert specs[0].maps == (str(tmp_path / "m.map"), "random-12x16")
  assert specs[0].failure_rates == (0.0, 0.5) and specs[0].speed_range == (1.0, 2.0)
  assert len(sweep.work_items(specs[0])) == 2 * 2 * 2 * 2 * 2 * 3
  # Flags override the file; --sizes replaces the whole map axis.
  args = cli.build_parser().parse_args(
      ["sweep", "--config", str(tmp_path / "s.toml"), "--sizes", "20",
       "--agents", "5", "--competency", "without", "--out", "x.jsonl",
       "--competency-exponent", "0.5", "--routing", "minmax"])
  options, out = cli.sweep_options(args)
  spec = sweep.spec_from_options(options)
  assert spec.competency_exponent == 0.5
  assert "competency_exponent=0.5" in spec.options()
  assert "competency_exponent" not in specs[0].options()
  assert sweep.planner_config(spec, True).competency_exponent == 0.5
  assert "routing=minmax" in spec.options() and "routing=minmax" in specs[0].options()
  assert sweep.planner_config(spec, True).routing == "minmax"
  args = cli.build_parser().parse_args(
      ["sweep", "--config", str(tmp_path / "s.toml"), "--routing", "paper"])
  paper = sweep.spec_from_options(cli.sweep_options(args)[0])
  assert "routing" not in paper.options() and paper.routing == "paper"
  assert out == "x.jsonl" and spec.maps == ("random-20x20",)
  assert spec.agents == (5,) and spec.competency == (False,)
  assert spec.teams == ("speed", "fov") and spec.seeds == 3
  (tmp_path / "bad.toml").write_text("agentz = [3]\n")
  with pytest.raises(ValueError, match="bad.toml: unknown key `agentz`"):
    sweep.read_config(str(tmp_path / "bad.toml"))


@pytest.mark.parametrize("options, message", [
    (dict(agents=[0]), r"agents: team sizes must be integers in \[1, 1024\], got 0"),
    (dict(agents=[5000]), "agents: team sizes must be integers in"),
    (dict(maps=["random-10000x10000"], sizes=[]), "maps: 'random-10000x10000' has more than"),
    (dict(first_seed=2 ** 32 - 2, seeds=4), "seeds: seeds 4294967294 .. 4294967297 go past"),
    (dict(first_seed=2 ** 64), "first_seed: must be an integer in"),
    (dict(batch=10 ** 9), "batch: must be an integer in"),
    (dict(fov_cells_range=[3, 10 ** 6]), "fov_cells_range: must be"),
    (dict(tsp_steps=10 ** 9), "tsp_steps: must be an integer in"),
    (dict(mission="coverage", max_time_s=1e12), "max_time_s: must be from dt_s"),
    (dict(teams=["mixed"]), "teams: must be among"),
    (dict(failure_rates=[0.2]), "failure_rates: rate 0.2 needs a mission"),
    (dict(failure_rates=[1.5], mission="coverage"), "failure_rates: must be numbers in"),
    (dict(maps=["nowhere.map"], sizes=[]), "maps: file 'nowhere.map' not found"),
    (dict(maps=["random-1x8"], sizes=[]), "maps: a random map needs at least"),
    (dict(competency=["maybe"]), "competency: expected true/false"),
    (dict(seeds=0), r"seeds: must be an integer in \[1, 4294967295\], got 0"),
    (dict(mission="hunt"), "mission: must be one of"),
    (dict(speed_range=[2.0, 1.0]), "speed_range: must be"),
    (dict(agents=[3, 3]), "agents: has repeated values"),
    (dict(competency_exponent=-0.5), "competency_exponent: must be a number >= 0"),
    (dict(routing="fastest"), "routing: must be one of"),
])
def test_bad_settings_name_the_field(options, message):
  with pytest.raises(ValueError, match=message):
    _spec(**options)


def test_progress_bar_counts_rate_and_time_left():
  now = [100.0]
  out = io.StringIO()
  bar = progress.Progress(10, done=2, label="sweep", stream=out, clock=lambda: now[0])
  now[0] += 4.0
  bar.update(4)                   # 4 new in 4 s: 1/s, 4 left -> 4 s
  line = out.getvalue().strip().splitlines()[-1]
  assert line.startswith("sweep 6/10 [") and " 60%" in line
  assert "1.00/s" in line and "0:04 elapsed" in line and "0:04 left" in line
  assert bar.seconds_left() == pytest.approx(4.0)
  with pytest.raises(ValueError, match="done <= total"):
    progress.Progress(3, done=4, stream=None)
  assert progress.format_seconds(3725) == "1:02:05"


# ---------------------------------------------------------------- runs


def _fake_simulate(seen):
  """A stand-in for `simulate_batch` that records its inputs."""
  def simulate_batch(batch, keys, config, failures=None):
    seen.append(dict(b=np.shape(batch.free)[0], failures=np.asarray(failures),
                     config=config, speed=np.asarray(batch.speed_mps)))
    b, k = np.shape(batch.speed_mps)
    speed = np.asarray(batch.speed_mps)
    return MissionResult(
        completion_time_s=jnp.asarray(10.0 * speed[:, 0]),
        complete=jnp.asarray(speed[:, 0] > 1.0), found=jnp.zeros(b, bool),
        coverage_curve=jnp.tile(jnp.linspace(0, 1, 5), (b, 1)),
        distance_m=jnp.asarray(speed * 3.0), swept_area_m2=jnp.ones((b, k)),
        waf=jnp.asarray(speed[:, 1]), replans=jnp.arange(b, dtype=jnp.int32),
        target_xy=jnp.zeros((b, 2)), timed_out=jnp.asarray(speed[:, 0] <= 1.0))
  return simulate_batch


def test_mission_rows_are_wired_from_simulate_batch(tmp_path, monkeypatch):
  from kctss_jax import mission
  seen = []
  monkeypatch.setattr(mission, "simulate_batch", _fake_simulate(seen))
  spec = _spec(mission="coverage", failure_rates=[0.0, 1.0], seeds=3, batch=4,
               max_time_s=100.0)
  path = str(tmp_path / "m.jsonl")
  stats = sweep.run_to_file(spec, path, progress=None)
  assert stats == dict(stats, total=6, ran=6, skipped=0, batches=2)
  assert [s["b"] for s in seen] == [4, 4]      # 3 items padded to the batch
  assert seen[0]["config"].mode == "coverage" and seen[0]["config"].max_time_s == 100.0
  assert np.isinf(seen[0]["failures"]).all()
  assert (np.isfinite(seen[1]["failures"]).sum(axis=1) == 2).all()
  rows = [json.loads(line) for line in open(path)]
  assert list(rows[0]) == list(spec.columns)
  for row, it in zip(rows, sweep.work_items(spec)):
    scen, fail = sweep.build_scenario(it.settings, it.seed, spec)
    speed = np.asarray(scen.speed_mps)
    assert row["seed"] == it.seed and row["failure_rate"] == it.settings.failure_rate
    assert row["completion_time_s"] == pytest.approx(10.0 * speed[0])
    assert row["complete"] == bool(speed[0] > 1.0) and row["coverage"] == 1.0
    assert row["distance_m_total"] == pytest.approx(3.0 * speed.sum())
    assert row["waf"] == pytest.approx(speed[1])
    assert row["failures"] == int((fail <= 10.0 * speed[0]).sum())
    assert row["timed_out"] == bool(speed[0] <= 1.0)
  assert sweep.run_to_file(spec, path, progress=None)["ran"] == 0
  assert len(open(path).readlines()) == 6


def _count_rows(path):
  try:
    with open(path) as f:
      return max(0, sum(1 for line in f if line.endswith("\n")) - 1)
  except FileNotFoundError:
    return 0


# A stand-in planner, the same code in this process and in the subprocess: a
# deterministic function of the batch and the keys that takes a while (so that
# a kill lands part-way), without the compile time of the real one.
FAKE_PLANNER = """
import time, types
import jax, numpy as np
from kctss_jax import planner

def plan_batch(batch, keys, config):
  time.sleep(0.15)
  speed, fov = np.asarray(batch.speed_mps), np.asarray(batch.fov_m)
  xy = np.asarray(batch.agents_xy)
  salt = np.asarray(jax.random.key_data(keys)).reshape(len(speed), -1)[:, -1] % 97
  route = speed * fov + xy[..., 0] + salt[:, None] / 7.0
  area = fov * speed
  return types.SimpleNamespace(
      route_length_m=route, makespan_s=(route / speed).max(axis=1),
      waf=area.std(axis=1) / area.mean(axis=1),
      waypoint_mask=np.asarray(batch.free).reshape(len(speed), -1)[:, :20],
      reversed_route=route > route.mean())
"""


def test_resume_after_sigkill_keeps_every_row_once(tmp_path, monkeypatch):
  seeds = 24
  spec = _spec(seeds=seeds)
  killed = tmp_path / "killed.csv"
  argv = ["sweep", *SMALL_FLAGS, "--seeds", str(seeds), "--out", str(killed)]
  proc = subprocess.Popen(
      [sys.executable, "-c", FAKE_PLANNER + "\nplanner.plan_batch = plan_batch\n"
       "import sys\nfrom kctss_jax import cli\n"
       f"sys.exit(cli.main({argv!r}))"], env=dict(os.environ, JAX_PLATFORMS="cpu"),
      stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
  deadline = time.monotonic() + 120
  while time.monotonic() < deadline and proc.poll() is None:
    if _count_rows(killed) >= 4:      # two batches on disk, ten to go
      proc.send_signal(signal.SIGKILL)
      break
    time.sleep(0.005)
  proc.wait()
  assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()
  before, _ = sweep.read_results(str(killed), spec.columns)
  assert 4 <= len(before) < seeds                    # killed part-way
  fake = {}
  exec(FAKE_PLANNER, fake)  # pylint: disable=exec-used
  from kctss_jax import planner
  monkeypatch.setattr(planner, "plan_batch", fake["plan_batch"])
  resumed = sweep.run_to_file(spec, str(killed), progress=None)
  assert resumed["skipped"] == len(before) and resumed["ran"] == seeds - len(before)
  full = tmp_path / "full.csv"
  assert sweep.run_to_file(spec, str(full), progress=None)["ran"] == seeds
  rows, _ = sweep.read_results(str(killed), spec.columns)
  assert len({sweep.row_key(r) for r in rows}) == len(rows) == seeds
  assert killed.read_text() == full.read_text()


def test_resume_with_the_planner_equals_an_uninterrupted_run(tmp_path):
  """Real plans: a run cut in the middle of a batch's write, then resumed."""
  # The paper routing honours SMALL's tiny TSP effort (resume is routing-blind;
  # minmax sweeps: test_sweep_without_routing_plans_with_minmax).
  spec = _spec(seeds=5, routing="paper")
  full = tmp_path / "full.csv"
  stats = sweep.run_to_file(spec, str(full), progress=None)
  assert stats["ran"] == 5 and stats["batches"] == 3     # 2 + 2 + 1 (padded)
  text = full.read_bytes()
  lines = text.splitlines(keepends=True)
  cut = tmp_path / "cut.csv"
  cut.write_bytes(b"".join(lines[:3]) + lines[3][:20])   # header, 2 rows, torn row
  resumed = sweep.run_to_file(spec, str(cut), progress=None)
  assert resumed["skipped"] == 2 and resumed["ran"] == 3
  assert cut.read_bytes() == text
  rows, _ = sweep.read_results(str(full), spec.columns)
  for row in rows:
    assert int(row["waypoints"]) > 0 and float(row["makespan_s"]) > 0
    assert 0 <= float(row["waf"]) < 5 and int(row["free_cells"]) > 0
  # Items split otherwise (other batches, other padding) give the same rows.
  items = sweep.work_items(spec)
  split = [r for part in (items[:1], items[1:4], items[4:]) for rows_ in
           sweep.run_items(part, spec) for r in rows_]
  assert sweep.encode_rows(split, spec.columns, "csv") == b"".join(lines[1:])
  # The command on the finished file runs nothing and keeps it as it is.
  assert cli.main(["sweep", *SMALL_FLAGS, "--seeds", "5", "--routing", "paper",
                   "--out", str(full)]) == 0
  assert full.read_bytes() == text


def test_mission_sweep_end_to_end(tmp_path, capsys):
  out = tmp_path / "m.csv"
  argv = ["sweep", *SMALL_FLAGS, "--seeds", "2", "--mission", "coverage",
          "--max-time-s", "400", "--failure-rates", "0.5", "--routing", "paper",
          "--out", str(out)]
  assert cli.main(argv) == 0
  text = capsys.readouterr().out
  assert "completion_time_s" in text and "2 scenarios run in 1 batches" in text
  rows, _ = sweep.read_results(str(out), _spec(mission="coverage", max_time_s=400.0,
                                               routing="paper").columns)
  assert len(rows) == 2
  for row in rows:
    assert row["complete"] == "true" and 0 < float(row["completion_time_s"]) < 400
    assert float(row["coverage"]) == 1.0 and 0 <= int(row["failures"]) <= 2
    assert float(row["distance_m_total"]) > 0
