"""The persistent XLA compilation cache: compile once per machine, not per process.

On by default when the package is imported: programs compiled by one process
(a notebook kernel, a sweep worker, a CI run) are stored under the user's cache
folder and loaded by the next one with the same JAX version and shapes. With
a size limit set (as here), JAX reads and writes entries under a lock file in
the folder, so several processes of one sweep can share it.

Beside the compiled programs, `programs.stored_jit` keeps the traced
programs and their executables (folder ``programs``) so a new process skips
tracing, lowering and the cache lookup as well.

Environment:
  KCTSS_CACHE_DIR: the folder (default ``$XDG_CACHE_HOME/kctss_jax/xla``, else
    ``~/.cache/kctss_jax/xla``).
  KCTSS_CACHE: ``0``, ``off``, ``false`` or ``no`` turns the cache off.
"""
import os
import shutil

import jax

from kctss_jax import programs
from kctss_jax import switches

# Entries are kept for programs that took at least this long to compile (s).
# Every write costs a scan of the whole folder (JAX's size limit: a stat and
# an access-time read per entry, 0.64 s at 8918 entries), so the small
# programs of eager `jnp` operations are cheaper to compile again than to keep.
_MIN_COMPILE_S = 0.2
# The cache folder is trimmed (least recently used first) beyond this size.
_MAX_BYTES = 4 * 2**30


def default_dir() -> str:
  """The cache folder in force: ``KCTSS_CACHE_DIR`` or the user cache folder."""
  explicit = os.environ.get("KCTSS_CACHE_DIR")
  if explicit:
    return os.path.abspath(os.path.expanduser(explicit))
  base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
      os.path.expanduser("~"), ".cache")
  return os.path.join(base, "kctss_jax", "xla")


def enabled_by_env() -> bool:
  """False when ``KCTSS_CACHE`` switches the cache off."""
  return switches.switched_on("KCTSS_CACHE")


def enable(path: str | None = None) -> str:
  """Points JAX's persistent compilation cache at ``path`` (default_dir()).

  Args:
    path: the cache folder; created when missing.

  Returns:
    The folder in use.
  """
  path = os.path.abspath(path or default_dir())
  os.makedirs(path, exist_ok=True)
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs",
                    _MIN_COMPILE_S)
  jax.config.update("jax_compilation_cache_max_size", _MAX_BYTES)
  return path


def enable_default() -> str | None:
  """Turns the cache on at import unless switched off or already configured.

  A cache folder the user set through JAX itself (``jax.config`` or
  ``JAX_COMPILATION_CACHE_DIR``) is left as it is.

  Returns:
    The folder in use, or None when the cache is off.
  """
  if not enabled_by_env():
    return None
  current = jax.config.jax_compilation_cache_dir
  if current:
    return current
  try:
    return enable()
  except OSError:  # an unwritable home: run without the cache
    return None


def info(path: str | None = None) -> dict:
  """Describes the cache folder.

  Returns:
    ``{"dir", "enabled", "entries", "programs", "executables", "bytes"}``:
    the folder, whether JAX writes to it now, the number of compiled programs
    stored, the numbers of traced programs and of their executables kept
    beside them (`programs.stored_jit`), and the bytes of all.
  """
  path = os.path.abspath(path or jax.config.jax_compilation_cache_dir
                         or default_dir())
  entries, traced, executables, size = 0, 0, 0, 0
  if os.path.isdir(path):
    for root, _, files in os.walk(path):
      for name in files:
        try:
          size += os.path.getsize(os.path.join(root, name))
        except OSError:
          continue
        entries += name.endswith("-cache")  # JAX keeps a "-atime" file beside
        traced += name.endswith(programs.SUFFIX)
        executables += name.endswith(programs.EXE_SUFFIX)
  return {"dir": path, "enabled": bool(jax.config.jax_compilation_cache_dir),
          "entries": entries, "programs": traced, "executables": executables,
          "bytes": size}


def clear(path: str | None = None) -> int:
  """Removes every entry of the cache folder; returns the number removed
  (compiled and traced programs, and their executables)."""
  path = os.path.abspath(path or jax.config.jax_compilation_cache_dir
                         or default_dir())
  found = info(path)
  removed = found["entries"] + found["programs"] + found["executables"]
  if os.path.isdir(path):
    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path, exist_ok=True)
  return removed


__all__ = ["clear", "default_dir", "enable", "enable_default",
           "enabled_by_env", "info"]
