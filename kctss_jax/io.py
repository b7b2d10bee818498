"""Scenario files in, plan files out.

Scenario files are TOML, read with the standard library's `tomllib` (no
dependency beyond the package's jax, numpy, optax and chex). Paths inside a
file are relative to the file's folder. Schema (every key except the team's
is optional; unknown keys are errors, so a typo does not pass silently)::

  [map]                      # exactly one source: `file`, or `boundary`
  file = "maps/room.map"     # .map: MovingAI; .yaml/.yml: ROS map_server
  format = "movingai"        # or "ros"; default from the file's extension
  cell_size = 1.0            # MovingAI only: metres per cell (default 1)
  unknown = "blocked"        # ROS only: unknown cells "blocked" or "free"
  frame_id = "map"           # frame of the exported plan (default "map")
  # A survey polygon instead of a file:
  # boundary = [[x, y], ...]          # or [[lat, lon], ...] with crs = "latlon"
  # holes = [[[x, y], ...], ...]
  # crs = "metres"                    # or "latlon"
  # cell_size = 2.0                   # required for polygons
  # rule = "centre"                   # or "inside" (whole cell inside)
  # origin = [x, y]                   # grid corner; [lat, lon] tangent point

  [[team]]                   # one table per agent, at least one
  name = "uav-1"             # default "agent-<k>"; names must be unique
  position = [4.5, 3.5]      # start (x, y) in the map's world frame, metres
  # position_latlon = [lat, lon]      # instead, on latitude/longitude maps
  speed_mps = 1.5            # > 0
  fov_m = 3.0                # side of the square FoV, > 0

  [prior]                    # optional Gaussian-mixture target prior
  peak = 0.5                 # prior at the mixture's highest cell
  floor = 0.0                # prior where the mixture is ~0
  [[prior.components]]
  mean = [20.0, 12.0]        # world frame, metres ([lat, lon] as mean_latlon)
  sigma = 5.0                # metres; a number or [sigma_x, sigma_y]
  weight = 1.0               # > 0, mixing weight (normalised over components)

  [mission]                  # planner settings
  seed = 0
  use_competency = true
  entropy_threshold = 0.1
  tsp_objective = "path"     # or "cycle"
  travel_cost_per_s = 1.0
  horizon_waypoints = 8
  min_points = 1

Without `[prior]` every free cell starts at 0.5 (unknown). The prior grid is
built here by `mixture_prior`; errors name the file, the key and the value.

Plans go out as JSON (`plan.json`), CSV (`plan.csv`), one ROS
`nav_msgs/Path`-shaped YAML per agent (`path_<name>.yaml`) and a PNG, every
file written to a temporary file first and renamed (`os.replace`), and every
output computed before the first file is written. `load_plan` reads the JSON
(or the CSV) back.
"""
from __future__ import annotations

import csv
import dataclasses
import io as _io
import json
import math
import os
import re
import tomllib
import numpy as np

from kctss_jax import maps
from kctss_jax.types import Plan, PlannerConfig, Scenario

PLAN_FORMAT = "kctss-plan"
PLAN_VERSION = 1


@dataclasses.dataclass
class AgentSpec:
  """One team member: start in world metres, speed, FoV side."""
  name: str
  position: tuple[float, float]
  speed_mps: float
  fov_m: float


@dataclasses.dataclass
class PriorComponent:
  """One Gaussian of the prior mixture, axis-aligned, in world metres."""
  mean: tuple[float, float]
  sigma: tuple[float, float]
  weight: float


