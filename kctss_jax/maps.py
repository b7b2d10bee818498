"""Real maps in: MovingAI `.map` grids, ROS map_server maps, survey polygons.

Every loader returns a `GridMap`: a boolean grid of cells robots may enter
plus the cell size and the pose of the grid in the map's own frame, so that a
plan computed on the grid can be handed back in that frame.

Grid and frames. The planner works in a local frame in which cell (r, c) has
its centre at ((c + 0.5) * cell_size, (r + 0.5) * cell_size): row index grows
with local y. A `GridMap` places that local frame in the map's world frame by
`origin` = (x, y, yaw): world = (x, y) + R(yaw) @ local. Per format:

* MovingAI: row 0 is the first map line after the header; origin (0, 0, 0).
* ROS map_server: the image's bottom row is grid row 0, and `origin` is the
  YAML's origin (the pose of the lower-left pixel), exactly as map_server
  places the map; so world coordinates are those of the robot's map frame.
* Polygons: row 0 holds the lowest y; origin is the lower-left corner of the
  polygon's bounding box (or the given origin). Latitude/longitude polygons
  are first projected on the local tangent plane (east, north in metres) at
  `geo_origin`.

Only numpy is used. The map_server YAML is a flat list of `key: value` lines,
so a small reader here (`read_flat_yaml`) replaces a YAML library, which the
package does not depend on at run time (jax, numpy, optax and chex only). The
PGM reader is also written here: P2 and P5 are a few lines of header and one
array, and a library (Pillow, imageio) would add a dependency for that alone.

Every bad input raises `ValueError` naming the file and the problem.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import tempfile
from typing import Sequence

import numpy as np

MOVINGAI_FREE = ".GS"
MOVINGAI_BLOCKED = "@OTW"

_WGS84_A = 6378137.0
_WGS84_F = 1.0 / 298.257223563


@dataclasses.dataclass
class GridMap:
  """A grid of traversable cells placed in a world frame.

  Attributes:
    free: (H, W) bool, True where robots may go (and the target may be).
    cell_size: metres per cell, > 0.
    origin: (x, y, yaw) pose of the grid's outer corner at row 0, col 0 in
      the world frame; yaw in radians.
    unknown: (H, W) bool, cells of unknown occupancy (ROS maps); all False
      for other formats. Whether they count as free is decided at load time.
    frame_id: name of the world frame (ROS `header.frame_id`).
    source: the file (or description) the map came from, for messages.
    geo_origin: (lat, lon) in degrees of the tangent point when the world
      frame is a local east/north plane of a latitude/longitude polygon.
  """
  free: np.ndarray
  cell_size: float
  origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
  unknown: np.ndarray | None = None
  frame_id: str = "map"
  source: str = ""
  geo_origin: tuple[float, float] | None = None

  def __post_init__(self):
    self.free = np.asarray(self.free, bool)
    if self.unknown is None:
      self.unknown = np.zeros_like(self.free)
    self.cell_size = float(self.cell_size)
    self.origin = tuple(float(v) for v in self.origin)

  @property
  def shape(self) -> tuple[int, int]:
    return self.free.shape

  def _rotation(self) -> np.ndarray:
    c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
    return np.array([[c, -s], [s, c]])

  def to_world(self, local_xy) -> np.ndarray:
    """Local planner coordinates (metres, (..., 2)) to the map's world frame."""
    local_xy = np.asarray(local_xy, np.float64)
    return local_xy @ self._rotation().T + np.array(self.origin[:2])

  def to_local(self, world_xy) -> np.ndarray:
    """World coordinates ((..., 2)) to local planner coordinates in metres."""
    world_xy = np.asarray(world_xy, np.float64)
    return (world_xy - np.array(self.origin[:2])) @ self._rotation()

  def world_yaw(self, local_yaw):
    """A heading in the local frame as a heading in the world frame."""
    return np.asarray(local_yaw) + self.origin[2]


def _fail(source, message):
  raise ValueError(f"{source}: {message}")


# ---------------------------------------------------------------- MovingAI


