"""Programs compiled while a block runs, for the benchmarks' output.

Counts from JAX's monitoring events (every XLA compilation request, and those
the persistent compilation cache answered) and from `kctss_jax.programs`
(stored programs traced, stored programs and compiled executables loaded from
disk), so a benchmark can say how many programs its first call compiled:

  with compile_count.counting() as compiled:
    first_call()
  result["compiled"] = compiled   # dict, filled when the block ends

`snapshot` and `since` give the same per program (seconds tracing, lowering
and compiling), for `first_call.py --programs N`.
"""
from __future__ import annotations

import collections
import contextlib
import threading

import jax

from kctss_jax import programs

# JAX's monitoring events: seconds tracing, lowering and compiling (every
# compilation request, answered from disk or not) per program, and the
# requests the persistent compilation cache answered.
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
           "/jax/core/compile/backend_compile_duration": "compile_s"}
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_totals = {"requests": 0, "cache_hits": 0}
_by_name = collections.defaultdict(collections.Counter)   # name -> seconds, compiles
_lock = threading.Lock()   # the TSP buckets compile on threads


def _on_event(event: str, **_) -> None:
  if event == _CACHE_HIT:
    with _lock:
      _totals["cache_hits"] += 1


def _on_duration(event: str, duration: float, **kwargs) -> None:
  field = _EVENTS.get(event)
  if field is None:
    return
  name = kwargs.get("fun_name", "?")
  name = name[4:-1] if name.startswith("jit(") else name
  with _lock:
    _by_name[name][field] += duration
    if field == "compile_s":
      _by_name[name]["compiles"] += 1
      _totals["requests"] += 1


jax.monitoring.register_event_listener(_on_event)
jax.monitoring.register_event_duration_secs_listener(_on_duration)


def snapshot():
  """The per-program seconds and the cache hits so far (for `since`)."""
  with _lock:
    return ({k: collections.Counter(v) for k, v in _by_name.items()},
            _totals["cache_hits"])


def since(before) -> dict:
  """Compilations since `snapshot()`: totals, and the programs by cost.

  Returns:
    ``compiles`` (requests), ``trace_s``, ``lower_s``, ``compile_s``
    (summed over threads), ``cache_hits``, and ``programs``: (name, its
    row) pairs, costliest (compile + trace + lower seconds) first.
  """
  table, hits = before
  now, hits_now = snapshot()
  rows = {}
  for name, counts in now.items():
    diff = counts - table.get(name, collections.Counter())
    if diff:
      rows[name] = {k: round(v, 3) for k, v in diff.items()}
  totals = collections.Counter()
  for row in rows.values():
    totals.update(row)
  top = sorted(rows.items(), key=lambda kv: -sum(
      kv[1].get(k, 0) for k in _EVENTS.values()))
  return dict(compiles=int(totals["compiles"]),
              **{k: round(totals[k], 2) for k in _EVENTS.values()},
              cache_hits=hits_now - hits, programs=top)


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
