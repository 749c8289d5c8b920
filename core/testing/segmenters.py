"""Conformance checks of segmenters, trained on toy mosaics (``toys.pool``).

Probabilities are checked with the host's own rules
(``plugin_checks.check_proba``); embeddings must be a float32 patch grid
``(N, h, w, D)``. A segmenter that does not implement ``save``/``load``
(raises ``NotImplementedError``) passes the round-trip check: checkpoints
are optional, resuming a run then retrains.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from novelmap.interfaces import Segmenter
from novelmap.plugin_checks import check_proba
from novelmap.testing import toys
from novelmap.testing._base import (
    Check,
    PluginUnderTest,
    check_get_params,
    checks_of,
    expect_refusal_before_fit,
)

SEED = 5


def _fitted(plugin: PluginUnderTest, seed: int = SEED) -> Segmenter:
    segmenter = plugin.build()
    data = toys.pool(n=4)
    out = segmenter.fit(
        data.images,
        data.labels,
        n_classes=toys.N_CLASSES,
        ignore_index=toys.IGNORE_INDEX,
        seed=seed,
    )
    assert out is segmenter, f"fit() returned {type(out).__name__}; expected the segmenter (self)"
    return segmenter


def _images() -> np.ndarray:
    return np.concatenate([toys.pool(n=2, seed=9).images, toys.novel_images()])


def _proba(segmenter: Segmenter, images: np.ndarray) -> np.ndarray:
    n, h, w, _ = images.shape
    return check_proba(segmenter.predict_proba(images), n, h, w, toys.N_CLASSES, None)


def _check_embedding(out: object, n: int, who: str) -> np.ndarray:
    assert isinstance(out, np.ndarray), f"{who} returned {type(out).__name__}; expected an ndarray"
    assert out.dtype == np.float32, f"{who} returned {out.dtype}; expected float32"
    assert out.ndim == 4 and out.shape[0] == n and 0 not in out.shape[1:], (
        f"{who} returned shape {out.shape}; expected (N, h, w, D) with N = {n}"
    )
    assert np.isfinite(out).all(), f"{who} returned NaN or infinite values"
    return out


def check_fit_returns_self(plugin: PluginUnderTest) -> None:
    """``fit(images, labels, n_classes=..., ignore_index=..., seed=...)`` returns self; the
    labels hold ignore-index pixels, which it must skip."""
    _fitted(plugin)


def check_predict_proba(plugin: PluginUnderTest) -> None:
    """``predict_proba`` gives float ``(N, H, W, K)`` in [0, 1] summing to 1 over ``K``."""
    _proba(_fitted(plugin), _images())


def check_embed(plugin: PluginUnderTest) -> None:
    """``embed`` gives a finite float32 patch grid ``(N, h, w, D)``; ``layer=None`` is the
    ``default_layer``."""
    segmenter = _fitted(plugin)
    images = _images()
    default = _check_embedding(segmenter.embed(images), len(images), "embed(images)")
    named = _check_embedding(
        segmenter.embed(images, segmenter.default_layer),
        len(images),
        f"embed(images, {segmenter.default_layer!r})",
    )
    np.testing.assert_allclose(
        named, default, rtol=1e-5, atol=1e-6, err_msg="layer None is not the default_layer"
    )


def check_predict_and_embed(plugin: PluginUnderTest) -> None:
    """``predict_and_embed`` gives what ``predict_proba`` and ``embed`` give."""
    segmenter = _fitted(plugin)
    images = _images()
    proba, emb = segmenter.predict_and_embed(images)
    np.testing.assert_allclose(
        _proba(segmenter, images), proba, rtol=1e-4, atol=1e-5, err_msg="probabilities differ"
    )
    np.testing.assert_allclose(
        segmenter.embed(images), emb, rtol=1e-4, atol=1e-5, err_msg="embeddings differ"
    )


def check_deterministic(plugin: PluginUnderTest) -> None:
    """Two fresh segmenters fitted with the same data and seed predict alike."""
    images = _images()
    a, b = (_proba(_fitted(plugin), images) for _ in range(2))
    np.testing.assert_allclose(
        a, b, rtol=1e-5, atol=1e-6, err_msg="same data and seed, different probabilities"
    )


def check_save_load_round_trip(plugin: PluginUnderTest) -> None:
    """Where ``save`` is implemented, it writes exactly ``path``, and a fresh segmenter's
    ``load(path)`` returns itself and predicts as the saved one did."""
    segmenter = _fitted(plugin)
    images = _images()
    with tempfile.TemporaryDirectory(prefix="novelmap-check-") as folder:
        path = os.path.join(folder, "segmenter.ckpt")
        try:
            segmenter.save(path)
        except NotImplementedError:
            return  # checkpoints are optional
        assert os.listdir(folder) == ["segmenter.ckpt"], (
            f"save(path) wrote {sorted(os.listdir(folder))}; expected exactly the file at path"
        )
        fresh = plugin.build()
        out = fresh.load(path)
        assert out is fresh, f"load() returned {type(out).__name__}; expected the segmenter"
        np.testing.assert_allclose(
            _proba(fresh, images),
            _proba(segmenter, images),
            rtol=1e-5,
            atol=1e-6,
            err_msg="the loaded segmenter predicts differently",
        )


def check_predict_before_fit_raises(plugin: PluginUnderTest) -> None:
    """``predict_proba`` on an unfitted segmenter raises instead of guessing."""
    expect_refusal_before_fit(lambda: plugin.build().predict_proba(_images()), "predict_proba()")


CHECKS: tuple[Check, ...] = checks_of(
    "segmenter",
    check_fit_returns_self,
    check_predict_proba,
    check_embed,
    check_predict_and_embed,
    check_deterministic,
    check_save_load_round_trip,
    check_predict_before_fit_raises,
    check_get_params,
)