@dataclasses.dataclass
class ScenarioSpec:
  """A parsed scenario file.

  Attributes:
    grid_map: the map, with its frame.
    team: the agents, in file order.
    prior: Gaussian-mixture components, or None for the flat 0.5 prior.
    prior_peak: prior value at the mixture's highest free cell.
    prior_floor: prior value where the mixture vanishes.
    mission: the `[mission]` settings after validation (with defaults).
    source: the scenario file (or description) for messages.
  """
  grid_map: maps.GridMap
  team: list[AgentSpec]
  prior: list[PriorComponent] | None = None
  prior_peak: float = 0.5
  prior_floor: float = 0.0
  mission: dict = dataclasses.field(default_factory=dict)
  source: str = ""

  @property
  def names(self) -> list[str]:
    return [a.name for a in self.team]

  def prior_grid(self) -> np.ndarray | None:
    """The (H, W) prior on the grid, or None for the default flat prior."""
    if self.prior is None:
      return None
    return mixture_prior(self.grid_map, self.prior, peak=self.prior_peak,
                         floor=self.prior_floor)

  def to_scenario(self) -> Scenario:
    """The validated `Scenario` in the planner's local frame."""
    xy = self.grid_map.to_local(np.array([a.position for a in self.team]))
    return Scenario.from_grid(
        self.grid_map.free, xy, np.array([a.speed_mps for a in self.team]),
        np.array([a.fov_m for a in self.team]),
        cell_size=self.grid_map.cell_size, prior=self.prior_grid())

  def planner_config(self) -> PlannerConfig:
    keys = {f.name for f in dataclasses.fields(PlannerConfig)}
    return PlannerConfig(**{k: v for k, v in self.mission.items() if k in keys})

  @property
  def seed(self) -> int:
    return int(self.mission.get("seed", 0))

  @property
  def frame_id(self) -> str:
    return self.grid_map.frame_id


# ---------------------------------------------------------------- prior


def mixture_prior(grid_map: maps.GridMap, components, *, peak: float = 0.5,
                  floor: float = 0.0) -> np.ndarray:
  """A Gaussian-mixture target prior evaluated at the cell centres.

  g(p) = sum_i w_i N(p; mu_i, diag(sx_i^2, sy_i^2)) with the weights
  normalised to sum 1, evaluated at every cell centre in world coordinates;
  then scaled into [0, 1] as floor + (peak - floor) * g / max g, the maximum
  taken over free cells. The default peak 0.5 is the most uncertain value, so
  the most likely cells carry the most entropy and get searched; cells far
  from every component fall to `floor` (low entropy, no waypoint when the
  floor is near 0). Blocked cells get 0.

  Args:
    grid_map: the map (cell centres go through its frame).
    components: `PriorComponent`s (mean and sigma in world metres).
    peak: value at the most likely free cell, in [0, 1].
    floor: value where the mixture vanishes, in [0, 1].

  Returns:
    (H, W) float64 prior in [0, 1].
  """
  h, w = grid_map.shape
  cs = grid_map.cell_size
  cols, rows = np.meshgrid(np.arange(w), np.arange(h))
  local = np.stack([(cols + 0.5) * cs, (rows + 0.5) * cs], axis=-1)
  world = grid_map.to_world(local)
  weights = np.array([c.weight for c in components], np.float64)
  weights = weights / weights.sum()
  g = np.zeros((h, w))
  for weight, c in zip(weights, components):
    sx, sy = c.sigma
    dx = (world[..., 0] - c.mean[0]) / sx
    dy = (world[..., 1] - c.mean[1]) / sy
    g += weight * np.exp(-0.5 * (dx * dx + dy * dy)) / (2 * math.pi * sx * sy)
  free = np.asarray(grid_map.free, bool)
  top = g[free].max() if free.any() else 0.0
  scaled = g / top if top > 0 else np.zeros_like(g)
  return np.where(free, floor + (peak - floor) * scaled, 0.0)


# ---------------------------------------------------------------- reading


