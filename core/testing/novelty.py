"""Conformance checks of novelty estimators, on toy mosaics with the kit's ``ToySegmenter``.

The pool shows two colours (classes 0 and 1); the novel image a third. Every
estimator is prepared with the toy grid's shape and then fitted, as the
pipeline does it. The checks hold an estimator to the interface: ``fit``
returns self, ``score`` gives ``(N, h, w)`` float heatmaps under the host's
rules (``plugin_checks.check_heatmaps``), higher on the novel image, the same
for the same seed and whatever the batching, and an error before ``fit``.
"""

from __future__ import annotations

import numpy as np

from novelmap.interfaces import NoveltyEstimator
from novelmap.mission.heatmap import cell_novelty
from novelmap.plugin_checks import check_heatmaps
from novelmap.testing import toys
from novelmap.testing._base import (
    Check,
    PluginUnderTest,
    check_get_params,
    checks_of,
    expect_refusal_before_fit,
)

SEED = 3


def _fitted(plugin: PluginUnderTest, seed: int = SEED) -> NoveltyEstimator:
    """A fresh estimator, prepared and fitted as the pipeline does it."""
    estimator = plugin.build()
    data = toys.pool()
    estimator.prepare(toys.GRID.shape)  # once, before the first fit
    out = estimator.fit(data, toys.fitted_toy_segmenter(data), seed=seed)
    assert out is estimator, f"fit() returned {type(out).__name__}; expected the estimator (self)"
    return estimator


def _score(estimator: NoveltyEstimator, images: np.ndarray, offset: int = 0) -> np.ndarray:
    cells = toys.cells_for(len(images), offset)
    return check_heatmaps(estimator.score(images, cells), len(images), None)


def check_fit_returns_self(plugin: PluginUnderTest) -> None:
    """``prepare(grid_shape)``, then ``fit(pool, segmenter, seed=...)`` returns the
    estimator itself."""
    _fitted(plugin)


def check_score_shape(plugin: PluginUnderTest) -> None:
    """``score`` gives float heatmaps ``(N, h, w)``, the same ``(h, w)`` for every image,
    finite (NaN only for unknown patches, never a whole heatmap), as the host requires."""
    estimator = _fitted(plugin)
    data = toys.pool(n=3, seed=11)
    heat = _score(estimator, data.images)
    single = _score(estimator, data.images[:1])
    assert single.shape[1:] == heat.shape[1:], (
        f"one image gave heatmaps of shape {single.shape[1:]}, three {heat.shape[1:]}"
    )


def check_novel_image_scores_higher(plugin: PluginUnderTest) -> None:
    """An image of a colour the pool never showed scores higher (its heatmap mean) than
    every pool image: higher means more novel."""
    estimator = _fitted(plugin)
    data = toys.pool()
    familiar = [cell_novelty(h) for h in _score(estimator, data.images)]
    novel = cell_novelty(_score(estimator, toys.novel_images(), offset=len(data))[0])
    assert novel > max(familiar), (
        f"the novel image scored {novel:.4g}, the pool images up to {max(familiar):.4g}; "
        "expected higher = more novel"
    )


def check_deterministic(plugin: PluginUnderTest) -> None:
    """Two fresh estimators fitted with the same pool and seed score alike."""
    images = np.concatenate([toys.pool(n=2, seed=5).images, toys.novel_images()])
    a, b = (_score(_fitted(plugin), images) for _ in range(2))
    np.testing.assert_allclose(
        a, b, rtol=1e-5, atol=1e-6, err_msg="same pool and seed, different scores"
    )


def check_batch_independent(plugin: PluginUnderTest) -> None:
    """Scoring images one at a time gives what scoring them together gives."""
    estimator = _fitted(plugin)
    images = np.concatenate([toys.pool(n=2, seed=5).images, toys.novel_images()])
    together = _score(estimator, images)
    alone = np.concatenate([_score(estimator, images[i : i + 1], i) for i in range(len(images))])
    np.testing.assert_allclose(
        alone, together, rtol=1e-4, atol=1e-5, err_msg="scores depend on the batch"
    )


def check_score_before_fit_raises(plugin: PluginUnderTest) -> None:
    """``score`` on an unfitted estimator raises instead of returning made-up heatmaps."""
    estimator = plugin.build()
    expect_refusal_before_fit(
        lambda: estimator.score(toys.novel_images(), toys.cells_for(1)), "score()"
    )


CHECKS: tuple[Check, ...] = checks_of(
    "novelty",
    check_fit_returns_self,
    check_score_shape,
    check_novel_image_scores_higher,
    check_deterministic,
    check_batch_independent,
    check_score_before_fit_raises,
    check_get_params,
)
