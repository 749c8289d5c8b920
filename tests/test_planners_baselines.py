"""random_walk and oracle: hand-worked paths, the oracle's dynamic programme, its errors."""

from __future__ import annotations

import itertools
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_planners import PLANNERS, blob_field, cell_means, fly, make_observe

from novelmap.errors import UserError
from novelmap.interfaces import Cell, MissionSpec
from novelmap.mission.flight import fly_mission
from novelmap_planners.oracle import (
    OraclePlanner,
    collectable_value,
    richest_paths,
    trace_path,
)
from novelmap_planners.random_walk import RandomWalkPlanner

# -- random walk ---------------------------------------------------------------------------


def test_random_walk_in_a_corridor_goes_to_the_end_and_back():
    path = fly(RandomWalkPlanner(), (1, 4), (0, 0), 6, field=None)
    assert path == [(0, 0), (0, 1), (0, 2), (0, 3), (0, 2), (0, 1), (0, 0)]


def test_random_walk_first_move_is_uniform_over_the_neighbours():
    firsts = Counter(
        fly(RandomWalkPlanner(), (3, 3), (1, 1), 2, None, seed=s)[1] for s in range(400)
    )
    assert set(firsts) == {(0, 1), (1, 2), (2, 1), (1, 0)}
    assert all(70 <= n <= 130 for n in firsts.values())


def test_random_walk_is_reproducible_and_depends_on_the_seed():
    paths = [fly(RandomWalkPlanner(), (6, 6), (3, 3), 20, None, seed=s) for s in range(5)]
    assert paths == [fly(RandomWalkPlanner(), (6, 6), (3, 3), 20, None, seed=s) for s in range(5)]
    assert len({tuple(p) for p in paths}) > 1


# -- the oracle's richest shortest paths -----------------------------------------------------


def test_richest_paths_by_hand():
    values = np.array([[0.0, 5.0, 1.0], [1.0, 0.0, 9.0]])
    best, from_row = richest_paths(values, (0, 0))
    # To (1, 2): E E S collects 5 + 1 + 9, E S E 5 + 0 + 9, S E E 1 + 0 + 9.
    assert best[1, 2] == 15.0
    assert trace_path(from_row, (0, 0), (1, 2)) == [(0, 0), (0, 1), (0, 2), (1, 2)]
    np.testing.assert_allclose(best, [[0, 5, 6], [1, 5, 15]])
    capped, _ = richest_paths(values, (0, 0), max_dist=1)
    assert np.isneginf(capped[1, 2]) and capped[0, 1] == 5.0


def monotone_paths(start, goal):
    dr, dc = goal[0] - start[0], goal[1] - start[1]
    moves = [(int(np.sign(dr)), 0)] * abs(dr) + [(0, int(np.sign(dc)))] * abs(dc)
    for order in set(itertools.permutations(moves)):
        cells, (r, c) = [], start
        for m in order:
            r, c = r + m[0], c + m[1]
            cells.append((r, c))
        yield cells


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 4), st.data())
def test_richest_paths_match_every_monotone_path(rows, cols, data):
    values = np.asarray(
        data.draw(st.lists(st.integers(0, 9), min_size=rows * cols, max_size=rows * cols)), float
    ).reshape(rows, cols)
    start = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    best, from_row = richest_paths(values, start)
    for goal in itertools.product(range(rows), range(cols)):
        brute = (
            max(sum(values[c] for c in p) for p in monotone_paths(start, goal))
            if goal != start
            else 0
        )
        assert best[goal] == brute
        traced = trace_path(from_row, start, goal)
        assert traced[0] == start and traced[-1] == goal
        assert sum(values[c] for c in traced[1:]) == brute


def test_collectable_value_shifts_to_zero_and_drops_non_finite():
    np.testing.assert_allclose(
        collectable_value(np.array([[-3.0, -1.0], [np.nan, 2.0]])), [[0.0, 2.0], [0.0, 5.0]]
    )
    np.testing.assert_array_equal(collectable_value(np.full((2, 2), np.nan)), 0.0)


# -- the oracle planner -------------------------------------------------------------------------


def oracle_fly(novelty, home, energy, seed=0):
    novelty = np.asarray(novelty, dtype=float)
    spec = MissionSpec(
        grid_shape=novelty.shape,
        start=Cell(*home),
        energy=energy,
        thresholds=(0.0, 1.0),
        cell_novelty=novelty,
        rng=np.random.default_rng(seed),
    )
    return fly_mission(OraclePlanner(), spec, make_observe(None))


def test_oracle_goes_for_the_most_novelty_per_move():
    # From (0, 2) with 4 moves: (0, 0) is worth 9 over 2 moves, (0, 4) only 2 over 2.
    path = oracle_fly([[9.0, 0.0, 0.0, 1.0, 1.0]], (0, 2), 4)
    assert path == [(0, 2), (0, 1), (0, 0), (0, 1), (0, 2)]
    # With 8 moves it also fetches the east end on the way.
    path = oracle_fly([[9.0, 0.0, 0.0, 1.0, 1.0]], (0, 2), 8)
    assert path == [(0, 2), (0, 1), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (0, 3), (0, 2)]


def test_oracle_collects_more_novelty_than_any_other_planner_on_a_blob():
    grid, home, energy = (12, 12), (9, 2), 40
    field = blob_field(grid, (3, 8), 2.0)
    means = cell_means(field, grid)

    def gain(name, seed):
        return sum(means[c] for c in set(fly(PLANNERS[name](), grid, home, energy, field, seed)))

    oracle = np.mean([gain("oracle", s) for s in range(3)])
    for name in PLANNERS:
        if name != "oracle":
            assert oracle >= np.mean([gain(name, s) for s in range(3)]), name


def test_oracle_needs_the_map_novelty_with_the_grid_shape():
    spec = MissionSpec(grid_shape=(3, 3), start=Cell(0, 0), energy=4)
    with pytest.raises(UserError, match="no cell_novelty"):
        OraclePlanner().reset(spec)
    spec = MissionSpec(grid_shape=(3, 3), start=Cell(0, 0), energy=4, cell_novelty=np.zeros((3, 4)))
    with pytest.raises(UserError, match=r"shape \(3, 4\), expected the grid shape \(3, 3\)"):
        OraclePlanner().reset(spec)
