"""Novelty over a whole map: every cell scored in batches."""

from __future__ import annotations

import numpy as np

from novelmap.grid import Grid
from novelmap.interfaces import Cell, MapData, NoveltyEstimator


def score_map(
    estimator: NoveltyEstimator, grid: Grid, data: MapData, batch_size: int = 32
) -> tuple[np.ndarray, np.ndarray]:
    """Score every cell of ``data``.

    Returns the patch field ``(rows * h, cols * w)``, each cell's heatmap in
    its place, and the cell novelty ``(rows, cols)``, each cell's mean.
    """
    cells = list(grid.cells())
    field: np.ndarray | None = None
    cell_novelty = np.empty(grid.shape, dtype=np.float64)
    for i in range(0, len(cells), batch_size):
        batch = cells[i : i + batch_size]
        heat = np.asarray(estimator.score(grid.stack_images(data, batch), batch), dtype=np.float32)
        if field is None:
            h, w = heat.shape[1:]
            field = np.empty((grid.rows * h, grid.cols * w), dtype=np.float32)
        for cell, hm in zip(batch, heat, strict=True):
            field[cell.row * h : (cell.row + 1) * h, cell.col * w : (cell.col + 1) * w] = hm
            cell_novelty[cell] = np.nanmean(hm)
    assert field is not None
    return field, cell_novelty


def cell_heatmap(field: np.ndarray, grid_shape: tuple[int, int], cell: Cell) -> np.ndarray:
    """Cut one cell's heatmap back out of a patch field made by ``score_map``."""
    h, w = field.shape[0] // grid_shape[0], field.shape[1] // grid_shape[1]
    return field[cell.row * h : (cell.row + 1) * h, cell.col * w : (cell.col + 1) * w]
