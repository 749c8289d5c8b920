"""Novelty over a whole map: every cell scored in batches."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData, NoveltyEstimator


class NoveltyField:
    """The patch field and cell novelty of a grid, filled in batch by batch.

    ``field`` is ``(rows * h, cols * w)``, each cell's heatmap in its place;
    ``cell_novelty`` is ``(rows, cols)``, each cell's mean.
    """

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        self.field: np.ndarray | None = None
        self.cell_novelty = np.empty(grid.shape, dtype=np.float64)

    def add(self, cells: Sequence[Cell], heat: np.ndarray) -> None:
        heat = np.asarray(heat, dtype=np.float32)
        h, w = heat.shape[1:]
        if self.field is None:
            self.field = np.empty((self.grid.rows * h, self.grid.cols * w), dtype=np.float32)
        for cell, hm in zip(cells, heat, strict=True):
            self.field[cell.row * h : (cell.row + 1) * h, cell.col * w : (cell.col + 1) * w] = hm
            self.cell_novelty[cell] = np.nanmean(hm)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        assert self.field is not None, "no cell was scored"
        return self.field, self.cell_novelty


def score_map(
    estimator: NoveltyEstimator, grid: Grid, data: MapData, batch_size: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Score every cell of ``data``: the patch field and the cell novelty (see ``NoveltyField``)."""
    cells = list(grid.cells())
    out = NoveltyField(grid)
    for i in range(0, len(cells), batch_size):
        batch = cells[i : i + batch_size]
        out.add(batch, estimator.score(grid.stack_images(data, batch), batch))
    return out.result()


def cell_heatmap(field: np.ndarray, grid_shape: tuple[int, int], cell: Cell) -> np.ndarray:
    """Cut one cell's heatmap back out of a patch field made by ``score_map``."""
    h, w = field.shape[0] // grid_shape[0], field.shape[1] // grid_shape[1]
    return field[cell.row * h : (cell.row + 1) * h, cell.col * w : (cell.col + 1) * w]
