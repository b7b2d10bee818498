"""Tests of the min-max routing core against plain numpy references."""
import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kctss_jax import routing
from kctss_jax.types import TSPConfig

# Tiny effort: cheap to compile and run, still every stage (k-means start,
# moves, ruin and recreate, re-ordering, restarts).
_TSP = TSPConfig(population=3, children=2, steps=0, steps_per_node=4,
                 moves_per_round=4, kick_span=3, chunk=16)


def _config(objective="path", rounds=2, team=True):
  return routing.RoutingConfig(objective=objective, restarts=2, kmeans_iters=3,
                               rounds=rounds, moves_per_point=2, candidates=4,
                               neighbours=4, perturb=2, ruin_size=3,
                               perturb_moves=2, team_moves=team, tsp=_TSP)


def team(rng, batch, n, k, shared=False):
  pts = (rng.random((batch, n, 2)) * 100).astype(np.float32)
  if shared:
    starts = np.broadcast_to(rng.random((batch, 1, 2)) * 100, (batch, k, 2))
  else:
    starts = rng.random((batch, k, 2)) * 100
  speed = rng.uniform(0.5, 2.0, (batch, k))
  return pts, starts.astype(np.float32), speed.astype(np.float32)


def travel_matrix(pts, starts):
  xy = np.concatenate([starts, pts], axis=1).astype(np.float64)
  return np.linalg.norm(xy[:, :, None] - xy[:, None], axis=-1)


def reference_length(travel, k, agent, route, objective):
  """Route length by plain summation over travel (starts first, then points)."""
  nodes = [agent] + [k + p for p in route]
  length = sum(travel[a, b] for a, b in zip(nodes[:-1], nodes[1:]))
  if objective == "cycle" and route:
    length += travel[nodes[-1], agent]
  return length


def check_routes(out, b, pts_mask, agent_mask, travel, speed, objective):
  """Every valid point once, in its agent's route; lengths and times match."""
  k = agent_mask.shape[0]
  routes = np.asarray(out.routes[b])
  assignment = np.asarray(out.assignment[b])
  seen = []
  for a in range(k):
    row = routes[a]
    count = int((row >= 0).sum())
    assert (row[:count] >= 0).all() and (row[count:] == -1).all()
    route = row[:count].tolist()
    if not agent_mask[a]:
      assert route == []
    assert all(assignment[p] == a for p in route)
    seen += route
    want = reference_length(travel, k, a, route, objective)
    np.testing.assert_allclose(out.route_length_m[b, a], want, rtol=1e-4,
                               atol=1e-3)
    want_t = want / speed[a] if agent_mask[a] else 0.0
    np.testing.assert_allclose(out.route_time_s[b, a], want_t, rtol=1e-4,
                               atol=1e-3)
  assert sorted(seen) == np.flatnonzero(pts_mask).tolist()
  assert (assignment[~pts_mask] == -1).all()
  np.testing.assert_allclose(out.makespan_s[b], np.max(out.route_time_s[b]),
                             rtol=0)


@pytest.mark.parametrize("team_moves", [False, True])
def test_routes_are_valid_and_never_worse_than_the_start(team_moves):
  rng = np.random.default_rng(0)
  pts, starts, speed = team(rng, 3, 11, 3)
  pts[2], starts[2] = pts[0], np.broadcast_to(starts[0, :1], (3, 2))  # shared start
  keys = jax.random.split(jax.random.key(1), 3)
  out, start = routing.solve_with_start(pts, starts, speed, keys,
                                        config=_config(team=team_moves))
  travel = travel_matrix(pts, starts)
  for b in range(3):
    check_routes(out, b, np.ones(11, bool), np.ones(3, bool), travel[b],
                 speed[b], "path")
    check_routes(start, b, np.ones(11, bool), np.ones(3, bool), travel[b],
                 speed[b], "path")
  assert (np.asarray(out.makespan_s) <= np.asarray(start.makespan_s)).all()


