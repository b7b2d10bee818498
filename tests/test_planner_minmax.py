"""The planner with routing="minmax": split, routes and lengths against numpy,
the core's guarantee, padding; routing="paper" against the stage composition."""
import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kctss_jax
from kctss_jax import buckets, minmax_stage, planner, scenario as scenario_lib
from kctss_jax import selection, stages
from kctss_jax.types import PlannerConfig
from test_minmax_travel import numpy_travel

# One fixed waypoint capacity keeps every plan of this file in one shape.
FAST = PlannerConfig(tsp=kctss_jax.TSPConfig(steps=8, population=2, children=2),
                     max_waypoints=32)
MINMAX = dataclasses.replace(FAST, routing="minmax")


def _scenario(seed, num_agents=3):
  rng = np.random.default_rng(seed)
  return scenario_lib.random_scenario(
      rng, height=12, width=12, num_agents=num_agents, num_obstacles=3,
      fov_cells_range=(3, 5))


def _numpy_travel(s, wp_xy):
  """(K + n, K + n) travel in numpy, as `minmax_stage.travel` defines it
  (`test_minmax_travel.numpy_travel`), and the straight-line lengths between
  the nodes (a lower bound: every entry is a real path)."""
  xy = np.concatenate([np.asarray(s.agents_xy, np.float64), wp_xy])
  return (numpy_travel(s, wp_xy),
          np.linalg.norm(xy[:, None] - xy[None], axis=-1))


def _core(s, key):
  """The stages of a minmax plan, run one by one: allocation, core routes
  and the start they improved."""
  batch = kctss_jax.stack([s])
  cov = stages.coverage(batch, MINMAX.entropy_threshold)
  config = stages.without_options(MINMAX)
  alloc = stages.allocate(batch, cov, None, MINMAX.max_waypoints, config)
  dist = minmax_stage.travel(batch, alloc, config.max_los_cells)
  out, start = minmax_stage.solve(
      batch, alloc, dist, key[None],
      minmax_stage.routing_config(config.tsp_objective))
  return alloc, out, start


def test_minmax_plan_visits_every_waypoint_once_with_numpy_lengths():
  s = _scenario(1)
  key = jax.random.key(0)
  p = planner.plan(s, key, MINMAX)
  alloc, out, start = _core(s, key)
  k = s.speed_mps.shape[0]
  t = planner.trim(p, k)
  n = t["waypoints"].shape[0]
  assert n > k
  # Each waypoint exactly once, in its owner's route.
  visited = np.concatenate(t["routes"])
  np.testing.assert_array_equal(np.sort(visited), np.arange(n))
  for a in range(k):
    np.testing.assert_array_equal(np.sort(t["routes"][a]),
                                  np.flatnonzero(t["assignment"] == a))
  # Lengths of the routes as flown (selection's direction) over numpy travel.
  d, full = _numpy_travel(s, t["waypoints"].astype(np.float64))
  for a in range(k):
    seq = [a] + [k + w for w in t["routes"][a]]
    hops = list(zip(seq[:-1], seq[1:]))
    want = sum(d[i, j] for i, j in hops)
    np.testing.assert_allclose(t["route_length_m"][a], want, rtol=1e-4, atol=1e-3)
    assert t["route_length_m"][a] >= sum(full[i, j] for i, j in hops) - 1e-3
  speed = np.asarray(s.speed_mps)
  np.testing.assert_allclose(t["makespan_s"], np.max(t["route_length_m"] / speed),
                             rtol=1e-6)
  # The areas of the new split add up to the clustering's covered area.
  np.testing.assert_allclose(t["allocated_area_m2"].sum(),
                             float(np.asarray(alloc.area_m2).sum()), rtol=1e-5)
  for a in range(k):
    if not len(t["routes"][a]):
      assert t["allocated_area_m2"][a] == 0
  # The core never ends worse than its start; the plan flies its routes.
  assert float(out.makespan_s[0]) <= float(start.makespan_s[0]) * (1 + 1e-6)
  flown = np.where(np.asarray(p.reversed_route)[:, None],
                   np.asarray(selection.reverse_routes(out.routes[0])),
                   np.asarray(out.routes[0]))
  # The planner routes at a finer capacity than the waypoints' (the same
  # routes: only -1 padding differs).
  routes = np.asarray(p.routes)
  width = min(routes.shape[1], flown.shape[1])
  np.testing.assert_array_equal(routes[:, :width], flown[:, :width])
  assert (routes[:, width:] == -1).all() and (flown[:, width:] == -1).all()
  np.testing.assert_array_equal(np.asarray(p.assignment), np.asarray(out.assignment[0]))


