"""Whole-map prediction and evaluation of a segmenter, cell by cell.

The map is predicted where the grid is: the result covers the grid's extent,
``rows * cell_size`` by ``cols * cell_size`` pixels from the top-left corner.
With ``border="drop"`` that leaves out the partial strip at the right and
bottom, which is therefore never evaluated; with ``border="pad"`` the extent
reaches past the map, and those pixels count as unlabelled (ignore index).

Each cell is predicted from its camera image (``Grid.cell_image``, margin
included, zeros outside the map), and only the cell itself, without its
margin, is written into the map.

With ``overlap > 0`` each cell's tile is widened by ``overlap`` pixels on
every side (beyond the margin): the segmenter sees ``cell_size + 2 * (margin
+ overlap)`` pixels and the probabilities of the central ``cell_size + 2 *
overlap`` pixels are added into the map. Every pixel gets the **unweighted
mean of the probabilities of all tiles that cover it** (its own cell's tile
and, near cell edges, its neighbours'), and its label is the argmax of that
mean (ties go to the lower class id). Tiles reaching beyond the grid's extent
are cut at its edge.

A subsample (``cells``, overlap 0 only) predicts and scores only those
cells: the rest of the label map is -1, and the scores carry ``sample``, the
cells evaluated and a bound on the mIoU's error against the full map: three
jackknife standard errors over the sampled cells, with the finite-population
correction ``sqrt(1 - n / N)`` (a statistical bound, not a certain one).

Memory: without overlap, labels are taken per batch of cells; with overlap,
probabilities are accumulated for one band of ``cell_size + 2 * overlap`` pixel
rows at a time, never for the whole map. ``evaluate_map`` counts the
confusion matrix block by block while it fills in the label map it returns.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData, Segmenter
from novelmap.mission import metrics

#: A predicted block: ``(y0, y1, x0, x1)`` in grid-extent pixels, and its labels.
Block = tuple[tuple[int, int, int, int], np.ndarray]
#: Called with each batch's camera images and cells before they are predicted.
BatchCallback = Callable[[np.ndarray, list[Cell]], None]


def grid_extent(grid: Grid) -> tuple[int, int]:
    """Height and width in pixels of the area the grid's cells cover."""
    return grid.rows * grid.cell_size, grid.cols * grid.cell_size


def _check_arguments(data: MapData, grid: Grid, overlap: int, batch_size: int) -> None:
    if int(overlap) != overlap or overlap < 0:
        raise UserError(f"predict_map: overlap must be an integer >= 0, got {overlap!r}")
    if int(batch_size) != batch_size or batch_size < 1:
        raise UserError(f"predict_map: batch_size must be an integer >= 1, got {batch_size!r}")
    if data.image.ndim != 3:
        raise UserError(
            f"predict_map: expected a map image (H, W, C), got shape {data.image.shape}"
        )


def _predict(segmenter: Segmenter, images: np.ndarray) -> np.ndarray:
    """``segmenter.predict_proba`` with its output shape checked."""
    proba = np.asarray(segmenter.predict_proba(images))
    if proba.ndim != 4 or proba.shape[:3] != images.shape[:3]:
        raise ValueError(
            f"{type(segmenter).__name__}.predict_proba returned shape {proba.shape} "
            f"for images of shape {images.shape}; expected {images.shape[:3]} + (n_classes,)"
        )
    return proba


def _batches(cells: list[Cell], size: int) -> Iterator[list[Cell]]:
    for start in range(0, len(cells), size):
        yield cells[start : start + size]


def _tiled_blocks(
    segmenter: Segmenter,
    data: MapData,
    grid: Grid,
    batch_size: int,
    on_batch: BatchCallback | None = None,
    cells: list[Cell] | None = None,
) -> Iterator[Block]:
    """One block per cell (of ``cells``, default all): argmax of its own tile, margin
    cropped off."""
    s, m = grid.cell_size, grid.margin
    for batch in _batches(list(grid.cells()) if cells is None else cells, batch_size):
        images = grid.stack_images(data, batch)
        if on_batch is not None:
            on_batch(images, batch)
        proba = _predict(segmenter, images)
        labels = proba[:, m : m + s, m : m + s].argmax(axis=-1)
        for cell, block in zip(batch, labels, strict=True):
            yield grid.window(cell), block


def _overlapping_blocks(
    segmenter: Segmenter, data: MapData, grid: Grid, overlap: int, batch_size: int
) -> Iterator[Block]:
    """One block per band of finished pixel rows; see the module docstring for the rule.

    "Canvas" coordinates are grid-extent pixels shifted by ``overlap``, so that
    tile ``(r, c)`` covers canvas rows ``[r*S, r*S + T)`` and columns
    ``[c*S, c*S + T)`` with ``T = S + 2*overlap``. The buffer holds canvas rows
    ``[r*S, r*S + T)`` while tile row ``r`` is added; afterwards the rows
    before ``(r+1)*S``, where the next tile row starts, are final.
    """
    s, m, o = grid.cell_size, grid.margin, overlap
    tile = s + 2 * o
    ext_h, ext_w = grid_extent(grid)
    tiles = Grid(grid.rows, grid.cols, s, margin=m + o)
    acc: np.ndarray | None = None

    def finished(rows: np.ndarray, canvas_y0: int) -> Iterator[Block]:
        y0, y1 = max(canvas_y0 - o, 0), min(canvas_y0 - o + len(rows), ext_h)
        if y1 > y0:
            band = rows[y0 - (canvas_y0 - o) : y1 - (canvas_y0 - o), o : o + ext_w]
            # argmax of the sum is the argmax of the mean: the tile count is per pixel.
            yield (y0, y1, 0, ext_w), band.argmax(axis=-1)

    for r in range(grid.rows):
        for batch in _batches([Cell(r, c) for c in range(grid.cols)], batch_size):
            proba = _predict(segmenter, tiles.stack_images(data, batch))
            if acc is None:
                acc = np.zeros((tile, ext_w + 2 * o, proba.shape[-1]), dtype=np.float32)
            for cell, p in zip(batch, proba, strict=True):
                acc[:, cell.col * s : cell.col * s + tile] += p[m : m + tile, m : m + tile]
        yield from finished(acc[:s], r * s)
        acc[: tile - s] = acc[s:]
        acc[tile - s :] = 0.0
    yield from finished(acc[: tile - s], grid.rows * s)


