"""Plans out: JSON, CSV, ROS Path YAML per agent, GeoJSON and a PNG, as one folder.

`plan_files` computes and checks every output in memory first (numbers are
finite: strict JSON; file names fit the filesystem; every dense route stays
on free cells); `write_plan` then writes them into a temporary folder beside
the target and moves that folder into place whole (`durable.replace_folder`),
so the target holds the old plan or the new one, never a mix or a part. A
target folder that holds anything other than a plan's files is refused
rather than replaced.

Routes are exported twice: as the planner's waypoints in visiting order, and
as the dense collision-free route a robot drives (`formats.dense_path`: the
start, every turn of the grid path around walls, every waypoint; for a closed
tour, `tsp_objective = "cycle"`, the return leg back to the start).

Files:
  plan.json: `format` "kctss-plan", `version` 3, `frame_id`, `cell_size`,
    `origin` [x, y, yaw], `geo_origin` [lat, lon] or null, `tsp_objective`,
    `makespan_s`, `waf`, `agents`: per agent `name`, `speed_mps`, `fov_m`,
    `start` [x, y], `waypoints` [[x, y], ...] in visiting order,
    `arrival_s` (per waypoint, as the planner counts travel),
    `route_length_m`, `reversed`, `closed` (a closed tour), `return_s`
    (closed tours: back at the start), and the dense route: `path`
    [[x, y], ...], `path_s` (time along it at the agent's speed),
    `waypoint_index` (the pose of each waypoint in `path`), `path_length_m`;
    with a geo origin also `start_latlon`, `waypoints_latlon` and
    `path_latlon` (WGS84 degrees, [lat, lon]).
  plan.csv: one row per waypoint (index 0 = the start) with the agent's point
    count and the number of agents on every row, so a cut file is detected.
  route.csv: one row per pose of the dense route, with latitude/longitude
    columns (empty without a geo origin), time, kind (start, turn, waypoint,
    return) and the same counts as plan.csv.
  path_<name>.yaml: a nav_msgs/msg/Path message of the dense route (ROS 2 by
    default: header.stamp.sec / nanosec, no seq; ROS 1 with `ros=1`).
  plan.geojson: plans with a geo origin only: RFC 7946 FeatureCollection,
    [lon, lat]; per agent its route (LineString) and region (MultiPoint of
    its waypoints).
  plan.png: the map, clusters, dense routes and waypoints (needs matplotlib).
"""
from __future__ import annotations

import csv
import io as _stdio
import json
import math
import os
import re
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from kctss_jax import buckets, durable, geodesic, minmax_stage, stages, viz
from kctss_jax.errors import fail
from kctss_jax.formats import dense_path, geo
from kctss_jax.formats.plan_read import (CSV_COLUMNS, PLAN_FORMAT, PLAN_VERSION,
                                         ROUTE_CSV_COLUMNS)
from kctss_jax.formats.scenario_file import ScenarioSpec
from kctss_jax.types import Plan, PlannerConfig, Scenario

_PLAN_FILE = re.compile(r"plan\.(json|csv|png|geojson)|route\.csv|"
                        r"path_[A-Za-z0-9_.\-]+\.yaml")
_NAME_MAX = 255  # bytes of a file name on common filesystems


def _hop_lengths(scenario: Scenario, plan_: Plan, agent: int,
                 route: np.ndarray, max_los_cells: int,
                 closed: bool = False) -> np.ndarray:
  """Travel length of each hop of an agent's route, as the paper planner
  counts it (``routing="paper"``; minmax plans: `_minmax_hop_lengths`).

  The paper planner's route length is a path over the travel matrix of the
  agent's start and its waypoints (`geodesic.travel_matrix`); the hops are
  read off the same matrix, so they sum to `route_length_m` for an open
  path. With `closed`, one more hop: from the last waypoint back to the start.
  """
  if len(route) == 0:
    return np.zeros((0,))
  # Padded with blocked cells to a power-of-two size (few compiled sizes; a
  # blocked cell outside the map changes no distance).
  h, w = np.shape(scenario.free)
  free = np.zeros((buckets.pow2_at_least(h, 16), buckets.pow2_at_least(w, 16)), bool)
  free[:h, :w] = np.asarray(scenario.free)
  free = jnp.asarray(free)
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
  size = buckets.pow2_at_least(n, 8)  # few compiled sizes
  points = np.zeros((size, 2), np.float32)
  points[0], points[1:n] = start, wps
  mask = np.arange(size) < n
  start_dist = np.zeros((size,), np.float32)
  start_dist[1:n] = field[rc[:, 0], rc[:, 1]] + to_centre
  dist = np.asarray(geodesic.travel_matrix(points, mask, start_dist, free, cs,
                                           max_los_cells))
  order = np.arange(n)
  if closed:
    order = np.append(order, 0)
  return dist[order[:-1], order[1:]].astype(np.float64)