def test_minmax_alone_equals_row_of_padded_batch():
  s = _scenario(1)
  other = _scenario(4, num_agents=4)
  key = jax.random.key(9)
  alone = planner.plan(s, key, MINMAX)
  keys = jnp.stack([key, jax.random.key(10)])
  both = planner.plan_batch(kctss_jax.stack([s, other]), keys, MINMAX)
  row = jax.tree_util.tree_map(lambda x: x[0], both)
  a, b = planner.trim(alone, 3), planner.trim(row, 3)
  for name in a:
    if name == "routes":
      for ra, rb in zip(a[name], b[name]):
        np.testing.assert_array_equal(ra, rb)
    else:
      np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_small_batches_run_their_chunks_on_one_thread(monkeypatch):
  monkeypatch.setattr(minmax_stage, "STAGE_THREADS", 2)
  monkeypatch.setattr(os, "cpu_count", lambda: 2)
  assert minmax_stage.stage_threads(minmax_stage.STAGE_THREADS_FROM - 1) == 1
  assert minmax_stage.stage_threads(minmax_stage.STAGE_THREADS_FROM) == 2
  monkeypatch.setattr(os, "cpu_count", lambda: 1)
  assert minmax_stage.stage_threads(minmax_stage.STAGE_THREADS_FROM) == 1


@pytest.mark.parametrize("threads", [1, 2])
def test_minmax_batch_in_chunks_equals_the_whole_batch(monkeypatch, threads):
  scenarios = [_scenario(seed) for seed in (2, 5, 7)]
  batch = kctss_jax.stack(scenarios)
  key = jax.random.key(3)
  monkeypatch.setattr(minmax_stage, "stage_threads", lambda b: 1)
  whole = planner.plan_batch(batch, key, MINMAX)
  # Room for two scenarios' travel per chunk: chunks of 2 (the last padded)
  # one after another, or chunks of 1 on two threads side by side.
  v = batch.agent_mask.shape[1] + whole.waypoint_mask.shape[1]
  monkeypatch.setattr(minmax_stage, "STAGE_CHUNK_ENTRIES", 2 * v * v)
  monkeypatch.setattr(minmax_stage, "stage_threads", lambda b: threads)
  assert minmax_stage.chunk_size(3, v, threads) == 2 // threads
  chunked = planner.plan_batch(batch, key, MINMAX)
  for name, value in whole.items():
    np.testing.assert_array_equal(np.asarray(value), np.asarray(chunked[name]),
                                  err_msg=name)


def test_minmax_routes_are_as_wide_as_the_longest_route_rung():
  plan = planner.plan_batch(kctss_jax.stack([_scenario(2), _scenario(5)]),
                            jax.random.key(3), MINMAX)
  longest = int(np.max(np.sum(np.asarray(plan.routes) >= 0, axis=-1)))
  capacity = plan.waypoint_mask.shape[-1]
  assert plan.routes.shape[-1] == min(buckets.pow2_or_half(longest), capacity)
  assert plan.routes.shape[-1] < capacity


def _paper_reference(batch, keys, config):
  """The planner's composition before the routing option (no stage-2 options)."""
  cov = stages.coverage(batch, config.entropy_threshold)
  alloc = stages.allocate(batch, cov, None, config.max_waypoints, config)
  sizes = np.asarray(alloc.sizes)
  live = np.asarray(batch.agent_mask)
  routes, fwd, rev = stages.route(batch, alloc, keys, sizes, live, config)
  fov_cells = np.asarray(batch.fov_m) / np.asarray(batch.cell_size)[:, None]
  max_radius = int(np.ceil(np.max(np.where(live, fov_cells, 0)) / 2.0))
  return stages.select(batch, alloc, jnp.asarray(routes), jnp.asarray(fwd),
                       jnp.asarray(rev), max_radius, config)


def test_paper_routing_is_the_stage_composition_bit_for_bit():
  batch = kctss_jax.stack([_scenario(1)])
  keys = jax.random.key(0)[None]
  got = planner.plan_batch(batch, keys, dataclasses.replace(FAST, routing="paper"))
  want = _paper_reference(batch, keys, FAST)
  for name in want.keys():
    np.testing.assert_array_equal(np.asarray(got[name]), np.asarray(want[name]),
                                  err_msg=name)


def test_routing_value_is_checked():
  with pytest.raises(ValueError, match="config.routing.*'fastest'"):
    planner.plan(_scenario(1), jax.random.key(0),
                 dataclasses.replace(FAST, routing="fastest"))
