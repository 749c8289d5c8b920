"""The tour planner: its solver against brute force, its energy rules, its values and replans.

The conformance kit's planner checks run on it in tests/test_conformance.py.
"""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from support_planners import blob_field, check_path, fly, make_observe, make_spec, missions

from novelmap.interfaces import Cell, MissionMemory, Observation
from novelmap.mission.flight import fly_mission
from novelmap_planners.tour import TourPlanner, prior_values
from novelmap_planners.tour_solver import solve_tour, tour_length


def _d(a: tuple[int, int], b: tuple[int, int]) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def best_value(values: np.ndarray, start, end, budget: int) -> float:
    """The exact optimum by Held-Karp over the cells worth something: for every subset,
    the shortest path from ``start`` through all of it to ``end``."""
    cells = [tuple(c) for c in np.argwhere(values > 0) if tuple(c) != tuple(start)]
    n = len(cells)
    inf = 10**9
    # shortest[mask][j]: from start through the cells of mask, ending at cells[j]
    shortest = [[inf] * n for _ in range(1 << n)]
    for j in range(n):
        shortest[1 << j][j] = _d(start, cells[j])
    best = 0.0
    for mask in range(1, 1 << n):
        row = shortest[mask]
        for j in range(n):
            if row[j] >= inf:
                continue
            if row[j] + _d(cells[j], end) <= budget:
                best = max(best, sum(values[cells[i]] for i in range(n) if mask >> i & 1))
            for k in range(n):
                if not mask >> k & 1:
                    nxt = row[j] + _d(cells[j], cells[k])
                    if nxt < shortest[mask | 1 << k][k]:
                        shortest[mask | 1 << k][k] = nxt
    return float(best)


@st.composite
def instances(draw):
    """Grids of up to 4 x 4 with up to 8 cells worth 1 to 9, start and end anywhere."""
    rows, cols = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    cells = list(itertools.product(range(rows), range(cols)))
    start, end = draw(st.sampled_from(cells)), draw(st.sampled_from(cells))
    values = np.zeros((rows, cols))
    for cell in draw(st.lists(st.sampled_from(cells), max_size=8, unique=True)):
        values[cell] = draw(st.integers(1, 9))
    budget = _d(start, end) + draw(st.integers(0, 14))
    return values, start, end, budget


@settings(max_examples=150, deadline=None, derandomize=True)
@given(instance=instances())
def test_the_solver_finds_the_exact_optimum_on_small_grids(instance):
    values, start, end, budget = instance
    tour = solve_tour(values, start, end, budget)
    assert tour_length(tour.stops, start, end) <= budget
    assert len(set(tour.stops)) == len(tour.stops)
    collected = sum(values[s] for s in tour.stops)
    assert collected == best_value(values, start, end, budget)


def test_the_solver_by_hand():
    # Three prizes at the corners of a 4 x 4 grid from home (0, 0): the whole loop
    # is 12 moves; with 6 only the 5 at (0, 3) is worth the trip; with 2 nothing is.
    values = np.zeros((4, 4))
    values[0, 3], values[3, 3], values[3, 0] = 5, 2, 1
    assert solve_tour(values, (0, 0), (0, 0), 2).stops == []
    assert solve_tour(values, (0, 0), (0, 0), 6).stops == [(0, 3)]
    assert sorted(solve_tour(values, (0, 0), (0, 0), 12).stops) == [(0, 3), (3, 0), (3, 3)]
    # Ending elsewhere: from (0, 0) to (3, 0) in 9 moves takes the 5 and the 2.
    stops = solve_tour(values, (0, 0), (3, 0), 9).stops
    assert stops == [(0, 3), (3, 3), (3, 0)] or sorted(stops) == [(0, 3), (3, 0), (3, 3)]


@settings(max_examples=12, deadline=None, derandomize=True)
@given(mission=missions(max_side=10, max_energy=40))
def test_tour_keeps_the_energy_rules_and_is_deterministic(mission):
    # Never stranded (every move leaves the way home), home at the end, within budget.
    grid_shape, start, energy, field, seed, annotated = mission
    path = fly(TourPlanner(), grid_shape, start, energy, field, seed, annotated)
    check_path(path, grid_shape, start, energy)
    assert path == fly(TourPlanner(), grid_shape, start, energy, field, seed, annotated)


def test_tour_flies_to_the_value_and_back():
    # A bump of novelty three cells east of home on a 1 x 7 corridor: the tour
    # goes out to it and comes back, though nothing on the way tells it where.
    field = blob_field((1, 7), centre=(0, 6), sigma=0.6)
    spec = make_spec((1, 7), (0, 0), 12, field)
    memory = MissionMemory.empty((1, 7))
    overview = np.full((1, 7), 0.0)
    overview[0, 6] = 3.0
    spec = _with_memory(spec, memory.copy(overview=overview, readonly=True))
    path = fly_mission(TourPlanner(), spec, make_observe(field))
    assert path == [Cell(0, c) for c in (0, 1, 2, 3, 4, 5, 6, 5, 4, 3, 2, 1, 0)]


def _with_memory(spec, memory):
    import dataclasses

    return dataclasses.replace(spec, memory=memory)


def test_prior_values():
    memory = MissionMemory.empty((2, 3))
    novelty = memory.novelty.copy()
    novelty[0, 1], novelty[1, 1] = 2.0, -1.0
    mission = memory.mission.copy()
    mission[0, 1] = mission[1, 1] = 1
    annotated = np.zeros((2, 3), dtype=bool)
    annotated[1, 2] = True
    overview = np.full((2, 3), np.nan)
    overview[0, 1], overview[0, 2], overview[1, 2] = 0.25, 1.5, 9.0
    memory = MissionMemory(annotated, novelty, memory.gradient, mission, overview)
    # The overview beats the remembered novelty; annotated cells are worth nothing;
    # below alpha (negative) is worth nothing; else initial_novelty.
    assert prior_values(memory, (2, 3), 0.5).tolist() == [[0.5, 0.25, 1.5], [0.5, 0.0, 0.0]]
    assert prior_values(None, (2, 3), 0.5).tolist() == [[0.5] * 3] * 2


def test_a_surprising_observation_replans_at_once():
    # On a flat field the observations match the prior (initial_novelty = the field's
    # threshold units), so the tour is solved every replan_every moves only; a field
    # far above the prior makes every observation a surprise and a reason to solve.
    planner = TourPlanner(replan_every=100, replan_tolerance=0.5)
    spec = make_spec((5, 5), (2, 2), 12, None)
    spec = _with_memory(spec, MissionMemory.empty((5, 5)).copy(readonly=True))
    import dataclasses

    spec = dataclasses.replace(spec, thresholds=(0.0, 1.0))
    for novelty, solves in ((0.5, 1), (5.0, 12)):
        planner.reset(spec)
        here, energy = Cell(2, 2), 12
        while True:
            nxt = planner.step(Observation(here, energy, novelty=novelty))
            if nxt is None or energy == 0:
                break
            here, energy = nxt, energy - 1
            if energy == 0:
                break
        assert len(planner.solve_seconds_) == solves, novelty
