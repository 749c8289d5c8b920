"""The shared energy rules of the planners: affordability, parity, reachability, routes."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap.geo.grid import Grid, manhattan
from novelmap.interfaces import Cell
from novelmap_planners.energy import (
    affordable_neighbours,
    can_afford,
    reachable_mask,
    route_to_nearest_unvisited,
    step_home,
)


def test_can_afford_counts_the_way_back():
    home = (0, 0)
    assert can_afford((0, 2), home, 3)  # 1 move there, 2 back
    assert not can_afford((0, 2), home, 2)
    assert can_afford((0, 0), home, 1)
    assert not can_afford((0, 0), home, 0)  # no move at all without energy


def test_without_slack_only_homeward_moves_are_affordable():
    grid = Grid(3, 3)
    # At (1, 1) with 2 moves left, home (0, 0) is exactly 2 away: no detour.
    assert affordable_neighbours(grid, (1, 1), (0, 0), 2) == [Cell(0, 1), Cell(1, 0)]
    # One more move of slack is not enough either: a detour costs two.
    assert affordable_neighbours(grid, (1, 1), (0, 0), 3) == [Cell(0, 1), Cell(1, 0)]
    assert affordable_neighbours(grid, (1, 1), (0, 0), 4) == grid.neighbours((1, 1))


@settings(max_examples=50, deadline=None)
@given(
    st.integers(1, 8), st.integers(1, 8), st.integers(0, 63), st.integers(0, 63), st.integers(0, 30)
)
def test_a_detour_needs_a_slack_of_two(rows, cols, here_i, home_i, extra):
    grid = Grid(rows, cols)
    here = divmod(here_i % (rows * cols), cols)
    home = divmod(home_i % (rows * cols), cols)
    energy = manhattan(here, home) + extra
    affordable = affordable_neighbours(grid, here, home, energy)
    for n in grid.neighbours(here):
        away = manhattan(n, home) > manhattan(here, home)
        assert (n in affordable) == (extra >= 2 if away else energy >= 1)


def test_step_home_goes_rows_first_and_stops_at_home():
    assert step_home((2, 3), (0, 0)) == Cell(1, 3)
    assert step_home((0, 3), (0, 0)) == Cell(0, 2)
    assert step_home((0, 0), (0, 0)) is None


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.data())
def test_reachable_mask_is_out_and_back_within_the_energy(rows, cols, data):
    here = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    home = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    energy = data.draw(st.integers(0, 20))
    mask = reachable_mask((rows, cols), here, home, energy)
    for r in range(rows):
        for c in range(cols):
            assert mask[r, c] == (manhattan(here, (r, c)) + manhattan((r, c), home) <= energy)


def test_route_skips_a_nearer_cell_it_could_not_come_back_from():
    grid = Grid(3, 5)
    visited = np.ones(grid.shape, dtype=bool)
    visited[0, 4] = visited[1, 0] = False
    # From (0, 2) with 5 moves, (0, 4) is 2 away but 4 from home (0, 0): 6 > 5.
    # (1, 0) is 3 away and 1 from home: 4 <= 5.
    route = route_to_nearest_unvisited(grid, (0, 2), (0, 0), 5, visited)
    assert route == [Cell(0, 2), Cell(1, 2), Cell(1, 1), Cell(1, 0)]
    # With one more move both fit, and the nearer one wins.
    route = route_to_nearest_unvisited(grid, (0, 2), (0, 0), 6, visited)
    assert route == [Cell(0, 2), Cell(0, 3), Cell(0, 4)]


def test_route_is_none_when_nothing_unvisited_is_reachable():
    grid = Grid(1, 6)
    visited = np.zeros(grid.shape, dtype=bool)
    visited[0, :4] = True
    # (0, 4) is 2 away from (0, 2) and 4 from home (0, 0): needs 6 moves.
    assert route_to_nearest_unvisited(grid, (0, 2), (0, 0), 5, visited) is None
    assert route_to_nearest_unvisited(grid, (0, 2), (0, 0), 6, visited)[-1] == Cell(0, 4)
    assert route_to_nearest_unvisited(grid, (0, 2), (0, 0), 0, visited) is None


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.data())
def test_every_move_of_a_route_is_affordable(rows, cols, data):
    grid = Grid(rows, cols)
    home = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    here = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    energy = manhattan(here, home) + data.draw(st.integers(0, 12))
    seed = data.draw(st.integers(0, 2**16))
    visited = np.random.default_rng(seed).random(grid.shape) < 0.7
    route = route_to_nearest_unvisited(grid, here, home, energy, visited)
    if route is None:
        reach = reachable_mask(grid.shape, here, home, energy) & ~visited
        reach[here] = False
        assert not reach.any()
        return
    assert route[0] == here and not visited[route[-1]]
    for i, (a, b) in enumerate(zip(route, route[1:], strict=False)):
        assert manhattan(a, b) == 1
        assert can_afford(b, home, energy - i)
    assert len(route) - 1 == manhattan(here, route[-1])  # a shortest route