def _minmax_hop_lengths(scenario: Scenario, plan_: Plan,
                        config: PlannerConfig) -> list[np.ndarray]:
  """Every agent's hop lengths as the min-max stage counts them.

  The stage prices travel over one matrix per scenario among every start and
  waypoint (`minmax_stage.travel`: straight segments between near waypoints,
  paths through the geodesics of pivots and starts), which can be shorter
  than a path through the route's own points only. The same matrix is built
  here from the plan's waypoints (padding-invariant: the valid waypoints
  first), so the hops sum to the plan's `route_length_m`.

  Returns:
    Per agent, (n,) float64 metres of its n hops in visiting order (start to
    first waypoint first; a closed tour's return leg last).
  """
  routes = np.asarray(plan_.routes)
  mask = np.asarray(plan_.waypoint_mask)
  count = int(mask.sum())
  width = min(len(mask), buckets.pow2_quarters(max(count, 1)))
  xy = jnp.asarray(np.asarray(plan_.waypoints, np.float32)[:width])
  wmask = jnp.asarray(mask[:width])
  cs = jnp.asarray(scenario.cell_size, jnp.float32)
  rc = jnp.floor(xy / cs).astype(jnp.int32)[:, ::-1]
  start_rc = geodesic.cell_of(scenario.agents_xy, cs)
  fields = geodesic.distance_fields(scenario.free, start_rc, scenario.agent_mask, cs)
  centre = (start_rc[:, ::-1].astype(jnp.float32) + 0.5) * cs
  to_centre = jnp.linalg.norm(scenario.agents_xy - centre, axis=-1)
  start_dist = fields[:, rc[:, 0], rc[:, 1]] + to_centre[:, None]
  k = int(np.shape(scenario.speed_mps)[0])
  zeros_k = jnp.zeros((k,), jnp.float32)
  alloc = stages.Allocation(
      rc=rc, xy=xy, mask=wmask, start_dist=start_dist,
      assignment=jnp.full((width,), -1, jnp.int32),
      sizes=jnp.zeros((k,), jnp.int32), order=jnp.arange(width, dtype=jnp.int32),
      offset=jnp.zeros((k,), jnp.int32),
      los_tables=geodesic.line_of_sight_tables(scenario.free),
      area_m2=zeros_k, eta_used=zeros_k, eta_paper=zeros_k,
      iterations=jnp.zeros((), jnp.int32))
  batch1 = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], scenario)
  alloc1 = jax.tree_util.tree_map(lambda x: x[None], alloc)
  dist = np.asarray(minmax_stage.travel(batch1, alloc1, config.max_los_cells)[0],
                    np.float64)
  closed = config.tsp_objective == "cycle"
  out = []
  for a in range(k):
    route = routes[a][routes[a] >= 0]
    if len(route) == 0:
      out.append(np.zeros((0,)))
      continue
    nodes = np.concatenate([[a], k + route] + ([[a]] if closed else []))
    out.append(dist[nodes[:-1], nodes[1:]])
  return out


