"""Where each mission starts: an explicit list, spread over the map, or one fixed cell.

Spread starts: mission ``k`` starts at the ``k``-th cell of :func:`spread_sequence`,
so every mission has its own home until the grid runs out of cells. The first
four are the centres of the four quadrants, NW, NE, SE, SW (:func:`spread_starts`;
on a grid too small for four distinct centres a centre that repeats an earlier
one is skipped). Every further start is the cell farthest from all earlier
starts: the largest Manhattan distance to the nearest of them (farthest-point
sampling over the grid's cells), ties broken in row-major order. A matrix with
more missions than cells starts over from the first.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import Cell


def spread_starts(grid_shape: tuple[int, int]) -> list[Cell]:
    """The centres of the four quadrants, in the order NW, NE, SE, SW."""
    rows, cols = grid_shape
    r0, r1 = rows // 4, min(rows - 1, (3 * rows) // 4)
    c0, c1 = cols // 4, min(cols - 1, (3 * cols) // 4)
    return [Cell(r0, c0), Cell(r0, c1), Cell(r1, c1), Cell(r1, c0)]


def spread_sequence(grid_shape: tuple[int, int], count: int) -> list[Cell]:
    """The first ``min(count, rows * cols)`` spread starts, all distinct (module docstring)."""
    rows, cols = (int(v) for v in grid_shape)
    return list(_spread(rows, cols, min(int(count), rows * cols)))


@lru_cache(maxsize=64)
def _spread(rows: int, cols: int, count: int) -> tuple[Cell, ...]:
    cells = list(dict.fromkeys(spread_starts((rows, cols))))[:count]
    r, c = np.indices((rows, cols))
    # Manhattan distance of every cell to its nearest start so far, in row-major order.
    dist = np.full(rows * cols, np.iinfo(np.int64).max, dtype=np.int64)
    for cell in cells:
        dist = np.minimum(dist, (np.abs(r - cell.row) + np.abs(c - cell.col)).ravel())
    while len(cells) < count:
        i = int(np.argmax(dist))  # the first maximum: the row-major tie-break
        cell = Cell(i // cols, i % cols)
        cells.append(cell)
        dist = np.minimum(dist, (np.abs(r - cell.row) + np.abs(c - cell.col)).ravel())
    return tuple(cells)


def mission_start(
    start: str | list,
    fixed_start: tuple[int, int] | None,
    grid_shape: tuple[int, int],
    mission: int,
) -> Cell:
    """The start (home) cell of ``mission`` (1-based); lists cycle, spread starts are
    distinct for up to ``rows * cols`` missions (module docstring)."""
    rows, cols = grid_shape
    if start == "spread":
        n = rows * cols
        return spread_sequence(grid_shape, (mission - 1) % n + 1)[-1]
    if start == "fixed":
        cells = [Cell(*fixed_start) if fixed_start is not None else spread_starts(grid_shape)[0]]
    else:
        cells = [Cell(*c) for c in start]
    cell = cells[(mission - 1) % len(cells)]
    if not (0 <= cell.row < rows and 0 <= cell.col < cols):
        key = "missions.fixed_start" if start == "fixed" else "missions.start"
        raise UserError(
            f"{key}: cell {list(cell)} is outside the {rows} x {cols} grid (rows x cols) "
            "of this world"
        )
    return cell
