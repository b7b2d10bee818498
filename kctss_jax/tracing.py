"""Counting traces of jitted functions, for compile-once checks.

`count_traces` is a context manager the caller owns: it reads the records of
`jax.log_compiles` inside its block (a jitted function is traced once per
new shape or static argument) and keeps no state beyond the block. Tests
and benchmarks use it to check that a sweep compiles once per bucket.
"""
import collections
import contextlib
import logging
import re
from typing import Iterator

import jax


# A program loaded by `programs.stored_jit` instead of traced logs this.
_LOADED = "Loaded stored program"


class _TraceLog(logging.Handler):
  """Counts programs built per function name: jax's "Finished tracing <name>"
  records and `programs`' "Loaded stored program <name>" records."""

  def __init__(self):
    super().__init__(logging.DEBUG)
    self.counts = collections.Counter()

  def emit(self, record):
    found = re.match(rf"(?:Finished tracing|{_LOADED}) (\S+) for ",
                     record.getMessage())
    if found:
      self.counts[found.group(1)] += 1


@contextlib.contextmanager
def count_traces() -> Iterator[collections.Counter]:
  """How often each jitted function is traced inside the block.

  Reads the records of `jax.log_compiles` (a jitted function is traced once
  per new shape or static argument) and the programs `programs.stored_jit`
  loads from disk instead of tracing them, so a caller can check compile-once
  behaviour of the package's stages without any counter in the package.

  Yields:
    A `collections.Counter` from function name (e.g. "_stage_tsp") to traces,
    filled while the block runs.
  """
  handler = _TraceLog()
  logger = logging.getLogger("jax")
  stored = logging.getLogger("kctss_jax.programs")
  level = stored.level
  logger.addHandler(handler)
  stored.addHandler(handler)
  stored.setLevel(logging.DEBUG)
  try:
    with jax.log_compiles():
      yield handler.counts
  finally:
    logger.removeHandler(handler)
    stored.removeHandler(handler)
    stored.setLevel(level)


__all__ = ["count_traces"]
