"""Boustrophedon ("lawnmower") sweeps over axis-aligned rectangles of cells.

A sweep flies the rectangle line by line: along rows (``axis="rows"``, each
line runs east-west) or along columns (``axis="cols"``, each line runs
north-south), turning at the end of each line into the next one. It starts
in one of the four corners and visits every cell exactly once in
``height * width - 1`` moves. Which corner it ends in follows from the parity
of the number of lines: an even number ends on the side it started on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from novelmap.api import Cell

Axis = Literal["rows", "cols"]
#: Corners as (vertical side, horizontal side); this order is the tie-break order.
CORNERS: tuple[str, ...] = ("nw", "ne", "se", "sw")


@dataclass(frozen=True)
class Rectangle:
    """Cells ``top .. top + height - 1`` by ``left .. left + width - 1``."""

    top: int
    left: int
    height: int
    width: int

    @property
    def bottom(self) -> int:
        return self.top + self.height - 1

    @property
    def right(self) -> int:
        return self.left + self.width - 1

    @property
    def area(self) -> int:
        return self.height * self.width

    def contains(self, cell: tuple[int, int]) -> bool:
        return self.top <= cell[0] <= self.bottom and self.left <= cell[1] <= self.right

    def corner(self, name: str) -> Cell:
        """The corner cell called ``"nw"``, ``"ne"``, ``"se"`` or ``"sw"``."""
        row = self.top if name[0] == "n" else self.bottom
        col = self.left if name[1] == "w" else self.right
        return Cell(row, col)


def boustrophedon(rect: Rectangle, axis: Axis = "rows", corner: str = "nw") -> list[Cell]:
    """Every cell of ``rect`` once, line by line along ``axis``, from ``corner``."""
    if corner not in CORNERS:
        raise ValueError(f"corner must be one of {CORNERS}, got {corner!r}")
    rows = list(range(rect.top, rect.bottom + 1))
    cols = list(range(rect.left, rect.right + 1))
    if corner[0] == "s":
        rows.reverse()
    if corner[1] == "e":
        cols.reverse()
    lines, along = (rows, cols) if axis == "rows" else (cols, rows)
    cells = []
    for i, line in enumerate(lines):
        # Every other line is flown backwards: that is the turn of the lawnmower.
        for pos in along if i % 2 == 0 else reversed(along):
            cells.append(Cell(line, pos) if axis == "rows" else Cell(pos, line))
    return cells


def sweep_ends(rect: Rectangle, axis: Axis = "rows", corner: str = "nw") -> tuple[Cell, Cell]:
    """The first and last cell of ``boustrophedon(rect, axis, corner)``, without the sweep.

    The sweep ends on the far side across its lines, and along its lines on the
    side it started on when the number of lines is even.
    """
    first = rect.corner(corner)
    far = rect.corner(("s" if corner[0] == "n" else "n") + ("e" if corner[1] == "w" else "w"))
    if axis == "rows":
        return first, Cell(far.row, far.col if rect.height % 2 == 1 else first.col)
    return first, Cell(far.row if rect.width % 2 == 1 else first.row, far.col)
