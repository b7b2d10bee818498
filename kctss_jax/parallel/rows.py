"""Rows of batched pytrees: batch sizes, keys, slices, padding, joining.

Every function here is about the leading (batch) axis of a pytree of arrays
and nothing else: the trees can be scenarios, plans or mission results.
"""
from __future__ import annotations

import functools
from typing import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import programs
from kctss_jax.errors import fail

# Key implementations `batch_keys` splits through a stored program (JAX's
# own, known by name); any other is split by `jax.random.split` directly.
_NAMED_IMPLS = ("threefry2x32", "rbg", "unsafe_rbg")


def batch_size_of(tree) -> int:
  """The leading size shared by every leaf of `tree`."""
  sizes = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(tree)}
  if len(sizes) != 1:
    fail("batch", f"leaves have different batch sizes {sorted(sizes)}")
  return sizes.pop()


def batch_keys(key, batch_size: int) -> jax.Array:
  """One key per row: a single key is split, an array of B keys is kept.

  Args:
    key: one PRNG key (typed, or a raw (2,) uint32 key) or B of them.
    batch_size: B.

  Returns:
    (B,) keys (or (B, 2) raw keys).

  Raises:
    ValueError: naming `key` and its shape when it is neither.
  """
  key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
  typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
  single_ndim = 0 if typed else 1
  if key.ndim == single_ndim:
    impl = str(jax.random.key_impl(key)) if typed else None
    if impl not in _NAMED_IMPLS:
      return jax.random.split(key, batch_size)
    # The same keys as `jax.random.split`, from a stored program: a new
    # process reads it instead of compiling JAX's split again.
    data = _split_data(jax.random.key_data(key), batch_size, impl)
    return jax.random.wrap_key_data(data, impl=impl)
  if key.ndim != single_ndim + 1 or key.shape[0] != batch_size:
    fail("key", f"expected one key or {batch_size} keys, got shape {key.shape}")
  return key


@functools.partial(programs.stored_jit, static_argnames=("count", "impl"))
def _split_data(data, count: int, impl: str) -> jax.Array:
  """(count, ...) uint32 key data of `jax.random.split` of one key's data."""
  return jax.random.key_data(jax.random.split(
      jax.random.wrap_key_data(data, impl=impl), count))


def is_single_key(key) -> bool:
  """True for one PRNG key (typed () or raw (2,)), False for an array of them."""
  key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
  return key.ndim == (0 if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else 1)


def take_rows(tree, start: int, stop: int, size: int | None = None):
  """Rows [start, stop) of every leaf, padded to `size` rows with the last.

  Args:
    tree: pytree of arrays (numpy, jax, PRNG keys) sharing the leading size.
    start: first row.
    stop: one past the last row (> start).
    size: rows of the result (>= stop - start); None: stop - start.

  Returns:
    The same pytree with `size` rows per leaf; rows past `stop - start`
    repeat row `stop - 1`.
  """
  n = stop - start
  size = n if size is None else size
  idx = np.minimum(np.arange(start, start + size), stop - 1)
  leaves, treedef = jax.tree_util.tree_flatten(tree)
  out = [x if isinstance(x, jax.Array) else np.asarray(x)[idx] for x in leaves]
  picked = [i for i, x in enumerate(leaves) if isinstance(x, jax.Array)
            and not (size == n and not start and stop == x.shape[0])]
  if picked:
    # Every device leaf in one program (eager indexing compiles one per
    # leaf shape, tens of milliseconds each in every new process); key
    # arrays travel as their raw data.
    impls = [jax.random.key_impl(leaves[i])
             if jnp.issubdtype(leaves[i].dtype, jax.dtypes.prng_key) else None
             for i in picked]
    data = [leaves[i] if impl is None else jax.random.key_data(leaves[i])
            for i, impl in zip(picked, impls)]
    taken = _gather_rows(data, jnp.asarray(idx, jnp.int32))
    for i, impl, x in zip(picked, impls, taken):
      out[i] = x if impl is None else jax.random.wrap_key_data(x, impl=impl)
  return jax.tree_util.tree_unflatten(treedef, out)


@programs.stored_jit
def _gather_rows(leaves, idx):
  """Rows ``idx`` (S,) of every array in the list ``leaves``."""
  return [x[idx] for x in leaves]


def padded_size(num_rows: int, num_devices: int) -> int:
  """Smallest multiple of `num_devices` >= `num_rows`."""
  return -(-num_rows // num_devices) * num_devices


def _leaf_name(path) -> str:
  last = path[-1] if path else None
  for attr in ("name", "key"):
    if hasattr(last, attr):
      return str(getattr(last, attr))
  return ""


def _pad_to(x, shape, value):
  """Pads the trailing axes of `x` up to `shape[1:]` with `value`."""
  widths = [(0, 0)] + [(0, t - s) for s, t in zip(x.shape[1:], shape[1:])]
  if all(w == (0, 0) for w in widths):
    return x
  if isinstance(x, np.ndarray):
    return np.pad(x, widths, constant_values=value)
  return jnp.pad(x, widths, constant_values=value)


def _common_trailing(trees):
  """Per leaf, the largest trailing shape over `trees` (same structure)."""
  leaves = [jax.tree_util.tree_leaves(t) for t in trees]
  return [tuple(max(s) for s in zip(*(np.shape(leaf[i]) for leaf in leaves)))
          for i in range(len(leaves[0]))]


def pad_results(trees: Sequence,
                pad_values: Mapping[str, object] | None = None) -> list:
  """Pads results of shards or chunks to common trailing sizes.

  Args:
    trees: results with one pytree structure and the same rank per leaf.
    pad_values: padding value per field name (fields not named pad with 0).

  Returns:
    The trees with every leaf padded to the largest trailing shape.
  """
  pad_values = {} if pad_values is None else pad_values
  shapes = _common_trailing(trees)
  out = []
  for tree in trees:
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    out.append(jax.tree_util.tree_unflatten(treedef, [
        _pad_to(x, shape, pad_values.get(_leaf_name(path), 0))
        for (path, x), shape in zip(flat, shapes)]))
  return out


def concat_rows(trees: Sequence, pad_values=None):
  """Results of consecutive chunks padded (`pad_results`) and joined."""
  trees = pad_results(trees, pad_values)
  return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.concatenate(xs)),
                                *trees)


__all__ = ["batch_keys", "batch_size_of", "concat_rows", "is_single_key",
           "pad_results", "padded_size", "take_rows"]