def _agent_record(gm, scenario, plan_, agent, k, config, dense,
                  minmax_hops=None) -> dict:
  routes = np.asarray(plan_.routes)
  route = routes[k][routes[k] >= 0]
  closed = bool(dense.closed)
  if minmax_hops is not None:
    hops = minmax_hops[k]
  else:
    hops = _hop_lengths(scenario, plan_, k, route, config.max_los_cells, closed)
  speed = float(scenario.speed_mps[k])
  times = np.cumsum(hops) / speed
  wps = gm.to_world(np.asarray(plan_.waypoints, np.float64)[route]).reshape(-1, 2)
  start = gm.to_world(np.asarray(scenario.agents_xy[k], np.float64))
  path = gm.to_world(dense.points).reshape(-1, 2)
  steps = np.hypot(*np.diff(dense.points, axis=0).T) if len(path) > 1 else np.zeros(0)
  path_s = np.concatenate([[0.0], np.cumsum(steps)]) / speed
  out = dict(name=agent.name, speed_mps=agent.speed_mps, fov_m=agent.fov_m,
             start=[float(v) for v in start], waypoints=wps.tolist(),
             arrival_s=times[:len(route)].tolist(),
             route_length_m=float(plan_.route_length_m[k]),
             reversed=bool(plan_.reversed_route[k]),
             closed=closed,
             path=path.tolist(), path_s=path_s.tolist(),
             waypoint_index=[int(i) for i in dense.waypoint_index],
             path_length_m=float(np.sum(steps)))
  if closed:
    out["return_s"] = float(times[-1])
  if gm.geo_origin is not None:
    out["start_latlon"] = geo.local_to_latlon(start, gm.geo_origin).tolist()
    out["waypoints_latlon"] = geo.local_to_latlon(wps, gm.geo_origin).reshape(-1, 2).tolist()
    out["path_latlon"] = geo.local_to_latlon(path, gm.geo_origin).reshape(-1, 2).tolist()
  return out


def check_finite(value, field: str = "plan") -> None:
  """Refuses NaN and infinities anywhere in a JSON-ready value.

  Raises:
    ValueError: naming the first field that is not finite.
  """
  if isinstance(value, float) and not math.isfinite(value):
    fail(field, f"is {value!r}, not a finite number (strict JSON has no "
         "NaN or Infinity); a speed or size too small for float32?")
  if isinstance(value, dict):
    for k, v in value.items():
      check_finite(v, f"{field}.{k}")
  elif isinstance(value, (list, tuple)):
    for i, v in enumerate(value):
      check_finite(v, f"{field}[{i}]")


def plan_routes(scenario: Scenario, plan_: Plan,
                config: PlannerConfig) -> list[dense_path.DenseRoute]:
  """Every agent's dense collision-free route (`formats.dense_path`), checked.

  A closed tour (`config.tsp_objective == "cycle"`) gets its return leg.

  Raises:
    ValueError: when a route would leave the free cells (it never should).
  """
  routes = dense_path.plan_dense_routes(
      scenario, plan_, closed=config.tsp_objective == "cycle",
      max_los_cells=config.max_los_cells)
  for k, r in enumerate(routes):
    if not dense_path.segments_on_free_cells(r.points, np.asarray(scenario.free),
                                             float(scenario.cell_size)):
      fail(f"agents[{k}].path", "leaves the free cells; not exported")
  return routes


def plan_record(spec: ScenarioSpec, scenario: Scenario, plan_: Plan,
                config: PlannerConfig | None = None,
                routes: list | None = None) -> dict:
  """The plan as a JSON-ready dict in the map's world frame (see module doc).

  Args:
    spec: the scenario file (names, frame).
    scenario: the `Scenario` that was planned (`spec.to_scenario()`).
    plan_: its unbatched `Plan`.
    config: the planner settings used (line-of-sight limit, closed tour);
      default `spec.planner_config()`.
    routes: the dense routes (`plan_routes`); computed when None.

  Returns:
    The record; every number in it is finite.

  Raises:
    ValueError: naming a field that is NaN or infinite.
  """
  config = config or spec.planner_config()
  routes = routes if routes is not None else plan_routes(scenario, plan_, config)
  gm = spec.grid_map
  minmax_hops = (_minmax_hop_lengths(scenario, plan_, config)
                 if config.routing == "minmax" else None)
  agents = [_agent_record(gm, scenario, plan_, agent, k, config, routes[k],
                          minmax_hops)
            for k, agent in enumerate(spec.team)]
  record = dict(format=PLAN_FORMAT, version=PLAN_VERSION, source=spec.source,
                frame_id=gm.frame_id, cell_size=gm.cell_size,
                origin=list(gm.origin),
                geo_origin=None if gm.geo_origin is None else list(gm.geo_origin),
                tsp_objective=config.tsp_objective,
                makespan_s=float(plan_.makespan_s), waf=float(plan_.waf),
                agents=agents)
  check_finite(record)
  return record