def load_movingai(path, *, cell_size: float = 1.0) -> GridMap:
  """Reads a MovingAI `.map` grid.

  The header is four lines, `type <name>`, `height <H>`, `width <W>` and
  `map`; then H lines of W characters. `.` `G` `S` are free, `@` `O` `T` `W`
  blocked.

  Args:
    path: the `.map` file.
    cell_size: metres per cell, > 0.

  Returns:
    A `GridMap` with row 0 the first map line and origin (0, 0, 0).

  Raises:
    ValueError: naming the file and the problem (header, truncation, row
      length, an unknown character with its line and column).
  """
  path = os.fspath(path)
  if not (isinstance(cell_size, (int, float)) and math.isfinite(cell_size)
          and cell_size > 0):
    _fail(path, f"cell_size must be a finite number > 0, got {cell_size!r}")
  try:
    with open(path, "rb") as f:
      raw = f.read()
  except OSError as e:
    _fail(path, f"cannot read the file ({e.strerror})")
  try:
    text = raw.decode("ascii")
  except UnicodeDecodeError as e:
    _fail(path, f"not an ASCII MovingAI map (byte {e.start} is not ASCII)")
  lines = text.split("\n")
  lines = [line[:-1] if line.endswith("\r") else line for line in lines]
  header, sizes, i = {}, {}, 0
  while True:
    if i >= len(lines) or (i == len(lines) - 1 and not lines[i]):
      _fail(path, "truncated header: no `map` line")
    words = lines[i].split()
    i += 1
    if not words:
      _fail(path, f"line {i}: empty line in the header")
    key = words[0].lower()
    if key == "map" and len(words) == 1:
      break
    if key not in ("type", "height", "width") or len(words) != 2:
      _fail(path, f"line {i}: expected `type NAME`, `height H`, `width W` or "
            f"`map`, got {lines[i - 1]!r}")
    if key in header:
      _fail(path, f"line {i}: `{key}` given twice")
    header[key] = words[1]
    if key in ("height", "width"):
      if not words[1].isdigit() or int(words[1]) < 1:
        _fail(path, f"line {i}: {key} must be a positive integer, got "
              f"{words[1]!r}")
      sizes[key] = int(words[1])
  for key in ("type", "height", "width"):
    if key not in header:
      _fail(path, f"header has no `{key}` line")
  height, width = sizes["height"], sizes["width"]
  # A final newline leaves one empty string at the end of `lines`.
  body = lines[i:i + height]
  present = len(body) - (1 if body and not body[-1] and
                         i + len(body) == len(lines) else 0)
  if present < height:
    _fail(path, f"truncated: the header says height {height} but only "
          f"{present} map lines follow")
  rest = [line for line in lines[i + height:] if line.strip()]
  if rest:
    _fail(path, f"line {i + height + 1}: more map lines than the header's "
          f"height {height}")
  lut = np.full(256, 2, np.uint8)  # 0 free, 1 blocked, 2 unknown character
  lut[np.frombuffer(MOVINGAI_FREE.encode(), np.uint8)] = 0
  lut[np.frombuffer(MOVINGAI_BLOCKED.encode(), np.uint8)] = 1
  free = np.zeros((height, width), bool)
  for r, line in enumerate(body):
    line_no = i + r + 1
    if len(line) != width:
      _fail(path, f"line {line_no}: expected {width} characters (the header's "
            f"width), got {len(line)}")
    codes = lut[np.frombuffer(line.encode(), np.uint8)]
    bad = np.flatnonzero(codes == 2)
    if bad.size:
      col = int(bad[0])
      _fail(path, f"line {line_no}, column {col + 1}: unknown character "
            f"{line[col]!r} (free: {MOVINGAI_FREE!r}, blocked: "
            f"{MOVINGAI_BLOCKED!r})")
    free[r] = codes == 0
  return GridMap(free=free, cell_size=float(cell_size), source=path)


def save_movingai(path, grid_map: GridMap) -> None:
  """Writes a grid as a MovingAI `.map` (free `.`, blocked `@`), atomically."""
  free = np.asarray(grid_map.free, bool)
  lines = ["type octile", f"height {free.shape[0]}", f"width {free.shape[1]}",
           "map"] + ["".join(np.where(row, ".", "@")) for row in free]
  atomic_write(path, ("\n".join(lines) + "\n").encode())


# ---------------------------------------------------------------- flat YAML


