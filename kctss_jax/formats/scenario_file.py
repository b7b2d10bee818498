"""TOML scenario and team files: a map, a team, a prior, planner settings.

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

  # Or, instead of [[team]] tables, starts from a MovingAI scenario file
  # (`formats.movingai`; a .map map of the same name and size):
  # [team]
  # scen = "room-32-32-4.map.scen"    # path relative to this file
  # scen_index = 0                    # first problem (0 = after `version`)
  # count = 3                         # agents: problems scen_index ..
  # speed_mps = 1.0                   # a number or a list of `count`
  # fov_m = [3.0, 3.0, 5.0]           # the same
  # names = ["a", "b", "c"]           # optional (default agent-<k>)

  [prior]                    # optional Gaussian-mixture target prior
  peak = 0.5                 # prior at the mixture's highest cell
  floor = 0.0                # prior where the mixture is ~0
  [[prior.components]]
  mean = [20.0, 12.0]        # world frame, metres ([lat, lon] as mean_latlon)
  sigma = 5.0                # metres; a number or [sigma_x, sigma_y]
  weight = 1.0               # > 0, mixing weight (normalised over components)

  [mission]                  # planner settings (PlannerConfig), all optional
  seed = 0                   # 0 .. 2**32 - 1
  use_competency = true
  competency_exponent = 1.0  # 0 .. 16; 0.5 splits area by sweep rate
  per_agent_tiling = false
  tuned_competency = false   # with tune_steps, tune_learning_rate
  entropy_threshold = 0.1    # 0 .. ln 2
  tsp_objective = "path"     # or "cycle"
  routing = "minmax"         # the default: the min-max team routing core;
                             # "paper": the paper's clusters + one TSP each
  travel_cost_per_s = 1.0
  horizon_waypoints = 8      # 1 .. 256
  min_points = 1
  # also: cluster_iters (1..10000), cluster_tol, max_los_cells (1..4096),
  # exhaustive_max_agents (0..12), ascent_sweeps (1..100), max_waypoints,
  # and every other PlannerConfig field by its name
  [mission.tsp]              # optional: TSPConfig fields (steps, population, ...)
  steps = 128

  [simulation]               # optional: MissionConfig fields (a mission replay)
  mode = "coverage"          # or "search"
  dt_s = 0.5
  motion = "holonomic"       # or "unicycle"
  target_velocity_mps = [0.0, 0.0]
  # ... every MissionConfig field but `planner` (that is [mission])

The `[mission]`, `[mission.tsp]` and `[simulation]` keys are derived from the
config dataclasses (`formats.config_fields`): every field of `PlannerConfig`,
`TSPConfig` and `MissionConfig` is a key, checked by its type.

Every number is checked as the planner holds it: starts on a free cell by the
float32 cell rule, speeds and FoVs > 0 and finite in float32, integer
settings within the bounds of `config_fields.LIMITS`. Agent names are at most
`MAX_NAME` characters of letters, digits, `_`, `-`, `.` (they name files).

Without `[prior]` every free cell starts at 0.5 (unknown). The prior grid is
built here by `mixture_prior`; errors name the file, the key and the value.

Plans go out through `formats.plan_export` and come back through
`formats.plan_read`.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re

import jax
import numpy as np

from kctss_jax import geodesic, planner
from kctss_jax.errors import fail
from kctss_jax.formats import config_fields, geo, movingai, polygon, ros_map
from kctss_jax.formats.grid import GridMap
from kctss_jax.formats.mixture import PriorComponent, mixture_prior
from kctss_jax.formats.toml_tables import TableReader, read_toml
from kctss_jax.types import MissionConfig, PlannerConfig, Scenario


@dataclasses.dataclass
class AgentSpec:
  """One team member: start in world metres, speed, FoV side."""
  name: str
  position: tuple[float, float]
  speed_mps: float
  fov_m: float


@dataclasses.dataclass
class ScenarioSpec:
  """A parsed scenario file.

  Attributes:
    grid_map: the map, with its frame.
    team: the agents, in file order.
    prior: Gaussian-mixture components, or None for the flat 0.5 prior.
    prior_peak: prior value at the mixture's highest free cell.
    prior_floor: prior value where the mixture vanishes.
    mission: the `[mission]` settings after validation (with `seed`):
      `PlannerConfig` field names, `tsp.<field>` for `TSPConfig`.
    source: the scenario file (or description) for messages.
    simulation: the `[simulation]` settings (`MissionConfig` fields).
  """
  grid_map: GridMap
  team: list[AgentSpec]
  prior: list[PriorComponent] | None = None
  prior_peak: float = 0.5
  prior_floor: float = 0.0
  mission: dict = dataclasses.field(default_factory=dict)
  source: str = ""
  simulation: dict = dataclasses.field(default_factory=dict)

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
    """The `PlannerConfig` of the `[mission]` settings (checked)."""
    try:
      return config_fields.planner_config(self.mission)
    except ValueError as e:
      fail(f"{self.source}: `mission`", str(e))

  def mission_config(self) -> MissionConfig:
    """The `MissionConfig` of `[simulation]`, planning with `planner_config`."""
    planner_ = self.planner_config()
    try:
      return config_fields.mission_config(self.simulation, planner_)
    except ValueError as e:
      fail(f"{self.source}: `simulation`", str(e))

  @property
  def seed(self) -> int:
    return int(self.mission.get("seed", 0))

  @property
  def frame_id(self) -> str:
    return self.grid_map.frame_id


# ---------------------------------------------------------------- reading


_MAP_KEYS = {"file", "format", "cell_size", "unknown", "frame_id", "boundary",
             "holes", "crs", "rule", "origin"}
_AGENT_KEYS = {"name", "position", "position_latlon", "speed_mps", "fov_m"}
_PRIOR_KEYS = {"peak", "floor", "components"}
_COMPONENT_KEYS = {"mean", "mean_latlon", "sigma", "weight"}


def _load_map(r: TableReader, data: dict, folder: str) -> GridMap:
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
      grid_map = movingai.load_movingai(path, cell_size=float(cell_size))
    else:
      if "cell_size" in data:
        r.fail("map.cell_size", "a ROS map carries its own resolution; remove it")
      unknown = r.choice(data, "map", "unknown", ("blocked", "free"), "blocked")
      grid_map = ros_map.load_ros_map(path, unknown=unknown)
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
    grid_map = polygon.rasterize_polygon(
        data["boundary"], holes, float(cell_size), crs=crs, rule=rule,
        origin=origin, source=f"{r.source}: `map`")
  grid_map.frame_id = frame_id
  return grid_map


MAX_NAME = 64  # characters of an agent name (it names a file)


def _agent_name(r: TableReader, entry, key: str, k: int, seen: dict) -> str:
  name = r.string(entry, key, "name", f"agent-{k}")
  if len(name) > MAX_NAME:
    r.fail(f"{key}.name", f"must be at most {MAX_NAME} characters (it names a "
           f"file), got {len(name)}: {name[:20]!r}...")
  if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name) or name in (".", ".."):
    r.fail(f"{key}.name", f"may hold only letters, digits, '_', '-', '.' "
           f"(it names files), got {name!r}")
  if name in seen:
    r.fail(f"{key}.name", f"{name!r} is already the name of team[{seen[name]}]")
  seen[name] = k
  return name


def _start(r: TableReader, entry, key: str, grid_map: GridMap):
  """The start in world metres, checked on a free cell as the planner sees it.

  The planner holds positions and the cell size in float32 and takes the cell
  as floor(x / cell_size) there (`geodesic.cell_of`, XLA's float32 division,
  which can differ from numpy's in the last bit), so the check calls it.
  """
  if ("position" in entry) == ("position_latlon" in entry):
    r.fail(f"{key}.position", "give exactly one of `position` and "
           "`position_latlon`")
  if "position" in entry:
    field = "position"
    position = r.pair(entry, key, field)
  else:
    field = "position_latlon"
    if grid_map.geo_origin is None:
      r.fail(f"{key}.{field}", "needs a map with crs = \"latlon\"")
    position = tuple(float(v) for v in geo.latlon_to_local(
        r.pair(entry, key, field), grid_map.geo_origin))
  local = grid_map.to_local(np.array(position))
  h, w = grid_map.shape
  extent = np.array([w, h], np.float64) * grid_map.cell_size
  if not ((local >= 0) & (local < extent)).all():
    r.fail(f"{key}.{field}", f"{list(entry[field])} lies outside the map "
           f"({w * grid_map.cell_size:g} x {h * grid_map.cell_size:g} m from its "
           "corner)")
  row, col = (int(v) for v in np.asarray(geodesic.cell_of(
      local.astype(np.float32), np.float32(grid_map.cell_size))))
  if not (0 <= row < h and 0 <= col < w):
    r.fail(f"{key}.{field}", f"{list(entry[field])} lies on the map's edge: "
           f"in float32 it falls in cell row {row}, col {col} of {h} x {w}")
  if not grid_map.free[row, col]:
    r.fail(f"{key}.{field}", f"{list(entry[field])} lies on a blocked cell "
           f"(row {row}, col {col}, as the planner computes it in float32)")
  return position


def _float32_positive(r: TableReader, entry, key: str, name: str) -> float:
  value = float(r.number(entry, key, name, positive=True))
  with np.errstate(over="ignore"):
    as32 = float(np.float32(value))
  if not (math.isfinite(as32) and as32 > 0):
    r.fail(f"{key}.{name}", f"{value!r} is 0 or inf in float32 (the planner's "
           "precision)")
  return value


_SCEN_TEAM_KEYS = {"scen", "scen_index", "count", "speed_mps", "fov_m", "names"}


def _per_agent(r: TableReader, data, name: str, count: int) -> list[float]:
  """A number for every agent, or a list of `count` numbers."""
  value = data.get(name)
  values = value if isinstance(value, list) else [value] * count
  if len(values) != count:
    r.fail(f"team.{name}", f"needs one value or a list of {count} (team.count), "
           f"got {len(values)}")
  return [_float32_positive(r, {name: v}, "team", name) for v in values]


def _scen_team(r: TableReader, data: dict, grid_map: GridMap, folder: str,
               scen) -> list[AgentSpec]:
  """A `[team]` table: starts from a MovingAI .scen file, shared settings."""
  data = r.table(data, "team", _SCEN_TEAM_KEYS)
  path, index = scen if scen is not None else (None, None)
  if path is None:
    path = os.path.join(folder, r.string(data, "team", "scen"))
  if index is None:
    index = int(r.number(data, "team", "scen_index", 0, integer=True, low=0))
  count = int(r.number(data, "team", "count", 1, integer=True, low=1,
                       high=4096))
  names = data.get("names", [f"agent-{k}" for k in range(count)])
  if not isinstance(names, list) or len(names) != count:
    r.fail("team.names", f"must be a list of {count} names (team.count), got "
           f"{names!r}")
  speeds = _per_agent(r, data, "speed_mps", count)
  fovs = _per_agent(r, data, "fov_m", count)
  starts = movingai.scen_starts(path, grid_map, index, count)
  entries = [dict(name=n, position=[float(v) for v in p], speed_mps=sp, fov_m=f)
             for n, p, sp, f in zip(names, starts, speeds, fovs)]
  return _load_team(r, entries, grid_map, key="team (from "
                    f"{os.path.basename(path)} problems {index}..{index + count - 1})")


def _load_team(r: TableReader, team, grid_map: GridMap, *, key: str = "team",
               folder: str = ".", scen=None) -> list[AgentSpec]:
  if isinstance(team, dict):
    return _scen_team(r, team, grid_map, folder, scen)
  if not isinstance(team, list) or not team:
    r.fail("team", "needs at least one [[team]] table with position, speed_mps "
           "and fov_m (or a [team] table with scen, count, speed_mps, fov_m)")
  starts = None
  if scen is not None:  # the shell's --scen: starts for the listed agents
    starts = movingai.scen_starts(scen[0], grid_map, scen[1] or 0, len(team))
  agents, seen = [], {}
  for k, entry in enumerate(team):
    item = f"{key}[{k}]"
    entry = r.table(entry, item, _AGENT_KEYS)
    if starts is not None:
      entry = {n: v for n, v in entry.items()
               if n not in ("position", "position_latlon")}
      entry["position"] = [float(v) for v in starts[k]]
    name = _agent_name(r, entry, item, k, seen)
    position = _start(r, entry, item, grid_map)
    agents.append(AgentSpec(
        name=name, position=position,
        speed_mps=_float32_positive(r, entry, item, "speed_mps"),
        fov_m=_float32_positive(r, entry, item, "fov_m")))
  return agents


def _load_prior(r: TableReader, data, grid_map: GridMap):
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
      mean = tuple(float(v) for v in geo.latlon_to_local(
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


def _load_mission(r: TableReader, data) -> dict:
  """`[mission]`: planner settings by name (and `seed`), `[mission.tsp]`."""
  if not isinstance(data, dict):
    r.fail("mission", f"must be a table, got {data!r}")
  settings = config_fields.planner_settings()
  plain = {k: v for k, v in data.items() if k != "tsp"}
  out = dict(seed=0)
  out.update(config_fields.read_table(r.source, "mission", plain, settings))
  if "tsp" in data:
    if not isinstance(data["tsp"], dict):
      r.fail("mission.tsp", f"must be a table of TSPConfig fields, got {data['tsp']!r}")
    out.update(config_fields.read_table(r.source, "mission.tsp", data["tsp"],
                                        settings, prefix="tsp."))
  return out


def _load_simulation(r: TableReader, data) -> dict:
  """`[simulation]`: `MissionConfig` settings by name."""
  if not isinstance(data, dict):
    r.fail("simulation", f"must be a table, got {data!r}")
  return config_fields.read_table(r.source, "simulation", data,
                                  config_fields.mission_settings())


def parse_scenario(data: dict, *, source: str = "<scenario>",
                   folder: str = ".", scen=None) -> ScenarioSpec:
  """Validates a scenario already read into a dict (the TOML schema above).

  Args:
    data: the file's top-level table.
    source: a name for error messages (the file path).
    folder: the folder map paths are relative to.
    scen: optional (path, first problem or None): a MovingAI `.scen` file
      whose starts replace the team's (the shell's `--scen`).

  Returns:
    A `ScenarioSpec`.

  Raises:
    ValueError: "<source>: `<key>`: <problem>, got <value>".
  """
  r = TableReader(source)
  r.table(data, "", {"map", "team", "prior", "mission", "simulation"})
  if "map" not in data:
    r.fail("map", "is required: a [map] table with `file` or `boundary`")
  grid_map = _load_map(r, data["map"], folder)
  team = _load_team(r, data.get("team"), grid_map, folder=folder, scen=scen)
  prior, peak, floor = None, 0.5, 0.0
  if "prior" in data:
    prior, peak, floor = _load_prior(r, data["prior"], grid_map)
  mission = _load_mission(r, data.get("mission", {}))
  simulation = _load_simulation(r, data.get("simulation", {}))
  spec = ScenarioSpec(grid_map=grid_map, team=team, prior=prior,
                      prior_peak=peak, prior_floor=floor, mission=mission,
                      source=source, simulation=simulation)
  spec.mission_config()  # the settings together (e.g. p_false_alarm < p_detect)
  if prior is not None:
    try:
      spec.prior_grid()
    except ValueError as e:
      fail(source, str(e))
  return spec


def load_scenario(path, *, scen=None) -> ScenarioSpec:
  """Reads and validates a TOML scenario file (schema in the module doc).

  Args:
    path: the `.toml` file; map paths inside are relative to its folder.
    scen: optional (path, first problem or None) of a MovingAI `.scen` file
      whose starts replace the team's.

  Returns:
    A `ScenarioSpec`; `.to_scenario()` gives the planner's `Scenario`.

  Raises:
    ValueError: naming the file, the key and the value.
  """
  path = os.fspath(path)
  return parse_scenario(read_toml(path), source=path,
                        folder=os.path.dirname(os.path.abspath(path)), scen=scen)


def load_map_and_team(map_path, team_path, *, scen=None) -> ScenarioSpec:
  """A scenario from a map file and a TOML team file.

  The team file holds `[[team]]` tables (or a `[team]` table with a `.scen`
  file) and optionally `[prior]`, `[mission]`, and a `[map]` table without
  `file` for map options (`cell_size`, `unknown`, `frame_id`).

  Args:
    map_path: a MovingAI `.map` or ROS map_server `.yaml`.
    team_path: the TOML team file.
    scen: optional (path, first problem or None), as for `load_scenario`.

  Returns:
    A `ScenarioSpec`.
  """
  team_path = os.fspath(team_path)
  data = read_toml(team_path)
  map_table = dict(data.get("map", {})) if isinstance(data.get("map", {}), dict) \
      else data.get("map")
  if isinstance(map_table, dict):
    if "file" in map_table or "boundary" in map_table:
      raise ValueError(f"{team_path}: `map`: the map comes from --map; remove "
                       "`map.file`/`map.boundary`")
    map_table["file"] = os.path.abspath(os.fspath(map_path))
  data = dict(data, map=map_table)
  return parse_scenario(data, source=team_path,
                        folder=os.path.dirname(os.path.abspath(team_path)),
                        scen=scen)


def plan_scenario(spec: ScenarioSpec, key=None):
  """Plans a scenario file's scenario.

  Args:
    spec: from `load_scenario`.
    key: PRNG key (default `jax.random.key(spec.seed)`).

  Returns:
    (scenario, plan, config).
  """
  scenario = spec.to_scenario()
  config = spec.planner_config()
  key = jax.random.key(spec.seed) if key is None else key
  return scenario, planner.plan(scenario, key, config), config