class _Reader:
  """Typed access to a TOML table with errors naming file, key and value."""

  def __init__(self, source: str):
    self.source = source

  def fail(self, key: str, message: str):
    raise ValueError(f"{self.source}: `{key}`: {message}")

  def table(self, data, key: str, allowed) -> dict:
    if not isinstance(data, dict):
      self.fail(key, f"must be a table, got {data!r}")
    for k in data:
      if k not in allowed:
        self.fail(f"{key}.{k}" if key else k,
                  f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return data

  def number(self, data, key, name, default=None, *, positive=False,
             low=None, high=None, integer=False):
    if name not in data:
      if default is None:
        self.fail(f"{key}.{name}", "is required")
      return default
    value = data[name]
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or \
        not math.isfinite(value):
      self.fail(f"{key}.{name}", f"must be a finite {'integer' if integer else 'number'}"
                f", got {value!r}")
    if positive and value <= 0:
      self.fail(f"{key}.{name}", f"must be > 0, got {value!r}")
    if low is not None and value < low:
      self.fail(f"{key}.{name}", f"must be >= {low}, got {value!r}")
    if high is not None and value > high:
      self.fail(f"{key}.{name}", f"must be <= {high}, got {value!r}")
    return value

  def choice(self, data, key, name, options, default):
    value = data.get(name, default)
    if value not in options:
      self.fail(f"{key}.{name}", f"must be one of {', '.join(map(repr, options))}, "
                f"got {value!r}")
    return value

  def pair(self, data, key, name) -> tuple[float, float]:
    value = data.get(name)
    if (not isinstance(value, list) or len(value) != 2 or
        any(isinstance(v, bool) or not isinstance(v, (int, float)) or
            not math.isfinite(v) for v in value)):
      self.fail(f"{key}.{name}", f"must be a pair of finite numbers, got {value!r}")
    return float(value[0]), float(value[1])

  def string(self, data, key, name, default=None):
    value = data.get(name, default)
    if not isinstance(value, str) or not value:
      self.fail(f"{key}.{name}", f"must be a non-empty string, got {value!r}")
    return value


_MAP_KEYS = {"file", "format", "cell_size", "unknown", "frame_id", "boundary",
             "holes", "crs", "rule", "origin"}
_AGENT_KEYS = {"name", "position", "position_latlon", "speed_mps", "fov_m"}
_PRIOR_KEYS = {"peak", "floor", "components"}
_COMPONENT_KEYS = {"mean", "mean_latlon", "sigma", "weight"}
_MISSION_KEYS = {"seed", "use_competency", "entropy_threshold", "tsp_objective",
                 "travel_cost_per_s", "horizon_waypoints", "min_points"}


def _read_toml(path: str) -> dict:
  try:
    with open(path, "rb") as f:
      return tomllib.load(f)
  except OSError as e:
    raise ValueError(f"{path}: cannot read the file ({e.strerror})") from None
  except tomllib.TOMLDecodeError as e:
    raise ValueError(f"{path}: not valid TOML ({e})") from None


def _load_map(r: _Reader, data: dict, folder: str) -> maps.GridMap:
  data = r.table(data, "map", _MAP_KEYS)
  has_file, has_polygon = "file" in data, "boundary" in data
  if has_file == has_polygon:
    r.fail("map", "give exactly one of `file` (a .map or ROS .yaml) and "
           f"`boundary` (a polygon), got keys {sorted(data)}")
  frame_id = r.string(data, "map", "frame_id", "map")
  if has_file:
    for k in ("boundary", "holes", "crs", "rule", "origin"):
      if k in data:
        r.fail(f"map.{k}", "applies to polygons only, not to map files")
    name = r.string(data, "map", "file")
    path = os.path.join(folder, name)
    ext = os.path.splitext(name)[1].lower()
    guess = {".map": "movingai", ".yaml": "ros", ".yml": "ros"}.get(ext)
    fmt = data.get("format", guess)
    if fmt not in ("movingai", "ros"):
      r.fail("map.format", f"must be 'movingai' or 'ros' (or a file ending in "
             f".map/.yaml), got {data.get('format', name)!r}")
    if not os.path.exists(path):
      r.fail("map.file", f"file {name!r} not found (looked at {path})")
    if fmt == "movingai":
      if "unknown" in data:
        r.fail("map.unknown", "applies to ROS maps only")
      cell_size = r.number(data, "map", "cell_size", 1.0, positive=True)
      grid_map = maps.load_movingai(path, cell_size=float(cell_size))
    else:
      if "cell_size" in data:
        r.fail("map.cell_size", "a ROS map carries its own resolution; remove it")
      unknown = r.choice(data, "map", "unknown", ("blocked", "free"), "blocked")
      grid_map = maps.load_ros_map(path, unknown=unknown)
  else:
    for k in ("format", "unknown"):
      if k in data:
        r.fail(f"map.{k}", "applies to map files only, not to polygons")
    cell_size = r.number(data, "map", "cell_size", positive=True)
    crs = r.choice(data, "map", "crs", ("metres", "latlon"), "metres")
    rule = r.choice(data, "map", "rule", ("centre", "inside"), "centre")
    origin = r.pair(data, "map", "origin") if "origin" in data else None
    holes = data.get("holes", [])
    if not isinstance(holes, list):
      r.fail("map.holes", f"must be a list of rings, got {holes!r}")
    grid_map = maps.rasterize_polygon(
        data["boundary"], holes, float(cell_size), crs=crs, rule=rule,
        origin=origin, source=f"{r.source}: `map`")
  grid_map.frame_id = frame_id
  return grid_map


def _load_team(r: _Reader, team, grid_map: maps.GridMap) -> list[AgentSpec]:
  if not isinstance(team, list) or not team:
    r.fail("team", "needs at least one [[team]] table with position, speed_mps "
           "and fov_m")
  agents, seen = [], {}
  h, w = grid_map.shape
  for k, entry in enumerate(team):
    key = f"team[{k}]"
    entry = r.table(entry, key, _AGENT_KEYS)
    name = r.string(entry, key, "name", f"agent-{k}")
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
      r.fail(f"{key}.name", f"may hold only letters, digits, '_', '-', '.' "
             f"(it names files), got {name!r}")
    if name in seen:
      r.fail(f"{key}.name", f"{name!r} is already the name of team[{seen[name]}]")
    seen[name] = k
    if ("position" in entry) == ("position_latlon" in entry):
      r.fail(f"{key}.position", "give exactly one of `position` and "
             "`position_latlon`")
    if "position" in entry:
      position = r.pair(entry, key, "position")
      field = "position"
    else:
      if grid_map.geo_origin is None:
        r.fail(f"{key}.position_latlon", "needs a map with crs = \"latlon\"")
      lat_lon = r.pair(entry, key, "position_latlon")
      position = tuple(float(v) for v in maps.latlon_to_local(lat_lon, grid_map.geo_origin))
      field = "position_latlon"
    local = grid_map.to_local(np.array(position))
    col, row = (int(v) for v in np.floor(local / grid_map.cell_size))
    if not (0 <= row < h and 0 <= col < w):
      r.fail(f"{key}.{field}", f"{list(entry[field])} lies outside the map "
             f"(cell row {row}, col {col} of {h} x {w})")
    if not grid_map.free[row, col]:
      r.fail(f"{key}.{field}", f"{list(entry[field])} lies on a blocked cell "
             f"(row {row}, col {col})")
    speed = r.number(entry, key, "speed_mps", positive=True)
    fov = r.number(entry, key, "fov_m", positive=True)
    agents.append(AgentSpec(name=name, position=position, speed_mps=float(speed),
                            fov_m=float(fov)))
  return agents


def _load_prior(r: _Reader, data, grid_map: maps.GridMap):
  data = r.table(data, "prior", _PRIOR_KEYS)
  peak = float(r.number(data, "prior", "peak", 0.5, low=0, high=1))
  floor = float(r.number(data, "prior", "floor", 0.0, low=0, high=1))
  if floor > peak:
    r.fail("prior.floor", f"must be <= prior.peak ({peak}), got {floor}")
  comps = data.get("components")
  if not isinstance(comps, list) or not comps:
    r.fail("prior.components", "needs at least one [[prior.components]] table, "
           f"got {comps!r}")
  out = []
  for i, comp in enumerate(comps):
    key = f"prior.components[{i}]"
    comp = r.table(comp, key, _COMPONENT_KEYS)
    if ("mean" in comp) == ("mean_latlon" in comp):
      r.fail(f"{key}.mean", "give exactly one of `mean` and `mean_latlon`")
    if "mean" in comp:
      mean = r.pair(comp, key, "mean")
    else:
      if grid_map.geo_origin is None:
        r.fail(f"{key}.mean_latlon", "needs a map with crs = \"latlon\"")
      mean = tuple(float(v) for v in maps.latlon_to_local(
          r.pair(comp, key, "mean_latlon"), grid_map.geo_origin))
    sigma = comp.get("sigma")
    if isinstance(sigma, list):
      sigma = r.pair(comp, key, "sigma")
      if min(sigma) <= 0:
        r.fail(f"{key}.sigma", f"must be > 0, got {comp['sigma']!r}")
    else:
      sigma = float(r.number(comp, key, "sigma", positive=True))
      sigma = (sigma, sigma)
    weight = float(r.number(comp, key, "weight", 1.0, positive=True))
    out.append(PriorComponent(mean=mean, sigma=sigma, weight=weight))
  return out, peak, floor


def _load_mission(r: _Reader, data) -> dict:
  data = r.table(data, "mission", _MISSION_KEYS)
  out = dict(seed=int(r.number(data, "mission", "seed", 0, integer=True)))
  if "use_competency" in data:
    if not isinstance(data["use_competency"], bool):
      r.fail("mission.use_competency", f"must be true or false, got "
             f"{data['use_competency']!r}")
    out["use_competency"] = data["use_competency"]
  if "entropy_threshold" in data:
    value = r.number(data, "mission", "entropy_threshold", low=0.0)
    if value >= math.log(2):
      r.fail("mission.entropy_threshold", f"must be < ln 2 = 0.693, got {value!r}")
    out["entropy_threshold"] = float(value)
  if "tsp_objective" in data:
    out["tsp_objective"] = r.choice(data, "mission", "tsp_objective",
                                    ("path", "cycle"), "path")
  if "travel_cost_per_s" in data:
    out["travel_cost_per_s"] = float(r.number(data, "mission", "travel_cost_per_s",
                                              low=0.0))
  for name in ("horizon_waypoints", "min_points"):
    if name in data:
      out[name] = int(r.number(data, "mission", name, integer=True,
                               low=1 if name == "horizon_waypoints" else 0))
  return out


def parse_scenario(data: dict, *, source: str = "<scenario>",
                   folder: str = ".") -> ScenarioSpec:
  """Validates a scenario already read into a dict (the TOML schema above).

  Args:
    data: the file's top-level table.
    source: a name for error messages (the file path).
    folder: the folder map paths are relative to.

  Returns:
    A `ScenarioSpec`.

  Raises:
    ValueError: "<source>: `<key>`: <problem>, got <value>".
  """
  r = _Reader(source)
  r.table(data, "", {"map", "team", "prior", "mission"})
  if "map" not in data:
    r.fail("map", "is required: a [map] table with `file` or `boundary`")
  grid_map = _load_map(r, data["map"], folder)
  team = _load_team(r, data.get("team"), grid_map)
  prior, peak, floor = None, 0.5, 0.0
  if "prior" in data:
    prior, peak, floor = _load_prior(r, data["prior"], grid_map)
  mission = _load_mission(r, data.get("mission", {}))
  return ScenarioSpec(grid_map=grid_map, team=team, prior=prior,
                      prior_peak=peak, prior_floor=floor, mission=mission,
                      source=source)


def load_scenario(path) -> ScenarioSpec:
  """Reads and validates a TOML scenario file (schema in the module doc).

  Args:
    path: the `.toml` file; map paths inside are relative to its folder.

  Returns:
    A `ScenarioSpec`; `.to_scenario()` gives the planner's `Scenario`.

  Raises:
    ValueError: naming the file, the key and the value.
  """
  path = os.fspath(path)
  return parse_scenario(_read_toml(path), source=path,
                        folder=os.path.dirname(os.path.abspath(path)))


def load_map_and_team(map_path, team_path) -> ScenarioSpec:
  """A scenario from a map file and a TOML team file.

  The team file holds `[[team]]` tables and optionally `[prior]`,
  `[mission]`, and a `[map]` table without `file` for map options
  (`cell_size`, `unknown`, `frame_id`).

  Args:
    map_path: a MovingAI `.map` or ROS map_server `.yaml`.
    team_path: the TOML team file.

  Returns:
    A `ScenarioSpec`.
  """
  team_path = os.fspath(team_path)
  data = _read_toml(team_path)
  map_table = dict(data.get("map", {})) if isinstance(data.get("map", {}), dict) \
      else data.get("map")
  if isinstance(map_table, dict):
    if "file" in map_table or "boundary" in map_table:
      raise ValueError(f"{team_path}: `map`: the map comes from --map; remove "
                       "`map.file`/`map.boundary`")
    map_table["file"] = os.path.abspath(os.fspath(map_path))
  data = dict(data, map=map_table)
  return parse_scenario(data, source=team_path,
                        folder=os.path.dirname(os.path.abspath(team_path)))


# ---------------------------------------------------------------- plans out


def _hop_lengths(scenario: Scenario, plan_: Plan, agent: int,
                 route: np.ndarray, max_los_cells: int) -> np.ndarray:
  """Travel length of each hop of an agent's route, as the planner counts it.

  The planner's route length is an open path over the travel matrix of the
  agent's start and its waypoints (`geodesic.travel_matrix`); the hops are
  read off the same matrix, so they sum to `route_length_m`.
  """
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  from kctss_jax import geodesic  # pylint: disable=g-import-not-at-top
  if len(route) == 0:
    return np.zeros((0,))
  free = scenario.free
  cs = scenario.cell_size
  start = np.asarray(scenario.agents_xy[agent], np.float32)
  start_rc = np.asarray(geodesic.cell_of(start, float(cs)))
  field = geodesic.distance_fields(free, jnp.asarray(start_rc[None]),
                                   jnp.ones((1,), bool), cs)[0]
  field = np.asarray(field)
  to_centre = float(np.linalg.norm(start - (start_rc[::-1] + 0.5) * float(cs)))
  wps = np.asarray(plan_.waypoints)[route]
  rc = np.floor(wps / float(cs)).astype(int)[:, ::-1]
  n = len(route) + 1
  size = max(8, 1 << (n - 1).bit_length())  # few compiled sizes
  points = np.zeros((size, 2), np.float32)
  points[0], points[1:n] = start, wps
  mask = np.arange(size) < n
  start_dist = np.zeros((size,), np.float32)
  start_dist[1:n] = field[rc[:, 0], rc[:, 1]] + to_centre
  dist = np.asarray(geodesic.travel_matrix(points, mask, start_dist, free, cs,
                                           max_los_cells))
  order = np.arange(n)
  return dist[order[:-1], order[1:]].astype(np.float64)


def plan_record(spec: ScenarioSpec, scenario: Scenario, plan_: Plan,
                config: PlannerConfig | None = None) -> dict:
  """The plan as a JSON-ready dict in the map's world frame.

  Args:
    spec: the scenario file (names, frame).
    scenario: the `Scenario` that was planned (`spec.to_scenario()`).
    plan_: its unbatched `Plan`.
    config: the planner settings used (for the hop lengths' line-of-sight
      limit); default `spec.planner_config()`.

  Returns:
    Dict with `format`, `version`, `frame_id`, `cell_size`, `origin`,
    `makespan_s`, `waf` and `agents`: per agent `name`, `speed_mps`, `fov_m`,
    `start` [x, y], `waypoints` [[x, y], ...] in visiting order,
    `arrival_s` (planned arrival time at each waypoint), `route_length_m`,
    `reversed`.
  """
  config = config or spec.planner_config()
  gm = spec.grid_map
  routes = np.asarray(plan_.routes)
  wps = np.asarray(plan_.waypoints, np.float64)
  agents = []
  for k, agent in enumerate(spec.team):
    route = routes[k][routes[k] >= 0]
    hops = _hop_lengths(scenario, plan_, k, route, config.max_los_cells)
    speed = float(scenario.speed_mps[k])
    agents.append(dict(
        name=agent.name, speed_mps=agent.speed_mps, fov_m=agent.fov_m,
        start=[float(v) for v in gm.to_world(np.asarray(scenario.agents_xy[k], np.float64))],
        waypoints=gm.to_world(wps[route]).tolist(),
        arrival_s=(np.cumsum(hops) / speed).tolist(),
        route_length_m=float(plan_.route_length_m[k]),
        reversed=bool(plan_.reversed_route[k])))
  return dict(format=PLAN_FORMAT, version=PLAN_VERSION, source=spec.source,
              frame_id=gm.frame_id, cell_size=gm.cell_size, origin=list(gm.origin),
              makespan_s=float(plan_.makespan_s), waf=float(plan_.waf),
              agents=agents)


def plan_csv(record: dict) -> str:
  """CSV text: one row per point (index 0 = the start), world coordinates."""
  out = _io.StringIO()
  writer = csv.writer(out, lineterminator="\n")
  writer.writerow(["agent", "name", "index", "x", "y", "arrival_s",
                   "route_length_m"])
  for k, a in enumerate(record["agents"]):
    writer.writerow([k, a["name"], 0, repr(a["start"][0]), repr(a["start"][1]),
                     0.0, repr(a["route_length_m"])])
    for i, ((x, y), t) in enumerate(zip(a["waypoints"], a["arrival_s"]), 1):
      writer.writerow([k, a["name"], i, repr(x), repr(y), repr(t),
                       repr(a["route_length_m"])])
  return out.getvalue()


def _yaw_towards(points: np.ndarray) -> np.ndarray:
  """Heading of each point towards the next (the last keeps the previous)."""
  yaw = np.zeros(len(points))
  last = 0.0
  for i in range(len(points) - 1):
    d = points[i + 1] - points[i]
    if np.hypot(*d) > 1e-9:
      last = math.atan2(d[1], d[0])
    yaw[i] = last
  if len(points) > 1:
    yaw[-1] = yaw[-2]
  # Points that repeat their successor take the next real heading.
  for i in range(len(points) - 2, -1, -1):
    if np.hypot(*(points[i + 1] - points[i])) <= 1e-9:
      yaw[i] = yaw[i + 1]
  return yaw


def path_yaml(record: dict, agent: int) -> str:
  """One agent's route as a `nav_msgs/Path` message in YAML (rostopic style).

  The first pose is the start; each pose faces the next point (the last one
  keeps its arrival heading); each pose's stamp is its planned arrival time.
  """
  a = record["agents"][agent]
  points = np.array([a["start"]] + list(a["waypoints"]), np.float64)
  times = [0.0] + list(a["arrival_s"])
  yaw = _yaw_towards(points)
  frame = json.dumps(record["frame_id"])
  lines = ["header:", "  seq: 0", "  stamp:", "    secs: 0", "    nsecs: 0",
           f"  frame_id: {frame}", "poses:"]
  for i, ((x, y), t, th) in enumerate(zip(points, times, yaw)):
    secs = int(math.floor(t))
    nsecs = min(int(round((t - secs) * 1e9)), 999_999_999)
    lines += [
        "  - header:", f"      seq: {i}", "      stamp:", f"        secs: {secs}",
        f"        nsecs: {nsecs}", f"      frame_id: {frame}", "    pose:",
        "      position:", f"        x: {float(x)!r}", f"        y: {float(y)!r}", "        z: 0.0",
        "      orientation:", "        x: 0.0", "        y: 0.0",
        f"        z: {math.sin(th / 2)!r}", f"        w: {math.cos(th / 2)!r}"]
  return "\n".join(lines) + "\n"


def plan_png(spec: ScenarioSpec, scenario: Scenario, plan_: Plan) -> bytes | None:
  """The map, clusters and routes as PNG bytes (None without matplotlib)."""
  try:
    import matplotlib  # pylint: disable=g-import-not-at-top
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  except ImportError:
    return None
  from kctss_jax import viz  # pylint: disable=g-import-not-at-top
  fig, ax = plt.subplots(figsize=(7, 7))
  try:
    viz.plot_plan(scenario, plan_, ax=ax, title=(
        f"{os.path.basename(spec.source)}: makespan {float(plan_.makespan_s):.1f} s, "
        f"WAF {float(plan_.waf):.2f}"))
    wps = np.asarray(plan_.waypoints)
    assign = np.asarray(plan_.assignment)
    mask = np.asarray(plan_.waypoint_mask)
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(spec.team), 1)))
    for k in range(len(spec.team)):  # clusters: the waypoints each agent owns
      mine = mask & (assign == k)
      ax.scatter(wps[mine, 0], wps[mine, 1], s=14, facecolors="none",
                 edgecolors=[colours[k % len(colours)]], linewidths=0.8)
      xy = np.asarray(scenario.agents_xy[k])
      ax.annotate(spec.team[k].name, xy, xytext=(4, 4), textcoords="offset points",
                  fontsize=7)
    h, _ = spec.grid_map.shape
    if spec.grid_map.origin != (0.0, 0.0, 0.0) or spec.grid_map.geo_origin:
      ax.set_ylim(0, h * spec.grid_map.cell_size)  # y up, as the map's frame
      ax.set_xlabel("x (m, grid frame; add the map origin for world)")
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()
  finally:
    plt.close(fig)