def plan_json(record: dict) -> str:
  """Strict JSON text of a plan record (NaN and infinities refused)."""
  check_finite(record)
  return json.dumps(record, indent=1, allow_nan=False) + "\n"


def plan_csv(record: dict) -> str:
  """CSV text: one row per point (index 0 = the start), world coordinates.

  Every row carries its agent's point count (`points`) and the number of
  agents (`agents`), which `plan_read.load_plan` checks, so a file cut at
  any byte is refused.
  """
  out = _stdio.StringIO()
  writer = csv.writer(out, lineterminator="\n")
  writer.writerow(CSV_COLUMNS)
  count = len(record["agents"])
  for k, a in enumerate(record["agents"]):
    points = [a["start"]] + list(a["waypoints"])
    times = [0.0] + list(a["arrival_s"])
    for i, ((x, y), t) in enumerate(zip(points, times)):
      writer.writerow([k, a["name"], i, len(points), repr(float(x)),
                       repr(float(y)), repr(float(t)),
                       repr(a["route_length_m"]), count])
  return out.getvalue()


def _path_of(a: dict):
  """(points (P, 2), times (P,), waypoint index (n,)) of an agent's record.

  Records without a dense path (version 1 and 2 files) give the straight
  hops: the start, then the waypoints.
  """
  if "path" in a:
    return (np.asarray(a["path"], np.float64).reshape(-1, 2),
            np.asarray(a["path_s"], np.float64), list(a["waypoint_index"]))
  points = np.array([a["start"]] + list(a["waypoints"]), np.float64)
  return points, np.array([0.0] + list(a["arrival_s"])), list(
      range(1, len(points)))


def route_csv(record: dict) -> str:
  """CSV text of the dense routes: one row per pose (index 0 = the start).

  Columns `ROUTE_CSV_COLUMNS`: world x, y; latitude, longitude (WGS84
  degrees, empty without a geo origin); `time_s` along the path at the
  agent's speed; `kind` start / turn / waypoint / return (the last pose of a
  closed tour, back at the start); `waypoint` the waypoint's number in
  plan.csv (1..n; 0 for the start and the return, -1 for turns). Like
  plan.csv every row carries its agent's pose count and the number of
  agents, so a cut file is refused (`plan_read.load_route_csv`).
  """
  out = _stdio.StringIO()
  writer = csv.writer(out, lineterminator="\n")
  writer.writerow(ROUTE_CSV_COLUMNS)
  count = len(record["agents"])
  origin = record.get("geo_origin")
  for k, a in enumerate(record["agents"]):
    points, times, index = _path_of(a)
    number = np.full(len(points), -1, np.int64)
    number[index] = np.arange(1, len(index) + 1)
    number[0] = 0
    kind = np.where(number > 0, "waypoint", "turn").astype(object)
    kind[0] = "start"
    if a.get("closed") and len(points) > 1:
      kind[-1], number[-1] = "return", 0
    latlon = (geo.local_to_latlon(points, origin).reshape(-1, 2) if origin
              else [("", "")] * len(points))
    for i in range(len(points)):
      lat, lon = latlon[i]
      writer.writerow([k, a["name"], i, len(points), repr(float(points[i, 0])),
                       repr(float(points[i, 1])),
                       lat if lat == "" else repr(float(lat)),
                       lon if lon == "" else repr(float(lon)),
                       repr(float(times[i])), kind[i], int(number[i]), count])
  return out.getvalue()