def _yaml_scalar(text: str, source: str, line_no: int):
  text = text.strip()
  if not text:
    return None
  if text[0] in "\"'":
    if len(text) < 2 or text[-1] != text[0]:
      _fail(source, f"line {line_no}: unterminated quoted string {text!r}")
    return text[1:-1]
  if text.startswith("["):
    if not text.endswith("]"):
      _fail(source, f"line {line_no}: unterminated list {text!r}")
    inner = text[1:-1].strip()
    return [] if not inner else [_yaml_scalar(t, source, line_no)
                                 for t in inner.split(",")]
  low = text.lower()
  if low in ("true", "yes", "on"):
    return True
  if low in ("false", "no", "off"):
    return False
  if low in ("null", "~"):
    return None
  try:
    return int(text)
  except ValueError:
    pass
  try:
    return float(text)
  except ValueError:
    return text


def read_flat_yaml(path) -> dict:
  """Reads a flat `key: value` YAML file such as a ROS map_server map.

  Supported: comments, quoted and plain strings, numbers, booleans, flow lists
  (`[a, b, c]`) and block lists (`- item` lines under a `key:` line). Nested
  mappings are not (map_server files have none).

  Args:
    path: the YAML file.

  Returns:
    Dict of the keys and their parsed values.

  Raises:
    ValueError: naming the file and the line of a malformed entry.
  """
  path = os.fspath(path)
  try:
    with open(path, encoding="utf-8") as f:
      lines = f.read().splitlines()
  except OSError as e:
    _fail(path, f"cannot read the file ({e.strerror})")
  except UnicodeDecodeError:
    _fail(path, "not a UTF-8 text file")
  out, last_key = {}, None
  for n, line in enumerate(lines, 1):
    stripped = re.sub(r"(^|\s)#.*$", "", line).rstrip()
    if not stripped.strip() or stripped.strip() in ("---", "..."):
      continue
    if stripped.lstrip().startswith("- "):
      if last_key is None or not isinstance(out[last_key], list):
        _fail(path, f"line {n}: list item without a `key:` line above")
      out[last_key].append(_yaml_scalar(stripped.lstrip()[2:], path, n))
      continue
    if stripped[0].isspace():
      _fail(path, f"line {n}: nested mappings are not supported: {line!r}")
    key, sep, value = stripped.partition(":")
    if not sep or not key.strip():
      _fail(path, f"line {n}: expected `key: value`, got {line!r}")
    key = key.strip()
    if key in out:
      _fail(path, f"line {n}: key `{key}` given twice")
    parsed = _yaml_scalar(value, path, n)
    out[key] = [] if parsed is None and not value.strip() else parsed
    last_key = key
  return out


# ---------------------------------------------------------------- PGM


