"""Monte-Carlo dropout novelty: the maths on hand-made samples, and the fcn segmenter's
stochastic forward passes behind it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from support_novelty import pool_of
from support_segmenters import textured_cells

from novelmap.errors import UserError
from novelmap.interfaces import Cell, Segmenter
from novelmap_novelty_mc_dropout.estimator import (
    MCDropoutNovelty,
    MCDropoutParams,
    moments_from_samples,
    pixel_novelty,
)
from novelmap_segmenter_fcn.segmenter import FCNSegmenter

torch.set_num_threads(1)
IGNORE = 255


class FixedSamples(Segmenter):
    """A segmenter whose MC-dropout samples are the "image" itself: ``(N, H, W, S * K)``
    holds ``S`` probability vectors over ``K`` classes per pixel."""

    def __init__(self, classes: int) -> None:
        self.classes = classes
        self.calls: list[tuple[int, int]] = []

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images):
        raise NotImplementedError

    def embed(self, images, layer=None):
        raise NotImplementedError

    def predict_proba_samples(self, images, samples, *, seed):
        self.calls.append((samples, seed))
        n, h, w, sk = images.shape
        return np.moveaxis(images.reshape(n, h, w, sk // self.classes, self.classes), 3, 0)


def cells(n: int) -> list[Cell]:
    return [Cell(0, i) for i in range(n)]


def fitted_on(segmenter, seed: int = 0, **params) -> MCDropoutNovelty:
    empty = pool_of(np.zeros((0, 2, 2, 3), np.float32), np.zeros((0, 2, 2), np.int64))
    return MCDropoutNovelty(**params).fit(empty, segmenter, seed=seed)


# -- the maths, worked by hand -----------------------------------------------------
# One 1 x 3 image, 2 samples over 2 classes per pixel: the passes disagree
# completely, agree on a coin flip, agree on a certainty.
SAMPLES = np.array(
    [[[[1.0, 0.0, 0.0, 1.0], [0.5, 0.5, 0.5, 0.5], [1.0, 0.0, 1.0, 0.0]]]], dtype=np.float32
)


def test_entropy_and_mutual_information_worked_by_hand():
    seg = FixedSamples(classes=2)
    mi = fitted_on(seg, measure="mutual_information", samples=2, patch_grid=None)
    ent = fitted_on(seg, measure="entropy", samples=2, patch_grid=None)
    # Mean (0.5, 0.5) everywhere but the last pixel: H = log 2, i.e. 1 after / log K.
    np.testing.assert_allclose(ent.score(SAMPLES, cells(1)), [[[1.0, 1.0, 0.0]]], atol=1e-7)
    # Disagreement only in the first pixel: each pass is certain there, so all of the
    # entropy is mutual information; the coin flip has none.
    np.testing.assert_allclose(mi.score(SAMPLES, cells(1)), [[[1.0, 0.0, 0.0]]], atol=1e-7)
    assert seg.calls == [(2, 0), (2, 0)]  # the fit seed goes to every call


def test_moments_and_pixel_novelty():
    s = np.moveaxis(SAMPLES.reshape(1, 1, 3, 2, 2), 3, 0)
    mean, pred, expected = moments_from_samples(s)
    np.testing.assert_allclose(mean[0, 0], [[0.5, 0.5], [0.5, 0.5], [1.0, 0.0]])
    np.testing.assert_allclose(pred[0, 0], [np.log(2), np.log(2), 0.0])
    np.testing.assert_allclose(expected[0, 0], [0.0, np.log(2), 0.0])
    assert pixel_novelty(pred, expected, 1, "entropy").max() == 0.0  # one class: no doubt
    np.testing.assert_array_equal(pixel_novelty(pred, pred + 1e-9, 2, "mutual_information"), 0)
    with pytest.raises(UserError, match="measure must be"):
        pixel_novelty(pred, expected, 2, "variance")


def test_patch_grid_pools_the_pixel_map():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=(2, 16, 16, 4)).reshape(2, 16, 16, 12).astype(np.float32)
    est = fitted_on(FixedSamples(classes=3), samples=4, patch_grid=4)
    heat = est.score(p, cells(2))
    assert heat.shape == (2, 4, 4) and heat.dtype == np.float32
    pixels = est.score_pixels(p)
    np.testing.assert_allclose(heat[0, 0, 0], pixels[0, :4, :4].mean(), rtol=1e-6)
    one_by_one = fitted_on(FixedSamples(classes=3), samples=4, patch_grid=4, batch_size=1)
    np.testing.assert_allclose(one_by_one.score(p, cells(2)), heat)


def test_errors():
    with pytest.raises(RuntimeError, match="before fit"):
        MCDropoutNovelty().score(SAMPLES, cells(1))

    class Deterministic(FixedSamples):
        predict_proba_samples = None

    empty = pool_of(np.zeros((0, 2, 2, 3), np.float32), np.zeros((0, 2, 2), np.int64))
    with pytest.raises(UserError) as info:
        MCDropoutNovelty().fit(empty, Deterministic(2), seed=0)
    assert len(info.value.lines) == 1
    assert "Deterministic has no stochastic forward passes" in str(info.value)
    est = fitted_on(FixedSamples(classes=2), samples=3)  # the fake returns 2 samples
    with pytest.raises(UserError, match=r"returned shape \(2, 1, 1, 3, 2\) for 3 samples"):
        est.score(SAMPLES, cells(1))
    with pytest.raises(UserError, match="1 images but 2 cells"):
        fitted_on(FixedSamples(classes=2), samples=2).score(SAMPLES, cells(2))
    with pytest.raises(ValueError, match="measure"):
        MCDropoutParams(measure="bald")


# -- through the fcn segmenter ------------------------------------------------------
@pytest.fixture(scope="module")
def trained():
    """A tiny FCN trained on two textures, with dropout 0.5 after fc6 and fc7."""
    images, labels = textured_cells(8, 32, np.random.default_rng(0))
    seg = FCNSegmenter(width=0.125, epochs=25, batch_size=4, val_fraction=0, dropout=0.5, lr=3e-3)
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    return seg, pool_of(images, labels)


def test_samples_are_probabilities_and_their_moments(trained):
    seg, pool = trained
    images = pool.images[:3]
    samples = seg.predict_proba_samples(images, 6, seed=4)
    assert samples.shape == (6, 3, 32, 32, 2) and samples.dtype == np.float32
    np.testing.assert_allclose(samples.sum(-1), 1.0, atol=1e-5)
    assert not np.allclose(samples[0], samples[1])  # the masks differ between passes
    mean, pred, expected = seg.predict_proba_moments(images, 6, seed=4)
    ref_mean, ref_pred, ref_expected = moments_from_samples(samples)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    np.testing.assert_allclose(pred, ref_pred, atol=1e-5)
    np.testing.assert_allclose(expected, ref_expected, atol=1e-5)
    assert (pred >= expected - 1e-6).all()  # mutual information is never negative


def test_passes_are_deterministic_and_do_not_depend_on_batching(trained):
    seg, pool = trained
    images = pool.images[:5]
    torch_state = torch.get_rng_state()
    a = seg.predict_proba_samples(images, 4, seed=1)
    np.testing.assert_array_equal(a, seg.predict_proba_samples(images, 4, seed=1))
    assert not np.allclose(a, seg.predict_proba_samples(images, 4, seed=2))
    assert torch.equal(torch.get_rng_state(), torch_state)  # no global randomness
    batch = seg.predict_batch_size
    try:
        seg.predict_batch_size = 2
        np.testing.assert_allclose(seg.predict_proba_samples(images, 4, seed=1), a, atol=1e-6)
        # An image's samples do not depend on the other images of the call.
        np.testing.assert_allclose(
            seg.predict_proba_samples(images[3:4], 4, seed=1), a[:, 3:4], atol=1e-6
        )
    finally:
        seg.predict_batch_size = batch
    est = MCDropoutNovelty(samples=4).fit(pool, seg, seed=1)
    heat = est.score(images, cells(5))
    np.testing.assert_array_equal(heat, est.score(images, cells(5)))
    est.batch_size = 1
    np.testing.assert_allclose(est.score(images, cells(5)), heat, atol=1e-6)


@pytest.mark.parametrize("measure", ["mutual_information", "entropy"])
def test_estimator_output_on_the_fcn(trained, measure):
    seg, pool = trained
    est = MCDropoutNovelty(samples=10, measure=measure).fit(pool, seg, seed=0)
    heat = est.score(pool.images[:3], cells(3))
    assert heat.shape == (3, 8, 8) and heat.dtype == np.float32
    assert np.isfinite(heat).all() and (heat >= 0).all() and (heat <= 1).all()
    assert heat.max() > 0


def test_mutual_information_is_zero_without_dropout():
    images, labels = textured_cells(4, 32, np.random.default_rng(0))
    seg = FCNSegmenter(width=0.0625, epochs=3, batch_size=2, val_fraction=0, dropout=0.0)
    seg.fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    samples = seg.predict_proba_samples(images, 5, seed=0)
    for s in samples:  # every pass is predict_proba
        np.testing.assert_allclose(s, seg.predict_proba(images), atol=1e-6)
    _, pred, expected = seg.predict_proba_moments(images, 5, seed=0)
    np.testing.assert_array_equal(pred, expected)
    pool = pool_of(images, labels)
    est = MCDropoutNovelty(samples=5).fit(pool, seg, seed=0)
    np.testing.assert_array_equal(est.score(images, cells(4)), 0.0)
    entropy = MCDropoutNovelty(samples=5, measure="entropy").fit(pool, seg, seed=0)
    assert entropy.score(images, cells(4)).max() > 0  # the prediction's own doubt remains


def test_inputs_far_from_the_training_data_score_higher(trained):
    seg, pool = trained
    familiar, _ = textured_cells(4, 32, np.random.default_rng(10))
    noise = np.random.default_rng(11).random((4, 32, 32, 3)).astype(np.float32)
    est = MCDropoutNovelty(samples=20, measure="entropy").fit(pool, seg, seed=0)
    near = est.score(familiar, cells(4)).mean(axis=(1, 2))
    far = est.score(noise, cells(4)).mean(axis=(1, 2))
    assert far.min() > 1.5 * near.max()


def test_samples_argument_is_checked(trained):
    seg, pool = trained
    for bad in (0, 2.5, True):
        with pytest.raises(UserError, match="samples must be an integer >= 1"):
            seg.predict_proba_samples(pool.images[:1], bad, seed=0)
    with pytest.raises(RuntimeError, match="not fitted"):
        FCNSegmenter().predict_proba_moments(pool.images[:1], 2, seed=0)
