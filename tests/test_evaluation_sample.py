"""``evaluation.sample``: mIoU on a fixed subsample of cells, with a bound on its error
against the full map (``novelmap.mission.evaluation``, docs/config.md)."""

from __future__ import annotations

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE as TINY
from support_segmenters import PixelRuleSegmenter, encode_labels

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData
from novelmap.mission import metrics
from novelmap.mission.evaluate import sampled_cells
from novelmap.mission.evaluation import evaluate_map
from novelmap.mission.run import run_pipeline

K, IGNORE, SIZE = 4, 255, 8


def _site(seed: int) -> tuple[MapData, Grid]:
    """A 30 x 30-cell map whose image encodes a prediction that is wrong at a rate
    that varies from cell to cell, as a segmenter's is, over blocks of classes."""
    rng = np.random.default_rng(seed)
    grid = Grid(30, 30, SIZE)
    truth = np.kron(rng.integers(0, K, (15, 15)), np.ones((2 * SIZE, 2 * SIZE), int))
    rate = np.kron(rng.beta(1, 4, (30, 30)), np.ones((SIZE, SIZE)))
    wrong = rng.random(truth.shape) < rate
    predicted = np.where(wrong, rng.integers(0, K, truth.shape), truth)
    return MapData(encode_labels(predicted, K, 3), truth), grid


def test_the_sample_is_fixed_spread_and_in_row_major_order():
    grid = Grid(34, 50, 128)
    a, b = sampled_cells(grid, 0.25, 0), sampled_cells(grid, 0.25, 0)
    assert a == b and len(a) == 425 and a == sorted(a)
    assert len(set(a)) == 425 and sampled_cells(grid, 0.25, 1) != a
    assert len({c.row for c in a}) == 34 and len({c.col for c in a}) == 50
    assert sampled_cells(grid, 1.0, 0) is None
    assert sampled_cells(Grid(1, 1, 8), 0.01, 0) == [Cell(0, 0)]


def test_a_sample_of_every_cell_is_the_full_evaluation():
    data, grid = _site(0)
    seg = PixelRuleSegmenter(K)
    full, full_map = evaluate_map(seg, data, grid, K, IGNORE)
    every, every_map = evaluate_map(seg, data, grid, K, IGNORE, cells=list(grid.cells()))
    assert every.pop("sample") == {"cells": 900, "of": 900, "miou_bound": 0.0}
    assert every == full
    np.testing.assert_array_equal(every_map, full_map)


def test_a_sample_predicts_only_its_cells_and_counts_only_them():
    data, grid = _site(1)
    seg = PixelRuleSegmenter(K)
    cells = sampled_cells(grid, 0.2, 3)
    scores, prediction = evaluate_map(seg, data, grid, K, IGNORE, batch_size=7, cells=cells)
    assert sum(shape[0] for shape in seg.calls) == len(cells) == 180
    chosen = set(cells)
    for cell in grid.cells():
        (y0, y1, x0, x1) = grid.window(cell)
        block = prediction[y0:y1, x0:x1]
        assert (block >= 0).all() if cell in chosen else (block == -1).all()
    expected = sum(
        metrics.confusion_matrix(
            data.labels[slice(*grid.window(c)[:2]), slice(*grid.window(c)[2:])],
            prediction[slice(*grid.window(c)[:2]), slice(*grid.window(c)[2:])],
            K,
            IGNORE,
        )
        for c in cells
    )
    assert scores["confusion"] == expected.tolist()
    assert scores["pixels"] == 180 * SIZE * SIZE


def test_the_jackknife_leaves_each_cell_out_in_turn():
    rng = np.random.default_rng(2)
    per_cell = rng.integers(0, 20, (9, 3, 3))
    total = per_cell.sum(0)
    loo = [metrics.mean_iou(total - c) for c in per_cell]
    se = np.sqrt(8 / 9 * np.sum((np.array(loo) - np.mean(loo)) ** 2))
    assert metrics.miou_standard_error(per_cell) == pytest.approx(se, rel=1e-12)
    assert np.isnan(metrics.miou_standard_error(per_cell[:1]))


def test_the_bound_holds_against_the_full_map_and_is_not_loose():
    """20 maps and samples: the error is within the bound (three standard errors) every
    time, and within one standard error about two times in three, as it should be."""
    within_one, errors = 0, []
    for seed in range(20):
        data, grid = _site(seed)
        seg = PixelRuleSegmenter(K)
        full = evaluate_map(seg, data, grid, K, IGNORE)[0]["miou"]
        scores = evaluate_map(seg, data, grid, K, IGNORE, cells=sampled_cells(grid, 0.25, seed))[0]
        error, bound = abs(scores["miou"] - full), scores["sample"]["miou_bound"]
        assert 0 < bound < 0.1 and error <= bound, (seed, error, bound)
        within_one += error <= bound / 3
        errors.append(error)
    assert 8 <= within_one <= 19 and max(errors) > 0


def test_a_sample_needs_tiles_that_do_not_overlap():
    with pytest.raises(UserError, match="sample 0.5 needs overlap 0"):
        run_pipeline({**TINY, "evaluation": {"sample": 0.5, "overlap": 4}}, out="unused")
    with pytest.raises(UserError, match="evaluation.sample"):
        run_pipeline({**TINY, "evaluation": {"sample": 0}}, out="unused")
