"""Checks of `routing.solve`'s inputs at the numpy edge, before tracing."""
from __future__ import annotations

import jax
import numpy as np

from kctss_jax.errors import fail


def _concrete(x) -> bool:
  """True when ``x`` holds values (not a tracer)."""
  return not isinstance(x, jax.core.Tracer)


def check_config(config) -> None:
  """Refuses settings the solver cannot run."""
  if config.objective not in ("path", "cycle"):
    fail("config.objective", f"must be 'path' or 'cycle', got {config.objective!r}")
  for name in ("restarts", "candidates", "neighbours", "improve_steps",
               "ruin_size"):
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
      fail(f"config.{name}", f"must be an int >= 1, got {value!r}")
  for name in ("kmeans_iters", "region_starts", "region_sweeps",
               "moves_per_point", "rounds", "perturb",
               "perturb_moves", "others", "ruin_min", "kick_work",
               "max_kicks", "ga_finish"):
    value = getattr(config, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
      fail(f"config.{name}", f"must be an int >= 0, got {value!r}")
  slack = config.accept_slack
  if (isinstance(slack, bool) or not isinstance(slack, (int, float))
      or not 0.0 <= slack < 1.0):
    fail("config.accept_slack", f"must be a number in [0, 1), got {slack!r}")
  if config.kick_rounds not in ("all", "last"):
    fail("config.kick_rounds",
         f"must be 'all' or 'last', got {config.kick_rounds!r}")
  for name in ("ga_start", "team_moves"):
    value = getattr(config, name)
    if not isinstance(value, bool):
      fail(f"config.{name}", f"must be a bool, got {value!r}")
  check_capacity(config)


def check_capacity(config) -> None:
  """Refuses a route capacity that is not a positive int or None."""
  cap = config.tsp_capacity
  if cap is not None and (not isinstance(cap, int) or cap < 1):
    fail("config.tsp_capacity", f"must be None or an int >= 1, got {cap!r}")


def check_inputs(points_xy, starts_xy, speed_mps, point_mask, agent_mask,
                 travel_m) -> None:
  """Checks shapes always, values where they are concrete.

  Raises:
    ValueError: naming the field and the bad value.
  """
  shape = lambda x: tuple(np.shape(x))
  p, s, v = shape(points_xy), shape(starts_xy), shape(speed_mps)
  if len(p) != 3 or p[2] != 2:
    fail("points_xy", f"must have shape (B, N, 2), got {p}")
  if len(s) != 3 or s[2] != 2 or s[0] != p[0]:
    fail("starts_xy", f"must have shape ({p[0]}, K, 2), got {s}")
  if s[1] < 1:
    fail("starts_xy", f"needs at least one agent, got shape {s}")
  batch, n, k = p[0], p[1], s[1]
  if v != (batch, k):
    fail("speed_mps", f"must have shape {(batch, k)}, got {v}")
  if point_mask is not None and shape(point_mask) != (batch, n):
    fail("point_mask", f"must have shape {(batch, n)}, got {shape(point_mask)}")
  if agent_mask is not None and shape(agent_mask) != (batch, k):
    fail("agent_mask", f"must have shape {(batch, k)}, got {shape(agent_mask)}")
  if travel_m is not None and shape(travel_m) != (batch, k + n, k + n):
    fail("travel_m",
         f"must have shape {(batch, k + n, k + n)} (starts, then points), "
         f"got {shape(travel_m)}")
  # No limit on the number of points: a route longer than the ordering's
  # capacity (`order.MAX_ROUTE`) keeps the order the moves give it.
  arrays = (points_xy, starts_xy, speed_mps, point_mask, agent_mask, travel_m)
  if not all(x is None or _concrete(x) for x in arrays):
    return
  pm = (np.ones((batch, n), bool) if point_mask is None
        else np.asarray(point_mask, bool))
  am = (np.ones((batch, k), bool) if agent_mask is None
        else np.asarray(agent_mask, bool))
  for name, x, m in (("points_xy", points_xy, pm), ("starts_xy", starts_xy, am)):
    x = np.asarray(x, np.float64)
    bad = ~np.isfinite(x).all(-1) & m
    if bad.any():
      b, i = np.argwhere(bad)[0]
      fail(name, f"must be finite, got {x[b, i].tolist()} at [{b}, {i}]")
  speed = np.asarray(speed_mps, np.float64)
  bad = ~(np.isfinite(speed) & (speed > 0)) & am
  if bad.any():
    b, i = np.argwhere(bad)[0]
    fail("speed_mps", f"must be finite and > 0, got {speed[b, i]} at [{b}, {i}]")
  none = pm.any(1) & ~am.any(1)
  if none.any():
    b = int(np.flatnonzero(none)[0])
    fail("agent_mask", f"all False in instance {b}, which has "
         f"{int(pm[b].sum())} points to visit")
  if travel_m is None:
    return
  t = np.asarray(travel_m, np.float64)
  nodes = np.concatenate([am, pm], axis=1)
  pair = nodes[:, :, None] & nodes[:, None, :]
  for what, bad in (("NaN", np.isnan(t) & pair),
                    ("negative", (t < 0) & pair)):
    if bad.any():
      b, i, j = np.argwhere(bad)[0]
      fail("travel_m", f"{what} entry {t[b, i, j]} at [{b}, {i}, {j}]")
  diff = np.abs(t - np.swapaxes(t, 1, 2))
  asym = (diff > 1e-5 * np.maximum(np.abs(t), 1.0)) & pair
  asym &= ~(np.isinf(t) & np.isinf(np.swapaxes(t, 1, 2)))
  if asym.any():
    b, i, j = np.argwhere(asym)[0]
    fail("travel_m", f"not symmetric: [{b}, {i}, {j}] = {t[b, i, j]} but "
         f"[{b}, {j}, {i}] = {t[b, j, i]}")
  # Every valid node must reach every other: a point cut off from a start
  # (or from the other points) has no finite route.
  cut = np.isinf(t) & pair
  cut[:, :k, :k] = False   # start to start never travelled
  if cut.any():
    b, i, j = np.argwhere(cut)[0]
    fail("travel_m", f"infinite entry at [{b}, {i}, {j}]: node {j} cannot be "
         f"reached from node {i} (nodes are the {k} starts, then the points)")
