"""Sharding over devices, chunks, and sweeps split over processes.

Sizes are those of test_sweep / test_mission (12 x 12 maps, 3 agents, the
small solver effort, batches of 2), so the in-process runs reuse their
compiled programs. Two tests start subprocesses: one with two host devices
(the device count is fixed when JAX starts), one a two-process JAX job on
127.0.0.1.
"""
import json
import os
import socket
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kctss_jax
from kctss_jax import durable, mission, parallel, planner, sweep
from kctss_jax.types import MissionConfig

from test_sweep import SMALL_FLAGS, _fake_rows, _spec

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEC = _spec(seeds=3)
MISSION = MissionConfig(planner=sweep.planner_config(SPEC, True),
                        max_time_s=400.0, replan_batch="full")


def _items(n):
  """The first n scenarios of SPEC, their keys and failure times."""
  built = [sweep.build_scenario(it.settings, it.seed, SPEC)
           for it in sweep.work_items(SPEC)[:n]]
  batch = kctss_jax.stack([s for s, _ in built])
  keys = jnp.stack([jax.random.key(s) for s in range(n)])
  fails = np.stack([f for _, f in built])
  fails[0, 1] = 6.0                    # one failure: a re-plan in the mission
  return batch, keys, fails


def _same(a, b):
  """Same fields, shapes, dtypes and bytes."""
  a = {k: np.asarray(v) for k, v in a.items()}
  b = {k: np.asarray(v) for k, v in b.items()}
  assert sorted(a) == sorted(b)
  for k in a:
    assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype, k
    assert a[k].tobytes() == b[k].tobytes(), k


def _env():
  env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT)
  for name in (parallel.ENV_COORDINATOR, parallel.ENV_NUM_PROCESSES,
               parallel.ENV_PROCESS_ID, "XLA_FLAGS"):
    env.pop(name, None)
  return env


# ---------------------------------------------------------------- pure parts


def test_share_splits_batches_disjointly_and_covers_the_items():
  spec = _spec(agents=[2, 3], seeds=5, batch=2)
  items = sweep.work_items(spec)
  for count in (1, 2, 3):
    shares = [sweep.share_items(items, spec.batch, p, count) for p in range(count)]
    keys = [sweep.item_key(it) for s in shares for it in s]
    assert sorted(keys) == sorted(sweep.item_key(it) for it in items)
    assert len(set(keys)) == len(items)
    for s in shares:   # list order within a share, whole batches only
      assert s == [it for it in items if it in s]
    assert shares == [sweep.share_items(items, spec.batch, p, count)
                      for p in range(count)]
  # Seeds in batches of 2 per setting: [0 1] [2 3] [4] | [0 1] [2 3] [4].
  assert [it.seed for it in sweep.share_items(items, 2, 1, 2)] == [2, 3, 0, 1, 4]
  with pytest.raises(ValueError, match="process_index: must be in"):
    sweep.share_items(items, 2, 2, 2)


@pytest.mark.parametrize("fmt", ["csv", "jsonl"])
def test_merge_parts_keeps_every_row_once_in_item_order(tmp_path, fmt):
  spec = _spec(seeds=6)
  path = str(tmp_path / f"r.{fmt}")
  rows = _fake_rows(spec, 6)
  sweep.prepare_results(path, spec)
  durable.append(path, sweep.encode_rows(rows[4:5], spec.columns, fmt))
  for pid, part_rows in ((0, [rows[3], rows[0]]), (1, [rows[1], rows[5], rows[4]])):
    part = sweep.part_path(path, pid, 2)
    sweep.prepare_results(part, spec)
    durable.append(part, sweep.encode_rows(part_rows, spec.columns, fmt))
  # A part of an earlier run with another process count overlaps the others.
  old = sweep.part_path(path, 0, 3)
  sweep.prepare_results(old, spec)
  durable.append(old, sweep.encode_rows([rows[2], rows[0]], spec.columns, fmt))
  assert sweep.merge_parts(spec, path) == 6
  expected = tmp_path / f"e.{fmt}"
  sweep.prepare_results(str(expected), spec)
  durable.append(str(expected), sweep.encode_rows(rows, spec.columns, fmt))
  assert open(path, "rb").read() == expected.read_bytes()
  assert sorted(os.listdir(tmp_path)) == sorted([f"r.{fmt}", f"e.{fmt}"])