def iter_predicted_blocks(
    segmenter: Segmenter,
    data: MapData,
    grid: Grid,
    overlap: int = 0,
    batch_size: int = 32,
    on_batch: BatchCallback | None = None,
    cells: list[Cell] | None = None,
) -> Iterator[Block]:
    """Predicted label blocks that together cover the grid's extent exactly once
    (with ``cells``, overlap 0 only: those cells' blocks).

    ``on_batch`` sees each batch of camera images (``Grid.cell_image``) before
    it is predicted, for work that shares the pass; overlap 0 only, since
    overlapping tiles are not camera images.
    """
    _check_arguments(data, grid, overlap, batch_size)
    if overlap == 0:
        return _tiled_blocks(segmenter, data, grid, batch_size, on_batch, cells)
    if on_batch is not None or cells is not None:
        raise ValueError("iter_predicted_blocks: on_batch and cells need overlap 0")
    return _overlapping_blocks(segmenter, data, grid, int(overlap), batch_size)


def predict_map(
    segmenter: Segmenter, data: MapData, grid: Grid, overlap: int = 0, batch_size: int = 32
) -> np.ndarray:
    """Label map ``(rows * cell_size, cols * cell_size)`` int32 of the grid's extent.

    ``batch_size`` cells go to ``predict_proba`` at a time; ``overlap`` as in
    the module docstring.
    """
    out = np.zeros(grid_extent(grid), dtype=np.int32)
    for (y0, y1, x0, x1), labels in iter_predicted_blocks(
        segmenter, data, grid, overlap, batch_size
    ):
        out[y0:y1, x0:x1] = labels
    return out


def grid_truth(data: MapData, grid: Grid, ignore_index: int) -> np.ndarray:
    """Ground truth over the grid's extent: cropped (drop) or padded with ``ignore_index`` (pad)."""
    ext_h, ext_w = grid_extent(grid)
    out = np.full((ext_h, ext_w), ignore_index, dtype=data.labels.dtype)
    h, w = min(ext_h, data.labels.shape[0]), min(ext_w, data.labels.shape[1])
    out[:h, :w] = data.labels[:h, :w]
    return out


def _nan_to_none(value: float) -> float | None:
    return None if np.isnan(value) else float(value)


def evaluate_map(
    segmenter: Segmenter,
    data: MapData,
    grid: Grid,
    n_classes: int,
    ignore_index: int,
    overlap: int = 0,
    batch_size: int = 32,
    on_batch: BatchCallback | None = None,
    cells: list[Cell] | None = None,
) -> tuple[dict, np.ndarray]:
    """Scores of the segmenter over the grid's cells, and the predicted label map.

    Returns ``(scores, prediction)``: ``prediction`` is ``predict_map``'s
    label map; ``scores`` is JSON-ready: ``confusion``, a ``K x K`` list of
    ints (rows = truth); ``iou``, a list with ``None`` for classes absent from
    truth and prediction; ``miou``, the mean over the other classes
    (``novelmap.mission.metrics``); ``pixel_accuracy``; and ``pixels``, the number of
    pixels evaluated. Only labelled pixels inside grid cells count.
    ``on_batch`` as in :func:`iter_predicted_blocks`. With ``cells`` (a
    subsample) only they are evaluated, the rest of ``prediction`` is -1, and
    ``scores["sample"]`` is ``{"cells", "of", "miou_bound"}`` (module docstring).
    """
    if data.labels.shape[:2] != data.image.shape[:2]:
        raise UserError(
            f"evaluate_map: labels of shape {data.labels.shape} do not match the image "
            f"of shape {data.image.shape[:2]}"
        )
    truth = grid_truth(data, grid, ignore_index)
    prediction = np.full(truth.shape, 0 if cells is None else -1, dtype=np.int32)
    per_block = []
    blocks = iter_predicted_blocks(segmenter, data, grid, overlap, batch_size, on_batch, cells)
    for (y0, y1, x0, x1), labels in blocks:
        prediction[y0:y1, x0:x1] = labels
        cm = metrics.confusion_matrix(truth[y0:y1, x0:x1], labels, n_classes, ignore_index)
        per_block.append(cm)
    confusion = np.sum(per_block, axis=0, dtype=np.int64)
    scores = {
        "confusion": confusion.tolist(),
        "iou": [_nan_to_none(v) for v in metrics.iou_per_class(confusion)],
        "miou": _nan_to_none(metrics.mean_iou(confusion)),
        "pixel_accuracy": _nan_to_none(metrics.pixel_accuracy(confusion)),
        "pixels": int(confusion.sum()),
    }
    if cells is not None:
        n, total = len(cells), grid.rows * grid.cols
        error = metrics.miou_standard_error(np.stack(per_block))
        scores["sample"] = {
            "cells": n,
            "of": total,
            "miou_bound": _nan_to_none(3.0 * error * np.sqrt(1.0 - n / total)),
        }
    return scores, prediction
