"""The process's memory mappings: counted, and relieved by dropping programs."""
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import count_traces
from kctss_jax import mappings
from kctss_jax import programs

linux = pytest.mark.skipif(not sys.platform.startswith("linux"),
                           reason="reads /proc")


def _compile_some(n: int, offset: float = 0.0):
  """n new executables (one jitted function per shape), run once each."""
  f = jax.jit(lambda x: jnp.sort(x) * 2.0 + jnp.cumsum(x) + offset)
  for size in range(1, n + 1):
    f(jnp.ones(size)).block_until_ready()
  return f


@linux
def test_count_is_the_lines_of_proc_maps():
  with open("/proc/self/maps", "rb") as f:
    lines = f.read().count(b"\n")
  assert abs(mappings.count() - lines) <= 8   # the read itself may map a page
  assert mappings.limit() > 0


@linux
def test_compiled_programs_hold_mappings_until_relieved():
  before = mappings.count()
  f = _compile_some(40, offset=1.0)
  grown = mappings.count()
  assert grown >= before + 40   # at least one mapping per executable
  assert not mappings.relieve(fraction=1.0)   # under the limit: kept
  with count_traces() as kept:
    f(jnp.ones(3)).block_until_ready()
  assert kept["<lambda>"] == 0
  assert mappings.relieve(fraction=0.0)
  assert mappings.count() < grown - 40
  with count_traces() as again:
    f(jnp.ones(3)).block_until_ready()
  assert again["<lambda>"] == 1   # dropped: traced (and compiled or loaded) again


def test_pending_follows_compilations():
  mappings.relieve_if_pending(fraction=1.0)
  assert not mappings.pending()
  jax.jit(lambda x: x * 3.0 - 1.5)(jnp.ones(5)).block_until_ready()
  assert mappings.pending()
  assert not mappings.relieve_if_pending(fraction=1.0)
  assert not mappings.pending()
  assert not mappings.relieve_if_pending(fraction=0.0)   # nothing new: no look


def _scaled(x, *, power):
  return jnp.cumsum(x ** power)


@linux
def test_a_stored_program_relieves_before_its_call(tmp_path, monkeypatch):
  monkeypatch.setattr(programs, "folder", lambda: str(tmp_path))
  programs.forget()
  stored = programs.stored_jit(_scaled, static_argnames="power")
  x = jnp.linspace(0.0, 1.0, 9)
  expected = np.cumsum(np.asarray(x) ** 2)
  np.testing.assert_allclose(stored(x, power=2), expected, rtol=1e-6)
  loaded = programs.counts()["loaded"]
  monkeypatch.setattr(mappings, "FRACTION", 0.0)   # every look drops
  mappings.note_executable()
  np.testing.assert_allclose(stored(x, power=2), expected, rtol=1e-6)
  # the program held in memory was dropped: read back from the folder
  assert programs.counts()["loaded"] == loaded + 1
  programs.forget()


def test_no_relief_inside_a_trace(tmp_path, monkeypatch):
  monkeypatch.setattr(programs, "folder", lambda: str(tmp_path))
  calls = []
  monkeypatch.setattr(mappings, "relieve_if_pending", lambda *a: calls.append(a))
  stored = programs.stored_jit(_scaled, static_argnames="power")
  mappings.note_executable()
  jax.jit(lambda x: stored(x, power=3))(jnp.ones(4)).block_until_ready()
  assert calls == []
  stored(jnp.ones(4), power=3)
  assert len(calls) == 1
  programs.forget()
