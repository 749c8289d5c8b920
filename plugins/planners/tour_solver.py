"""The orienteering problem on the grid, solved with PyVRP's prize-collecting routing.

The problem: from ``start``, end at ``end`` after at most ``budget`` moves, and
collect the most value; a cell's value counts once, when the tour visits it
as a stop. Between stops the drone flies a shortest path (on the grid
graph without obstacles, the Manhattan distance), so cells not chosen as
stops may be passed through. This is a prize-collecting TSP with a length
limit: every cell worth something is an optional client whose prize is its
value, the one vehicle starts at ``start``, ends at ``end`` and may drive at
most ``budget``.

Why PyVRP: its iterated local search handles optional clients with prizes
and a vehicle's ``max_distance`` directly, its C++ core solves the 32-stop
instances of a step in milliseconds, and a fixed seed with an iteration limit
makes every solve reproducible. (OR-Tools' routing does the same with
disjunction penalties, but it is a 30 MB wheel against 1.2 MB.)

Prizes are integers: values are scaled so that the richest stop is worth
``PRIZE_SCALE``; a move costs 1, so among tours of equal prize the solver
prefers the shorter one, and a stop worth less than ``1 / PRIZE_SCALE`` of the
richest is not worth a detour of one move.
"""

from __future__ import annotations

import itertools
import time
from typing import NamedTuple

import numpy as np

from novelmap.api import Cell

#: The integer prize of the richest stop (see the module docstring).
PRIZE_SCALE = 10_000


class Tour(NamedTuple):
    """A solved tour: the stops in order (``start`` and ``end`` left out) and how long
    the solve took in seconds."""

    stops: list[Cell]
    seconds: float


def tour_length(stops: list[Cell], start: tuple[int, int], end: tuple[int, int]) -> int:
    """Moves of the tour ``start``, ``stops``..., ``end`` on shortest paths."""
    points = [tuple(start), *(tuple(s) for s in stops), tuple(end)]
    return int(sum(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in itertools.pairwise(points)))


def candidate_stops(
    values: np.ndarray, start: tuple[int, int], end: tuple[int, int], budget: int, limit: int
) -> list[Cell]:
    """The cells offered to the solver: worth more than 0, reachable (``d(start, t) +
    d(t, end) <= budget``), not ``start``; the ``limit`` richest, ties to the nearer
    to ``start``, then row-major (so equal values do not favour the north-west)."""
    rows, cols = np.indices(values.shape)
    d_start = np.abs(rows - start[0]) + np.abs(cols - start[1])
    d_end = np.abs(rows - end[0]) + np.abs(cols - end[1])
    ok = (values > 0) & (d_start + d_end <= budget)
    ok[tuple(start)] = False
    r, c = np.nonzero(ok)
    order = np.lexsort((r * values.shape[1] + c, d_start[r, c], -values[r, c]))[:limit]
    return [Cell(int(r[i]), int(c[i])) for i in order]


def solve_tour(
    values: np.ndarray,
    start: tuple[int, int],
    end: tuple[int, int],
    budget: int,
    *,
    max_stops: int = 32,
    iterations: int = 100,
    seed: int = 0,
    time_limit: float | None = None,
) -> Tour:
    """The stops of a tour from ``start`` to ``end`` within ``budget`` moves that collects
    the most of ``values`` (``(rows, cols)``, >= 0) the solver finds.

    ``iterations`` bounds PyVRP's search: with it and ``seed`` fixed the answer
    is reproducible. ``time_limit`` (seconds) stops the search earlier when it
    is reached, at the price of reproducibility (a slower machine searches
    less). The tour returned always fits the budget: if the solver's best is
    infeasible (it never was in the tests), no stop is returned.
    """
    import pyvrp
    from pyvrp.stop import MaxIterations, MaxRuntime, MultipleCriteria

    t0 = time.perf_counter()
    values = np.asarray(values, dtype=np.float64)
    if budget < abs(start[0] - end[0]) + abs(start[1] - end[1]):
        raise ValueError(f"budget {budget} cannot reach {tuple(end)} from {tuple(start)}")
    stops = candidate_stops(values, start, end, budget, max_stops)
    if len(stops) <= 1:  # nothing to choose: every candidate is reachable on its own
        return Tour(stops, time.perf_counter() - t0)
    points = np.array([start, end, *stops], dtype=np.int64)
    distances = np.abs(points[:, None, :] - points[None, :, :]).sum(axis=2)
    top = max(float(values[s]) for s in stops)
    prizes = [max(int(round(values[s] / top * PRIZE_SCALE)), 1) for s in stops]
    data = pyvrp.ProblemData(
        locations=[pyvrp.Location(float(r), float(c)) for r, c in points],
        clients=[
            pyvrp.Client(i + 2, prize=prize, required=False) for i, prize in enumerate(prizes)
        ],
        depots=[pyvrp.Depot(0), pyvrp.Depot(1)],
        vehicle_types=[pyvrp.VehicleType(1, start_depot=0, end_depot=1, max_distance=budget)],
        distance_matrices=[distances],
        duration_matrices=[np.zeros_like(distances)],
    )
    stop = MaxIterations(iterations)
    if time_limit is not None:
        stop = MultipleCriteria([stop, MaxRuntime(time_limit)])
    # The empty tour is feasible: the search starts from it and keeps the best feasible.
    result = pyvrp.solve(
        data,
        stop,
        seed=seed,
        collect_stats=False,
        display=False,
        initial_solution=pyvrp.Solution(data, []),
    )
    best = result.best
    order: list[Cell] = []
    if best.is_feasible() and best.routes():
        order = [stops[int(a.idx)] for a in best.routes()[0] if a.is_client()]  # client index
    if tour_length(order, start, end) > budget:  # belt and braces: never plan past the battery
        order = []
    return Tour(order, time.perf_counter() - t0)
