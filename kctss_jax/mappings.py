"""The process's memory mappings, kept under the kernel's limit.

An XLA CPU executable keeps the machine code of each of its kernels in a few
memory mappings of its own (code, constants, data) until JAX's caches drop
it: one of the planner's stage programs holds about 200, one `plan_batch`
call on a new shape about 2800. Linux refuses a process more than
``vm.max_map_count`` mappings (65530 by default); past that XLA cannot load
code and the process dies (a segmentation fault while it reports the
failure). A study that plans some twenty shapes in one process (a sweep over
map and team sizes, a long notebook session) would get there.

`relieve` drops every compiled program held in memory (JAX's caches and the
stored programs registered with `on_relieve`) when the process holds more
than `FRACTION` of the limit; later calls load their programs from the
compilation cache again (seconds, not a crash). `programs.stored_jit` calls
`relieve_if_pending` at the start of every call made outside a trace, which
looks at the mappings only after an executable was compiled or loaded since
the last look.
"""
from __future__ import annotations

import functools
import gc
import threading

import jax

# Programs are dropped above this fraction of the kernel's limit.
FRACTION = 0.5
# Linux's default `vm.max_map_count`, used where it cannot be read.
DEFAULT_LIMIT = 65530
# JAX's monitoring event of every compilation (a compilation-cache hit too).
_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"

_droppers = []            # callables that release programs held in memory
_pending = threading.Event()   # an executable was made since the last look


def count() -> int:
  """Memory mappings of this process (0 where ``/proc`` is not there)."""
  try:
    with open("/proc/self/maps", "rb") as f:
      return sum(1 for _ in f)
  except OSError:
    return 0


@functools.lru_cache(maxsize=1)
def limit() -> int:
  """The kernel's limit of mappings per process (``vm.max_map_count``)."""
  try:
    with open("/proc/sys/vm/max_map_count", encoding="ascii") as f:
      return int(f.read().strip())
  except (OSError, ValueError):
    return DEFAULT_LIMIT


def on_relieve(dropper) -> None:
  """Registers ``dropper()``, called by `relieve` to release held programs."""
  _droppers.append(dropper)


def note_executable() -> None:
  """Marks that an executable was compiled or loaded (see `relieve_if_pending`)."""
  _pending.set()


def pending() -> bool:
  """True when an executable was made since `relieve_if_pending` last looked."""
  return _pending.is_set()


def relieve(fraction: float | None = None) -> bool:
  """Drops the compiled programs held in memory when the mappings are too many.

  Args:
    fraction: drop above ``fraction * limit()`` mappings (0 drops always);
      `FRACTION` when None.

  Returns:
    True when the programs were dropped.
  """
  fraction = FRACTION if fraction is None else fraction
  if count() <= fraction * limit():
    return False
  for dropper in list(_droppers):
    dropper()
  jax.clear_caches()
  gc.collect()
  return True


def relieve_if_pending(fraction: float | None = None) -> bool:
  """`relieve`, if an executable was made since the last look (else free)."""
  if not _pending.is_set():
    return False
  _pending.clear()
  return relieve(fraction)


def _on_duration(event: str, _duration: float, **_) -> None:
  if event == _BACKEND_COMPILE:
    _pending.set()


jax.monitoring.register_event_duration_secs_listener(_on_duration)


__all__ = ["DEFAULT_LIMIT", "FRACTION", "count", "limit", "note_executable",
           "on_relieve", "pending", "relieve", "relieve_if_pending"]
