"""Shared test helpers: small random maps, plain numpy references, traces."""
import os

# Tests run on the CPU; keep XLA from grabbing every core's worth of threads
# per process when pytest runs several.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite compiles through jax.jit (its programs and compilation-cache
# entries are those of the kernels); tests/test_programs.py turns the
# traced-program folder on for itself.
os.environ.setdefault("KCTSS_PROGRAMS", "0")
# The suite compiles with XLA's default loops (its compilation-cache entries
# are those of the kernels); tests/test_xla_flags.py runs processes with the
# loop setting on.
os.environ.setdefault("KCTSS_XLA_FLAGS", "0")

import numpy as np
import pytest

from kctss_jax import mappings
from kctss_jax.tracing import count_traces  # noqa: F401  (for the tests)


def accepted_cuts(path, text: str, load, step: int = 1) -> list[int]:
  """Lengths at which `load` accepts `text` cut short (every `step` chars).

  Every refusal must be a ValueError whose message starts with the path.
  """
  accepted = []
  for cut in range(0, len(text), step):
    path.write_text(text[:cut])
    try:
      load(path)
      accepted.append(cut)
    except ValueError as e:
      assert str(e).startswith(str(path) + ":"), str(e)
  return accepted


def random_free_grid(rng: np.random.Generator, height: int, width: int,
                     density: float) -> np.ndarray:
  """Random obstacles cell by cell plus a few rectangles."""
  free = rng.random((height, width)) >= density
  for _ in range(rng.integers(0, 3)):
    r0, c0 = rng.integers(0, height), rng.integers(0, width)
    free[r0:r0 + rng.integers(1, 4), c0:c0 + rng.integers(1, 4)] = False
  return free


def reachable_from(free: np.ndarray, starts_rc) -> np.ndarray:
  """4-connected flood fill (numpy reference)."""
  seen = np.zeros_like(free)
  stack = [tuple(s) for s in starts_rc if free[tuple(s)]]
  for s in stack:
    seen[s] = True
  while stack:
    r, c = stack.pop()
    for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
      if 0 <= nr < free.shape[0] and 0 <= nc < free.shape[1] and free[nr, nc] \
          and not seen[nr, nc]:
        seen[nr, nc] = True
        stack.append((nr, nc))
  return seen


def chebyshev_covered(is_wp: np.ndarray, radius: int) -> np.ndarray:
  """Cells within Chebyshev distance `radius` of a waypoint (numpy reference)."""
  out = np.zeros_like(is_wp)
  for r, c in np.argwhere(is_wp):
    out[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1] = True
  return out


@pytest.fixture
def rng():
  return np.random.default_rng(0)


# Every executable a process compiles keeps a few memory mappings for its
# machine code until JAX's caches drop it. A test worker compiles thousands
# (hypothesis draws new shapes), and past the kernel's per-process mapping
# limit (`vm.max_map_count`, 65530 by default) XLA can no longer load code: a
# compilation-cache read fails, and the worker crashes (a segmentation
# fault) while raising that error. After each module, a worker holding more
# than half the limit drops its compiled programs (`mappings.relieve`; later
# calls load from the compilation cache again): most suite code compiles
# through `jax.jit`, outside the stored programs' own check.
# `KCTSS_TEST_MAPPINGS_LOG=FILE` appends each module's count.


@pytest.fixture(autouse=True, scope="module")
def _bounded_mappings():
  yield
  if os.environ.get("KCTSS_TEST_MAPPINGS_LOG"):
    with open(os.environ["KCTSS_TEST_MAPPINGS_LOG"], "a") as f:
      f.write(f"{os.getpid()} {mappings.count()} "
              f"{os.environ.get('PYTEST_CURRENT_TEST', '')}\n")
  mappings.relieve()


# Tests that count traces (`count_traces`) would see a relief in the middle
# of a test as programs traced again. Before each test, a worker past
# `_BEFORE_TEST` of the limit drops its programs, leaving a tenth of the
# limit (~6500 mappings, far more than one test compiles) before the
# stored programs' own check at `mappings.FRACTION`.
_BEFORE_TEST = mappings.FRACTION - 0.1


@pytest.fixture(autouse=True)
def _headroom_before_test():
  mappings.relieve(_BEFORE_TEST)
  yield