def read_pgm(path) -> tuple[np.ndarray, int]:
  """Reads a PGM image, ASCII (P2) or binary (P5), 8 or 16 bit.

  Args:
    path: the `.pgm` file.

  Returns:
    (image, maxval): image (H, W) uint16 with row 0 the top row of the
    picture, and the header's maximum grey value.

  Raises:
    ValueError: naming the file and the problem (magic number, header,
      truncated or surplus pixel data).
  """
  path = os.fspath(path)
  try:
    with open(path, "rb") as f:
      data = f.read()
  except OSError as e:
    _fail(path, f"cannot read the image ({e.strerror})")
  magic = data[:2]
  if magic not in (b"P2", b"P5"):
    _fail(path, f"not a PGM image: magic number {magic!r}, expected b'P2' or "
          "b'P5' (convert other formats to PGM)")
  # Header: magic, width, height, maxval, separated by whitespace/comments.
  fields, pos = [], 2
  while len(fields) < 3:
    while pos < len(data) and (data[pos:pos + 1].isspace() or data[pos] == ord("#")):
      if data[pos] == ord("#"):
        end = data.find(b"\n", pos)
        pos = len(data) if end < 0 else end + 1
      else:
        pos += 1
    start = pos
    while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos] != ord("#"):
      pos += 1
    if start == pos:
      _fail(path, f"truncated PGM header: {len(fields)} of 3 numbers "
            "(width, height, maxval)")
    token = data[start:pos]
    if not token.isdigit():
      _fail(path, f"bad PGM header value {token!r}: expected a positive integer")
    fields.append(int(token))
  width, height, maxval = fields
  if width < 1 or height < 1:
    _fail(path, f"PGM size must be positive, got {width} x {height}")
  if not 1 <= maxval <= 65535:
    _fail(path, f"PGM maxval must be in 1..65535, got {maxval}")
  if pos >= len(data):
    _fail(path, "truncated: no pixel data after the PGM header")
  n = width * height
  if magic == b"P5":
    pos += 1  # exactly one whitespace byte ends the header
    depth = 1 if maxval < 256 else 2
    body = data[pos:]
    if len(body) != n * depth:
      what = "truncated" if len(body) < n * depth else "surplus data"
      _fail(path, f"{what}: a {width} x {height} image with maxval {maxval} "
            f"needs {n * depth} bytes of pixels, got {len(body)}")
    dtype = np.uint8 if depth == 1 else np.dtype(">u2")
    image = np.frombuffer(body, dtype).astype(np.uint16)
  else:
    text = re.sub(rb"#[^\n]*", b" ", data[pos:])
    tokens = text.split()
    if len(tokens) != n:
      what = "truncated" if len(tokens) < n else "surplus data"
      _fail(path, f"{what}: a {width} x {height} image needs {n} pixel values, "
            f"got {len(tokens)}")
    try:
      image = np.array([int(t) for t in tokens], np.int64)
    except ValueError:
      _fail(path, "P2 pixel values must be integers")
    image = image.astype(np.int64)
  if image.max() > maxval:
    _fail(path, f"pixel value {int(image.max())} exceeds maxval {maxval}")
  return image.reshape(height, width).astype(np.uint16), maxval


def write_pgm(path, image, maxval: int | None = None, *, binary: bool = True):
  """Writes an (H, W) integer image as PGM (P5 or P2), atomically.

  Args:
    path: output file.
    image: (H, W) integers in [0, maxval], row 0 the picture's top row.
    maxval: header maxval (default 255, or 65535 when a value exceeds 255).
    binary: P5 when True, P2 (ASCII) otherwise.
  """
  image = np.asarray(image)
  if maxval is None:
    maxval = 255 if image.max() <= 255 else 65535
  height, width = image.shape
  header = f"{'P5' if binary else 'P2'}\n{width} {height}\n{maxval}\n".encode()
  if binary:
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    body = image.astype(dtype).tobytes()
  else:
    body = ("\n".join(" ".join(str(int(v)) for v in row) for row in image)
            + "\n").encode()
  atomic_write(path, header + body)


# ---------------------------------------------------------------- ROS maps


def _number(meta, key, source, *, low=None, high=None, strict_low=False):
  value = meta.get(key)
  if isinstance(value, bool) or not isinstance(value, (int, float)) or \
      not math.isfinite(value):
    _fail(source, f"`{key}` must be a finite number, got {value!r}")
  if low is not None and (value < low or (strict_low and value <= low)):
    _fail(source, f"`{key}` must be {'>' if strict_low else '>='} {low}, got {value!r}")
  if high is not None and value > high:
    _fail(source, f"`{key}` must be <= {high}, got {value!r}")
  return float(value)