def test_take_rows_and_pad_results_pad_explicitly():
  tree = dict(a=np.arange(6).reshape(3, 2), k=jax.random.split(jax.random.key(0), 3))
  out = parallel.take_rows(tree, 1, 3, 4)
  np.testing.assert_array_equal(out["a"], [[2, 3], [4, 5], [4, 5], [4, 5]])
  assert jnp.all(jax.random.key_data(out["k"])[2:] ==
                 jax.random.key_data(tree["k"])[2])
  p1 = kctss_jax.Plan(**{f: np.ones((1, 2, 3)) for f in ("routes",)},
                      **{f: np.ones((1, 2)) for f in ("waypoints", "waypoint_mask",
                                                      "assignment")},
                      **{f: np.ones((1,)) for f in ("route_length_m", "makespan_s",
                                                    "waf", "allocated_area_m2",
                                                    "eta", "reversed_route")})
  p2 = p1.replace(routes=np.ones((1, 2, 5)), assignment=np.ones((1, 4)),
                  waypoint_mask=np.ones((1, 4)))
  a, b = parallel.pad_results([p1, p2], planner.PAD_VALUES)
  assert a.routes.shape == (1, 2, 5) and (a.routes[..., 3:] == -1).all()
  assert a.assignment.shape == (1, 4) and (a.assignment[:, 2:] == -1).all()
  assert (a.waypoint_mask[:, 2:] == 0).all() and b.routes is p2.routes


def test_take_rows_and_batch_keys_equal_plain_indexing_and_split():
  rng = np.random.default_rng(3)
  tree = dict(f=jnp.asarray(rng.random((5, 3, 2), dtype=np.float32)),
              i=jnp.arange(10, dtype=jnp.int32).reshape(5, 2),
              b=jnp.asarray(rng.random(5) < 0.5), n=rng.random((5, 4)),
              k=jax.random.split(jax.random.key(7), 5),
              r=jax.random.split(jax.random.key(7, impl="rbg"), 5))
  for start, stop, size in ((0, 5, None), (1, 4, None), (2, 5, 6), (4, 5, 2)):
    out = parallel.take_rows(tree, start, stop, size)
    idx = np.minimum(np.arange(start, start + (size or stop - start)), stop - 1)
    for name in ("f", "i", "b", "n"):
      np.testing.assert_array_equal(np.asarray(out[name]), np.asarray(tree[name])[idx])
      assert out[name].dtype == tree[name].dtype
    for name in ("k", "r"):
      assert jax.random.key_impl(out[name]) == jax.random.key_impl(tree[name])
      np.testing.assert_array_equal(jax.random.key_data(out[name]),
                                    np.asarray(jax.random.key_data(tree[name]))[idx])
  assert parallel.take_rows(tree, 0, 5)["f"] is tree["f"]       # whole: untouched
  for impl in ("threefry2x32", "rbg"):
    key = jax.random.key(11, impl=impl)
    for count in (1, 4, 9):
      np.testing.assert_array_equal(
          jax.random.key_data(parallel.batch_keys(key, count)),
          jax.random.key_data(jax.random.split(key, count)))
  raw = jax.random.PRNGKey(5)
  np.testing.assert_array_equal(parallel.batch_keys(raw, 3), jax.random.split(raw, 3))


def test_bad_devices_chunks_and_processes(monkeypatch):
  local = len(jax.local_devices())
  for bad, message in ((0, "devices: expected 1 to"), (local + 1, "devices: expected 1 to"),
                       ([], "devices: is empty"), ("cpu", "is not a local device")):
    with pytest.raises(ValueError, match=message):
      parallel.resolve_devices(bad)
  batch, keys, _ = _items(2)
  for bad in (0, 1.5, True):
    with pytest.raises(ValueError, match="chunk_size: must be an integer >= 1"):
      planner.plan_batch(batch, keys, chunk_size=bad)
  for name in (parallel.ENV_COORDINATOR, parallel.ENV_NUM_PROCESSES,
               parallel.ENV_PROCESS_ID, "SLURM_JOB_ID", "OMPI_COMM_WORLD_SIZE"):
    monkeypatch.delenv(name, raising=False)
  assert parallel.initialize() == (0, 1)            # nothing asked: alone
  assert parallel.initialize(num_processes=1) == (0, 1)
  with pytest.raises(ValueError, match="process_id: must be in \\[0, 2\\), got 2"):
    parallel.initialize("127.0.0.1:1234", 2, 2)
  with pytest.raises(ValueError, match="coordinator_address: is needed"):
    parallel.initialize(None, 2, 0)
  with pytest.raises(ValueError, match="coordinator_address: expected host:port"):
    parallel.initialize("localhost", 2, 0)
  monkeypatch.setenv(parallel.ENV_NUM_PROCESSES, "two")
  with pytest.raises(ValueError, match="KCTSS_NUM_PROCESSES: expected an integer"):
    parallel.initialize()


# ---------------------------------------------------------------- chunks