def write_plan(out_dir, spec: ScenarioSpec, scenario: Scenario, plan_: Plan, *,
               config: PlannerConfig | None = None, png: bool = True) -> dict:
  """Writes `plan.json`, `plan.csv`, `path_<name>.yaml` and `plan.png`.

  Every output is computed first; each file is then written to a temporary
  file in `out_dir` and renamed into place, so a failure leaves no partly
  written file.

  Args:
    out_dir: output folder (created).
    spec: the scenario file.
    scenario: the planned `Scenario`.
    plan_: its unbatched `Plan`.
    config: planner settings used.
    png: also draw the figure (needs matplotlib).

  Returns:
    Dict of written file name -> path.
  """
  record = plan_record(spec, scenario, plan_, config)
  files = {"plan.json": (json.dumps(record, indent=1) + "\n").encode(),
           "plan.csv": plan_csv(record).encode()}
  for k, a in enumerate(record["agents"]):
    files[f"path_{a['name']}.yaml"] = path_yaml(record, k).encode()
  if png:
    image = plan_png(spec, scenario, plan_)
    if image is not None:
      files["plan.png"] = image
  out_dir = os.fspath(out_dir)
  written = {}
  for name, data in files.items():
    path = os.path.join(out_dir, name)
    maps.atomic_write(path, data)
    written[name] = path
  return written


def load_plan(path) -> dict:
  """Reads a written plan back (`plan.json`, or `plan.csv`).

  Args:
    path: the JSON or CSV file.

  Returns:
    Dict with `frame_id` (JSON only), `agents`: per agent `name`, `start`
    (2,), `waypoints` (n, 2), `arrival_s` (n,), `route_length_m` -- float64
    numpy arrays in world coordinates.

  Raises:
    ValueError: naming the file and the problem.
  """
  path = os.fspath(path)
  try:
    with open(path, encoding="utf-8") as f:
      text = f.read()
  except OSError as e:
    raise ValueError(f"{path}: cannot read the file ({e.strerror})") from None
  if path.endswith(".csv"):
    return _load_plan_csv(path, text)
  try:
    record = json.loads(text)
  except json.JSONDecodeError as e:
    raise ValueError(f"{path}: not valid JSON ({e})") from None
  if not isinstance(record, dict) or record.get("format") != PLAN_FORMAT:
    raise ValueError(f"{path}: `format`: expected {PLAN_FORMAT!r}, got "
                     f"{record.get('format') if isinstance(record, dict) else record!r}")
  agents = []
  for k, a in enumerate(record.get("agents", [])):
    try:
      wps = np.asarray(a["waypoints"], np.float64).reshape(-1, 2)
      agent = dict(name=str(a["name"]), start=np.asarray(a["start"], np.float64),
                   waypoints=wps, arrival_s=np.asarray(a["arrival_s"], np.float64),
                   route_length_m=float(a["route_length_m"]))
    except (KeyError, TypeError, ValueError) as e:
      raise ValueError(f"{path}: `agents[{k}]`: malformed entry ({e!r})") from None
    if agent["arrival_s"].shape != (len(wps),) or agent["start"].shape != (2,):
      raise ValueError(f"{path}: `agents[{k}]`: waypoints, arrival_s and start "
                       "disagree in length")
    agents.append(agent)
  return dict(frame_id=record.get("frame_id"), makespan_s=record.get("makespan_s"),
              agents=agents)