def load_ros_map(yaml_path, *, unknown: str = "blocked") -> GridMap:
  """Reads a ROS map_server map: the YAML description and its PGM image.

  YAML keys: `image` (path, relative to the YAML's folder), `resolution`
  (metres per pixel, > 0), `origin` ([x, y, yaw] of the lower-left pixel),
  `negate` (0/1), `occupied_thresh`, `free_thresh`, optional `mode`
  (`trinary` default, `scale` or `raw`).

  A pixel's occupancy is p = (maxval - v) / maxval, or v / maxval with
  `negate`; as map_server does, p > occupied_thresh is blocked and
  p < free_thresh free; anything between is unknown (`trinary` and `scale`
  alike: for travel a graded value is neither free nor blocked). In `raw`
  mode the value is the occupancy in percent (map_server's raw numbers),
  `negate` does not apply, values above 100 are unknown and the thresholds
  classify v / 100.

  Args:
    yaml_path: the map's YAML file.
    unknown: "blocked" (default) treats unknown cells as blocked for travel
      and for the target; "free" treats them as free.

  Returns:
    A `GridMap` whose grid row 0 is the image's bottom row, with the map's
    resolution and origin, and the unknown cells marked.

  Raises:
    ValueError: naming the file and the key or problem.
  """
  yaml_path = os.fspath(yaml_path)
  if unknown not in ("blocked", "free"):
    _fail(yaml_path, f"unknown must be 'blocked' or 'free', got {unknown!r}")
  meta = read_flat_yaml(yaml_path)
  for key in ("image", "resolution", "origin", "negate", "occupied_thresh",
              "free_thresh"):
    if key not in meta:
      _fail(yaml_path, f"missing key `{key}`")
  image_name = meta["image"]
  if not isinstance(image_name, str) or not image_name:
    _fail(yaml_path, f"`image` must be a file name, got {image_name!r}")
  resolution = _number(meta, "resolution", yaml_path, low=0, strict_low=True)
  origin = meta["origin"]
  if (not isinstance(origin, list) or len(origin) not in (2, 3) or
      any(isinstance(v, bool) or not isinstance(v, (int, float)) or
          not math.isfinite(v) for v in origin)):
    _fail(yaml_path, f"`origin` must be [x, y, yaw] numbers, got {origin!r}")
  origin = [float(v) for v in origin] + [0.0] * (3 - len(origin))
  negate = meta["negate"]
  if negate not in (0, 1, True, False):
    _fail(yaml_path, f"`negate` must be 0 or 1, got {negate!r}")
  occ_t = _number(meta, "occupied_thresh", yaml_path, low=0, high=1)
  free_t = _number(meta, "free_thresh", yaml_path, low=0, high=1)
  if not free_t < occ_t:
    _fail(yaml_path, f"`free_thresh` ({free_t}) must be below `occupied_thresh` "
          f"({occ_t})")
  mode = meta.get("mode", "trinary")
  if mode not in ("trinary", "scale", "raw"):
    _fail(yaml_path, f"`mode` must be trinary, scale or raw, got {mode!r}")
  image_path = os.path.join(os.path.dirname(os.path.abspath(yaml_path)),
                            image_name)
  if not os.path.exists(image_path):
    _fail(yaml_path, f"`image` file {image_name!r} not found (looked at "
          f"{image_path})")
  image, maxval = read_pgm(image_path)
  image = image[::-1].astype(np.float64)  # bottom row first: grid row 0
  if mode == "raw":
    occ = image / 100.0
    unknown_cells = image > 100
  else:
    occ = image / maxval if negate else (maxval - image) / maxval
    unknown_cells = np.zeros(image.shape, bool)
  blocked = (occ > occ_t) & ~unknown_cells
  free = (occ < free_t) & ~unknown_cells
  unknown_cells = ~blocked & ~free
  if unknown == "free":
    free = free | unknown_cells
  return GridMap(free=free, cell_size=resolution, origin=tuple(origin),
                 unknown=unknown_cells, source=yaml_path)


def save_ros_map(yaml_path, grid_map: GridMap, *, image_name: str | None = None,
                 binary: bool = True) -> None:
  """Writes a grid as a ROS map_server map (trinary PGM + YAML), atomically.

  Free cells are written 254, blocked 0 and unknown cells 205, as map_saver
  does; the YAML carries the grid's cell size and origin.

  Args:
    yaml_path: output YAML file; the image goes beside it.
    grid_map: the map.
    image_name: image file name (default: the YAML's name with `.pgm`).
    binary: P5 when True, P2 otherwise.
  """
  yaml_path = os.fspath(yaml_path)
  image_name = image_name or os.path.splitext(os.path.basename(yaml_path))[0] + ".pgm"
  free = np.asarray(grid_map.free, bool)
  unknown = np.asarray(grid_map.unknown, bool) & ~free
  image = np.where(free, 254, np.where(unknown, 205, 0))[::-1]
  write_pgm(os.path.join(os.path.dirname(os.path.abspath(yaml_path)), image_name),
            image, 255, binary=binary)
  x, y, yaw = grid_map.origin
  text = (f"image: {image_name}\nresolution: {grid_map.cell_size!r}\n"
          f"origin: [{x!r}, {y!r}, {yaw!r}]\nnegate: 0\n"
          "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n")
  atomic_write(yaml_path, text.encode())


