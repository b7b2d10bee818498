"""Beyond one call, one device and one machine: shards, chunks, processes.

Three layers, each usable alone:

* Devices. `map_batch` runs a batched function over the batch axis of its
  arguments sharded across local devices: the rows are padded (copies of the
  last row) to a multiple of the device count, laid out with a
  `NamedSharding` over a one-axis `Mesh` (`BATCH_AXIS`), and each device runs
  the function on its own shard -- on its own host thread, because
  `plan_batch` and `simulate_batch` read small values back between their
  jitted stages (capacities, TSP buckets, re-planning checks) and that host
  logic runs per shard. The per-device results are padded to common trailing
  sizes with each field's padding value, assembled into one sharded array
  (`jax.make_array_from_single_device_arrays`) and the padding rows dropped.
  Every scenario's result is a function of its own inputs and key (the
  planner's and the mission's padding invariant), so a sharded call returns
  the same arrays, bit for bit, as one device.
  With `XLA_FLAGS=--xla_force_host_platform_device_count=N` a CPU shows N
  devices; on a machine with several accelerators they are the devices.

* Chunks. With `chunk_size` the batch goes through in chunks of that many
  rows (each padded to the same size, so it compiles once), every chunk's
  result is copied to the host before the next starts, and the working
  memory is that of one chunk. `stream` yields chunk results one by one and
  takes its scenarios from any iterable, so neither the inputs nor the
  outputs of the whole batch need to be held at once.

* Processes. `initialize` starts `jax.distributed` from flags, environment
  variables (`KCTSS_COORDINATOR`, `KCTSS_NUM_PROCESSES`, `KCTSS_PROCESS_ID`)
  or a cluster manager it detects (SLURM); `run_sweep` then lets every process
  run its share of a sweep's work items into its own part file and merges the
  parts into the results file, every row once, in work-item order.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import glob
import os
import sys
import threading
import time
from typing import Callable, Iterable, Iterator, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"

# Padding values of result fields whose trailing sizes differ between shards
# or chunks (the waypoint capacity and the route length follow the data);
# every other field pads with 0 / False.
PAD_VALUES = {"assignment": -1, "routes": -1}

ENV_COORDINATOR = "KCTSS_COORDINATOR"
ENV_NUM_PROCESSES = "KCTSS_NUM_PROCESSES"
ENV_PROCESS_ID = "KCTSS_PROCESS_ID"

_SHARD = threading.local()


def _fail(field: str, message: str):
  raise ValueError(f"{field}: {message}")


# ---------------------------------------------------------------- devices


def _current_shard_device():
  return getattr(_SHARD, "device", None)


def resolve_devices(devices=None) -> tuple:
  """The devices a batched call runs on.

  Args:
    devices: None (every local device; inside a shard, the shard's own), an
      int N (the first N local devices) or a sequence of local devices.

  Returns:
    A non-empty tuple of distinct local devices.

  Raises:
    ValueError: naming `devices` and the bad value.
  """
  inner = _current_shard_device()
  local = jax.local_devices()
  if devices is None:
    return (inner,) if inner is not None else tuple(local)
  if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
    if not 1 <= devices <= len(local):
      _fail("devices", f"expected 1 to {len(local)} local devices, got {devices}")
    return tuple(local[:int(devices)])
  try:
    devices = tuple(devices)
  except TypeError:
    _fail("devices", f"expected None, a count or a sequence of devices, got "
          f"{devices!r}")
  if not devices:
    _fail("devices", "is empty")
  for d in devices:
    if d not in local:
      _fail("devices", f"{d!r} is not a local device of this process "
            f"({len(local)} local devices)")
  if len(set(devices)) != len(devices):
    _fail("devices", f"lists a device twice: {list(devices)}")
  return devices


def batch_mesh(devices=None) -> Mesh:
  """A one-axis mesh (`BATCH_AXIS`) over `resolve_devices(devices)`."""
  return Mesh(np.array(resolve_devices(devices), dtype=object), (BATCH_AXIS,))


def _default_device():
  return jax.config.jax_default_device or jax.local_devices()[0]


def splits(batch_size: int, devices=None, chunk_size=None) -> bool:
  """Whether a call of `batch_size` rows goes through `map_batch`.

  False exactly where a plain call already does the work: one device, the
  default one (or, inside a shard, the shard's), and no chunk smaller than
  the batch.
  """
  if chunk_size is not None:
    check_chunk_size(chunk_size)
    if chunk_size < batch_size:
      return True
  devs = resolve_devices(devices)
  if len(devs) > 1:
    return True
  return devs[0] != (_current_shard_device() or _default_device())


def check_chunk_size(chunk_size) -> int:
  if (not isinstance(chunk_size, (int, np.integer)) or isinstance(chunk_size, bool)
      or chunk_size < 1):
    _fail("chunk_size", f"must be an integer >= 1 (or None), got {chunk_size!r}")
  return int(chunk_size)


def padded_size(num_rows: int, num_devices: int) -> int:
  """Smallest multiple of `num_devices` >= `num_rows`."""
  return -(-num_rows // num_devices) * num_devices


def batch_size_of(tree) -> int:
  """The leading size shared by every leaf of `tree`."""
  sizes = {np.shape(x)[0] for x in jax.tree_util.tree_leaves(tree)}
  if len(sizes) != 1:
    _fail("batch", f"leaves have different batch sizes {sorted(sizes)}")
  return sizes.pop()


def _is_key(x) -> bool:
  return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def take_rows(tree, start: int, stop: int, size: int | None = None):
  """Rows [start, stop) of every leaf, padded to `size` rows with the last.

  Args:
    tree: pytree of arrays (numpy, jax, PRNG keys) sharing the leading size.
    start: first row.
    stop: one past the last row (> start).
    size: rows of the result (>= stop - start); None: stop - start.

  Returns:
    The same pytree with `size` rows per leaf; rows past `stop - start`
    repeat row `stop - 1`.
  """
  n = stop - start
  size = n if size is None else size
  idx = np.minimum(np.arange(start, start + size), stop - 1)

  def one(x):
    if isinstance(x, jax.Array):
      return x[jnp.asarray(idx)] if size != n or start or stop != x.shape[0] else x
    return np.asarray(x)[idx]

  return jax.tree_util.tree_map(one, tree)


def _leaf_name(path) -> str:
  last = path[-1] if path else None
  for attr in ("name", "key"):
    if hasattr(last, attr):
      return str(getattr(last, attr))
  return ""


def _pad_to(x, shape, value):
  """Pads the trailing axes of `x` up to `shape[1:]` with `value`."""
  widths = [(0, 0)] + [(0, t - s) for s, t in zip(x.shape[1:], shape[1:])]
  if all(w == (0, 0) for w in widths):
    return x
  if isinstance(x, np.ndarray):
    return np.pad(x, widths, constant_values=value)
  return jnp.pad(x, widths, constant_values=value)


def _common_trailing(trees):
  """Per leaf, the largest trailing shape over `trees` (same structure)."""
  leaves = [jax.tree_util.tree_leaves(t) for t in trees]
  return [tuple(max(s) for s in zip(*(np.shape(l[i]) for l in leaves)))
          for i in range(len(leaves[0]))]


def pad_results(trees: Sequence, pad_values=None) -> list:
  """Pads results of shards or chunks to common trailing sizes.

  Args:
    trees: results with one pytree structure and the same rank per leaf.
    pad_values: padding value per field name (default `PAD_VALUES`; others 0).

  Returns:
    The trees with every leaf padded to the largest trailing shape.
  """
  pad_values = PAD_VALUES if pad_values is None else pad_values
  shapes = _common_trailing(trees)
  out = []
  for tree in trees:
    flat, treedef = jax.tree_util.tree_flatten_with_path(tree)
    out.append(jax.tree_util.tree_unflatten(treedef, [
        _pad_to(x, shape, pad_values.get(_leaf_name(path), 0))
        for (path, x), shape in zip(flat, shapes)]))
  return out


@contextlib.contextmanager
def _on_device(device):
  """Runs the body as one shard on `device` (nested calls stay on it)."""
  before = _current_shard_device()
  _SHARD.device = device
  try:
    with jax.default_device(device):
      yield
  finally:
    _SHARD.device = before


def _run_sharded(fn: Callable, args, devices: tuple, rows: int, pad_values):
  """One chunk: `rows` rows of `args` (already a multiple of the devices).

  Returns:
    fn's result over the chunk, its leaves sharded over the mesh's batch axis.
  """
  mesh = Mesh(np.array(devices, dtype=object), (BATCH_AXIS,))
  sharding = NamedSharding(mesh, PartitionSpec(BATCH_AXIS))
  per = rows // len(devices)
  # Lay the chunk out over the mesh, then hand each device its own shard.
  placed = jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), args)

  def shard_of(i):
    device = devices[i]
    def local(x):
      for s in x.addressable_shards:
        if s.device == device:
          return s.data
      raise AssertionError(f"no shard on {device}")
    return jax.tree_util.tree_map(local, placed)

  def run(i):
    with _on_device(devices[i]):
      out = fn(*shard_of(i))
      return jax.block_until_ready(out)

  if len(devices) == 1:
    results = [run(0)]
  else:
    with concurrent.futures.ThreadPoolExecutor(len(devices)) as pool:
      results = list(pool.map(run, range(len(devices))))
  results = [jax.tree_util.tree_map(lambda x, d=d: jax.device_put(x, d), r)
             for r, d in zip(results, devices)]
  results = pad_results(results, pad_values)
  flat = [jax.tree_util.tree_leaves(r) for r in results]
  treedef = jax.tree_util.tree_structure(results[0])
  leaves = []
  for i in range(len(flat[0])):
    parts = [f[i] for f in flat]
    shape = (per * len(devices),) + tuple(parts[0].shape[1:])
    leaves.append(jax.make_array_from_single_device_arrays(shape, sharding, parts))
  return jax.tree_util.tree_unflatten(treedef, leaves)


def stream_rows(fn: Callable, args, *, devices=None, chunk_size=None,
                pad_values=None) -> Iterator[tuple[int, int, object]]:
  """`fn` over chunks of the batch, each sharded over the devices.

  Args:
    fn: a batched function of the positional `args` (leading axis B on every
      array leaf) returning a pytree with leading axis B.
    args: tuple of its arguments (pytrees; None allowed).
    devices: see `resolve_devices`.
    chunk_size: rows per chunk (None: the whole batch at once).
    pad_values: see `pad_results`.

  Yields:
    (start, stop, result) per chunk in order, padding rows dropped; the
    result of a single whole-batch chunk stays sharded on the devices, the
    results of several chunks are numpy arrays.
  """
  b = batch_size_of(args)
  devs = resolve_devices(devices)
  chunk = b if chunk_size is None else min(check_chunk_size(chunk_size), b)
  rows = padded_size(chunk, len(devs))
  for start in range(0, b, chunk):
    stop = min(start + chunk, b)
    out = _run_sharded(fn, take_rows(args, start, stop, rows), devs, rows,
                       pad_values)
    n = stop - start
    if chunk < b:
      out = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)
    elif n != rows:
      out = jax.tree_util.tree_map(lambda x: x[:n], out)
    yield start, stop, out


def map_batch(fn: Callable, args, *, devices=None, chunk_size=None,
              pad_values=None):
  """`fn(*args)` over the batch axis, sharded over devices and chunked.

  Args:
    fn, args, devices, chunk_size, pad_values: see `stream_rows`.

  Returns:
    The result over the whole batch, padding rows dropped: sharded over the
    devices for one chunk (replicated on them where B is not a multiple of
    the device count, as XLA cannot shard an uneven axis); with several chunks the chunks' results padded to
    common trailing sizes and concatenated (jax arrays on the default device).
  """
  parts = [out for _, _, out in stream_rows(
      fn, args, devices=devices, chunk_size=chunk_size, pad_values=pad_values)]
  if len(parts) == 1:
    return parts[0]
  parts = pad_results(parts, pad_values)
  return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.concatenate(xs)),
                                *parts)


def stream(scenarios: Iterable, key, fn: Callable, *, num: int | None = None,
           chunk_size: int, devices=None) -> Iterator[tuple[int, int, object]]:
  """Batched results of scenarios taken from an iterable, chunk by chunk.

  Only one chunk of scenarios is stacked at a time, so a study of many
  thousands of scenarios (generated on the fly) runs in the memory of one
  chunk. Keys: one per scenario, the same as `plan_batch(stack(all), key)`
  would use.

  Args:
    scenarios: unbatched `Scenario`s.
    key: an array of N keys, or one key with `num` = N (split like
      `planner.batch_keys`).
    fn: fn(batch, keys) -> batched result, e.g. `planner.plan_batch` or
      `functools.partial(mission.simulate_batch, config=...)` bound so.
    num: number of scenarios (with a single key).
    chunk_size: scenarios per chunk (each chunk padded to it; one compile).
    devices: see `resolve_devices`.

  Yields:
    (start, stop, result) per chunk, padding rows dropped.
  """
  from kctss_jax import planner  # pylint: disable=g-import-not-at-top
  from kctss_jax.scenario import stack  # pylint: disable=g-import-not-at-top
  chunk_size = check_chunk_size(chunk_size)
  key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
  single = key.ndim == (0 if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else 1)
  if single:
    if num is None:
      _fail("num", "is needed with a single key (the number of scenarios)")
    keys = planner.batch_keys(key, num)
  else:
    keys = key
  start = 0
  pending = []
  it = iter(scenarios)
  while True:
    for s in it:
      pending.append(s)
      if len(pending) == chunk_size:
        break
    if not pending:
      return
    n = len(pending)
    if start + n > keys.shape[0]:
      _fail("key", f"{keys.shape[0]} keys for more scenarios than that")
    batch = stack(pending + [pending[-1]] * (chunk_size - n))
    ks = take_rows(keys, start, start + n, chunk_size)
    _, _, out = next(stream_rows(fn, (batch, ks), devices=devices))
    out = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)
    yield start, start + n, out
    start += n
    pending = []


# ---------------------------------------------------------------- processes


def _env_int(name: str):
  text = os.environ.get(name)
  if text in (None, ""):
    return None
  try:
    return int(text)
  except ValueError:
    _fail(name, f"expected an integer, got {text!r}")


def initialize(coordinator_address: str | None = None,
               num_processes: int | None = None,
               process_id: int | None = None, *,
               local_device_ids=None) -> tuple[int, int]:
  """Joins (or starts) a JAX multi-process job, if one is asked for.

  Each setting comes from its argument, else from `KCTSS_COORDINATOR`
  ("host:port" of process 0), `KCTSS_NUM_PROCESSES` and `KCTSS_PROCESS_ID`.
  With none of them set, a cluster manager that `jax.distributed` detects by
  itself (SLURM, Open MPI, Kubernetes ...) supplies them; with neither, or
  with one process, nothing is started (a single-process run).

  Args:
    coordinator_address: "host:port" of process 0's coordinator.
    num_processes: processes in the job (>= 1).
    process_id: this process, in [0, num_processes).
    local_device_ids: passed on to `jax.distributed.initialize`.

  Returns:
    (process_index, process_count).

  Raises:
    ValueError: naming the setting and the bad value.
  """
  if coordinator_address is None:
    coordinator_address = os.environ.get(ENV_COORDINATOR) or None
  if num_processes is None:
    num_processes = _env_int(ENV_NUM_PROCESSES)
  if process_id is None:
    process_id = _env_int(ENV_PROCESS_ID)
  if num_processes is not None and num_processes < 1:
    _fail("num_processes", f"must be >= 1, got {num_processes}")
  if process_id is not None and not (
      0 <= process_id < (num_processes or process_id + 1)):
    _fail("process_id", f"must be in [0, {num_processes}), got {process_id}")
  if coordinator_address is not None and (
      ":" not in coordinator_address or not coordinator_address.rsplit(":", 1)[1].isdigit()):
    _fail("coordinator_address", f"expected host:port, got {coordinator_address!r}")
  if jax.distributed.is_initialized():
    return jax.process_index(), jax.process_count()
  given = (coordinator_address, num_processes, process_id)
  if num_processes == 1:
    return 0, 1
  if all(v is None for v in given):
    if not _cluster_detected():
      return 0, 1
    jax.distributed.initialize(local_device_ids=local_device_ids)
  else:
    missing = [n for n, v in zip(("coordinator_address", "num_processes",
                                  "process_id"), given) if v is None]
    if missing:
      _fail(missing[0], "is needed for a multi-process run (set it, or "
            f"{ENV_COORDINATOR}, {ENV_NUM_PROCESSES} and {ENV_PROCESS_ID})")
    jax.distributed.initialize(coordinator_address, num_processes, process_id,
                               local_device_ids=local_device_ids)
  return jax.process_index(), jax.process_count()


def _cluster_detected() -> bool:
  """A cluster manager that `jax.distributed.initialize()` reads by itself."""
  slurm = "SLURM_JOB_ID" in os.environ and int(os.environ.get("SLURM_NTASKS", "1")) > 1
  mpi = int(os.environ.get("OMPI_COMM_WORLD_SIZE", "1")) > 1
  return slurm or mpi


def barrier(name: str) -> None:
  """Waits until every process of the job reaches `name` (no-op alone)."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils  # pylint: disable=g-import-not-at-top
    multihost_utils.sync_global_devices(name)


def share(items: Sequence, batch: int, process_index: int,
          process_count: int) -> list:
  """This process's share of a sweep's work items.

  The items go in the sweep's batches (consecutive items of one setting, at
  most `batch` at a time); batch j goes to process j mod `process_count`.
  Every process computes the same split from the same list, and the shares
  are disjoint and cover the list.

  Args:
    items: work items in their fixed order.
    batch: items per batch (`SweepSpec.batch`).
    process_index: this process.
    process_count: processes in the job.

  Returns:
    The items of this process, in list order.
  """
  from kctss_jax import sweep  # pylint: disable=g-import-not-at-top
  if not 0 <= process_index < process_count:
    _fail("process_index", f"must be in [0, {process_count}), got {process_index}")
  out = []
  for j, group in enumerate(sweep._batches(list(items), batch)):  # pylint: disable=protected-access
    if j % process_count == process_index:
      out.extend(group)
  return out


def part_path(path: str, process_index: int, process_count: int) -> str:
  """The part file of one process: `<path>.part-<i>-of-<n><ext>`."""
  root, ext = os.path.splitext(os.fspath(path))
  return f"{root}.part-{process_index}-of-{process_count}{ext}"


def _part_files(path: str) -> list[str]:
  root, ext = os.path.splitext(os.fspath(path))
  return sorted(glob.glob(glob.escape(root) + ".part-*-of-*" + glob.escape(ext)))


def merge_parts(spec, path: str) -> int:
  """Merges the part files of `path` into it; every row once.

  The rows of the results file and of every part file (of any process
  count) are combined, each work item kept once (rows are pure functions of
  their item, so copies agree), ordered as `work_items(spec)` with rows of
  other items after them, and written to a temporary file renamed over
  `path`; then the part files are removed.

  Args:
    spec: the sweep.
    path: the results file.

  Returns:
    The number of rows in the merged file.
  """
  from kctss_jax import sweep  # pylint: disable=g-import-not-at-top
  path = os.fspath(path)
  fmt = sweep.file_format(path)
  columns = spec.columns
  parts = _part_files(path)
  merged: dict[tuple, dict] = {}
  for source in [path] + parts:
    rows, _ = sweep.read_results(source, columns)
    for row in rows:
      merged.setdefault(sweep.row_key(row), row)
  order = {sweep.item_key(it): i for i, it in enumerate(sweep.work_items(spec))}
  keys = sorted(merged, key=lambda k: (order.get(k, len(order)),))
  data = b""
  if fmt == "csv":
    data = sweep.encode_rows([dict(zip(columns, columns))], columns, "csv")
  data += sweep.encode_rows([merged[k] for k in keys], columns, fmt)
  tmp = f"{path}.merge-{os.getpid()}.tmp"
  with open(tmp, "wb") as f:
    f.write(data)
    f.flush()
    os.fsync(f.fileno())
  os.replace(tmp, path)
  for p in parts:
    os.remove(p)
  sweep._fsync_dir(path)  # pylint: disable=protected-access
  return len(keys)


def run_sweep(spec, path: str, *, progress=sys.stderr, devices=None,
              process_index: int | None = None,
              process_count: int | None = None) -> dict:
  """Runs (or resumes) a sweep as one of the processes of a JAX job.

  Process 0 prepares the results file (header, torn line, options check);
  every process then reads the rows already there, takes its share of the
  remaining items (`share`) and runs it into its own part file
  (`part_path`, itself resumable), and after a barrier process 0 merges the
  parts into the results file (`merge_parts`). The file must be on a
  filesystem every process sees. Alone (one process) this is
  `sweep.run_sweep` on the file itself.

  Args:
    spec: the sweep.
    path: the results file, `.csv` or `.jsonl`.
    progress: stream for this process's progress bar (None: none).
    devices: local devices each batch is sharded over (`resolve_devices`).
    process_index: this process (default `jax.process_index()`).
    process_count: processes (default `jax.process_count()`).

  Returns:
    Dict: total (items of the sweep), skipped (done before), ran (by this
    process), batches (of this process), seconds, process_index,
    process_count, part (this process's part file, or None), rows (in the
    merged file; process 0 only, else None).
  """
  from kctss_jax import sweep  # pylint: disable=g-import-not-at-top
  path = os.fspath(path)
  pid = jax.process_index() if process_index is None else process_index
  count = jax.process_count() if process_count is None else process_count
  if count == 1:
    stats = sweep.run_sweep(spec, path, progress=progress, devices=devices)
    rows, _ = sweep.read_results(path, spec.columns)
    return dict(stats, process_index=0, process_count=1, part=None,
                rows=len(rows))
  t0 = time.perf_counter()
  # Every process checks the file first (read only), so a file of another
  # sweep stops them all, not process 0 alone.
  rows, _ = sweep.read_results(path, spec.columns)
  for i, row in enumerate(rows, 1):
    if sweep._text(row["options"]) != spec.options():  # pylint: disable=protected-access
      _fail("out", f"{path}: row {i} was made with options {row['options']!r}, "
            f"this sweep has {spec.options()!r}; use another file")
  if pid == 0:
    sweep.prepare_results(path, spec)
  barrier("kctss-sweep-prepared")
  rows, _ = sweep.read_results(path, spec.columns)
  done = {sweep.row_key(r) for r in rows}
  items = sweep.work_items(spec)
  todo = [it for it in items if sweep.item_key(it) not in done]
  mine = share(todo, spec.batch, pid, count)
  part = part_path(path, pid, count)
  stats = sweep.run_sweep(spec, part, progress=progress, items=mine,
                          devices=devices)
  barrier("kctss-sweep-parts-written")
  merged = merge_parts(spec, path) if pid == 0 else None
  barrier("kctss-sweep-merged")
  return dict(total=len(items), skipped=len(items) - len(todo),
              ran=stats["ran"], batches=stats["batches"],
              seconds=time.perf_counter() - t0, process_index=pid,
              process_count=count, part=part, rows=merged)