def _load_plan_csv(path: str, text: str) -> dict:
  rows = list(csv.DictReader(_io.StringIO(text)))
  want = {"agent", "name", "index", "x", "y", "arrival_s", "route_length_m"}
  if not rows or not want <= set(rows[0]):
    raise ValueError(f"{path}: expected a header with columns {sorted(want)}")
  agents: dict[int, dict] = {}
  for n, row in enumerate(rows, 2):
    try:
      k, i = int(row["agent"]), int(row["index"])
      x, y, t = float(row["x"]), float(row["y"]), float(row["arrival_s"])
      length = float(row["route_length_m"])
    except (TypeError, ValueError):
      raise ValueError(f"{path}: line {n}: malformed row {row}") from None
    a = agents.setdefault(k, dict(name=row["name"], points=[], times=[],
                                  route_length_m=length))
    if i != len(a["points"]):
      raise ValueError(f"{path}: line {n}: index {i} out of order for agent {k}")
    a["points"].append((x, y))
    a["times"].append(t)
  out = []
  for k in sorted(agents):
    a = agents[k]
    pts = np.asarray(a["points"], np.float64)
    out.append(dict(name=a["name"], start=pts[0], waypoints=pts[1:].reshape(-1, 2),
                    arrival_s=np.asarray(a["times"][1:], np.float64),
                    route_length_m=a["route_length_m"]))
  return dict(frame_id=None, makespan_s=None, agents=out)


def plan_scenario(spec: ScenarioSpec, key=None):
  """Plans a scenario file's scenario.

  Args:
    spec: from `load_scenario`.
    key: PRNG key (default `jax.random.key(spec.seed)`).

  Returns:
    (scenario, plan, config).
  """
  import jax  # pylint: disable=g-import-not-at-top
  from kctss_jax import planner  # pylint: disable=g-import-not-at-top
  scenario = spec.to_scenario()
  config = spec.planner_config()
  key = jax.random.key(spec.seed) if key is None else key
  return scenario, planner.plan(scenario, key, config), config
