"""Softmax-confidence novelty on fixed probabilities with values worked by hand."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from support_novelty import FixedProbaSegmenter, pool_of

from novelmap.errors import UserError
from novelmap.interfaces import Cell
from novelmap_novelty_softmax.estimator import (
    SoftmaxNovelty,
    SoftmaxParams,
    pixel_novelty,
    pool_patches,
)

# One 2 x 2 image over 4 classes: confident, two-way split, uniform, 70/10/10/10.
PROBA = np.array(
    [[[[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.0, 0.0]],
      [[0.25, 0.25, 0.25, 0.25], [0.7, 0.1, 0.1, 0.1]]]]
)  # fmt: skip
MAX_SOFTMAX = np.array([[[0.0, 0.5], [0.75, 0.3]]])
ENTROPY = np.array(
    [[[0.0, np.log(2) / np.log(4)],
      [1.0, -(0.7 * np.log(0.7) + 3 * 0.1 * np.log(0.1)) / np.log(4)]]]
)  # fmt: skip


def fitted(**params) -> SoftmaxNovelty:
    empty = pool_of(np.zeros((0, 2, 2, 4)), np.zeros((0, 2, 2), np.int64))
    return SoftmaxNovelty(**params).fit(empty, FixedProbaSegmenter(), seed=0)


def test_pixel_novelty_worked_by_hand():
    np.testing.assert_allclose(pixel_novelty(PROBA, "max_softmax"), MAX_SOFTMAX, atol=1e-12)
    np.testing.assert_allclose(pixel_novelty(PROBA, "entropy"), ENTROPY, atol=1e-12)


def test_per_pixel_heatmaps_with_null_patch_grid():
    for measure, expected in [("max_softmax", MAX_SOFTMAX), ("entropy", ENTROPY)]:
        heat = fitted(measure=measure, patch_grid=None).score(PROBA, [Cell(0, 0)])
        assert heat.shape == (1, 2, 2) and heat.dtype == np.float32
        np.testing.assert_allclose(heat, expected, atol=1e-6)


def test_one_patch_is_the_mean_over_the_cell():
    heat = fitted(patch_grid=1).score(PROBA, [Cell(0, 0)])
    np.testing.assert_allclose(heat, [[[MAX_SOFTMAX.mean()]]], atol=1e-6)


def test_patch_grid_averages_blocks_of_pixels():
    # A 4 x 4 image of 2 classes whose top-left 2 x 2 block is uncertain.
    proba = np.zeros((1, 4, 4, 2))
    proba[..., 0] = 1.0
    proba[0, :2, :2] = [0.6, 0.4]
    proba[0, 3, 3] = [0.5, 0.5]
    heat = fitted(patch_grid=2).score(proba, [Cell(0, 0)])
    np.testing.assert_allclose(heat, [[[0.4, 0.0], [0.0, 0.5 / 4]]], atol=1e-6)


def test_single_class_has_zero_entropy_novelty():
    np.testing.assert_array_equal(pixel_novelty(np.ones((1, 3, 3, 1)), "entropy"), 0.0)


@settings(max_examples=40, deadline=None)
@given(
    logits=arrays(np.float64, (2, 6, 6, 3), elements=st.floats(-8, 8)),
    measure=st.sampled_from(["max_softmax", "entropy"]),
)
def test_novelty_lies_in_its_range_and_pooling_keeps_the_mean(logits, measure):
    p = np.exp(logits - logits.max(axis=-1, keepdims=True))
    p /= p.sum(axis=-1, keepdims=True)
    pix = pixel_novelty(p, measure)
    upper = 1 - 1 / 3 if measure == "max_softmax" else 1.0
    assert (pix >= 0).all() and (pix <= upper + 1e-12).all()
    for g in (1, 2, 3, 6):  # sizes dividing 6: exact block means, so the mean is kept
        pooled = pool_patches(pix, g)
        assert pooled.shape == (2, g, g)
        np.testing.assert_allclose(pooled.mean(axis=(1, 2)), pix.mean(axis=(1, 2)), atol=1e-12)


def test_indivisible_patch_grid_uses_bins_covering_the_image():
    pix = np.arange(25, dtype=np.float64).reshape(1, 5, 5)
    pooled = pool_patches(pix, 2)  # bins rows/cols 0-2 and 2-4 (adaptive pooling)
    np.testing.assert_allclose(pooled, [[[6.0, 8.0], [16.0, 18.0]]])


def test_batches_give_the_same_result_as_one_call():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=(5, 8, 8))
    cells = [Cell(0, i) for i in range(5)]
    np.testing.assert_allclose(
        fitted(batch_size=2).score(p, cells), fitted(batch_size=10).score(p, cells)
    )


def test_errors_name_what_was_expected():
    with pytest.raises(RuntimeError, match="before fit"):
        SoftmaxNovelty().score(PROBA, [Cell(0, 0)])
    with pytest.raises(UserError, match="1 images but 2 cells"):
        fitted(patch_grid=None).score(PROBA, [Cell(0, 0), Cell(0, 1)])
    with pytest.raises(UserError, match="measure must be"):
        pixel_novelty(PROBA, "margin")
    with pytest.raises(ValueError, match="measure"):
        SoftmaxParams(measure="margin")


def test_bad_probability_shape_from_the_segmenter_is_reported():
    class Flat(FixedProbaSegmenter):
        def predict_proba(self, images):
            return np.zeros((len(images), 4))

    est = SoftmaxNovelty(patch_grid=None)
    est.fit(pool_of(PROBA[:0], np.zeros((0, 2, 2))), Flat(), seed=0)
    with pytest.raises(UserError, match=r"predict_proba returned shape \(1, 4\)"):
        est.score(PROBA, [Cell(0, 0)])