# ---------------------------------------------------------------- polygons


def latlon_to_local(latlon, origin_latlon) -> np.ndarray:
  """WGS84 latitude/longitude to east/north metres on the tangent plane.

  The exact local tangent plane (ENU) at `origin_latlon`, height 0: the point
  goes to Earth-centred coordinates on the WGS84 ellipsoid and is rotated
  into east, north, up at the origin; up is dropped.

  Args:
    latlon: (..., 2) degrees (lat, lon).
    origin_latlon: (2,) degrees, the tangent point.

  Returns:
    (..., 2) float64 (x east, y north) in metres.
  """
  latlon = np.asarray(latlon, np.float64)
  lat0, lon0 = np.radians(np.asarray(origin_latlon, np.float64))
  e2 = _WGS84_F * (2 - _WGS84_F)

  def ecef(lat, lon):
    n = _WGS84_A / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    return np.stack([n * np.cos(lat) * np.cos(lon), n * np.cos(lat) * np.sin(lon),
                     n * (1 - e2) * np.sin(lat)], axis=-1)

  lat, lon = np.radians(latlon[..., 0]), np.radians(latlon[..., 1])
  d = ecef(lat, lon) - ecef(lat0, lon0)
  east = -np.sin(lon0) * d[..., 0] + np.cos(lon0) * d[..., 1]
  north = (-np.sin(lat0) * np.cos(lon0) * d[..., 0]
           - np.sin(lat0) * np.sin(lon0) * d[..., 1] + np.cos(lat0) * d[..., 2])
  return np.stack([east, north], axis=-1)


def polygon_area(ring) -> float:
  """Signed shoelace area of a closed ring (n, 2); positive anticlockwise."""
  ring = np.asarray(ring, np.float64)
  x, y = ring[:, 0], ring[:, 1]
  return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _as_ring(points, name: str, source: str) -> np.ndarray:
  try:
    ring = np.asarray(points, np.float64)
  except (TypeError, ValueError):
    _fail(source, f"{name} must be a list of [x, y] pairs, got {points!r}")
  if ring.ndim != 2 or ring.shape[1] != 2:
    _fail(source, f"{name} must be a list of [x, y] pairs, got shape {ring.shape}")
  if not np.isfinite(ring).all():
    _fail(source, f"{name} has a non-finite coordinate")
  if len(ring) > 1 and np.array_equal(ring[0], ring[-1]):
    ring = ring[:-1]  # closed rings repeat the first vertex
  if len(ring) < 3:
    _fail(source, f"{name} needs at least 3 distinct vertices, got {len(ring)}")
  return ring


def _segments_intersect(p1, p2, q1, q2, eps):
  """Whether closed segments p1p2 and q1q2 meet (broadcast over leading axes)."""
  def orient(a, b, c):
    return ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
            - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))

  def on_segment(a, b, c):  # c collinear with ab: inside its box?
    return ((np.minimum(a[..., 0], b[..., 0]) - eps <= c[..., 0]) &
            (c[..., 0] <= np.maximum(a[..., 0], b[..., 0]) + eps) &
            (np.minimum(a[..., 1], b[..., 1]) - eps <= c[..., 1]) &
            (c[..., 1] <= np.maximum(a[..., 1], b[..., 1]) + eps))

  d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
  d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
  proper = (((d1 > eps) & (d2 < -eps)) | ((d1 < -eps) & (d2 > eps))) & \
           (((d3 > eps) & (d4 < -eps)) | ((d3 < -eps) & (d4 > eps)))
  touch = ((np.abs(d1) <= eps) & on_segment(q1, q2, p1)) | \
          ((np.abs(d2) <= eps) & on_segment(q1, q2, p2)) | \
          ((np.abs(d3) <= eps) & on_segment(p1, p2, q1)) | \
          ((np.abs(d4) <= eps) & on_segment(p1, p2, q2))
  return proper | touch