def _padded(pts, starts, speed, rng, extra_n, extra_k):
  """Same instances with masked points and agents inserted at random places."""
  batch, n, _ = pts.shape
  k = starts.shape[1]
  pos_p = np.sort(rng.choice(n + extra_n, n, replace=False))
  pos_a = np.sort(rng.choice(k + extra_k, k, replace=False))
  big_p = rng.random((batch, n + extra_n, 2)).astype(np.float32) * 1e3
  big_p[:, pos_p] = pts
  big_s = np.full((batch, k + extra_k, 2), np.nan, np.float32)
  big_s[:, pos_a] = starts
  big_v = np.full((batch, k + extra_k), -1.0, np.float32)
  big_v[:, pos_a] = speed
  pm = np.zeros((batch, n + extra_n), bool)
  pm[:, pos_p] = True
  am = np.zeros((batch, k + extra_k), bool)
  am[:, pos_a] = True
  return big_p, big_s, big_v, pm, am, pos_p, pos_a


def test_alone_equals_padded_batch():
  rng = np.random.default_rng(2)
  pts, starts, speed = team(rng, 2, 8, 2)
  keys = jax.random.split(jax.random.key(3), 2)
  alone = routing.solve(pts[:1], starts[:1], speed[:1], keys[:1],
                        config=_config())
  big = _padded(pts, starts, speed, rng, 3, 1)
  big_p, big_s, big_v, pm, am, pos_p, pos_a = big
  # Three rows: another instance, ours, and ours again with its own key.
  rows = [1, 0, 0]
  padded = routing.solve(big_p[rows], big_s[rows], big_v[rows],
                         keys[np.array([1, 0, 0])], point_mask=pm[rows],
                         agent_mask=am[rows], config=_config())
  for row in (1, 2):
    np.testing.assert_array_equal(padded.makespan_s[row], alone.makespan_s[0])
    np.testing.assert_array_equal(padded.route_length_m[row][pos_a],
                                  alone.route_length_m[0])
    routes = np.asarray(padded.routes[row])[pos_a]
    mapped = np.where(alone.routes[0] >= 0,
                      pos_p[np.maximum(np.asarray(alone.routes[0]), 0)], -1)
    np.testing.assert_array_equal(routes[:, :8], mapped)
    assert (routes[:, 8:] == -1).all()


@settings(max_examples=4, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), shared=st.booleans())
def test_padded_routes_match_numpy_reference(seed, shared):
  rng = np.random.default_rng(seed)
  pts, starts, speed = team(rng, 3, 8, 2, shared)
  big_p, big_s, big_v, pm, am, _, _ = _padded(pts, starts, speed, rng, 3, 1)
  out, start = routing.solve_with_start(
      big_p, big_s, big_v, jax.random.key(seed % 1000), point_mask=pm,
      agent_mask=am, config=_config())
  travel = travel_matrix(np.nan_to_num(big_p), np.nan_to_num(big_s))
  for b in range(3):
    check_routes(out, b, pm[b], am[b], travel[b], big_v[b], "path")
  # Moves and perturbations never leave the team slower than its start.
  assert (np.asarray(out.makespan_s) <= np.asarray(start.makespan_s)).all()


def test_cycle_counts_the_return_leg_and_uses_travel_m():
  rng = np.random.default_rng(4)
  pts, starts, speed = team(rng, 3, 11, 3)
  # Detour-like travel: straight line times a symmetric factor >= 1.
  travel = travel_matrix(pts, starts)
  factor = 1 + rng.random(travel.shape)
  travel = (travel * (factor + np.swapaxes(factor, 1, 2)) / 2).astype(np.float32)
  # Row 2 has one valid point: its cycle is the way there and back.
  mask = np.ones((3, 11), bool)
  mask[2, 1:] = False
  out = routing.solve(pts, starts, speed, jax.random.key(0), travel_m=travel,
                      point_mask=mask, config=_config("cycle"))
  for b in range(3):
    check_routes(out, b, mask[b], np.ones(3, bool),
                 travel[b].astype(np.float64), speed[b], "cycle")
  a = int(out.assignment[2, 0])
  np.testing.assert_allclose(out.route_length_m[2, a], 2 * travel[2, a, 3],
                             rtol=1e-6)


def _base():
  rng = np.random.default_rng(5)
  return team(rng, 2, 5, 2)


@pytest.mark.parametrize("change, field", [
    (lambda a: dict(a, points_xy=a["points_xy"][:, :, :1]), "points_xy"),
    (lambda a: dict(a, starts_xy=a["starts_xy"][:1]), "starts_xy"),
    (lambda a: dict(a, speed_mps=a["speed_mps"][:, :1]), "speed_mps"),
    (lambda a: dict(a, points_xy=np.where(np.arange(5)[None, :, None] == 2,
                                          np.nan, a["points_xy"])),
     "points_xy"),
    (lambda a: dict(a, speed_mps=a["speed_mps"] * np.array([1, 0])), "speed_mps"),
    (lambda a: dict(a, agent_mask=np.zeros((2, 2), bool)), "agent_mask"),
    (lambda a: dict(a, point_mask=np.ones((2, 4), bool)), "point_mask"),
    (lambda a: dict(a, travel_m=-a["travel_m"]), "travel_m"),
    (lambda a: dict(a, travel_m=a["travel_m"] + np.triu(np.ones((7, 7)))),
     "travel_m"),
    (lambda a: dict(a, travel_m=np.where(np.eye(7, k=3) > 0, np.inf,
                                         a["travel_m"])), "travel_m"),
])
def test_bad_inputs_name_the_field(change, field):
  pts, starts, speed = _base()
  args = dict(points_xy=pts, starts_xy=starts, speed_mps=speed,
              travel_m=travel_matrix(pts, starts))
  args = change(args)
  with pytest.raises(ValueError, match=field):
    routing.solve(key=jax.random.key(0), config=_config(), **args)


def test_bad_config_names_the_field():
  pts, starts, speed = _base()
  with pytest.raises(ValueError, match="config.objective"):
    routing.solve(pts, starts, speed, jax.random.key(0),
                  config=routing.RoutingConfig(objective="loop"))
  with pytest.raises(ValueError, match="config.restarts"):
    routing.solve(pts, starts, speed, jax.random.key(0),
                  config=routing.RoutingConfig(restarts=0))
  with pytest.raises(ValueError, match="config.others"):
    routing.solve(pts, starts, speed, jax.random.key(0),
                  config=routing.RoutingConfig(others=-1))
  with pytest.raises(ValueError, match="config.team_moves"):
    routing.solve(pts, starts, speed, jax.random.key(0),
                  config=routing.RoutingConfig(team_moves=1))
  with pytest.raises(ValueError, match="config.kick_rounds"):
    routing.solve(pts, starts, speed, jax.random.key(0),
                  config=routing.RoutingConfig(kick_rounds="first"))


def test_masked_agent_never_takes_a_point_even_at_distance_zero():
  rng = np.random.default_rng(21)
  pts, starts, speed = team(rng, 1, 10, 3)
  pts[0, 0] = 0.0                       # where a masked agent's start is zeroed
  agent_mask = np.array([[True, False, True]])
  config = routing.RoutingConfig(restarts=4, kmeans_iters=3, rounds=1,
                                 candidates=4, neighbours=4, tsp=_TSP)
  out = routing.solve(pts, starts, speed, jax.random.key(2),
                      agent_mask=agent_mask, config=config)
  check_routes(out, 0, np.ones(10, bool), agent_mask[0],
               travel_matrix(pts, np.where(agent_mask[..., None], starts, 0.0))[0],
               speed[0], "path")
