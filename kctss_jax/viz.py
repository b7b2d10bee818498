"""Matplotlib figures of scenarios and plans (imported only where plotting)."""
from __future__ import annotations

import numpy as np

from kctss_jax.types import Plan, Scenario


def plot_plan(scenario: Scenario, plan: Plan, ax=None, *, title: str | None = None):
  """Draws the map, each agent's waypoints and route, and the starts.

  Args:
    scenario: an unbatched `Scenario`.
    plan: its unbatched `Plan`.
    ax: a matplotlib Axes (a new figure when None).
    title: optional title.

  Returns:
    The Axes.
  """
  import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top
  if ax is None:
    _, ax = plt.subplots(figsize=(7, 7))
  free = np.asarray(scenario.free)
  prior = np.asarray(scenario.prior)
  cs = float(scenario.cell_size)
  h, w = free.shape
  extent = (0, w * cs, h * cs, 0)
  shade = np.where(free, 1.0 - 0.5 * (prior > 0), 0.25)
  ax.imshow(shade, cmap="gray", vmin=0, vmax=1, extent=extent, interpolation="nearest")
  live = np.asarray(scenario.agent_mask)
  xy = np.asarray(scenario.agents_xy)
  wps = np.asarray(plan.waypoints)
  routes = np.asarray(plan.routes)
  colours = plt.cm.tab20(np.linspace(0, 1, max(int(live.sum()), 1)))
  for k in np.flatnonzero(live):
    route = routes[k][routes[k] >= 0]
    colour = colours[k % len(colours)]
    path = np.concatenate([xy[k:k + 1], wps[route]]) if len(route) else xy[k:k + 1]
    ax.plot(path[:, 0], path[:, 1], "-", color=colour, lw=1.2)
    ax.plot(wps[route, 0], wps[route, 1], ".", color=colour, ms=3)
    ax.plot(xy[k, 0], xy[k, 1], "*", color=colour, ms=12, mec="k")
  ax.set_xlim(0, w * cs)
  ax.set_ylim(h * cs, 0)
  ax.set_xlabel("x (m)")
  ax.set_ylabel("y (m)")
  ax.set_title(title or f"makespan {float(plan.makespan_s):.1f} s, WAF {float(plan.waf):.2f}")
  return ax
