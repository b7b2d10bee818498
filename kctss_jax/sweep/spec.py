"""A sweep's settings: the grid, the fixed options, config files and flags.

`SweepSpec` is the grid axes, the number of seeds per setting and the fixed
options; `validate` refuses a bad one (a ValueError naming the field);
`read_config` and `spec_from_options` build one from a TOML / flat YAML file
or from command-line text.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import tomllib
from typing import NamedTuple

import numpy as np

from kctss_jax.formats import config_fields, flat_yaml
from kctss_jax.errors import fail

TEAMS = ("homogeneous", "speed", "fov", "both")
MISSION_MODES = ("coverage", "search")
ROUTINGS = ("minmax", "paper")  # PlannerConfig.routing, the default first
# Options that `SweepSpec.options` leaves out at these values, so that files
# written before the option existed keep their keys and resume: name -> the
# value a row without the part was made with. A file's rows without
# `routing=` were planned by the paper's planner (the default then); a spec
# of today's default (minmax) writes `routing=minmax` and does not take them.
IMPLIED_OPTIONS = {"competency_exponent": "1.0", "routing": "paper"}
RANDOM_MAP = re.compile(r"^random-(\d+)x(\d+)$")

SETTING_COLUMNS = ("map", "height", "width", "cell_size", "agents", "team",
                   "competency", "failure_rate", "seed", "mode", "options")
PLAN_METRICS = ("free_cells", "waypoints", "makespan_s", "waf",
                "route_m_total", "route_m_max", "reversed_routes")
MISSION_METRICS = ("free_cells", "completion_time_s", "complete", "found",
                   "coverage", "waf", "replans", "distance_m_total",
                   "distance_m_max", "failures", "timed_out")
# Columns that identify a row's work item (with the options, checked apart).
KEY_COLUMNS = ("map", "agents", "team", "competency", "failure_rate", "seed")


class Settings(NamedTuple):
  """One point of the grid (everything but the seed)."""
  map: str            # "random-HxW" or a map file path
  agents: int         # team size
  team: str           # one of TEAMS
  competency: bool    # PlannerConfig.use_competency
  failure_rate: float  # chance each agent fails during the mission


class WorkItem(NamedTuple):
  """One scenario of the sweep."""
  settings: Settings
  seed: int


@dataclasses.dataclass(frozen=True)
class SweepSpec:
  """A sweep: grid axes, seeds per setting and fixed options.

  Attributes:
    maps: map axis: "random-HxW" (random rectangles, `obstacles` of them) or
      paths of MovingAI `.map` / ROS map_server `.yaml` files.
    agents: team sizes.
    teams: team make-ups: "homogeneous" (every agent the mean speed and the
      middle FoV of the ranges), "speed" (speeds differ), "fov" (FoVs differ),
      "both".
    competency: with (True) and/or without (False) coverage competency.
    failure_rates: chance that each agent fails, at a time drawn uniformly in
      [0, T) with T the team's ideal sweep time (free area over the summed
      speed x FoV); one agent always survives. Rates above 0 need `mission`.
    seeds: Monte Carlo scenarios per setting.
    first_seed: seeds are first_seed, ..., first_seed + seeds - 1.
    batch: scenarios per batched call.
    mission: None for planning metrics (`plan_batch`); "coverage" or
      "search" for mission metrics (`simulate_batch` in that mode).
    obstacles: rectangles on random maps.
    speed_range: (low, high) m/s for drawn speeds.
    fov_cells_range: (low, high) FoV side in cells, odd values drawn.
    dt_s: mission time step.
    max_time_s: mission time limit.
    tsp_steps: TSP local-search steps (None: the planner's per-size default).
    tsp_population: TSP population (with tsp_steps).
    tsp_children: TSP children (with tsp_steps).
    max_waypoints: fixed waypoint capacity (None: from each batch).
    competency_exponent: `PlannerConfig.competency_exponent` of the plans
      with competency (1: the paper's weights; 0.5: areas in proportion to
      the sweep rate).
    routing: `PlannerConfig.routing` of every plan: "minmax" (the default,
      as `PlannerConfig`) or "paper". The options key holds `routing=X`
      only where X is not "paper", as files written before the option
      (all "paper") do.
  """
  maps: tuple[str, ...] = ("random-32x32",)
  agents: tuple[int, ...] = (3,)
  teams: tuple[str, ...] = ("both",)
  competency: tuple[bool, ...] = (True,)
  failure_rates: tuple[float, ...] = (0.0,)
  seeds: int = 8
  first_seed: int = 0
  batch: int = 8
  mission: str | None = None
  obstacles: int = 4
  speed_range: tuple[float, float] = (0.5, 2.0)
  fov_cells_range: tuple[int, int] = (3, 7)
  dt_s: float = 0.5
  max_time_s: float = 3600.0
  tsp_steps: int | None = None
  tsp_population: int = 6
  tsp_children: int = 4
  max_waypoints: int | None = None
  competency_exponent: float = 1.0
  routing: str = "minmax"
  # Further config fields: ((name, value), ...) sorted by name; a name is a
  # `PlannerConfig` field ("per_agent_tiling", "tsp.steps") or
  # "simulation.<MissionConfig field>" (as `kctss plan --set`).
  settings: tuple = ()

  def __post_init__(self):
    validate(self)

  @property
  def mode(self) -> str:
    return self.mission or "plan"

  @property
  def columns(self) -> tuple[str, ...]:
    return SETTING_COLUMNS + (MISSION_METRICS if self.mission else PLAN_METRICS)

  def options(self) -> str:
    """The fixed options that change results, as one canonical string."""
    parts = [f"mode={self.mode}", f"obstacles={self.obstacles}",
             f"speed={text(float(self.speed_range[0]))}-"
             f"{text(float(self.speed_range[1]))}",
             f"fov_cells={self.fov_cells_range[0]}-{self.fov_cells_range[1]}"]
    if self.mission:
      parts += [f"dt_s={text(float(self.dt_s))}",
                f"max_time_s={text(float(self.max_time_s))}"]
    if self.tsp_steps is not None:
      parts += [f"tsp={self.tsp_steps}/{self.tsp_population}/{self.tsp_children}"]
    if self.max_waypoints is not None:
      parts += [f"max_waypoints={self.max_waypoints}"]
    # Only when not the value implied by a missing part (IMPLIED_OPTIONS),
    # so that files written before these options resume.
    if text(float(self.competency_exponent)) != IMPLIED_OPTIONS["competency_exponent"]:
      parts += [f"competency_exponent={text(float(self.competency_exponent))}"]
    if self.routing != IMPLIED_OPTIONS["routing"]:
      parts += [f"routing={self.routing}"]
    for name, value in self.settings:
      parts += [f"set:{name}={text(value)}"]
    return ";".join(parts)


# ---------------------------------------------------------------- validation

# Upper bounds of the settings that size arrays or loops, so that a sweep that
# cannot fit in memory or time is refused before it starts (inclusive).
MAX_RANDOM_MAP_CELLS = 1 << 22     # H x W of a random map (2048 x 2048)
MAX_AGENTS = 1024
MAX_SEED = 2 ** 32 - 1             # jax.random.key takes 32-bit seeds
MAX_BATCH = 4096
MAX_OBSTACLES = 1 << 20
MAX_FOV_CELLS = 4096
MAX_TSP = 1 << 20                  # tsp_steps; population, children: MAX_BATCH
MAX_WAYPOINTS = 1 << 20
MAX_MISSION_STEPS = 10_000_000     # max_time_s / dt_s (as `check_mission_config`)


def _is_int(v) -> bool:
  return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_num(v) -> bool:
  return (_is_int(v) or isinstance(v, (float, np.floating))) and math.isfinite(v)


# Settings a sweep sets through its own fields (and its grid axes); `set`
# may not name them.
_OWN_SETTINGS = ("seed", "use_competency", "tsp", "max_waypoints",
                 "competency_exponent", "routing", "simulation.mode",
                 "simulation.dt_s", "simulation.max_time_s",
                 "simulation.planner")


def check_settings(settings) -> None:
  """Refuses `set` entries that are not (known name, valid value) pairs."""
  if not isinstance(settings, tuple):
    fail("set", f"expected a tuple of (name, value), got {settings!r}")
  names = [entry[0] if isinstance(entry, tuple) and len(entry) == 2 else None
           for entry in settings]
  if None in names:
    fail("set", f"expected (name, value) pairs, got {settings!r}")
  if names != sorted(set(names)):
    fail("set", f"names must be distinct and sorted, got {names}")
  for name, value in settings:
    if name in _OWN_SETTINGS or name.startswith("tsp."):
      fail("set", f"{name!r} is a sweep setting of its own (use its key)")
    found = config_fields.find_setting(name)
    if found is None or name.startswith("mission."):
      fail("set", f"unknown setting {name!r}; {config_fields.known_keys()}")
    config_fields.check_value(f"set.{name}", found[2], value)


def parse_settings(entries) -> tuple:
  """`set` entries ("KEY=VALUE" strings or a name -> value table) as a tuple."""
  if isinstance(entries, dict):
    pairs = list(entries.items())
  else:
    if isinstance(entries, str):
      entries = [entries]
    pairs = [config_fields.parse_assignment(str(e)) for e in entries]
  out = {}
  for name, value in pairs:
    if name in out:
      fail("set", f"{name!r} given twice")
    out[name] = value
  return tuple(sorted(out.items()))


def validate(spec: SweepSpec) -> None:
  """Raises ValueError naming the field and the value of a bad setting."""
  for field in ("maps", "agents", "teams", "competency", "failure_rates"):
    values = getattr(spec, field)
    if not isinstance(values, tuple) or not values:
      fail(field, f"needs at least one value, got {values!r}")
    if len(set(values)) != len(values):
      fail(field, f"has repeated values: {list(values)}")
  for m in spec.maps:
    if not isinstance(m, str) or not m:
      fail("maps", f"expected 'random-HxW' or a map file, got {m!r}")
    found = RANDOM_MAP.match(m)
    if found:
      if min(int(found.group(1)), int(found.group(2))) < 2:
        fail("maps", f"a random map needs at least 2 x 2 cells, got {m!r}")
      if int(found.group(1)) * int(found.group(2)) > MAX_RANDOM_MAP_CELLS:
        fail("maps", f"{m!r} has more than {MAX_RANDOM_MAP_CELLS} cells")
    elif os.path.splitext(m)[1].lower() not in (".map", ".yaml", ".yml"):
      fail("maps", f"{m!r} is neither 'random-HxW' nor a .map/.yaml file")
    elif not os.path.exists(m):
      fail("maps", f"file {m!r} not found")
  for a in spec.agents:
    if not _is_int(a) or not 1 <= a <= MAX_AGENTS:
      fail("agents", f"team sizes must be integers in [1, {MAX_AGENTS}], got {a!r}")
  for t in spec.teams:
    if t not in TEAMS:
      fail("teams", f"must be among {list(TEAMS)}, got {t!r}")
  for c in spec.competency:
    if not isinstance(c, (bool, np.bool_)):
      fail("competency", f"must be true or false, got {c!r}")
  for r in spec.failure_rates:
    if not _is_num(r) or not 0 <= r <= 1:
      fail("failure_rates", f"must be numbers in [0, 1], got {r!r}")
    if r > 0 and spec.mission is None:
      fail("failure_rates", f"rate {r} needs a mission (failures happen "
            "during a mission; set mission = 'coverage' or 'search')")
  for field, low, high in (("seeds", 1, MAX_SEED), ("first_seed", 0, MAX_SEED),
                           ("batch", 1, MAX_BATCH),
                           ("obstacles", 0, MAX_OBSTACLES),
                           ("tsp_population", 1, MAX_BATCH),
                           ("tsp_children", 1, MAX_BATCH)):
    v = getattr(spec, field)
    if not _is_int(v) or not low <= v <= high:
      fail(field, f"must be an integer in [{low}, {high}], got {v!r}")
  if spec.first_seed + spec.seeds - 1 > MAX_SEED:
    fail("seeds", f"seeds {spec.first_seed} .. {spec.first_seed + spec.seeds - 1} "
         f"go past {MAX_SEED} (PRNG seeds are 32-bit)")
  for field, high in (("tsp_steps", MAX_TSP), ("max_waypoints", MAX_WAYPOINTS)):
    v = getattr(spec, field)
    if v is not None and (not _is_int(v) or not 1 <= v <= high):
      fail(field, f"must be an integer in [1, {high}] (or unset), got {v!r}")
  check_settings(spec.settings)
  if not _is_num(spec.competency_exponent) or spec.competency_exponent < 0:
    fail("competency_exponent", f"must be a number >= 0, got "
          f"{spec.competency_exponent!r}")
  if spec.routing not in ROUTINGS:
    fail("routing", f"must be one of {list(ROUTINGS)}, got {spec.routing!r}")
  if spec.mission is not None and spec.mission not in MISSION_MODES:
    fail("mission", f"must be one of {list(MISSION_MODES)} (or unset), got "
          f"{spec.mission!r}")
  lo_hi = spec.speed_range
  if (len(lo_hi) != 2 or not all(_is_num(v) for v in lo_hi)
      or not 0 < lo_hi[0] <= lo_hi[1]):
    fail("speed_range", f"must be [low, high] with 0 < low <= high, got {lo_hi!r}")
  lo_hi = spec.fov_cells_range
  if (len(lo_hi) != 2 or not all(_is_int(v) for v in lo_hi)
      or not 1 <= lo_hi[0] <= lo_hi[1] <= MAX_FOV_CELLS):
    fail("fov_cells_range", f"must be [low, high] integers with 1 <= low <= "
          f"high <= {MAX_FOV_CELLS}, got {lo_hi!r}")
  for field in ("dt_s", "max_time_s"):
    v = getattr(spec, field)
    if not _is_num(v) or v <= 0:
      fail(field, f"must be a number > 0, got {v!r}")
  if spec.mission is not None and not (
      spec.dt_s <= spec.max_time_s <= spec.dt_s * MAX_MISSION_STEPS):
    fail("max_time_s", f"must be from dt_s ({spec.dt_s!r} s) to "
         f"{MAX_MISSION_STEPS} steps of it, got {spec.max_time_s!r}")


def text(value) -> str:
  """One canonical text per value: what CSV cells hold and keys compare."""
  if isinstance(value, (bool, np.bool_)):
    return "true" if value else "false"
  if isinstance(value, (float, np.floating)):
    return repr(float(value))
  return str(value)


# ---------------------------------------------------------------- settings in


CONFIG_KEYS = ("maps", "sizes", "agents", "teams", "competency",
               "failure_rates", "seeds", "first_seed", "batch", "mission",
               "obstacles", "speed_range", "fov_cells_range", "dt_s",
               "max_time_s", "tsp_steps", "tsp_population", "tsp_children",
               "max_waypoints", "competency_exponent", "routing", "set", "out")
_LISTS = ("maps", "sizes", "agents", "teams", "competency", "failure_rates")


def read_config(path: str) -> dict:
  """A sweep config file: TOML (`.toml`) or flat YAML (`.yaml`/`.yml`).

  Both hold top-level `key = value` (`key: value`) entries from
  `CONFIG_KEYS`; lists as `[a, b]` (YAML also as `- item` lines). Paths in
  `maps` and `out` are relative to the file's folder.

  Args:
    path: the config file.

  Returns:
    Dict of the entries, paths resolved.

  Raises:
    ValueError: naming the file and the key of a bad entry.
  """
  path = os.fspath(path)
  ext = os.path.splitext(path)[1].lower()
  if ext == ".toml":
    try:
      with open(path, "rb") as f:
        data = tomllib.load(f)
    except OSError as e:
      raise ValueError(f"{path}: cannot read the file ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
      raise ValueError(f"{path}: not valid TOML ({e})") from None
  elif ext in (".yaml", ".yml"):
    data = flat_yaml.read_flat_yaml(path)
  else:
    raise ValueError(f"{path}: a sweep config must be .toml or .yaml, got {ext!r}")
  folder = os.path.dirname(os.path.abspath(path))
  out = {}
  for key, value in data.items():
    if key not in CONFIG_KEYS:
      raise ValueError(f"{path}: unknown key `{key}`; known: {', '.join(CONFIG_KEYS)}")
    if isinstance(value, dict) and key != "set":
      raise ValueError(f"{path}: `{key}`: expected a value or a list, got a table")
    if key == "maps":
      value = [v if not isinstance(v, str) or RANDOM_MAP.match(v)
               or os.path.isabs(v) else os.path.join(folder, v)
               for v in (value if isinstance(value, list) else [value])]
    if key == "out" and isinstance(value, str) and not os.path.isabs(value):
      value = os.path.join(folder, value)
    out[key] = value
  return out


def _as_bool(value, field):
  if isinstance(value, (bool, np.bool_)):
    return bool(value)
  text = str(value).strip().lower()
  if text in ("true", "yes", "on", "with", "1"):
    return True
  if text in ("false", "no", "off", "without", "0"):
    return False
  fail(field, f"expected true/false (or with/without), got {value!r}")


def _as_int(value, field):
  if _is_int(value):
    return int(value)
  if isinstance(value, str) and re.fullmatch(r"\s*-?\d+\s*", value):
    return int(value)
  fail(field, f"expected an integer, got {value!r}")


def _as_float(value, field):
  if _is_num(value):
    return float(value)
  try:
    out = float(value)
  except (TypeError, ValueError):
    fail(field, f"expected a number, got {value!r}")
  if not math.isfinite(out):
    fail(field, f"expected a finite number, got {value!r}")
  return out


def spec_from_options(options: dict) -> SweepSpec:
  """A `SweepSpec` from config entries / flags (values may be text).

  `sizes` (map sides N, random N x N maps) and `maps` (files or
  "random-HxW") both feed the map axis; with neither, random 32 x 32 maps.

  Args:
    options: entries named as in `CONFIG_KEYS` (`out` is ignored here).

  Returns:
    The validated spec.

  Raises:
    ValueError: naming the entry and the bad value.
  """
  o = dict(options)
  for key in o:
    if key not in CONFIG_KEYS:
      fail(key, "unknown sweep setting")
  for key in _LISTS + ("speed_range", "fov_cells_range"):
    if key in o and not isinstance(o[key], (list, tuple)):
      o[key] = [o[key]]
  kwargs = {}
  map_axis = [f"random-{_as_int(n, 'sizes')}x{_as_int(n, 'sizes')}"
              for n in o.get("sizes", [])]
  map_axis += [str(m) for m in o.get("maps", [])]
  if map_axis:
    kwargs["maps"] = tuple(map_axis)
  if "agents" in o:
    kwargs["agents"] = tuple(_as_int(v, "agents") for v in o["agents"])
  if "teams" in o:
    kwargs["teams"] = tuple(str(v) for v in o["teams"])
  if "competency" in o:
    kwargs["competency"] = tuple(_as_bool(v, "competency") for v in o["competency"])
  if "failure_rates" in o:
    kwargs["failure_rates"] = tuple(_as_float(v, "failure_rates")
                                    for v in o["failure_rates"])
  for key in ("seeds", "first_seed", "batch", "obstacles", "tsp_population",
              "tsp_children"):
    if o.get(key) is not None:
      kwargs[key] = _as_int(o[key], key)
  for key in ("tsp_steps", "max_waypoints"):
    if o.get(key) is not None:
      kwargs[key] = _as_int(o[key], key)
  for key in ("dt_s", "max_time_s", "competency_exponent"):
    if o.get(key) is not None:
      kwargs[key] = _as_float(o[key], key)
  if o.get("routing") is not None:
    kwargs["routing"] = str(o["routing"])
  if o.get("set"):
    kwargs["settings"] = parse_settings(o["set"])
  if o.get("mission") not in (None, "", "plan", "none", False):
    kwargs["mission"] = str(o["mission"])
  if "speed_range" in o:
    kwargs["speed_range"] = tuple(_as_float(v, "speed_range") for v in o["speed_range"])
  if "fov_cells_range" in o:
    kwargs["fov_cells_range"] = tuple(_as_int(v, "fov_cells_range")
                                      for v in o["fov_cells_range"])
  return SweepSpec(**kwargs)
