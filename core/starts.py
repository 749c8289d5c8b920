"""Where each mission starts: an explicit list, spread over the map, or one fixed cell."""

from __future__ import annotations

from novelmap.errors import UserError
from novelmap.interfaces import Cell


def spread_starts(grid_shape: tuple[int, int]) -> list[Cell]:
    """The centres of the four quadrants, in the order NW, NE, SE, SW."""
    rows, cols = grid_shape
    r0, r1 = rows // 4, min(rows - 1, (3 * rows) // 4)
    c0, c1 = cols // 4, min(cols - 1, (3 * cols) // 4)
    return [Cell(r0, c0), Cell(r0, c1), Cell(r1, c1), Cell(r1, c0)]


def mission_start(
    start: str | list,
    fixed_start: tuple[int, int] | None,
    grid_shape: tuple[int, int],
    mission: int,
) -> Cell:
    """The start (home) cell of ``mission`` (1-based); lists and spread starts cycle."""
    if start == "spread":
        cells = spread_starts(grid_shape)
    elif start == "fixed":
        cells = [Cell(*fixed_start) if fixed_start is not None else spread_starts(grid_shape)[0]]
    else:
        cells = [Cell(*c) for c in start]
    cell = cells[(mission - 1) % len(cells)]
    rows, cols = grid_shape
    if not (0 <= cell.row < rows and 0 <= cell.col < cols):
        key = "missions.fixed_start" if start == "fixed" else "missions.start"
        raise UserError(
            f"{key}: cell {list(cell)} is outside the {rows} x {cols} grid (rows x cols) "
            "of this world"
        )
    return cell