def _check_simple(rings: list[np.ndarray], names: list[str], source: str):
  """Raises when edges of the rings cross or touch (other than neighbours)."""
  starts = np.concatenate(rings)
  ends = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
  ring_id = np.concatenate([np.full(len(r), i) for i, r in enumerate(rings)])
  local = np.concatenate([np.arange(len(r)) for r in rings])
  sizes = np.array([len(r) for r in rings])[ring_id]
  scale = float(np.max(np.abs(starts))) + 1.0
  eps = 1e-12 * scale * scale
  n = len(starts)
  for i0 in range(0, n, 256):
    i = np.arange(i0, min(i0 + 256, n))[:, None]
    j = np.arange(n)[None, :]
    hit = _segments_intersect(starts[i], ends[i], starts[j], ends[j], eps)
    same = ring_id[i] == ring_id[j]
    diff = (local[j] - local[i]) % sizes[i]
    neighbour = same & ((diff == 1) | (diff == sizes[i] - 1) | (diff == 0))
    hit &= ~neighbour & (j > i)
    if hit.any():
      a, b = np.argwhere(hit)[0]
      a, b = int(i[a, 0]), int(b)
      where = (f"edge {local[a]} of {names[ring_id[a]]}", f"edge {local[b]} of "
               f"{names[ring_id[b]]}")
      _fail(source, f"polygon is not simple: {where[0]} meets {where[1]} "
            "(self-intersecting or overlapping rings)")


def _inside(points, ring) -> np.ndarray:
  """Even-odd point-in-ring test, (P, 2) points against an (n, 2) ring."""
  x, y = points[:, 0], points[:, 1]
  inside = np.zeros(len(points), bool)
  for (x1, y1), (x2, y2) in zip(ring, np.roll(ring, -1, axis=0)):
    if y1 == y2:
      continue
    crosses = (y1 > y) != (y2 > y)
    x_at = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    inside ^= crosses & (x < x_at)
  return inside


def _cells_touched(ring, x0, y0, cs, height, width) -> np.ndarray:
  """Cells whose open square an edge of the ring passes through."""
  touched = np.zeros((height, width), bool)
  for p, q in zip(ring, np.roll(ring, -1, axis=0)):
    lo = np.floor((np.minimum(p, q) - (x0, y0)) / cs).astype(int) - 1
    hi = np.floor((np.maximum(p, q) - (x0, y0)) / cs).astype(int) + 1
    c0, r0 = np.maximum(lo, 0)
    c1, r1 = np.minimum(hi, (width - 1, height - 1))
    if c0 > c1 or r0 > r1:
      continue
    cols, rows = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
    t_lo, t_hi = np.zeros(cols.shape), np.ones(cols.shape)
    ok = np.ones(cols.shape, bool)
    for axis, index, origin in ((0, cols, x0), (1, rows, y0)):
      a_min = origin + index * cs
      a_max = a_min + cs
      d = q[axis] - p[axis]
      if d == 0:
        ok &= (a_min < p[axis]) & (p[axis] < a_max)
      else:
        t1, t2 = (a_min - p[axis]) / d, (a_max - p[axis]) / d
        t_lo = np.maximum(t_lo, np.minimum(t1, t2))
        t_hi = np.minimum(t_hi, np.maximum(t1, t2))
    ok &= t_lo < t_hi - 1e-12
    touched[rows[ok], cols[ok]] = True
  return touched


