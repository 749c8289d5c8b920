"""The random control: a fixed, smooth, image-blind field over the map."""

from __future__ import annotations

import numpy as np
import pytest
from support_novelty import PatchProjectionSegmenter, pool_of

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell
from novelmap.mission.metrics import auroc
from novelmap_novelty_random.estimator import RandomNovelty, RandomParams
from novelmap_novelty_random.field import random_field

EMPTY_POOL = pool_of(np.zeros((0, 8, 8, 3), np.float32), np.zeros((0, 8, 8), np.int64))


def fitted(grid: Grid, fit_seed: int = 0, **params) -> RandomNovelty:
    """Prepared with the grid's shape, then fitted, as the pipeline does it."""
    est = RandomNovelty(**params)
    est.prepare(grid.shape)
    return est.fit(EMPTY_POOL, PatchProjectionSegmenter(), seed=fit_seed)


def all_cells(grid: Grid) -> list[Cell]:
    return list(grid.cells())


def stitched(est: RandomNovelty, grid: Grid) -> np.ndarray:
    """The heatmaps of every cell laid out as the map."""
    g = est.patch_grid
    heat = est.score(np.zeros((len(grid), 1, 1, 1)), all_cells(grid))
    return (
        heat.reshape(grid.rows, grid.cols, g, g)
        .transpose(0, 2, 1, 3)
        .reshape(grid.rows * g, grid.cols * g)
    )


def lag_correlation(field: np.ndarray, lag: int) -> float:
    """Correlation of values ``lag`` patches apart, along rows and columns."""
    a = np.r_[field[:, :-lag].ravel(), field[:-lag].ravel()]
    b = np.r_[field[:, lag:].ravel(), field[lag:].ravel()]
    return float(np.corrcoef(a, b)[0, 1])


def test_field_is_a_pure_function_of_seed_and_shape():
    a = random_field((3, 4), 8, 1.5, seed=7)
    np.testing.assert_array_equal(a, random_field((3, 4), 8, 1.5, seed=7))
    assert not np.allclose(a, random_field((3, 4), 8, 1.5, seed=8))
    assert a.shape == (24, 32)
    assert a.min() == 0.0 and a.max() == 1.0


def test_the_fit_seed_does_not_change_the_field_but_the_seed_param_does():
    grid = Grid(4, 5)
    cells = all_cells(grid)
    images = np.zeros((len(cells), 1, 1, 1))
    first = fitted(grid, fit_seed=1).score(images, cells)
    np.testing.assert_array_equal(first, fitted(grid, fit_seed=99).score(images, cells))
    assert not np.allclose(first, fitted(grid, seed=3).score(images, cells))


def test_refitting_for_the_next_mission_keeps_the_same_field():
    grid = Grid(3, 3)
    est = fitted(grid, fit_seed=1)
    field = est.field_
    est.fit(EMPTY_POOL, PatchProjectionSegmenter(), seed=2)
    assert est.field_ is field


def test_the_field_is_drawn_for_the_shape_prepare_gives():
    # Bit for bit the pure function of (seed, grid shape, patch_grid, length_scale).
    est = fitted(Grid(3, 5), seed=4, length_scale=1.5, patch_grid=4)
    np.testing.assert_array_equal(est.field_, random_field((3, 5), 4, 1.5, seed=4))
    with pytest.raises(RuntimeError, match=r"fit called before prepare\(grid_shape\)"):
        RandomNovelty().fit(EMPTY_POOL, PatchProjectionSegmenter(), seed=0)


def test_scores_ignore_the_images():
    grid = Grid(2, 2)
    est = fitted(grid)
    rng = np.random.default_rng(0)
    cells = [Cell(1, 0), Cell(0, 1)]
    a = est.score(rng.random((2, 16, 16, 3)), cells)
    b = est.score(np.zeros((2, 16, 16, 3)), cells)
    np.testing.assert_array_equal(a, b)


def test_heatmaps_tile_the_field_so_cells_agree_at_their_borders():
    grid = Grid(6, 7)
    est = fitted(grid, length_scale=1.0, seed=5)
    mosaic = stitched(est, grid)
    np.testing.assert_allclose(mosaic, est.field_, atol=1e-7)
    g = est.patch_grid
    # Steps across a cell border are no larger than steps inside a cell.
    col_steps = np.abs(np.diff(mosaic, axis=1))
    across = col_steps[:, g - 1 :: g]
    inside = np.delete(col_steps, np.s_[g - 1 :: g], axis=1)
    assert across.mean() < 1.5 * inside.mean()
    assert across.max() <= inside.max() * 1.5


def test_neighbouring_patches_correlate_and_far_ones_do_not():
    # Length scale 1 cell = 8 patches: correlation exp(-r^2 / 256) at r patches.
    field = random_field((24, 24), 8, 1.0, seed=0)
    assert lag_correlation(field, 1) > 0.95
    assert lag_correlation(field, 8) > 0.6  # one cell away: exp(-1/4) = 0.78 in theory
    assert abs(lag_correlation(field, 48)) < 0.2  # six cells away: ~0 in theory


def test_zero_length_scale_is_white_noise():
    field = random_field((10, 10), 8, 0.0, seed=0)
    assert abs(lag_correlation(field, 1)) < 0.1


def test_heatmaps_have_gradients_for_the_planner():
    from novelmap.mission.heatmap import heatmap_gradient

    grid = Grid(4, 4)
    heat = fitted(grid).score(np.zeros((len(grid), 1, 1, 1)), all_cells(grid))
    grads = np.array([heatmap_gradient(h) for h in heat])
    assert (np.abs(grads).sum(axis=1) > 0).all()


def test_control_is_not_systematically_informative():
    # An 8 x 8 map whose top-left 3 x 3 cells are "novel": averaged over fields, AUROC ~ 0.5.
    # With half a cell of length scale one field's AUROC has a spread of ~0.15,
    # so the mean of 40 fields is within 0.1 of 0.5 unless the field is biased.
    grid = Grid(8, 8)
    novel = np.zeros(grid.shape, bool)
    novel[:3, :3] = True
    is_novel = np.repeat(novel.ravel(), 64)
    scores = [
        auroc(
            fitted(grid, seed=s, length_scale=0.5).score(np.zeros((64, 1, 1, 1)), all_cells(grid)),
            is_novel,
        )
        for s in range(40)
    ]
    assert abs(np.mean(scores) - 0.5) < 0.1


def test_cells_beyond_the_fitted_grid_read_the_field_periodically():
    # A calibration map larger than the survey is scored on cells the survey lacks.
    est = fitted(Grid(2, 3))
    far = est.score(np.zeros((2, 1, 1, 1)), [Cell(2, 0), Cell(3, 4)])
    near = est.score(np.zeros((2, 1, 1, 1)), [Cell(0, 0), Cell(1, 1)])
    np.testing.assert_array_equal(far, near)


def test_errors_name_what_was_expected():
    grid = Grid(2, 3)
    with pytest.raises(RuntimeError, match="before fit"):
        RandomNovelty().score(np.zeros((1, 1, 1, 1)), [Cell(0, 0)])
    with pytest.raises(UserError, match=r"cell \(-1, 0\) is not a grid cell"):
        fitted(grid).score(np.zeros((1, 1, 1, 1)), [Cell(-1, 0)])
    with pytest.raises(UserError, match="2 images but 1 cells"):
        fitted(grid).score(np.zeros((2, 1, 1, 1)), [Cell(0, 0)])
    with pytest.raises(UserError, match="length_scale must be >= 0"):
        random_field((2, 2), 8, -1.0, seed=0)
    with pytest.raises(ValueError, match="patch_grid"):
        RandomParams(patch_grid=0)
