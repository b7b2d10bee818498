"""XLA's CPU settings for the planner's loops and compile time, set at import before JAX starts.

XLA's CPU runtime runs a while loop as a sequence of kernels, one per fused
operation, handed one by one to its thread pool on every iteration, unless
the loop is small: then the whole loop is compiled into one kernel. "Small"
is ``xla_cpu_small_while_loop_byte_threshold``, the bytes XLA's cost model
says one iteration accesses (1 KiB by default). The route orderings are
loops of many short steps (one 2-opt / Or-opt candidate scan each) over a
route's own arrays, far past 1 KiB and far too short for the hand-offs: on
2 cores a step on a route of 1279 points took 9.7 us as separate kernels and
4.3 us as one, and the 10-agent 200x200 plan of `experiments/bench_plan.py`
(routes of up to 1133 points) 6.8 s and 3.8 s warm, the same plan bit for
bit. Every loop one kernel (1 GiB) made large batches slower instead (16
scenarios of 50 agents, before `tsp._one_gather`: 5.8 s against 3.4 s with
either planner), so the limit is `THRESHOLD`, 10 MB: a step of one route of
up to about 1500 points (its travel matrix counts whole), not the batched
loops of large batches.

Beside it, LLVM's optimisation level for the CPU kernels is `OPT_LEVEL` (1;
XLA's default is 2): on 2 cores `kctss` with an empty compilation cache
planned in 28.8 s against 32.9-36.5 s, the 10-agent case's first call took 41.9 s
against 49.6 s, and the warm calls measured stayed within this machine's
spread (the 10-agent case 2.0-2.6 s against 2.0-2.9 s, 16 scenarios of 50
agents 3.5-3.6 s against 3.2-3.7 s with minmax routing and 2.5-2.7 s against
2.8 s with the paper's), with the same results bit for bit: compilation is
most of a new process's first call, and level 2's extra passes bought no
measured speed.

`enable_default` adds both to ``XLA_FLAGS``. XLA reads its flags once,
when JAX starts its CPU backend, so this holds only where `kctss_jax` is
imported before anything runs on JAX; where the backend started earlier the
flags are not set and a warning says so (the plans are the same, the long
orderings slower). ``KCTSS_XLA_FLAGS=0`` leaves XLA's defaults; a
``xla_backend_extra_options`` or ``xla_backend_optimization_level`` the
user already gives in ``XLA_FLAGS`` is left as it is (the other setting is
still added).
"""
from __future__ import annotations

import os
import warnings

from jax._src import xla_bridge  # backends_are_initialized: no public equivalent

from kctss_jax import switches

OPTION = "xla_cpu_small_while_loop_byte_threshold"
# Bytes per iteration below which a loop is one kernel (module docstring).
THRESHOLD = 10_000_000
OPT_OPTION = "xla_backend_optimization_level"
# LLVM optimisation level of the compiled kernels (module docstring).
OPT_LEVEL = 1
_EXTRA = "xla_backend_extra_options"


def _entries(flags: str) -> list[str]:
  """The ``XLA_FLAGS`` entries `enable_default` would add to ``flags``."""
  out = []
  if OPTION not in flags and _EXTRA not in flags:
    out.append(f"--{_EXTRA}={OPTION}={THRESHOLD}")
  if OPT_OPTION not in flags:
    out.append(f"--{OPT_OPTION}={OPT_LEVEL}")
  return out


def flag() -> str:
  """The ``XLA_FLAGS`` entries `enable_default` adds to empty flags."""
  return " ".join(_entries(""))


def enabled_by_env() -> bool:
  """False when ``KCTSS_XLA_FLAGS`` switches the settings off."""
  return switches.switched_on("KCTSS_XLA_FLAGS")


def enable_default() -> bool:
  """Adds `flag()`'s entries to ``XLA_FLAGS`` unless off, given already, or too late.

  Each entry is added unless the user's ``XLA_FLAGS`` sets that option (the
  loop threshold: unless it gives any ``xla_backend_extra_options``).

  Returns:
    True when ``XLA_FLAGS`` holds the loop option (added here or by the user).
  """
  flags = os.environ.get("XLA_FLAGS", "")
  add = _entries(flags)
  if not enabled_by_env() or not add:
    return OPTION in flags
  if xla_bridge.backends_are_initialized():
    warnings.warn(
        "kctss_jax was imported after JAX started its backend, so its XLA "
        f"settings ({' '.join(add)}) are not applied (the same plans; long "
        "routes up to 2x slower without the loop one, compiles longer "
        "without the level); import kctss_jax first or set them in "
        "XLA_FLAGS",
        RuntimeWarning, stacklevel=3)
    return OPTION in flags
  flags = " ".join([flags] + add).strip()
  os.environ["XLA_FLAGS"] = flags
  return OPTION in flags
