"""The energy rules every planner of this package obeys, in one place.

Energy is a number of cell moves. A move to ``target`` with ``energy_left``
moves in hand is *affordable* when the drone can still get home afterwards:
``manhattan(target, home) <= energy_left - 1``. Every move changes the
Manhattan distance to home by exactly one, so the *slack*
``energy_left - manhattan(here, home)`` keeps its parity for the whole mission:

* a move towards home is affordable whenever any move is (``energy_left >= 1``);
* a move away from home (a detour) needs ``slack >= 2``, since it costs the
  step out and the step back;
* with ``slack < 2`` only the moves towards home are affordable, so a planner
  that always picks an affordable move flies home on a shortest path by itself.

A cell ``t`` is *reachable* from ``here`` when the drone can fly to it and then
home: ``manhattan(here, t) + manhattan(t, home) <= energy_left``. Every cell on
a shortest path from ``here`` to a reachable ``t`` is reachable too, and every
move along such a path is affordable (triangle inequality), so planners can
commit to a route to a reachable cell without re-checking it.
"""

from __future__ import annotations

import numpy as np

from novelmap.api import Cell, Grid, manhattan, nearest_unvisited


def can_afford(target: tuple[int, int], home: tuple[int, int], energy_left: int) -> bool:
    """Whether a move to ``target`` (a neighbour of the current cell) still lets the drone get home."""
    return energy_left >= 1 and manhattan(target, home) <= energy_left - 1


def affordable_neighbours(
    grid: Grid, here: tuple[int, int], home: tuple[int, int], energy_left: int
) -> list[Cell]:
    """The 4-neighbours of ``here`` the drone may move to, in N, E, S, W order."""
    return [n for n in grid.neighbours(here) if can_afford(n, home, energy_left)]


def step_towards(here: tuple[int, int], goal: tuple[int, int]) -> Cell | None:
    """The next cell of ``straight_path(here, goal)`` (rows first), or ``None`` at the goal.

    One comparison per axis: building the whole path to take its first step
    would cost the distance, which on a large grid is the grid's side.
    """
    if here[0] != goal[0]:
        return Cell(here[0] + (1 if goal[0] > here[0] else -1), here[1])
    if here[1] != goal[1]:
        return Cell(here[0], here[1] + (1 if goal[1] > here[1] else -1))
    return None


def step_home(here: tuple[int, int], home: tuple[int, int]) -> Cell | None:
    """The next cell on the straight shortest path home, or ``None`` when already there."""
    return step_towards(here, home)


def reachable_mask(
    shape: tuple[int, int], here: tuple[int, int], home: tuple[int, int], energy_left: int
) -> np.ndarray:
    """Boolean ``(rows, cols)``: the cells the drone can fly to and still get home from."""
    rows, cols = np.indices(shape)
    out_there = np.abs(rows - here[0]) + np.abs(cols - here[1])
    back_home = np.abs(rows - home[0]) + np.abs(cols - home[1])
    return out_there + back_home <= energy_left


def route_to_nearest_unvisited(
    grid: Grid,
    here: tuple[int, int],
    home: tuple[int, int],
    energy_left: int,
    visited: np.ndarray,
) -> list[Cell] | None:
    """Shortest route from ``here`` (included) to the closest unvisited reachable cell.

    Unreachable cells are hidden from the search by marking them visited, so the
    route found always leaves enough energy to get home. The search is bounded
    by the farthest any reachable cell can be: from
    ``d(here, t) + d(t, home) <= e`` and ``d(t, home) >= d(here, t) - d(here, home)``
    follows ``d(here, t) <= (e + d(here, home)) // 2``. ``None`` when there is
    no such cell.

    The same bound keeps the cost independent of the grid's size: the search
    runs on the window of cells within ``max_dist`` rows and columns of
    ``here`` (nothing outside it is reachable), so only that window's masks
    are built.
    """
    if energy_left < 1:
        return None
    max_dist = (energy_left + manhattan(here, home)) // 2
    r0, c0 = max(here[0] - max_dist, 0), max(here[1] - max_dist, 0)
    r1, c1 = min(here[0] + max_dist + 1, grid.rows), min(here[1] + max_dist + 1, grid.cols)
    window = Grid(r1 - r0, c1 - c0)
    local_here, local_home = (here[0] - r0, here[1] - c0), (home[0] - r0, home[1] - c0)
    blocked = visited[r0:r1, c0:c1] | ~reachable_mask(
        window.shape, local_here, local_home, energy_left
    )
    route = nearest_unvisited(window, local_here, blocked, max_dist=max_dist)
    return None if route is None else [Cell(r + r0, c + c0) for r, c in route]
