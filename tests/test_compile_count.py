"""experiments/compile_count.py: programs compiled inside a block."""
import os
import sys

import jax
import jax.numpy as jnp

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(_ROOT, "experiments"))
try:
  import compile_count  # pylint: disable=g-import-not-at-top
finally:
  sys.path.pop(0)


def test_a_new_program_counts_once_and_a_warm_call_not_at_all():
  x = jnp.arange(11.0)
  f = jax.jit(lambda v: jnp.cumsum(v) * 7.25 - jnp.sort(v)[::-1])
  with compile_count.counting() as first:
    f(x).block_until_ready()
  assert first["xla_compiled"] + first["compilation_cache_hits"] == 1
  assert first["stored_traced"] == first["stored_loaded"] == 0
  with compile_count.counting() as warm:
    f(x).block_until_ready()
  assert set(warm) == set(first)
  assert all(v == 0 for v in warm.values()), warm
  y = jnp.arange(12.0)
  with compile_count.counting() as other_shape:
    f(y).block_until_ready()
  assert other_shape["xla_compiled"] + other_shape["compilation_cache_hits"] == 1


def test_since_lists_each_new_program_by_name():
  x = jnp.arange(5.0)

  def shifted_cumsum(v):
    return jnp.cumsum(v) + 3.5

  before = compile_count.snapshot()
  jax.jit(shifted_cumsum)(x).block_until_ready()
  out = compile_count.since(before)
  names = dict(out["programs"])
  assert names["shifted_cumsum"]["compiles"] == 1
  assert out["compiles"] == sum(int(row.get("compiles", 0)) for row in names.values())
  assert out["compile_s"] >= 0 and out["cache_hits"] >= 0
