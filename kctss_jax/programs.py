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

Reading those executables is most of what a warm process's first call
still pays. `expect` marks a block (the planner marks each `plan_batch`
call, tagged by its settings and input shapes): the programs the block used
are listed under its tag (a ``.jaxlist`` file), and the next block with
that tag, in this process or another, has background threads read them
and their executables while it runs (XLA reads an executable with the GIL
released, so the block's own thread goes on meanwhile).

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

import atexit
import collections
import contextlib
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
from kctss_jax import switches

FOLDER = "programs"
SUFFIX = ".jaxprog"
EXE_SUFFIX = ".jaxexe"
LIST_SUFFIX = ".jaxlist"
_FORMAT = b"kctss-program-1\n"
_EXE_FORMAT = b"kctss-executable-1\n"
_LIST_FORMAT = "kctss-programs-1"
_CACHE_HIT = "/jax/compilation_cache/cache_hits"   # JAX's monitoring event
# The folder is trimmed (oldest first) beyond this size.
_MAX_BYTES = 1 * 2**30
# JAX settings that change what a Python function traces to.
_TRACE_FLAGS = ("jax_enable_x64", "jax_default_prng_impl",
                "jax_threefry_partitionable", "jax_default_matmul_precision",
                "jax_numpy_rank_promotion", "jax_numpy_dtype_promotion")
_LOG = logging.getLogger(__name__)
_ALL = weakref.WeakSet()  # every StoredFunction, for `forget`
_counts = {"traced": 0, "loaded": 0, "executables": 0, "read_ahead": 0}
_counts_lock = threading.Lock()


def folder() -> str | None:
  """The programs folder, or None while it or the compilation cache is off."""
  if not switches.switched_on("KCTSS_PROGRAMS"):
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
  """The CPU an executable was compiled for (model and instruction sets)
  and the XLA flags it was compiled with."""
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
                   devices[0].platform, devices[0].device_kind,
                   os.environ.get("XLA_FLAGS", "")])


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
  """Programs traced (and stored), programs loaded from disk, compiled
  executables loaded from disk, and how many of those programs background
  threads had read ahead (`expect`), so far."""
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
    if _recorders:
      _note(runner.path)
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
      runner = _PREFETCH.take(path)
      if runner is None:
        runner = _load(path)
      if runner is not None:
        _LOG.debug("Loaded stored program %s for jit", self.__name__)
      else:
        runner = self._export(path, specs, in_tree, dict(static))
      self._runners[mem_key] = runner
      if runner is not False:
        _held.add(runner.path)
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
  _PREFETCH.drop()
  _held.clear()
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


def _load(path: str, count: bool = True):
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
  if count:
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


def _load_executable(path: str, count: bool = True):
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
  if count:
    _count("executables")
  mappings.note_executable()   # read ahead or not, it holds mappings now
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
    if name.endswith((SUFFIX, EXE_SUFFIX, LIST_SUFFIX)):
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