def _split_antimeridian(lonlat: np.ndarray) -> list[np.ndarray]:
  """A line of [lon, lat] cut where it crosses longitude 180 (RFC 7946 3.1.9).

  Each crossing becomes two parts that end and start on the antimeridian
  (at +-180, the latitude interpolated on the unwrapped longitudes).
  """
  parts, current = [], [lonlat[0]]
  for p, q in zip(lonlat[:-1], lonlat[1:]):
    d = q[0] - p[0]
    if abs(d) <= 180.0:
      current.append(q)
      continue
    edge = 180.0 if d < 0 else -180.0  # the side p is on
    q_unwrapped = q[0] + (360.0 if d < 0 else -360.0)
    t = (edge - p[0]) / (q_unwrapped - p[0])
    lat = p[1] + t * (q[1] - p[1])
    current.append(np.array([edge, lat]))
    parts.append(np.array(current))
    current = [np.array([-edge, lat]), q]
  parts.append(np.array(current))
  return parts


def _line_geometry(lonlat: np.ndarray) -> dict:
  if len(lonlat) < 2:
    return dict(type="Point", coordinates=lonlat[0].tolist())
  parts = _split_antimeridian(lonlat)
  if len(parts) == 1:
    return dict(type="LineString", coordinates=parts[0].tolist())
  return dict(type="MultiLineString", coordinates=[p.tolist() for p in parts])


def plan_geojson(record: dict) -> str | None:
  """GeoJSON (RFC 7946) of a plan made from latitude/longitude, or None.

  A FeatureCollection with two features per agent, coordinates
  [longitude, latitude] in WGS84 degrees:

  * `kind` "route": the dense route (a LineString from the start through
    every turn and waypoint; back to the start for a closed tour; a
    MultiLineString where it crosses longitude 180; a Point for an agent
    that does not move), with `name`, `speed_mps`, `fov_m`, `closed`,
    `path_length_m` and `time_s` (per position) as properties;
  * `kind` "region": the agent's waypoints (cell centres of the area it
    searches) as a MultiPoint, in visiting order.

  Returns:
    The JSON text, or None when the plan has no geo origin.
  """
  origin = record.get("geo_origin")
  if not origin:
    return None
  features = []
  for a in record["agents"]:
    points, times, _ = _path_of(a)
    lonlat = geo.local_to_latlon(points, origin).reshape(-1, 2)[:, ::-1]
    props = dict(name=a["name"], kind="route", speed_mps=a["speed_mps"],
                 fov_m=a["fov_m"], closed=bool(a.get("closed", False)),
                 path_length_m=float(a.get("path_length_m", 0.0)),
                 time_s=[float(t) for t in times])
    features.append(dict(type="Feature", geometry=_line_geometry(lonlat),
                         properties=props))
    wps = np.asarray(a["waypoints"], np.float64).reshape(-1, 2)
    region = geo.local_to_latlon(wps, origin).reshape(-1, 2)[:, ::-1]
    features.append(dict(
        type="Feature", geometry=dict(type="MultiPoint", coordinates=region.tolist()),
        properties=dict(name=a["name"], kind="region", waypoints=len(wps))))
  collection = dict(type="FeatureCollection", features=features)
  check_finite(collection, "geojson")
  return json.dumps(collection, allow_nan=False) + "\n"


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



def _stamp(t: float, ros: int) -> list[str]:
  secs = int(math.floor(t))
  nsecs = min(int(round((t - secs) * 1e9)), 999_999_999)
  if ros == 1:
    return [f"secs: {secs}", f"nsecs: {nsecs}"]
  return [f"sec: {secs}", f"nanosec: {nsecs}"]