@pytest.mark.slow
def test_chunked_plan_and_mission_match_the_whole_batch():
  batch, keys, fails = _items(2)
  whole = planner.plan_batch(batch, keys, sweep.planner_config(SPEC, True))
  chunked = planner.plan_batch(batch, keys, sweep.planner_config(SPEC, True),
                               chunk_size=1)
  _same(whole, chunked)
  ran = mission.simulate_batch(batch, keys, MISSION, failures=fails)
  assert int(np.asarray(ran.replans)[0]) >= 1
  _same(ran, mission.simulate_batch(batch, keys, MISSION, failures=fails,
                                    chunk_size=1))


# ---------------------------------------------------------------- devices


_TWO_DEVICES = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    sys.path.insert(0, {tests!r})
    import test_distributed as t
    from kctss_jax import durable, mission, parallel, planner, sweep
    assert len(jax.local_devices()) == 2, jax.local_devices()
    seen = []
    rows = parallel.map_batch(
        lambda x: seen.append(sorted(d.id for d in x.devices())) or x * 2,
        (np.arange(3.0),))
    batch, keys, fails = t._items(3)
    plan = planner.plan_batch(batch, keys, sweep.planner_config(t.SPEC, True))
    ran = mission.simulate_batch(batch, keys, t.MISSION, failures=fails)
    spread = len(plan.makespan_s.sharding.device_set)
    np.savez({out!r}, **{{"plan_" + k: np.asarray(v) for k, v in plan.items()}},
             **{{"mission_" + k: np.asarray(v) for k, v in ran.items()}})
    print(json.dumps(dict(spread=spread, seen=sorted(seen),
                          rows=np.asarray(rows).tolist())))
""")


@pytest.mark.slow
def test_two_host_devices_give_the_results_of_one(tmp_path):
  out = str(tmp_path / "two.npz")
  env = _env()
  env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
  # The two-device run goes through the stored programs (traced and stored
  # into a fresh folder), this process through jax.jit.
  env["KCTSS_PROGRAMS"] = "1"
  env["KCTSS_CACHE_DIR"] = str(tmp_path / "cache")
  code = _TWO_DEVICES.format(tests=os.path.dirname(os.path.abspath(__file__)),
                             out=out)
  proc = subprocess.Popen([sys.executable, "-c", code], env=env, cwd=ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
  # The one-device reference runs here meanwhile (this process has one device).
  assert len(jax.local_devices()) == 1
  batch, keys, fails = _items(3)
  plan = planner.plan_batch(batch, keys, sweep.planner_config(SPEC, True))
  ran = mission.simulate_batch(batch, keys, MISSION, failures=fails)
  stdout, stderr = proc.communicate(timeout=900)
  assert proc.returncode == 0, stderr[-3000:]
  report = json.loads(stdout.strip().splitlines()[-1])
  # Each device got one shard of the padded rows [0, 1, 2, 2].
  assert report["seen"] == [[0], [1]] and report["rows"] == [0.0, 2.0, 4.0]
  assert report["spread"] == 2
  two = np.load(out)
  _same({k[5:]: two[k] for k in two.files if k.startswith("plan_")}, plan)
  _same({k[8:]: two[k] for k in two.files if k.startswith("mission_")}, ran)


# ---------------------------------------------------------------- processes


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_two_processes_write_exactly_the_rows_of_one(tmp_path):
  # The paper routing, whose tiny TSP effort (SMALL) keeps the three
  # processes' compiles short; the split of the work is routing-blind.
  spec = _spec(seeds=4, routing="paper")
  joint = tmp_path / "joint.csv"
  port = _free_port()
  flags = [sys.executable, "-m", "kctss_jax", "sweep", *SMALL_FLAGS, "--seeds",
           "4", "--routing", "paper", "--out", str(joint),
           "--coordinator", f"127.0.0.1:{port}",
           "--num-processes", "2"]
  procs = [subprocess.Popen(flags + ["--process-id", str(i)], env=_env(),
                            cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True) for i in range(2)]
  alone = tmp_path / "alone.csv"
  stats = sweep.run_to_file(spec, str(alone), progress=None)
  assert stats["ran"] == 4
  results = [p.communicate(timeout=900) for p in procs]
  for p, (_, err) in zip(procs, results):
    assert p.returncode == 0, err[-3000:]
  assert "process 1: 2 scenarios run in 1 batches" in results[1][0]
  assert "2 scenarios run by process 0 of 2 in 1 batches" in results[0][0]
  assert joint.read_bytes() == alone.read_bytes()
  rows, _ = sweep.read_results(str(joint), spec.columns)
  assert sorted(sweep.row_key(r) for r in rows) == sorted(
      sweep.item_key(it) for it in sweep.work_items(spec))
  assert sorted(os.listdir(tmp_path)) == ["alone.csv", "joint.csv"]
