"""XLA's CPU setting for the planner's loops, set at import before JAX starts.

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

`enable_default` adds the option to ``XLA_FLAGS``. XLA reads its flags once,
when JAX starts its CPU backend, so this holds only where `kctss_jax` is
imported before anything runs on JAX; where the backend started earlier the
flag is not set and a warning says so (the plans are the same, the long
orderings slower). ``KCTSS_XLA_FLAGS=0`` leaves XLA's default, and a
``xla_backend_extra_options`` the user already gives in ``XLA_FLAGS`` is
left as it is.
"""
from __future__ import annotations

import os
import warnings

from jax._src import xla_bridge  # backends_are_initialized: no public equivalent

OPTION = "xla_cpu_small_while_loop_byte_threshold"
# Bytes per iteration below which a loop is one kernel (module docstring).
THRESHOLD = 10_000_000
_EXTRA = "xla_backend_extra_options"
_OFF = ("0", "off", "false", "no")


def flag() -> str:
  """The ``XLA_FLAGS`` entry `enable_default` adds."""
  return f"--{_EXTRA}={OPTION}={THRESHOLD}"


def enabled_by_env() -> bool:
  """False when ``KCTSS_XLA_FLAGS`` switches the setting off."""
  return os.environ.get("KCTSS_XLA_FLAGS", "1").strip().lower() not in _OFF


def enable_default() -> bool:
  """Adds `flag()` to ``XLA_FLAGS`` unless off, given already, or too late.

  Returns:
    True when ``XLA_FLAGS`` holds the option (added here or by the user).
  """
  flags = os.environ.get("XLA_FLAGS", "")
  if OPTION in flags:
    return True
  if not enabled_by_env() or _EXTRA in flags:
    return False
  if xla_bridge.backends_are_initialized():
    warnings.warn(
        "kctss_jax was imported after JAX started its backend, so XLA runs "
        "the route orderings' loops as separate kernels (the same plans, "
        "long routes up to 2x slower); import kctss_jax first or set "
        f"XLA_FLAGS={flag()}",
        RuntimeWarning, stacklevel=3)
    return False
  os.environ["XLA_FLAGS"] = f"{flags} {flag()}".strip()
  return True