def rasterize_polygon(boundary, holes: Sequence = (), cell_size: float = 1.0, *,
                      crs: str = "metres", rule: str = "centre",
                      origin=None, source: str = "polygon") -> GridMap:
  """A survey area given as a polygon with holes, as a free grid.

  Args:
    boundary: (n, 2) outer ring: (x, y) metres, or (lat, lon) degrees when
      `crs` is "latlon". The ring may repeat its first vertex at the end.
    holes: rings of the same kind inside the boundary (no-survey areas).
    cell_size: metres per cell, > 0.
    crs: "metres" or "latlon" (WGS84, projected on the local tangent plane).
    rule: "centre" (a cell counts when its centre is inside the area) or
      "inside" (only when the whole cell lies inside the area; SCoPP's rule).
    origin: the grid's lower-left corner in the world frame: (x, y) metres
      for "metres" (default: the bounding box's lower-left corner); for
      "latlon" the tangent point (lat, lon) in degrees (default: the minimum
      latitude and minimum longitude of the boundary), which is also the
      grid's lower-left corner.
    source: a name for the polygon in error messages.

  Returns:
    A `GridMap`: free where the rule admits a cell, blocked elsewhere; the
    grid spans the polygon's bounding box from `origin`.

  Raises:
    ValueError: for too few vertices, non-finite coordinates, zero area,
      self-intersecting or overlapping rings, holes outside the boundary, a
      bad cell size, crs or rule.
  """
  if crs not in ("metres", "latlon"):
    _fail(source, f"crs must be 'metres' or 'latlon', got {crs!r}")
  if rule not in ("centre", "inside"):
    _fail(source, f"rule must be 'centre' or 'inside', got {rule!r}")
  if isinstance(cell_size, bool) or not isinstance(cell_size, (int, float)) or \
      not math.isfinite(cell_size) or cell_size <= 0:
    _fail(source, f"cell_size must be a finite number > 0, got {cell_size!r}")
  rings = [_as_ring(boundary, "boundary", source)]
  names = ["the boundary"]
  for k, hole in enumerate(holes):
    rings.append(_as_ring(hole, f"hole {k}", source))
    names.append(f"hole {k}")
  geo_origin = None
  if crs == "latlon":
    for ring, name in zip(rings, names):
      if (np.abs(ring[:, 0]) > 90).any() or (np.abs(ring[:, 1]) > 180).any():
        _fail(source, f"{name}: latitude/longitude out of range")
    geo_origin = (tuple(float(v) for v in origin) if origin is not None
                  else (float(rings[0][:, 0].min()), float(rings[0][:, 1].min())))
    rings = [latlon_to_local(r, geo_origin) for r in rings]
    corner = np.zeros(2)
  else:
    corner = (np.asarray(origin, np.float64) if origin is not None
              else rings[0].min(axis=0))
  _check_simple(rings, names, source)
  scale = float(np.ptp(rings[0], axis=0).max())
  for ring, name in zip(rings, names):
    if abs(polygon_area(ring)) <= 1e-9 * max(scale, 1e-300) ** 2:
      _fail(source, f"{name} has no area (its vertices are collinear)")
  for ring, name in zip(rings[1:], names[1:]):
    if not _inside(ring[:1], rings[0])[0]:
      _fail(source, f"{name} lies outside the boundary")
  top = rings[0].max(axis=0)
  width, height = (int(v) for v in np.maximum(np.ceil((top - corner) / cell_size), 1))
  cols, rows = np.meshgrid(np.arange(width), np.arange(height))
  centres = np.stack([corner[0] + (cols.ravel() + 0.5) * cell_size,
                      corner[1] + (rows.ravel() + 0.5) * cell_size], axis=1)
  inside = _inside(centres, rings[0])
  for ring in rings[1:]:
    inside &= ~_inside(centres, ring)
  free = inside.reshape(height, width)
  if rule == "inside":
    for ring in rings:
      free &= ~_cells_touched(ring, corner[0], corner[1], cell_size, height, width)
  if not free.any():
    _fail(source, f"no cell of {cell_size} m is inside the polygon (rule {rule!r})")
  return GridMap(free=free, cell_size=float(cell_size),
                 origin=(float(corner[0]), float(corner[1]), 0.0),
                 source=source, geo_origin=geo_origin)


def polygon_area_m2(boundary, holes: Sequence = (), *, crs: str = "metres",
                    origin=None) -> float:
  """Area of a polygon with holes in square metres (tangent plane for latlon)."""
  rings = [np.asarray(boundary, np.float64)] + [np.asarray(h, np.float64) for h in holes]
  if crs == "latlon":
    origin = origin if origin is not None else (rings[0][:, 0].min(), rings[0][:, 1].min())
    rings = [latlon_to_local(r, origin) for r in rings]
  return abs(polygon_area(rings[0])) - sum(abs(polygon_area(r)) for r in rings[1:])


# ---------------------------------------------------------------- writing


def atomic_write(path, data: bytes) -> None:
  """Writes bytes to `path` through a temporary file and `os.replace`.

  The temporary file lives in the target's folder so the rename is atomic; a
  failure leaves any previous file untouched and removes the temporary.
  """
  path = os.fspath(path)
  folder = os.path.dirname(os.path.abspath(path))
  os.makedirs(folder, exist_ok=True)
  fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".",
                             suffix=".tmp", dir=folder)
  try:
    with os.fdopen(fd, "wb") as f:
      f.write(data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise
