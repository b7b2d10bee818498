"""Traced programs kept on disk, so a new process neither traces nor lowers them.

JAX's persistent compilation cache (`cache.py`) stores compiled executables,
but every process still traces each program and lowers it to find its cache
key: for the planner's TSP programs that is seconds each, most of the first
call of a process whose compilation cache is warm. `stored_jit` keeps the
lowered program (a `jax.export` serialisation) in the ``programs`` folder of
the compilation cache, keyed by the function, its static arguments, the
structure, shapes and dtypes of its inputs, the package's sources, JAX's
version and the JAX settings that change tracing. A process that finds the
program calls it without running the Python function. Beside each program
its compiled executable is kept (``.jaxexe``, keyed also by the machine's
CPU) when this process compiled it, so a call whose inputs sit on the
default device loads it directly: no lowering, no compilation-cache lookup.
Other calls (inputs sharded over several devices), and programs whose
executable came from the compilation cache, compile through that cache as
before.

Calls inside another trace (a caller's `jax.jit` or `vmap`), calls while the
compilation cache is off (``KCTSS_CACHE=0``) or the programs folder is
(``KCTSS_PROGRAMS=0``: the test suite does this, so its compiled programs
are those of `jax.jit`), and programs that cannot be exported run through
`jax.jit` as usual. The stored and the traced program are
the same computation: results are identical bit for bit (tests compare them).
The folder is trusted as the compilation cache is (its files are loaded and run):
keep it where only its user writes.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
import os
import pickle
import platform
import logging
import threading
import weakref

import jax
from jax import export as jax_export
from jax._src import core as _jax_core  # trace_state_clean: no public equivalent
from jax.experimental import serialize_executable

from kctss_jax import durable
from kctss_jax import mappings

FOLDER = "programs"
_OFF = ("0", "off", "false", "no")
SUFFIX = ".jaxprog"
EXE_SUFFIX = ".jaxexe"
_FORMAT = b"kctss-program-1\n"
_EXE_FORMAT = b"kctss-executable-1\n"
_CACHE_HIT = "/jax/compilation_cache/cache_hits"   # JAX's monitoring event
# The folder is trimmed (oldest first) beyond this size.
_MAX_BYTES = 1 * 2**30
# JAX settings that change what a Python function traces to.
_TRACE_FLAGS = ("jax_enable_x64", "jax_default_prng_impl",
                "jax_threefry_partitionable", "jax_default_matmul_precision",
                "jax_numpy_rank_promotion", "jax_numpy_dtype_promotion")
_LOG = logging.getLogger(__name__)
_ALL = weakref.WeakSet()  # every StoredFunction, for `forget`
_counts = {"traced": 0, "loaded": 0, "executables": 0}
_counts_lock = threading.Lock()


def folder() -> str | None:
  """The programs folder, or None while it or the compilation cache is off."""
  if os.environ.get("KCTSS_PROGRAMS", "1").strip().lower() in _OFF:
    return None
  xla_dir = jax.config.jax_compilation_cache_dir
  return os.path.join(xla_dir, FOLDER) if xla_dir else None


@functools.lru_cache(maxsize=1)
def _sources_digest() -> str:
  """sha256 of every source file of the package (any edit makes new keys)."""
  root = os.path.dirname(os.path.abspath(__file__))
  digest = hashlib.sha256()
  for base, dirs, files in os.walk(root):
    dirs.sort()
    for name in sorted(files):
      if name.endswith(".py"):
        path = os.path.join(base, name)
        digest.update(os.path.relpath(path, root).encode())
        with open(path, "rb") as f:
          digest.update(f.read())
  return digest.hexdigest()


def _environment() -> str:
  """JAX's version, the backend, its device count and the tracing settings."""
  flags = [f"{name}={getattr(jax.config, name, None)!r}" for name in _TRACE_FLAGS]
  return "|".join([jax.__version__, jax.lib.__version__, jax.default_backend(),
                   f"devices={jax.device_count()}", *flags])


@functools.lru_cache(maxsize=1)
def _machine() -> str:
  """The CPU an executable was compiled for (model and instruction sets)."""
  text = ""
  try:
    with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
      for line in f:
        if line.startswith(("model name", "flags", "Features")):
          text += line
          if line.startswith(("flags", "Features")):
            break
  except OSError:
    pass
  devices = jax.devices()
  return "|".join([platform.machine(), platform.processor(), text,
                   devices[0].platform, devices[0].device_kind])


def _default_device_only(leaves) -> bool:
  """True when no input is a jax array placed other than on the default device."""
  default = jax.devices()[0]
  for leaf in leaves:
    if isinstance(leaf, jax.Array):
      devices = leaf.sharding.device_set
      if len(devices) != 1 or default not in devices:
        return False
  return True


def _spec(leaf) -> jax.ShapeDtypeStruct:
  """Shape, dtype and weak type of an input leaf (what a program is traced for)."""
  aval = jax.typeof(leaf)
  return jax.ShapeDtypeStruct(aval.shape, aval.dtype,
                              weak_type=getattr(aval, "weak_type", False))


def _spec_text(spec: jax.ShapeDtypeStruct) -> str:
  return f"{spec.dtype}{list(spec.shape)}{'w' if spec.weak_type else ''}"


def counts() -> dict:
  """Programs traced (and stored), programs loaded from disk and compiled
  executables loaded from disk so far."""
  with _counts_lock:
    return dict(_counts)


def _count(kind: str) -> None:
  with _counts_lock:
    _counts[kind] += 1


class StoredFunction:
  """`jax.jit(fun)` whose lowered programs are kept on disk (see module doc)."""

  def __init__(self, fun, static_argnames=()):
    functools.update_wrapper(self, fun)
    self._fun = fun
    self._static = tuple(static_argnames)
    self._jitted = jax.jit(fun, static_argnames=self._static)
    self._name = f"{fun.__module__}.{fun.__qualname__}"
    self._signature = inspect.signature(fun)
    kinds = {p.kind for p in self._signature.parameters.values()}
    if kinds & {inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD,
                inspect.Parameter.POSITIONAL_ONLY}:
      raise TypeError(f"stored_jit needs named parameters: {self._name}")
    self._runners = {}   # memory key -> (jitted exported call, output treedef)
    self._lock = threading.Lock()
    self._key_locks = {}
    _ALL.add(self)

  def __call__(self, *args, **kwargs):
    if mappings.pending() and _outside_traces():
      mappings.relieve_if_pending()
    place = folder()
    if place is None:
      return self._jitted(*args, **kwargs)
    bound = self._signature.bind(*args, **kwargs)
    bound.apply_defaults()
    static = tuple((n, bound.arguments[n]) for n in self._static)
    dynamic = {n: v for n, v in bound.arguments.items() if n not in self._static}
    leaves, in_tree = jax.tree_util.tree_flatten(dynamic)
    if any(isinstance(x, jax.core.Tracer) for x in leaves):
      return self._jitted(*args, **kwargs)
    try:
      specs = [_spec(x) for x in leaves]
    except TypeError:  # a leaf JAX cannot type: let jit report it
      return self._jitted(*args, **kwargs)
    mem_key = (in_tree, tuple(_spec_text(x) for x in specs), repr(static))
    runner = self._runners.get(mem_key)
    if runner is None:
      runner = self._runner(place, mem_key, specs, in_tree, static)
    if runner is False:
      return self._jitted(*args, **kwargs)
    if _default_device_only(leaves):
      call = runner.executable(specs)
    else:
      call = runner.jitted()
    return jax.tree_util.tree_unflatten(runner.out_tree, call(*leaves))

  def _runner(self, place, mem_key, specs, in_tree, static):
    with self._lock:
      lock = self._key_locks.setdefault(mem_key, threading.Lock())
    with lock:
      if mem_key in self._runners:
        return self._runners[mem_key]
      text = "\n".join([_FORMAT.decode(), _sources_digest(), _environment(),
                        self._name, str(mem_key[0]), " ".join(mem_key[1]),
                        mem_key[2]])
      path = os.path.join(place, hashlib.sha256(text.encode()).hexdigest()
                          + SUFFIX)
      runner = _load(path)
      if runner is not None:
        _LOG.debug("Loaded stored program %s for jit", self.__name__)
      else:
        runner = self._export(path, specs, in_tree, dict(static))
      self._runners[mem_key] = runner
      return runner

  def _export(self, path, specs, in_tree, static):
    """Traces the program once, stores it, and returns its runner (or False)."""
    out_trees = []

    def flat(*flat_leaves):
      named = jax.tree_util.tree_unflatten(in_tree, flat_leaves)
      out = self._fun(**named, **static)
      out_leaves, out_tree = jax.tree_util.tree_flatten(out)
      out_trees.append(out_tree)
      return out_leaves

    flat.__name__ = getattr(self._fun, "__name__", "stored")
    flat.__qualname__ = getattr(self._fun, "__qualname__", flat.__name__)
    try:
      exported = jax_export.export(jax.jit(flat, keep_unused=True))(*specs)
      blob = exported.serialize()
      tree_blob = pickle.dumps(out_trees[-1])
    except Exception:  # noqa: BLE001 (callbacks, unpicklable trees: plain jit)
      return False
    _count("traced")
    try:
      os.makedirs(os.path.dirname(path), exist_ok=True)
      durable.atomic_write(path, _FORMAT + len(tree_blob).to_bytes(8, "little")
                           + tree_blob + bytes(blob))
      _trim(os.path.dirname(path))
    except OSError:  # an unwritable cache: the program still runs
      pass
    return _Runner(path, exported, out_trees[-1])


def forget() -> None:
  """Drops the programs held in memory (the next call reads the folder again)."""
  for stored in list(_ALL):
    with stored._lock:  # pylint: disable=protected-access
      stored._runners.clear()  # pylint: disable=protected-access


mappings.on_relieve(forget)


def _outside_traces() -> bool:
  """True when no trace (a caller's jit, vmap, grad) is in progress."""
  clean = getattr(_jax_core, "trace_state_clean", None)
  return clean() if clean is not None else False


def _read(path: str) -> bytes | None:
  """The bytes of ``path``, or None when it cannot be read."""
  try:
    with open(path, "rb") as f:
      return f.read()
  except OSError:
    return None


def _remove(path: str) -> None:
  try:
    os.remove(path)
  except OSError:
    pass


def _load(path: str):
  """The runner stored at ``path``, or None when it is missing or unreadable."""
  data = _read(path)
  if data is None:
    return None
  try:
    if not data.startswith(_FORMAT):
      raise ValueError("not a stored program")
    start = len(_FORMAT)
    size = int.from_bytes(data[start:start + 8], "little")
    out_tree = pickle.loads(data[start + 8:start + 8 + size])
    exported = jax_export.deserialize(bytearray(data[start + 8 + size:]))
  except Exception:  # noqa: BLE001 (a damaged entry is traced again)
    _remove(path)
    return None
  _count("loaded")
  return _Runner(path, exported, out_tree)


class _Runner:
  """One stored program: its jitted call, and its compiled executable."""

  def __init__(self, path: str, exported, out_tree):
    self.path = path
    self.out_tree = out_tree
    self._exported = exported
    self._jitted = None
    self._executable = None
    self._lock = threading.Lock()

  def jitted(self):
    """`jax.jit` of the program (compiles through the compilation cache)."""
    if self._jitted is None:
      self._jitted = jax.jit(self._exported.call)
    return self._jitted

  def executable(self, specs):
    """The program compiled for inputs on the default device.

    Loaded from the ``.jaxexe`` file beside the program when it is there and
    was compiled on this machine's CPU; else compiled (through the
    compilation cache) and stored there unless that cache supplied it.
    """
    if self._executable is not None:
      return self._executable
    with self._lock:
      if self._executable is None:
        path = self.path[:-len(SUFFIX)] + EXE_SUFFIX
        compiled = _load_executable(path)
        if compiled is None:
          _watch.active, _watch.hit = True, False
          try:
            compiled = self.jitted().lower(*specs).compile()
          finally:
            _watch.active = False
          # An executable read back from the compilation cache serialises
          # without its code (it fails to run once loaded): only one compiled
          # here is kept.
          if not _watch.hit:
            _store_executable(path, compiled)
        self._executable = compiled
    return self._executable


_watch = threading.local()   # this thread's compile: did it hit the cache?


def _on_event(event: str, **_) -> None:
  if event == _CACHE_HIT and getattr(_watch, "active", False):
    _watch.hit = True


jax.monitoring.register_event_listener(_on_event)


def _machine_digest() -> bytes:
  return hashlib.sha256(_machine().encode()).digest()


def _load_executable(path: str):
  """The executable stored at ``path`` for this CPU, or None."""
  data = _read(path)
  head = _EXE_FORMAT + _machine_digest()
  if data is None or not data.startswith(head):
    return None                   # another machine's (or format's): compile
  try:
    blob, in_tree, out_tree = pickle.loads(data[len(head):])
    compiled = serialize_executable.deserialize_and_load(blob, in_tree, out_tree)
  except Exception:  # noqa: BLE001 (a damaged entry is compiled again)
    _remove(path)
    return None
  _count("executables")
  mappings.note_executable()
  return compiled


def _store_executable(path: str, compiled) -> None:
  """Writes ``compiled`` beside its program (skipped where not serialisable)."""
  try:
    blob, in_tree, out_tree = serialize_executable.serialize(compiled)
    data = pickle.dumps((blob, in_tree, out_tree))
  except Exception:  # noqa: BLE001 (a backend without serialisation)
    return
  try:
    durable.atomic_write(path, _EXE_FORMAT + _machine_digest() + data)
    _trim(os.path.dirname(path))
  except OSError:
    pass


def _trim(place: str) -> None:
  """Removes the oldest stored programs beyond `_MAX_BYTES`."""
  entries = []
  for name in os.listdir(place):
    if name.endswith((SUFFIX, EXE_SUFFIX)):
      path = os.path.join(place, name)
      try:
        st = os.stat(path)
      except OSError:
        continue
      entries.append((st.st_mtime, st.st_size, path))
  total = sum(size for _, size, _ in entries)
  for _, size, path in sorted(entries):
    if total <= _MAX_BYTES:
      break
    try:
      os.remove(path)
      total -= size
    except OSError:
      pass


def stored_jit(fun=None, *, static_argnames=()):
  """Like `jax.jit`, with the lowered program kept on disk across processes.

  Usable as ``@stored_jit`` or ``@functools.partial(stored_jit,
  static_argnames=...)``. Static arguments must have a stable ``repr`` (the
  planner's frozen dataclasses, ints, strings, tuples).
  """
  if fun is None:
    return functools.partial(stored_jit, static_argnames=static_argnames)
  if isinstance(static_argnames, str):
    static_argnames = (static_argnames,)
  return StoredFunction(fun, static_argnames)


__all__ = ["StoredFunction", "counts", "folder", "forget", "stored_jit"]
