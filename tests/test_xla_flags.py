"""XLA's loop and optimisation-level settings: added at import, left to the user."""
import json
import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import programs, tsp, xla_flags

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fresh(monkeypatch, started=False, **env):
  for name in ("XLA_FLAGS", "KCTSS_XLA_FLAGS"):
    monkeypatch.delenv(name, raising=False)
  for name, value in env.items():
    monkeypatch.setenv(name, value)
  monkeypatch.setattr(xla_flags.xla_bridge, "backends_are_initialized",
                      lambda: started)


def _python(code: str, flags_on: bool) -> str:
  """Output of ``code`` in a new process, with or without the setting."""
  env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT,
             KCTSS_XLA_FLAGS="1" if flags_on else "0", KCTSS_CACHE="0")
  env.pop("XLA_FLAGS", None)
  out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
  assert out.returncode == 0, out.stderr[-2000:]
  return out.stdout.strip().splitlines()[-1]


def test_import_adds_the_flag_unless_switched_off():
  code = "import os, kctss_jax; print(os.environ.get('XLA_FLAGS', '-'))"
  assert _python(code, True) == xla_flags.flag()
  assert _python(code, False) == "-"
  # This suite runs with XLA's default loops (conftest).
  assert xla_flags.OPTION not in os.environ.get("XLA_FLAGS", "")


def test_added_beside_the_users_flags(monkeypatch):
  _fresh(monkeypatch, XLA_FLAGS="--xla_force_host_platform_device_count=2")
  assert xla_flags.enable_default()
  assert os.environ["XLA_FLAGS"] == (
      "--xla_force_host_platform_device_count=2 " + xla_flags.flag())
  assert xla_flags.enable_default()          # once only
  assert os.environ["XLA_FLAGS"].count(xla_flags.OPTION) == 1


def test_switched_off_or_given_by_the_user(monkeypatch):
  _fresh(monkeypatch, KCTSS_XLA_FLAGS="0")
  assert not xla_flags.enable_default()
  assert "XLA_FLAGS" not in os.environ
  own = "--xla_backend_extra_options=xla_cpu_enable_fast_math=true"
  _fresh(monkeypatch, XLA_FLAGS=own)
  assert not xla_flags.enable_default()   # the user's extra options stay
  assert os.environ["XLA_FLAGS"] == (
      f"{own} --{xla_flags.OPT_OPTION}={xla_flags.OPT_LEVEL}")
  level = f"--{xla_flags.OPT_OPTION}=3"
  _fresh(monkeypatch, XLA_FLAGS=level)
  assert xla_flags.enable_default()       # the loop option added, not the level
  assert os.environ["XLA_FLAGS"].split() == [
      level, f"--xla_backend_extra_options={xla_flags.OPTION}="
      f"{xla_flags.THRESHOLD}"]
  both = f"{own} {level}"
  _fresh(monkeypatch, XLA_FLAGS=both)
  assert not xla_flags.enable_default()
  assert os.environ["XLA_FLAGS"] == both


def test_too_late_warns_and_changes_nothing(monkeypatch):
  _fresh(monkeypatch, started=True)
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    assert not xla_flags.enable_default()
  assert "XLA_FLAGS" not in os.environ
  assert any("imported after JAX started" in str(w.message) for w in caught)


def test_stored_executables_are_keyed_by_the_flags(monkeypatch):
  programs._machine.cache_clear()
  try:
    monkeypatch.setenv("XLA_FLAGS", "")
    plain = programs._machine_digest()
    programs._machine.cache_clear()
    monkeypatch.setenv("XLA_FLAGS", xla_flags.flag())
    assert programs._machine_digest() != plain
  finally:
    programs._machine.cache_clear()


_DIGEST = """
import hashlib, json
import numpy as np
import jax
import kctss_jax
from kctss_jax import tsp
rng = np.random.default_rng(3)
xy = rng.uniform(0, 50, (2, 340, 2)).astype(np.float32)
d = np.sqrt(((xy[:, :, None] - xy[:, None]) ** 2).sum(-1))
mask = np.ones((2, 340), bool)
mask[1, 300:] = False
tours = np.where(mask, np.arange(340), -1).astype(np.int32)
keys = jax.random.split(jax.random.key(1), 2)
out, length = tsp.improve(d, mask, tours, keys=keys, kicks_per_node=1,
                          kick_above=256)
small, _ = tsp.solve(d[:, :40, :40], mask[:, :40], keys)
DIGESTS = [hashlib.sha256(np.asarray(x).tobytes()).hexdigest()
           for x in (out, length, small)]
"""


def test_same_tours_with_and_without_the_flag():
  # A process with the loops as one kernel and LLVM's level 1 against this
  # one (XLA's defaults): kicked local search over 340 nodes (one gather per
  # step) and the GA, bit for bit.
  code = _DIGEST + "\nimport os\n"
  code += "assert kctss_jax.xla_flags.OPTION in os.environ['XLA_FLAGS']\n"
  code += "assert kctss_jax.xla_flags.OPT_OPTION in os.environ['XLA_FLAGS']\n"
  code += "print(json.dumps(DIGESTS))\n"
  theirs = json.loads(_python(code, True))
  scope = {}
  exec(_DIGEST, scope)   # noqa: S102 (the same code in this process)
  assert scope["DIGESTS"] == theirs


def test_one_gather_reads_what_each_term_reads():
  # A step's best move on a working matrix above `tsp._ONE_GATHER_ABOVE`:
  # the same delta and move through one gather as through a gather per term.
  rng = np.random.default_rng(5)
  n = tsp._ONE_GATHER_ABOVE + 20
  xy = rng.uniform(0, 50, (n, 2)).astype(np.float32)
  d = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
  count = jnp.int32(n - 7)
  w = tsp._working_matrix(jnp.asarray(d), jnp.arange(n, dtype=jnp.int32),
                          count, "path")
  nbr = tsp._neighbours(w, count, 8)
  # Node 0 first, the other valid nodes in random order, then the tail slots.
  valid = np.concatenate([[0], 1 + rng.permutation(int(count) - 1)])
  t = jnp.asarray(np.concatenate([valid, np.arange(int(count), n + 1)]),
                  jnp.int32)
  pos = tsp._inverse(t)
  assert w.shape[0] > tsp._ONE_GATHER_ABOVE

  @jax.jit
  def both(x):
    one = tsp._node_move(w, nbr, t, pos, x, count)
    each = tsp._node_terms(lambda u, v: w[u, v], nbr, t, pos, x, count)
    return one, each

  for x in (0, 1, 2, 57, int(count) - 2, int(count) - 1):
    (d1, c1), (d2, c2) = both(jnp.int32(x))
    assert np.asarray(d1).tobytes() == np.asarray(d2).tobytes()
    assert int(c1) == int(c2)