def path_yaml(record: dict, agent: int, *, ros: int = 2) -> str:
  """One agent's dense route as a nav_msgs Path message in YAML.

  ROS 2 (`ros=2`, the default; what `ros2 topic pub` and Nav2 take):
  `header.stamp.sec` / `nanosec`, no `seq`. ROS 1 (`ros=1`, rostopic):
  `header.seq` and `stamp.secs` / `nsecs`. The poses are the dense
  collision-free route (`path` of the record: the start, every turn around
  walls and every waypoint; back at the start for a closed tour); a comment
  line names the poses that are waypoints (route order). Each pose faces the
  next point (the last keeps its arrival heading); each pose's stamp is its
  time along the path at the agent's speed, in seconds from the start.

  Args:
    record: from `plan_record`.
    agent: the agent's index.
    ros: 2 or 1.

  Returns:
    The YAML text.
  """
  if ros not in (1, 2):
    fail("ros", f"must be 1 or 2, got {ros!r}")
  a = record["agents"][agent]
  points, times, index = _path_of(a)
  yaw = _yaw_towards(points)
  frame = json.dumps(record["frame_id"])
  seq = (lambda i, pad: [f"{pad}seq: {i}"]) if ros == 1 else (lambda i, pad: [])
  lines = [f"# nav_msgs Path of {json.dumps(a['name'])}; waypoints at poses: "
           f"{', '.join(str(i) for i in index) or 'none'}"
           + ("; the last pose is the return to the start" if a.get("closed")
              and len(points) > 1 else "")]
  lines += ["header:"] + seq(0, "  ") + ["  stamp:"] + [
      "    " + s for s in _stamp(0.0, ros)] + [f"  frame_id: {frame}", "poses:"]
  for i, ((x, y), t, th) in enumerate(zip(points, times, yaw)):
    lines += ["  - header:"] + seq(i, "      ") + ["      stamp:"] + [
        "        " + s for s in _stamp(t, ros)] + [
        f"      frame_id: {frame}", "    pose:",
        "      position:", f"        x: {float(x)!r}", f"        y: {float(y)!r}",
        "        z: 0.0", "      orientation:", "        x: 0.0", "        y: 0.0",
        f"        z: {math.sin(th / 2)!r}", f"        w: {math.cos(th / 2)!r}"]
  return "\n".join(lines) + "\n"


def plan_png(spec: ScenarioSpec, scenario: Scenario, plan_: Plan,
             routes: list | None = None) -> bytes | None:
  """The map, clusters and dense routes as PNG bytes (None without matplotlib)."""
  fig = viz.new_figure((7, 7))
  if fig is None:
    return None
  ax = fig.add_subplot()
  viz.plot_plan(scenario, plan_, ax=ax, paths=None if routes is None else [
      r.points for r in routes], title=(
      f"{os.path.basename(spec.source)}: makespan {float(plan_.makespan_s):.1f} s, "
      f"WAF {float(plan_.waf):.2f}"))
  viz.plot_clusters(ax, scenario, plan_, spec.names)
  h, _ = spec.grid_map.shape
  if spec.grid_map.origin != (0.0, 0.0, 0.0) or spec.grid_map.geo_origin:
    ax.set_ylim(0, h * spec.grid_map.cell_size)  # y up, as the map's frame
    ax.set_xlabel("x (m, grid frame; add the map origin for world)")
  return viz.png_bytes(fig)


def _check_file_name(name: str) -> None:
  if len(name.encode()) > _NAME_MAX or not _PLAN_FILE.fullmatch(name):
    fail("agents.name", f"the output file {name[:40]!r}... is not a valid "
         f"file name (at most {_NAME_MAX} bytes of letters, digits, '_', '-', '.')")


def plan_files(spec: ScenarioSpec, scenario: Scenario, plan_: Plan, *,
               config: PlannerConfig | None = None, png: bool = True,
               ros: int = 2) -> dict[str, bytes]:
  """Every output file of a plan, computed and checked in memory.

  Args:
    spec: the scenario file.
    scenario: the planned `Scenario`.
    plan_: its unbatched `Plan`.
    config: planner settings used.
    png: also draw the figure (skipped without matplotlib).
    ros: 2 (default) or 1, the ROS version of the path files.

  Returns:
    File name -> bytes: plan.json, plan.csv, route.csv, path_<name>.yaml,
    plan.geojson (plans with a geo origin) and plan.png.

  Raises:
    ValueError: for a number that is not finite or a bad file name.
  """
  config = config or spec.planner_config()
  routes = plan_routes(scenario, plan_, config)
  record = plan_record(spec, scenario, plan_, config, routes)
  files = {"plan.json": plan_json(record).encode(),
           "plan.csv": plan_csv(record).encode(),
           "route.csv": route_csv(record).encode()}
  for k, a in enumerate(record["agents"]):
    files[f"path_{a['name']}.yaml"] = path_yaml(record, k, ros=ros).encode()
  geojson = plan_geojson(record)
  if geojson is not None:
    files["plan.geojson"] = geojson.encode()
  if png:
    image = plan_png(spec, scenario, plan_, routes)
    if image is not None:
      files["plan.png"] = image
  for name in files:
    _check_file_name(name)
  return files


