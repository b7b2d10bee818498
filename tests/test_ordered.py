"""ordered_sum: a numpy reference and independence from the batch width."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from kctss_jax.ordered import ordered_sum


def numpy_ordered_sum(x):
  """Pairwise sum of the last axis: pad to a power of two, add the halves."""
  x = np.asarray(x, np.float32)
  n = x.shape[-1]
  width = 1 << max(0, (n - 1).bit_length())
  x = np.concatenate([x, np.zeros(x.shape[:-1] + (width - n,), np.float32)], -1)
  while x.shape[-1] > 1:
    half = x.shape[-1] // 2
    x = (x[..., :half] + x[..., half:]).astype(np.float32)
  return x[..., 0]


@settings(max_examples=20, deadline=None)
@given(rows=st.integers(1, 9), n=st.integers(1, 300), seed=st.integers(0, 2**16))
def test_matches_numpy_reference_bit_for_bit(rows, n, seed):
  x = np.random.default_rng(seed).normal(0, 100, (rows, n)).astype(np.float32)
  got = np.asarray(ordered_sum(jnp.asarray(x)))
  np.testing.assert_array_equal(got, numpy_ordered_sum(x))
  np.testing.assert_allclose(got, x.astype(np.float64).sum(-1), rtol=1e-4, atol=1e-2)


@pytest.mark.parametrize("n", [64, 128, 1000])
def test_row_sums_do_not_depend_on_the_batch_width(n):
  # jnp.sum's rounding on a CPU may change with the number of rows; this may not.
  x = np.random.default_rng(n).uniform(0, 10, (64, n)).astype(np.float32)
  f = jax.jit(lambda a: ordered_sum(a, axis=-1))
  whole = np.asarray(f(x))
  for rows in (1, 4, 32):
    assert whole[:rows].tobytes() == np.asarray(f(x[:rows])).tobytes()


def test_axis_empty_and_integer_inputs():
  x = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
  np.testing.assert_array_equal(np.asarray(ordered_sum(x, axis=1)), x.sum(1))
  assert ordered_sum(jnp.zeros((3, 0))).shape == (3,)
  assert ordered_sum(jnp.array([True, True, False])) == 2
  assert ordered_sum(jnp.arange(5)).dtype == jnp.arange(5).dtype
