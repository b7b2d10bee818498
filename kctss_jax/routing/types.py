"""Settings and result types of the min-max routing core."""
from __future__ import annotations

import dataclasses
from typing import Literal, NamedTuple

import chex

from kctss_jax import tsp


def _route_tsp() -> tsp.TSPConfig:
  """Ordering settings for one route; its effort follows the route's size."""
  return tsp.TSPConfig(steps=0, steps_per_node=4, moves_per_round=8,
                       chunk=64, kick_span=10)


@dataclasses.dataclass(frozen=True)
class RoutingConfig:
  """Static settings of `routing.solve` (hashable, jit-static).

  Attributes:
    objective: "path" (open: a robot stops at its last point) or "cycle"
      (every robot returns to its own start; the return leg counts).
    restarts: independent starts per instance; the best result is kept
      (smallest makespan, then smallest total time).
    kmeans_iters: Lloyd iterations of the competency-weighted k-means start.
    region_starts: where a travel matrix is given, the last this many
      restarts start from balanced regions of the travel around the starts
      (`construct.regions`: point counts in proportion to speed) instead of
      the k-means in straight-line space; without one every restart is
      k-means (so straight-line results do not depend on it). On DARP's
      grids (`experiments/darp_grid.py`) 1 brought maze-32-32-4 with 8
      robots from 1.180 to 1.063 of DARP's bound.
    region_sweeps: passes over the agents of the regions' balancing
      (`construct.balance`).
    rounds: local-search rounds; each round runs the inter-route moves (until
      none helps or ``moves_per_point`` per point), then improves every
      route's order with `tsp.improve`; a new order is kept only where
      shorter.
    ga_start: order the start's routes with `tsp.solve` (the memetic GA)
      instead of `tsp.improve` from the k-means order: on the `kctss`
      batch about 2% shorter makespans for about 2.5x the routing time.
    ga_finish: in instances of at most this many valid points, order the
      best restart's routes once more with `tsp.solve` (the memetic GA) at
      the end, each new order kept only where shorter (2-opt and Or-opt,
      `tsp.improve`, left open paths of 25 points up to 2% above LKH-3's
      order of the same points). 0: never.
    moves_per_point: inter-route moves tried per round per valid point
      (the trip count follows each instance's own size, not its padding).
    candidates: points of the slowest route examined per move (those whose
      removal saves the most length).
    others: points of the other routes examined per move (those whose
      removal saves the most time).
    team_moves: price each move by the team's new (makespan, total time)
      and take it where that drops (`moves.step`), instead of by its pair
      of routes' new finishing time.
    neighbours: nearest nodes per point; a point is inserted next to one of
      them (or after any start, or at any route's end), so a move costs
      O(candidates * (neighbours + K)), not O(N).
    improve_steps: most `tsp.improve` steps per route point in a round.
    perturb: ruin-and-recreate perturbations per round (`ruin.perturb`):
      each removes ``ruin_size`` nearby points, reinserts them where the
      team finishes earliest, runs the moves again (at most
      ``perturb_moves`` moves) and is kept where the team's (makespan,
      total time) is no worse. 0: none.
    ruin_size: points removed and reinserted by one perturbation (the
      most, with ``ruin_min``).
    ruin_min: fewest points one perturbation removes: each draws its size
      uniformly in [ruin_min, ruin_size] (the nearest to its seed point
      first). Past ``ruin_size``: always ``ruin_size`` (the default: ruins
      of 5 to 25 points did not help on random teams of 50-100 points).
    kick_work: perturbations per round are ``kick_work`` over the
      instance's own valid point count where that is more than
      ``perturb`` (at most ``max_kicks``): an instance of under
      ``kick_work / perturb`` points gets more perturbations, each of them
      cheaper than on a large instance. 0: always ``perturb``.
    max_kicks: most perturbations per round from ``kick_work``.
    accept_slack: a perturbed team is kept where its makespan is below the
      current one's times ``1 + accept_slack * (1 - i / kicks)`` at
      perturbation i of a round (a threshold that falls to 0), besides
      where the team is no worse; the round's best team is the one kept.
      0: only where no worse (the default: 0.02 ended random teams of
      50-100 points 0.1-0.3% later).
    perturb_moves: most inter-route moves after a perturbation.
    kick_rounds: where the orderings of routes of more than
      `order.KICK_FROM` points kick (iterated local search): "all" (every
      round's ordering) or "last" (only the last round's; the earlier ones
      run the local search alone). On DARP's grids (`experiments/
      darp_grid.py`, `solve` over 550-1100 sub-cells per robot, warm,
      same process) "last" took 0.35-0.43x the time of "all" and ended at
      1.054-1.095 of DARP's bound instead of 1.041-1.063: the moves of
      each round work on the kicked routes' lengths.
    tsp_capacity: longest route (points) that is re-ordered; longer routes
      keep the order the moves gave them. None: up to `order.MAX_ROUTE`
      (4095) points with `tsp.improve`, 511 (`order.MAX_GA_ROUTE`) for the
      GA start. Each round orders at the longest route's size, rounded up
      to a power of two, so the cost follows the routes, not the padding.
    tsp: settings of `tsp.solve` for ``ga_start`` (its objective is
      replaced by ``objective``) and the neighbour count of `tsp.improve`;
      fixed, so padding never changes them.
  """
  objective: Literal["path", "cycle"] = "path"
  restarts: int = 2
  kmeans_iters: int = 12
  region_starts: int = 1
  region_sweeps: int = 32
  rounds: int = 3
  moves_per_point: int = 2
  candidates: int = 12
  neighbours: int = 8
  improve_steps: int = 8
  perturb: int = 15
  ruin_size: int = 25
  ruin_min: int = 25
  kick_work: int = 3000
  max_kicks: int = 60
  accept_slack: float = 0.0
  perturb_moves: int = 5
  others: int = 0
  team_moves: bool = True
  ga_start: bool = False
  ga_finish: int = 150
  kick_rounds: Literal["all", "last"] = "all"
  tsp_capacity: int | None = None
  tsp: tsp.TSPConfig = dataclasses.field(default_factory=_route_tsp)


class Routes(NamedTuple):
  """Routes of a team per instance, batch axis first."""
  assignment: chex.Array      # (B, N) int32 agent of each point, -1 for masked points
  routes: chex.Array          # (B, K, R) int32 point indices in visiting order, -1 padded (R = N)
  route_length_m: chex.Array  # (B, K) float32 metres, from the start (and back for "cycle")
  route_time_s: chex.Array    # (B, K) float32 s, route_length_m / speed_mps (0 if idle/masked)
  makespan_s: chex.Array      # (B,) float32 seconds, the largest route_time_s
