"""Programs compiled while a block runs, for the benchmarks' output.

Counts from JAX's monitoring events (every XLA compilation request, and those
the persistent compilation cache answered) and from `kctss_jax.programs`
(stored programs traced, stored programs and compiled executables loaded from
disk), so a benchmark can say how many programs its first call compiled:

  with compile_count.counting() as compiled:
    first_call()
  result["compiled"] = compiled   # dict, filled when the block ends
"""
from __future__ import annotations

import contextlib
import threading

import jax

from kctss_jax import programs

_REQUEST = "/jax/core/compile/backend_compile_duration"   # every compilation
_CACHE_HIT = "/jax/compilation_cache/cache_hits"          # answered from disk
_totals = {"requests": 0, "cache_hits": 0}
_lock = threading.Lock()


def _on_event(event: str, **_) -> None:
  if event == _CACHE_HIT:
    with _lock:
      _totals["cache_hits"] += 1


def _on_duration(event: str, _duration: float, **_) -> None:
  if event == _REQUEST:
    with _lock:
      _totals["requests"] += 1


jax.monitoring.register_event_listener(_on_event)
jax.monitoring.register_event_duration_secs_listener(_on_duration)


def totals() -> dict:
  """Counts since the import of this module (see `counting`)."""
  with _lock:
    jax_counts = dict(_totals)
  stored = programs.counts()
  return dict(xla_compiled=jax_counts["requests"] - jax_counts["cache_hits"],
              compilation_cache_hits=jax_counts["cache_hits"],
              stored_traced=stored["traced"], stored_loaded=stored["loaded"],
              executables_loaded=stored["executables"])


@contextlib.contextmanager
def counting():
  """Yields a dict that holds, when the block ends, what it compiled.

  Keys: ``xla_compiled`` (programs XLA compiled), ``compilation_cache_hits``
  (programs read back from the compilation cache), ``stored_traced`` (stored
  programs traced and written), ``stored_loaded`` (stored programs read
  instead of traced), ``executables_loaded`` (their executables read instead
  of compiled).
  """
  out = {}
  before = totals()
  try:
    yield out
  finally:
    after = totals()
    out.update({k: after[k] - before[k] for k in after})
