"""Traced programs kept on disk: the same results, loaded instead of traced."""
import os
import time

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import count_traces
import kctss_jax
from kctss_jax import programs
from kctss_jax import scenario as scenario_lib
from kctss_jax.types import PlannerConfig


@chex.dataclass
class _Pair:
  x: chex.Array  # (n,) float32
  key: chex.Array  # () PRNG key


def _noisy_sum(pair, scale, *, power):
  noise = jax.random.uniform(pair.key, pair.x.shape)
  return _Pair(x=jnp.cumsum(pair.x ** power) * scale + noise,
               key=jax.random.split(pair.key)[0])


@pytest.fixture
def folder(tmp_path, monkeypatch):
  monkeypatch.setattr(programs, "folder", lambda: str(tmp_path))
  programs.forget()
  yield tmp_path
  programs.forget()


def _leaves(tree):
  return [np.asarray(jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
                     else x) for x in jax.tree_util.tree_leaves(tree)]


def _same(a, b):
  la, lb = _leaves(a), _leaves(b)
  return len(la) == len(lb) and all(
      x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
      for x, y in zip(la, lb))


def test_stored_equals_jit_and_loads_without_tracing(folder):
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.linspace(0.0, 3.0, 7), key=jax.random.key(4))
  plain = jax.jit(_noisy_sum, static_argnames="power")(pair, 2.0, power=3)
  before = programs.counts()
  first = stored(pair, 2.0, power=3)
  assert _same(first, plain)
  assert programs.counts()["traced"] == before["traced"] + 1
  assert len([n for n in os.listdir(folder) if n.endswith(programs.SUFFIX)]) == 1
  programs.forget()
  with count_traces() as traces:
    again = stored(pair, 2.0, power=3)
  assert _same(again, plain)
  assert programs.counts()["loaded"] == before["loaded"] + 1
  assert programs.counts()["traced"] == before["traced"] + 1
  # Counted as a program of the function, loaded, not traced.
  assert traces["_noisy_sum"] == 1


def test_new_shapes_statics_and_dtypes_make_new_programs(folder):
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.ones(5), key=jax.random.key(0))
  stored(pair, 1.0, power=2)
  stored(pair, 1.0, power=3)
  stored(_Pair(x=jnp.ones(6), key=jax.random.key(0)), 1.0, power=2)
  stored(pair, jnp.float32(1.0), power=2)  # a strong float32, not a weak one
  names = [n for n in os.listdir(folder) if n.endswith(programs.SUFFIX)]
  assert len(names) == 4
  out = stored(pair, 1.0, power=3)
  assert _same(out, jax.jit(_noisy_sum, static_argnames="power")(pair, 1.0, power=3))


def test_inside_a_trace_and_with_the_cache_off_it_is_plain_jit(folder, monkeypatch):
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.arange(4.0), key=jax.random.key(1))
  outer = jax.jit(lambda p: stored(p, 3.0, power=1).x)(pair)
  np.testing.assert_array_equal(outer, _noisy_sum(pair, 3.0, power=1).x)
  assert not os.listdir(folder)
  monkeypatch.setattr(programs, "folder", lambda: None)
  off = stored(pair, 3.0, power=1)
  assert _same(off, jax.jit(_noisy_sum, static_argnames="power")(pair, 3.0, power=1))
  assert not os.listdir(folder)


def test_a_damaged_program_is_traced_again(folder):
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.ones(3), key=jax.random.key(2))
  want = stored(pair, 1.5, power=2)
  (path,) = [folder / n for n in os.listdir(folder) if n.endswith(programs.SUFFIX)]
  path.write_bytes(path.read_bytes()[:40])
  programs.forget()
  traced = programs.counts()["traced"]
  assert _same(stored(pair, 1.5, power=2), want)
  assert programs.counts()["traced"] == traced + 1
  assert path.stat().st_size > 40


def _shifted(pair, scale, *, offset):
  return _Pair(x=jnp.cumsum(pair.x) * scale + offset + jax.random.uniform(
      pair.key, pair.x.shape), key=jax.random.split(pair.key)[0])


def _unseen_offset() -> float:
  """A constant no earlier run compiled (so the compilation cache misses)."""
  return float(time.time_ns() % 10**9)


def test_executable_is_stored_and_loaded_for_this_machine_only(folder, monkeypatch):
  stored = programs.stored_jit(_shifted, static_argnames="offset")
  pair = _Pair(x=jnp.arange(5.0), key=jax.random.key(4))
  offset = _unseen_offset()
  want = stored(pair, 2.0, offset=offset)
  assert _same(want, jax.jit(_shifted, static_argnames="offset")(pair, 2.0, offset=offset))
  (exe,) = [folder / n for n in os.listdir(folder) if n.endswith(programs.EXE_SUFFIX)]
  programs.forget()
  loaded = programs.counts()["executables"]
  assert _same(stored(pair, 2.0, offset=offset), want)
  assert programs.counts()["executables"] == loaded + 1
  # A damaged executable is dropped and the program compiled again.
  damaged = exe.read_bytes()[:60]
  exe.write_bytes(damaged)
  programs.forget()
  assert _same(stored(pair, 2.0, offset=offset), want)
  assert programs.counts()["executables"] == loaded + 1
  assert not exe.exists() or exe.read_bytes() != damaged
  # Another CPU's executable is not loaded.
  monkeypatch.setattr(programs, "_machine", lambda: "another cpu")
  programs.forget()
  assert _same(stored(pair, 2.0, offset=offset), want)
  assert programs.counts()["executables"] == loaded + 1


