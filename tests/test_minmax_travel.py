"""minmax_stage.travel against numpy: both methods, real paths, padding."""
import jax.numpy as jnp
import numpy as np
import pytest

import kctss_jax
from kctss_jax import geodesic, minmax_stage, scenario as scenario_lib, stages
from kctss_jax.types import PlannerConfig
from test_geodesic import segment_clear_ref
from test_geodesic_neighbours import neighbour_travel_ref

CONFIG = stages.without_options(PlannerConfig(max_waypoints=32))


def _scenario(seed, num_agents=3):
  rng = np.random.default_rng(seed)
  return scenario_lib.random_scenario(
      rng, height=12, width=12, num_agents=num_agents, num_obstacles=3,
      fov_cells_range=(3, 5))


def _alloc(batch):
  cov = stages.coverage(batch, CONFIG.entropy_threshold)
  return stages.allocate(batch, cov, None, CONFIG.max_waypoints, CONFIG)


def start_dist_ref(s, wp_xy):
  """(K, n) grid geodesic from each start's cell plus the leg to its centre."""
  cs = float(s.cell_size)
  xy = np.asarray(s.agents_xy, np.float64)
  starts = np.floor(xy[:, ::-1] / cs).astype(int)
  fields = np.asarray(geodesic.distance_fields(
      s.free, jnp.asarray(starts), s.agent_mask, s.cell_size), np.float64)
  rc = np.floor(wp_xy[:, ::-1] / cs).astype(int)
  off = np.linalg.norm(xy - (starts[:, ::-1] + 0.5) * cs, axis=1)
  sd = fields[:, rc[:, 0], rc[:, 1]] + off[:, None]
  return np.where(np.asarray(s.agent_mask)[:, None], sd, np.inf)


def numpy_travel(s, wp_xy):
  """(K + n, K + n) `minmax_stage.travel` (method "neighbours") in numpy:
  starts first; start -> waypoint the grid geodesic, waypoint -> waypoint
  `geodesic.neighbour_travel_matrix` with the starts as landmarks."""
  k, n = s.speed_mps.shape[0], wp_xy.shape[0]
  sd = start_dist_ref(s, wp_xy)
  ww, _, _ = neighbour_travel_ref(
      wp_xy, np.ones(n, bool), np.asarray(s.free), float(s.cell_size),
      CONFIG.max_los_cells, minmax_stage.TRAVEL_NEIGHBOURS,
      minmax_stage.TRAVEL_PIVOTS, sd, minmax_stage.TRAVEL_RELAX_ROUNDS)
  d = np.zeros((k + n, k + n))
  d[:k, k:] = np.minimum(sd, minmax_stage.UNREACHABLE_M)
  d[k:, :k] = d[:k, k:].T
  d[k:, k:] = np.minimum(ww, minmax_stage.UNREACHABLE_M)
  live = np.concatenate([np.asarray(s.agent_mask), np.ones(n, bool)])
  return np.where(live[:, None] & live[None, :], d, 0.0)


def test_travel_matches_numpy_and_is_made_of_real_paths():
  s = _scenario(1)
  batch = kctss_jax.stack([s])
  alloc = _alloc(batch)
  mask = np.asarray(alloc.mask[0])
  wp = np.asarray(alloc.xy[0])[mask].astype(np.float64)
  k, n = s.speed_mps.shape[0], wp.shape[0]
  assert n > minmax_stage.TRAVEL_NEIGHBOURS // 2
  nodes = np.concatenate([np.arange(k), k + np.flatnonzero(mask)])
  got = {m: np.asarray(minmax_stage.travel(batch, alloc, CONFIG.max_los_cells,
                                           m)[0])[np.ix_(nodes, nodes)]
         for m in minmax_stage.METHODS}
  np.testing.assert_allclose(got["neighbours"], numpy_travel(s, wp),
                             rtol=1e-5, atol=1e-4)
  sd = start_dist_ref(s, wp)
  euclid = np.linalg.norm(wp[:, None] - wp[None], axis=-1)
  for method, d in got.items():
    np.testing.assert_allclose(d[:k, k:], sd, rtol=1e-5, atol=1e-4,
                               err_msg=method)
    ww = d[k:, k:].astype(np.float64)
    np.testing.assert_array_equal(ww, ww.T)
    assert (ww >= euclid * (1 - 1e-6) - 1e-4).all(), method
  # Straight where a tested pair has line of sight: every pair for
  # "all_pairs", each waypoint's nearest for "neighbours".
  _, nbr, clear = neighbour_travel_ref(
      wp, np.ones(n, bool), np.asarray(s.free), float(s.cell_size),
      CONFIG.max_los_cells, minmax_stage.TRAVEL_NEIGHBOURS, 0, None, 0)
  for i, m in zip(*np.nonzero(clear)):
    np.testing.assert_allclose(got["neighbours"][k + i, k + nbr[i, m]],
                               euclid[i, nbr[i, m]], rtol=1e-5, atol=1e-5)
  for i in range(n):
    for j in range(n):
      if segment_clear_ref(wp[i], wp[j], np.asarray(s.free),
                           float(s.cell_size), CONFIG.max_los_cells):
        np.testing.assert_allclose(got["all_pairs"][k + i, k + j],
                                   euclid[i, j], rtol=1e-5, atol=1e-5)


def test_travel_is_the_same_at_any_waypoint_width():
  # The planner cuts the waypoint axis to the batch's largest count: the
  # valid waypoints come first, and the matrix does not see the padding.
  batch = kctss_jax.stack([_scenario(2)])
  alloc = _alloc(batch)
  mask = np.asarray(alloc.mask)
  count = int(mask.sum(1).max())
  assert count < mask.shape[1] and (mask[:, :count].sum(1) == mask.sum(1)).all()
  part = alloc.replace(rc=alloc.rc[:, :count], xy=alloc.xy[:, :count],
                       mask=alloc.mask[:, :count],
                       start_dist=alloc.start_dist[:, :, :count])
  wide = np.asarray(minmax_stage.travel(batch, alloc, CONFIG.max_los_cells))
  cut = np.asarray(minmax_stage.travel(batch, part, CONFIG.max_los_cells))
  v = cut.shape[1]
  np.testing.assert_array_equal(wide[:, :v, :v], cut)
  assert (wide[:, v:] == 0).all()


def test_travel_in_chunks_equals_one_call(monkeypatch):
  # Chunks of two scenarios over three: the last one overlaps the first.
  batch = kctss_jax.stack([_scenario(seed) for seed in (1, 2, 3)])
  alloc = _alloc(batch)
  whole = np.asarray(minmax_stage.travel(batch, alloc, CONFIG.max_los_cells))
  v = whole.shape[1]
  for per_call in (1, 2):
    monkeypatch.setattr(minmax_stage, "TRAVEL_CHUNK_ENTRIES", per_call * v * v)
    got = np.asarray(minmax_stage.travel(batch, alloc, CONFIG.max_los_cells))
    np.testing.assert_array_equal(got, whole)


def test_travel_method_is_checked():
  batch = kctss_jax.stack([_scenario(1)])
  with pytest.raises(ValueError, match="method.*'dense'"):
    minmax_stage.travel(batch, _alloc(batch), CONFIG.max_los_cells, "dense")