def check_out_dir(out_dir) -> str:
  """Refuses an output folder that cannot take a plan, before planning.

  Accepted: a missing folder (its parent is created), an empty folder, or a
  folder holding only a plan's files (plan.json, plan.csv, plan.png,
  path_*.yaml), which is replaced whole.

  Returns:
    The folder as an absolute path.

  Raises:
    ValueError: naming the folder: a file, a folder with other files in it,
      the current folder or one above it, or a parent that cannot be written.
  """
  out_dir = os.path.abspath(os.fspath(out_dir))
  here = os.getcwd()
  if os.path.commonpath([out_dir, here]) == out_dir:
    fail(out_dir, "--out is the current folder or one above it; give a folder "
         "of its own")
  if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
    fail(out_dir, "--out is a file, not a folder")
  if os.path.isdir(out_dir):
    others = sorted(n for n in os.listdir(out_dir) if not _PLAN_FILE.fullmatch(n))
    if others:
      fail(out_dir, f"holds files that are not a plan's ({', '.join(others[:3])}"
           f"{', ...' if len(others) > 3 else ''}); give an empty folder or "
           "one with an older plan")
  parent = os.path.dirname(out_dir)
  probe = parent
  while not os.path.exists(probe):
    probe = os.path.dirname(probe)
  if not os.path.isdir(probe) or not os.access(probe, os.W_OK | os.X_OK):
    fail(out_dir, f"cannot write in {probe}")
  return out_dir


def write_folder(out_dir, files: dict[str, bytes]) -> dict[str, str]:
  """Writes files into a fresh folder and moves it into place as `out_dir`.

  Args:
    out_dir: the target folder (checked by `check_out_dir`).
    files: file name -> bytes.

  Returns:
    File name -> final path.

  Raises:
    ValueError: from `check_out_dir`.
    OSError: when the disk refuses a write; the old folder is then intact.
  """
  out_dir = check_out_dir(out_dir)
  parent = os.path.dirname(out_dir)
  os.makedirs(parent, exist_ok=True)
  staged = tempfile.mkdtemp(prefix="." + os.path.basename(out_dir) + ".new.",
                            dir=parent)
  try:
    for name, data in files.items():
      with open(os.path.join(staged, name), "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    durable.fsync_dir(os.path.join(staged, "x"))
    durable.replace_folder(staged, out_dir)
  except BaseException:
    if os.path.isdir(staged):
      for name in os.listdir(staged):
        os.remove(os.path.join(staged, name))
      os.rmdir(staged)
    raise
  return {name: os.path.join(out_dir, name) for name in files}


def write_plan(out_dir, spec: ScenarioSpec, scenario: Scenario, plan_: Plan, *,
               config: PlannerConfig | None = None, png: bool = True,
               ros: int = 2) -> dict[str, str]:
  """Writes plan.json, plan.csv, path_<name>.yaml and plan.png as one folder.

  Every output is computed and checked first (`plan_files`), then written
  into a temporary folder and moved into place whole (`write_folder`).

  Args:
    out_dir: output folder (created; an older plan in it is replaced whole).
    spec: the scenario file.
    scenario: the planned `Scenario`.
    plan_: its unbatched `Plan`.
    config: planner settings used.
    png: also draw the figure (needs matplotlib).
    ros: 2 (default) or 1, the ROS version of the path files.

  Returns:
    Dict of written file name -> path.
  """
  files = plan_files(spec, scenario, plan_, config=config, png=png, ros=ros)
  return write_folder(out_dir, files)


__all__ = ["CSV_COLUMNS", "PLAN_FORMAT", "PLAN_VERSION", "ROUTE_CSV_COLUMNS",
           "check_finite", "check_out_dir", "path_yaml", "plan_csv",
           "plan_files", "plan_geojson", "plan_json", "plan_png", "plan_record",
           "plan_routes", "route_csv", "write_folder", "write_plan"]
