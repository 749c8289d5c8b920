"""The trivial ``NearestClassMeanSegmenter`` used to swap the FCN out of a pipeline."""

from __future__ import annotations

import numpy as np
import pytest
from support_segmenters import NearestClassMeanSegmenter, fit_recording_epochs, textured_cells

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import MapData, Segmenter
from novelmap.mission.evaluation import evaluate_map

IGNORE = 255
COLOURS = np.array([[0.1, 0.2, 0.3, 0.9], [0.8, 0.2, 0.4, 0.1], [0.4, 0.9, 0.1, 0.5]], np.float32)


def coloured(n: int, size: int, seed: int = 0, noise: float = 0.05):
    """Cells whose classes have distinct colours (4 bands) plus noise."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 3, (n, size, size))
    images = COLOURS[labels] + noise * rng.standard_normal((n, size, size, 4)).astype(np.float32)
    return np.clip(images, 0, 1).astype(np.float32), labels


def test_fits_and_predicts_coloured_classes():
    images, labels = coloured(6, 32)
    labels[:, :4] = IGNORE
    seg, losses = fit_recording_epochs(NearestClassMeanSegmenter(), images, labels, 3, IGNORE)
    assert isinstance(seg, Segmenter)
    np.testing.assert_allclose(seg.means_, COLOURS, atol=0.01)
    test_images, test_labels = coloured(2, 32, seed=1)
    proba = seg.predict_proba(test_images)
    assert proba.shape == (2, 32, 32, 3) and proba.dtype == np.float32
    np.testing.assert_allclose(proba.sum(axis=-1), 1, atol=1e-5)
    assert (proba.argmax(axis=-1) == test_labels).mean() > 0.99
    assert [e for e, _ in losses] == [1] and losses[0][1] < 0.05


def test_a_class_missing_from_the_pool_is_never_predicted():
    images, labels = coloured(2, 16)
    labels[labels == 2] = IGNORE
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    proba = seg.predict_proba(COLOURS[None, None, [2]])  # a pixel of the unseen colour
    assert proba[..., 2].max() == 0.0


def test_cannot_tell_textures_apart():
    # The textured cells differ only in texture: a per-pixel rule is near chance.
    images, labels = textured_cells(4, 32, np.random.default_rng(0))
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=2, ignore_index=IGNORE, seed=0)
    assert (seg.predict_proba(images).argmax(axis=-1) == labels).mean() < 0.7


def test_embedding_is_a_16_px_patch_grid():
    images, labels = coloured(2, 128)
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    emb = seg.embed(images)
    assert emb.shape == (2, 8, 8, 8) and emb.dtype == np.float32
    patch = images[1, 16:32, 48:64]
    np.testing.assert_allclose(emb[1, 1, 3, :4], patch.mean(axis=(0, 1)), rtol=1e-5)
    np.testing.assert_allclose(emb[1, 1, 3, 4:], patch.std(axis=(0, 1)), rtol=1e-4)
    assert seg.embed(images[:, :40, :40]).shape == (2, 3, 3, 8)  # partial patches count
    proba, emb2 = seg.predict_and_embed(images, "bands")
    np.testing.assert_array_equal(emb2, emb)
    with pytest.raises(UserError, match="unknown layer 'conv5_1'"):
        seg.embed(images, "conv5_1")


def test_round_trip(tmp_path):
    images, labels = coloured(2, 16)
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    path = str(tmp_path / "ncm.npz")
    seg.save(path)
    fresh = NearestClassMeanSegmenter().load(path)
    np.testing.assert_array_equal(fresh.predict_proba(images), seg.predict_proba(images))


def test_errors():
    with pytest.raises(RuntimeError, match="not fitted"):
        NearestClassMeanSegmenter().predict_proba(np.zeros((1, 4, 4, 4), np.float32))
    images, labels = coloured(1, 8)
    with pytest.raises(UserError, match="no labelled pixel"):
        NearestClassMeanSegmenter().fit(
            images, np.full_like(labels, IGNORE), n_classes=3, ignore_index=IGNORE, seed=0
        )
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    with pytest.raises(UserError, match=r"expected images \(N, H, W, 4\)"):
        seg.predict_proba(np.zeros((1, 4, 4, 3), np.float32))


def test_whole_map_evaluation():
    images, labels = coloured(1, 48, seed=2)
    data = MapData(images[0], labels[0])
    seg = NearestClassMeanSegmenter().fit(images, labels, n_classes=3, ignore_index=IGNORE, seed=0)
    result, _ = evaluate_map(seg, data, Grid(3, 3, 16), n_classes=3, ignore_index=IGNORE, overlap=4)
    assert result["miou"] > 0.98 and result["pixels"] == 48 * 48
