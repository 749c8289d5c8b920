"""``oracle``: knows every cell's novelty and greedily flies where it is richest.

The ceiling the reports compare against. It receives ``spec.cell_novelty``
(rows, cols), the mean novelty of every cell under the current model.

Values: novelty is shifted so that the least novel cell is worth 0 (scores of
some estimators, a flow's negative log-likelihood say, can be negative, and a
greedy ratio needs non-negative values); non-finite cells are worth 0 too. A
cell already flown in this mission is worth nothing more.

The rule, a greedy orienteering heuristic: from the current cell, for every
unvisited cell ``t`` the drone can reach and still get home from, find the
*richest shortest path* to it (the monotone staircase whose unvisited cells
hold the most value; dynamic programming over the cells by distance) and
score ``t`` by the value of that path per move. Fly the whole path to the best
``t`` (ties broken with ``spec.rng``), then choose again. When no unvisited
cell is reachable any more, fly home. Committing to a whole path (instead of
re-planning every step) guarantees progress: every leg ends on a new cell.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from pydantic import BaseModel, ConfigDict

from novelmap.api import Cell, Configurable, MissionSpec, Observation, PlannerTags, UserError
from novelmap_planners.base import GridPlanner
from novelmap_planners.energy import reachable_mask

_TIE = 1e-9  # values are sums of O(1) novelties; closer than this is a tie


def richest_paths(
    values: np.ndarray, start: tuple[int, int], max_dist: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Best value of a shortest path from ``start`` to every cell, and how to trace it.

    A shortest path on the grid is a monotone staircase, so the best one to
    ``t`` comes through one of (at most) two predecessors, the neighbours of
    ``t`` one step closer to ``start``; cells are filled in order of distance.
    ``best[t]`` sums ``values`` over the path without ``start``, with ``t``.
    ``from_row[t]`` is True when the predecessor is the vertical neighbour
    (ties go to it). Cells beyond ``max_dist`` are left at ``-inf``.
    """
    values = np.asarray(values, dtype=np.float64)
    rows, cols = np.indices(values.shape)
    d_row, d_col = rows - start[0], cols - start[1]
    dist = np.abs(d_row) + np.abs(d_col)
    step_r, step_c = np.sign(d_row), np.sign(d_col)
    best = np.full(values.shape, -np.inf)
    best[tuple(start)] = 0.0
    from_row = np.zeros(values.shape, dtype=bool)
    last = int(dist.max()) if max_dist is None else min(int(dist.max()), max_dist)
    for k in range(1, last + 1):
        r, c = np.nonzero(dist == k)
        # Where a step is 0 the "predecessor" is the cell itself, still -inf here.
        via_row = best[r - step_r[r, c], c]
        via_col = best[r, c - step_c[r, c]]
        take_row = via_row >= via_col
        best[r, c] = values[r, c] + np.where(take_row, via_row, via_col)
        from_row[r, c] = take_row
    return best, from_row


def trace_path(from_row: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[Cell]:
    """The path ``richest_paths`` found from ``start`` to ``goal``, both included."""
    path = [Cell(*goal)]
    r, c = goal
    while (r, c) != tuple(start):
        if from_row[r, c]:
            r -= int(np.sign(r - start[0]))
        else:
            c -= int(np.sign(c - start[1]))
        path.append(Cell(r, c))
    return path[::-1]


def collectable_value(cell_novelty: np.ndarray) -> np.ndarray:
    """Novelty shifted so that the least novel cell is worth 0; non-finite cells are worth 0."""
    values = np.asarray(cell_novelty, dtype=np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return np.zeros(values.shape)
    return np.where(finite, values - values[finite].min(), 0.0)


class OracleParams(BaseModel):
    """``oracle`` has no parameters: it is told the novelty of every cell."""

    model_config = ConfigDict(extra="forbid")


class OraclePlanner(Configurable, GridPlanner):
    """Greedy novelty collector with perfect knowledge of the map.

    Fitted per mission: ``values_`` (what each cell is worth, see the module
    docstring) and ``route_`` (the cells of the current leg still to fly).
    """

    tags = PlannerTags(requires_novelty=True, uses_map_novelty=True, role="oracle")
    name = "oracle"

    Params = OracleParams

    def _begin(self, spec: MissionSpec) -> None:
        if spec.cell_novelty is None:
            raise UserError(
                "oracle planner: the mission spec has no cell_novelty; it needs the "
                "(rows, cols) novelty of every cell under the current model"
            )
        novelty = np.asarray(spec.cell_novelty)
        if novelty.shape != self.grid_.shape:
            raise UserError(
                f"oracle planner: cell_novelty has shape {novelty.shape}, "
                f"expected the grid shape {self.grid_.shape}"
            )
        self.values_ = collectable_value(novelty)
        self.rng_ = spec.rng
        self.route_: deque[Cell] = deque()

    def _choose(self, here: Cell, observation: Observation) -> Cell | None:
        if not self.route_:
            self.route_ = deque(self._next_leg(here, observation.energy_left))
        return self.route_.popleft() if self.route_ else None

    def _next_leg(self, here: Cell, energy: int) -> list[Cell]:
        """The cells after ``here`` of the richest path to the best target; empty if none.

        Works on the window of cells within ``(energy + d(here, home)) // 2``
        rows and columns of ``here``: no reachable cell lies outside it (see
        ``energy.route_to_nearest_unvisited``), and neither does any shortest
        path to one, so a leg costs what the energy allows, not the grid's
        size. Ties are broken over the window's cells in row-major order, the
        same order as over the whole grid, so the choice is the same.
        """
        reach = (energy + abs(here.row - self.home_.row) + abs(here.col - self.home_.col)) // 2
        r0, c0 = max(here.row - reach, 0), max(here.col - reach, 0)
        window = np.s_[r0 : here.row + reach + 1, c0 : here.col + reach + 1]
        visited, values = self.visited_[window], self.values_[window]
        local = Cell(here.row - r0, here.col - c0)
        home = (self.home_.row - r0, self.home_.col - c0)
        targets = reachable_mask(visited.shape, local, home, energy) & ~visited
        if not targets.any():
            return []
        rows, cols = np.indices(visited.shape)
        dist = np.abs(rows - local.row) + np.abs(cols - local.col)
        max_dist = int(dist[targets].max())
        remaining = np.where(visited, 0.0, values)
        best, from_row = richest_paths(remaining, local, max_dist)
        score = np.where(targets, best / np.maximum(dist, 1), -np.inf)
        top = score.max()
        tied = np.flatnonzero(score >= top - _TIE)
        goal = np.unravel_index(tied[int(self.rng_.integers(len(tied)))], score.shape)
        leg = trace_path(from_row, local, (int(goal[0]), int(goal[1])))[1:]
        return [Cell(r + r0, c + c0) for r, c in leg]