class _Prefetcher:
  """Stored programs and their executables read in background threads.

  Reading an executable is most of the cost of a warm process's first call
  (tens to hundreds of milliseconds each); XLA reads it with the GIL
  released, so threads that read the next programs while the caller's
  thread dispatches and waits for the device hide much of it. `take`
  hands a program over to the first call that needs it: one already read,
  one still queued (the caller reads it itself, now), or one being read
  (the caller waits for it).
  """

  def __init__(self):
    self._lock = threading.Lock()
    self._queue = collections.deque()   # program paths not started
    self._busy = {}                     # path -> Event, being read
    self._ready = {}                    # path -> (runner, executable read)
    self._threads = []
    self._running = 0                   # threads not yet past their last read
    self._stop = False
    self._generation = 0                # `drop` discards reads under way

  def start(self, paths) -> None:
    """Queues the programs at ``paths`` not held or queued already."""
    with self._lock:
      if self._stop:
        return
      for path in paths:
        if (path in _held or path in self._busy or path in self._ready
            or path in self._queue):
          continue
        self._queue.append(path)
      while self._running < min(_READERS, len(self._queue)):
        self._running += 1
        thread = threading.Thread(target=self._work, daemon=True,
                                  name="kctss-programs")
        try:
          thread.start()
        except RuntimeError:  # no more threads: the callers read them
          self._running -= 1
          break
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]

  def _work(self) -> None:
    while True:
      with self._lock:
        if not self._queue or self._stop:
          self._running -= 1
          return
        path = self._queue.popleft()
        done = self._busy[path] = threading.Event()
        generation = self._generation
      result = None
      try:
        runner = _load(path, count=False)
        if runner is not None:
          exe = _load_executable(runner.path[:-len(SUFFIX)] + EXE_SUFFIX,
                                 count=False)
          runner._executable = exe  # pylint: disable=protected-access
          result = (runner, exe is not None)
      finally:
        with self._lock:
          del self._busy[path]
          if result is not None and generation == self._generation:
            self._ready[path] = result
        done.set()

  def take(self, path: str):
    """The runner read for ``path`` (counted as loaded), or None."""
    with self._lock:
      if path in self._queue:
        self._queue.remove(path)
        return None
      done = self._busy.get(path)
    if done is not None:
      done.wait()
    with self._lock:
      result = self._ready.pop(path, None)
    if result is None:
      return None
    runner, has_executable = result
    _count("read_ahead")
    _count("loaded")
    if has_executable:
      _count("executables")
    return runner

  def drop(self) -> None:
    """Forgets the queue and the programs read but not taken."""
    with self._lock:
      self._queue.clear()
      self._ready.clear()
      self._generation += 1

  def close(self) -> None:
    """Stops the threads after their current reads (at exit)."""
    with self._lock:
      self._stop = True
      self._queue.clear()
      threads = list(self._threads)
    for thread in threads:
      thread.join()


# Threads reading ahead: two keep the next large executable coming while a
# smaller one is read.
_READERS = 2
_PREFETCH = _Prefetcher()
atexit.register(_PREFETCH.close)
_held = set()       # paths of the programs some StoredFunction holds
_recorders = []     # the program paths used in each open `expect` block
_recorders_lock = threading.Lock()


def _note(path: str) -> None:
  """Adds ``path`` to every open `expect` block's programs (in first-use order)."""
  with _recorders_lock:
    for used in _recorders:
      if path not in used:
        used[path] = None


def _list_path(place: str, tag: str) -> str:
  text = "\n".join([_LIST_FORMAT, _sources_digest(), _environment(), tag])
  return os.path.join(place, hashlib.sha256(text.encode()).hexdigest()
                      + LIST_SUFFIX)


def _read_list(path: str) -> list[str]:
  """The program file names listed at ``path`` (none when unreadable)."""
  data = _read(path)
  if data is None:
    return []
  lines = data.decode("ascii", errors="replace").splitlines()
  if not lines or lines[0] != _LIST_FORMAT:
    return []
  return [n for n in lines[1:] if n.endswith(SUFFIX) and os.sep not in n]


@contextlib.contextmanager
def expect(tag: str):
  """Reads ahead the programs that a block tagged ``tag`` used last time.

  The block's stored programs (those of every thread, in the order of their
  first use) are listed on disk under ``tag`` when it ends without an
  error; the next block with the same tag (in this process or another) has
  background threads read those programs and their executables while it
  runs, each handed over when its first call comes (`_Prefetcher`). A
  program the block no longer uses is read for nothing; one it now uses
  and the list lacks is read when called, as without the list. Results are
  the same either way.

  Args:
    tag: what the block's programs follow from, e.g. a call's settings and
      input shapes (any text; hashed with the package's sources).
  """
  place = folder()
  if place is None:
    yield
    return
  path = _list_path(place, tag)
  known = _read_list(path)
  if known:
    _PREFETCH.start([os.path.join(place, name) for name in known])
  used = {}
  with _recorders_lock:
    _recorders.append(used)
  ok = False
  try:
    yield
    ok = True
  finally:
    with _recorders_lock:
      del _recorders[next(i for i, r in enumerate(_recorders) if r is used)]
      last = not _recorders
    if last:
      _PREFETCH.drop()
    names = [os.path.basename(p) for p in used]
    if ok and names and names != known:
      try:
        durable.atomic_write(path, "\n".join([_LIST_FORMAT, *names, ""]).encode())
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


__all__ = ["StoredFunction", "counts", "expect", "folder", "forget", "stored_jit"]