def test_no_executable_kept_from_a_compilation_cache_hit(folder, tmp_path_factory):
  if not jax.config.jax_compilation_cache_dir:
    pytest.skip("the compilation cache is off")
  previous = jax.config.jax_persistent_cache_min_compile_time_secs
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
  try:
    stored = programs.stored_jit(_shifted, static_argnames="offset")
    pair = _Pair(x=jnp.arange(4.0), key=jax.random.key(1))
    offset = _unseen_offset()
    want = stored(pair, 3.0, offset=offset)    # compiled here: kept
    assert [n for n in os.listdir(folder) if n.endswith(programs.EXE_SUFFIX)]
    other = tmp_path_factory.mktemp("other")
    programs.folder = lambda: str(other)       # restored by the fixture's monkeypatch
    programs.forget()
    again = stored(pair, 3.0, offset=offset)   # traced again, compiled from the cache
  finally:
    jax.config.update("jax_persistent_cache_min_compile_time_secs", previous)
  assert _same(again, want)
  names = os.listdir(other)
  assert any(n.endswith(programs.SUFFIX) for n in names)
  assert not any(n.endswith(programs.EXE_SUFFIX) for n in names)
  programs.forget()
  assert _same(stored(pair, 3.0, offset=offset), want)


def test_named_parameters_only():
  with pytest.raises(TypeError, match="named parameters"):
    programs.stored_jit(lambda *xs: xs[0])


def test_planner_identical_traced_stored_and_loaded(folder, monkeypatch):
  rng = np.random.default_rng(5)
  batch = kctss_jax.stack([scenario_lib.random_scenario(
      rng, height=12, width=12, num_agents=3, num_obstacles=1) for _ in range(2)])
  config = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=4, population=2, children=2),
                         max_waypoints=32)
  run = lambda: kctss_jax.plan_batch(batch, jax.random.key(7), config)
  monkeypatch.setattr(programs, "folder", lambda: None)
  plain = run()
  monkeypatch.setattr(programs, "folder", lambda: str(folder))
  stored = run()
  programs.forget()
  before = programs.counts()
  loaded = run()
  after = programs.counts()
  assert after["loaded"] > before["loaded"]
  # The call before listed its programs: this one read them ahead.
  assert after["read_ahead"] > before["read_ahead"]
  assert _same(plain, stored) and _same(plain, loaded)


def _list_files(folder):
  return [n for n in os.listdir(folder) if n.endswith(programs.LIST_SUFFIX)]


def test_expect_reads_the_last_blocks_programs_ahead(folder):
  first = programs.stored_jit(_shifted, static_argnames="offset")
  second = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.arange(6.0), key=jax.random.key(3))
  offset = _unseen_offset()

  def block():
    with programs.expect("two programs"):
      a = first(pair, 2.0, offset=offset)
      return a, second(a, 0.5, power=2)

  want = block()
  assert _same(want[0], jax.jit(_shifted, static_argnames="offset")(pair, 2.0, offset=offset))
  (listed,) = _list_files(folder)
  names = (folder / listed).read_text().split()[1:]
  # Both programs, in the order of their first call.
  assert len(names) == 2 and all((folder / n).exists() for n in names)
  programs.forget()
  before = programs.counts()
  with count_traces() as traces:
    got = block()
  after = programs.counts()
  assert _same(got, want)
  assert after["traced"] == before["traced"]
  assert after["loaded"] == before["loaded"] + 2
  # The first program may be taken from the queue by its caller before the
  # background thread starts it; the second one is read ahead.
  assert after["read_ahead"] - before["read_ahead"] >= 1
  assert traces["_shifted"] == 1 and traces["_noisy_sum"] == 1
  # The list is unchanged (not rewritten with the same names).
  assert _list_files(folder) == [listed]
  assert (folder / listed).read_text().split()[1:] == names


def test_expect_with_a_stale_list_or_an_error(folder):
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.ones(4), key=jax.random.key(5))
  with programs.expect("changing"):
    want = stored(pair, 1.0, power=2)
  (listed,) = _list_files(folder)
  # A list naming a program that is gone, or damaged, is only a wasted read.
  (folder / listed).write_text(f"kctss-programs-1\n{'0' * 64}{programs.SUFFIX}\n"
                               "../outside.jaxprog\n")
  programs.forget()
  with programs.expect("changing"):
    got = stored(pair, 1.0, power=2)
    other = stored(pair, 1.0, power=3)
  assert _same(got, want)
  assert _same(other, jax.jit(_noisy_sum, static_argnames="power")(pair, 1.0, power=3))
  names = (folder / listed).read_text().split()[1:]
  assert len(names) == 2 and all((folder / n).exists() for n in names)
  # A block that raises lists nothing.
  with pytest.raises(RuntimeError):
    with programs.expect("fails"):
      stored(pair, 2.0, power=2)
      raise RuntimeError("stop")
  assert _list_files(folder) == [listed]
  # Nested blocks each list what ran inside them.
  with programs.expect("outer"):
    stored(pair, 1.0, power=2)
    with programs.expect("inner"):
      stored(pair, 1.0, power=3)
  assert len(_list_files(folder)) == 3


def test_expect_is_plain_without_the_folder(monkeypatch):
  monkeypatch.setattr(programs, "folder", lambda: None)
  stored = programs.stored_jit(_noisy_sum, static_argnames="power")
  pair = _Pair(x=jnp.ones(3), key=jax.random.key(6))
  with programs.expect("off"):
    got = stored(pair, 1.0, power=1)
  assert _same(got, jax.jit(_noisy_sum, static_argnames="power")(pair, 1.0, power=1))
