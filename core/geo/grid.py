"""Cell geometry shared by the pipeline and every planner.

A map of ``H x W`` pixels is cut into square cells of ``cell_size`` pixels.
With ``border="drop"`` a partial strip at the right or bottom edge is left out
of the grid; with ``border="pad"`` it becomes a row or column of cells whose
missing pixels are zero and labelled with the ignore index. ``margin`` widens
the camera footprint around each cell (context for the network); the margin
pixels are never labelled, only the cell itself is.

Energy is counted in cell moves, and moves are between 4-neighbours, so the
shortest-path distance on an empty grid is the Manhattan distance.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import DIRECTIONS, Cell, MapData

Border = Literal["drop", "pad"]


@dataclass(frozen=True)
class Grid:
    """``rows x cols`` cells of ``cell_size`` px over a map; see the module docstring."""

    rows: int
    cols: int
    cell_size: int = 128
    margin: int = 0

    @classmethod
    def for_map(
        cls, height: int, width: int, cell_size: int = 128, border: Border = "drop", margin: int = 0
    ) -> Grid:
        if cell_size < 1:
            raise UserError(f"cell size: expected an integer >= 1, got {cell_size}")
        if border == "drop":
            rows, cols = height // cell_size, width // cell_size
        elif border == "pad":
            rows, cols = -(-height // cell_size), -(-width // cell_size)
        else:
            raise UserError(f"grid border: expected 'drop' or 'pad', got {border!r}")
        if rows < 1 or cols < 1:
            raise UserError(
                f"map of {width} x {height} px (width x height) is smaller than one cell of {cell_size} px"
            )
        return cls(rows, cols, cell_size, margin)

    @property
    def shape(self) -> tuple[int, int]:
        return self.rows, self.cols

    def __len__(self) -> int:
        return self.rows * self.cols

    def cells(self) -> Iterator[Cell]:
        """Every cell in row-major order."""
        for r in range(self.rows):
            for c in range(self.cols):
                yield Cell(r, c)

    def contains(self, cell: tuple[int, int]) -> bool:
        return 0 <= cell[0] < self.rows and 0 <= cell[1] < self.cols

    def neighbours(self, cell: tuple[int, int]) -> list[Cell]:
        """The 4-neighbours inside the grid, in N, E, S, W order."""
        out = []
        for d in DIRECTIONS:
            n = Cell(cell[0] + d.row, cell[1] + d.col)
            if self.contains(n):
                out.append(n)
        return out

    def window(self, cell: tuple[int, int]) -> tuple[int, int, int, int]:
        """Pixel window ``(y0, y1, x0, x1)`` of the cell itself, without margin."""
        y0, x0 = cell[0] * self.cell_size, cell[1] * self.cell_size
        return y0, y0 + self.cell_size, x0, x0 + self.cell_size

    # -- the camera ---------------------------------------------------------
    def _crop(self, array, cell: tuple[int, int], pad: int, fill) -> np.ndarray:
        """The cell's window widened by ``pad``, as a new ndarray; outside the map is ``fill``.

        ``array`` is an ndarray or a lazy map array (``novelmap.geo.windowed``): it is
        only asked for ``shape``, ``dtype`` and one 2-D slice inside the map, so a
        lazy one reads just this window from disk."""
        if not self.contains(cell):
            raise IndexError(f"cell {tuple(cell)} is outside the {self.rows} x {self.cols} grid")
        y0, y1, x0, x1 = self.window(cell)
        y0, y1, x0, x1 = y0 - pad, y1 + pad, x0 - pad, x1 + pad
        h, w = array.shape[:2]
        out = np.full((y1 - y0, x1 - x0) + tuple(array.shape[2:]), fill, dtype=array.dtype)
        sy0, sy1, sx0, sx1 = max(y0, 0), min(y1, h), max(x0, 0), min(x1, w)
        if sy1 > sy0 and sx1 > sx0:
            out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = np.asarray(array[sy0:sy1, sx0:sx1])
        return out

    def cell_image(self, data: MapData, cell: tuple[int, int]) -> np.ndarray:
        """The camera image of a cell, ``(S + 2m, S + 2m, C)``; outside the map is zero."""
        return self._crop(data.image, cell, self.margin, 0)

    def cell_labels(self, data: MapData, cell: tuple[int, int], ignore_index: int) -> np.ndarray:
        """Labels of the cell's footprint; the margin and outside the map are ``ignore_index``."""
        out = self._crop(data.labels, cell, self.margin, ignore_index)
        if self.margin:
            m = self.margin
            inner = out[m:-m, m:-m].copy()
            out[:] = ignore_index
            out[m:-m, m:-m] = inner
        return out

    def stack_images(self, data: MapData, cells: Iterable[tuple[int, int]]) -> np.ndarray:
        return np.stack([self.cell_image(data, c) for c in cells])

    def stack_labels(
        self, data: MapData, cells: Iterable[tuple[int, int]], ignore_index: int
    ) -> np.ndarray:
        return np.stack([self.cell_labels(data, c, ignore_index) for c in cells])


def manhattan(a: tuple[int, int], b: tuple[int, int]) -> int:
    """Moves between two cells on a grid without obstacles."""
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


def straight_path(start: tuple[int, int], goal: tuple[int, int]) -> list[Cell]:
    """A shortest 4-connected path from ``start`` to ``goal`` (both included):
    rows first, then columns. Deterministic, no search needed on an empty grid."""
    path = [Cell(*start)]
    r, c = start
    while r != goal[0]:
        r += 1 if goal[0] > r else -1
        path.append(Cell(r, c))
    while c != goal[1]:
        c += 1 if goal[1] > c else -1
        path.append(Cell(r, c))
    return path


def nearest_unvisited(
    grid: Grid, start: tuple[int, int], visited: np.ndarray, max_dist: int | None = None
) -> list[Cell] | None:
    """Breadth-first search for the closest cell with ``visited[cell] == False``.

    Returns the path from ``start`` (included) to that cell, or ``None`` when
    every cell within ``max_dist`` moves is visited. Neighbours are expanded in
    N, E, S, W order, so the result is deterministic. The search touches at
    most the cells within ``max_dist``, which bounds its cost.
    """
    start = Cell(*start)
    parent: dict[Cell, Cell | None] = {start: None}
    queue = deque([(start, 0)])
    while queue:
        cell, dist = queue.popleft()
        if not visited[cell] and cell != start:
            path = [cell]
            while parent[path[-1]] is not None:
                path.append(parent[path[-1]])
            return path[::-1]
        if max_dist is not None and dist >= max_dist:
            continue
        for n in grid.neighbours(cell):
            if n not in parent:
                parent[n] = cell
                queue.append((n, dist + 1))
    return None
