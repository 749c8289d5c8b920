"""Segmenters and data for tests: a trivial but complete ``Segmenter`` and small textured cells.

``NearestClassMeanSegmenter`` classifies each pixel by its band values alone
(a Gaussian nearest-class-mean rule with one shared per-band variance), so a
pipeline can run end to end without a network. ``PixelRuleSegmenter`` and
``TilePositionSegmenter`` are fixed rules whose output is known exactly, for
testing the whole-map tiling.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict

from novelmap import hookimpl
from novelmap.errors import UserError
from novelmap.interfaces import Segmenter

#: Side of the square pixel patches ``NearestClassMeanSegmenter.embed`` pools over
#: (16, like conv5_1 of the FCN: a 128 px cell gives an 8 x 8 grid).
PATCH = 16


def _softmax(logits: np.ndarray) -> np.ndarray:
    z = logits - logits.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def _patch_pool(values: np.ndarray, patch: int, reduce) -> np.ndarray:
    """``reduce`` over ``patch x patch`` blocks of ``(N, H, W, C)``; edge blocks may be smaller."""
    n, h, w, c = values.shape
    rows, cols = -(-h // patch), -(-w // patch)
    out = np.empty((n, rows, cols, c), dtype=np.float32)
    for i in range(rows):
        for j in range(cols):
            block = values[:, i * patch : (i + 1) * patch, j * patch : (j + 1) * patch]
            out[:, i, j] = reduce(block, axis=(1, 2))
    return out


class NearestClassMeanSegmenter(Segmenter):
    """Per-pixel Gaussian nearest-class-mean segmenter on band values.

    ``fit`` stores each class's mean band vector and the pooled within-class
    variance per band; ``predict_proba`` is the softmax of
    ``-0.5 * sum_b (x_b - mean_kb)^2 / var_b`` over the classes seen in
    training (classes absent from the pool get probability 0). ``embed`` has
    one layer, ``"bands"``: per 16 x 16 patch, the mean and the standard
    deviation of each band, ``(N, ceil(H/16), ceil(W/16), 2C)``.
    """

    default_layer = "bands"
    layers = ("bands",)

    def __init__(self, *, min_variance: float = 1e-4) -> None:
        self.min_variance = min_variance

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        # The signature is Segmenter.fit's (novelmap.interfaces), types and all.
        images = np.asarray(images, dtype=np.float64)
        labels = np.asarray(labels)
        if images.ndim != 4 or labels.shape != images.shape[:3]:
            raise UserError(
                f"NearestClassMeanSegmenter.fit: expected images (N, H, W, C) and labels (N, H, W), "
                f"got {images.shape} and {labels.shape}"
            )
        keep = labels != ignore_index
        x, y = images[keep], labels[keep].astype(np.int64)
        if y.size == 0:
            raise UserError("NearestClassMeanSegmenter.fit: the pool has no labelled pixel")
        counts = np.bincount(y, minlength=n_classes)
        sums = np.zeros((n_classes, images.shape[-1]))
        np.add.at(sums, y, x)
        present = counts > 0
        means = np.zeros_like(sums)
        means[present] = sums[present] / counts[present, None]
        variance = ((x - means[y]) ** 2).mean(axis=0)
        self.means_ = means
        self.variance_ = np.maximum(variance, self.min_variance)
        self.present_ = present
        self.n_classes_ = n_classes
        self.in_channels_ = images.shape[-1]
        if on_epoch is not None:
            # One "epoch": report the pool's mean negative log-likelihood.
            proba = self._proba(x)[np.arange(y.size), y]
            on_epoch(1, float(-np.log(np.maximum(proba, 1e-12)).mean()))
        return self

    def _check(self, images: np.ndarray) -> np.ndarray:
        if not hasattr(self, "means_"):
            raise RuntimeError("NearestClassMeanSegmenter: not fitted; call fit() or load()")
        images = np.asarray(images, dtype=np.float64)
        if images.ndim != 4 or images.shape[-1] != self.in_channels_:
            raise UserError(
                f"NearestClassMeanSegmenter: expected images (N, H, W, {self.in_channels_}), "
                f"got {images.shape}"
            )
        return images

    def _proba(self, x: np.ndarray) -> np.ndarray:
        # sum_b (x_b - m_kb)^2 / v_b expanded, so that no (..., K, C) array is built.
        inv = 1.0 / self.variance_
        d2 = (
            (x**2 * inv).sum(axis=-1, keepdims=True)
            - 2.0 * x @ (self.means_ * inv).T
            + (self.means_**2 * inv).sum(axis=-1)
        )
        logits = np.where(self.present_, -0.5 * d2, -np.inf)
        return _softmax(logits)

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        return self._proba(self._check(images)).astype(np.float32)

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        layer = self.default_layer if layer is None else layer
        if layer not in self.layers:
            raise UserError(
                f"NearestClassMeanSegmenter.embed: unknown layer {layer!r}; expected 'bands'"
            )
        images = self._check(images)
        mean = _patch_pool(images, PATCH, np.mean)
        std = _patch_pool(images, PATCH, np.std)
        return np.concatenate([mean, std], axis=-1)

    def save(self, path: str) -> None:
        # Write to a file object: np.savez would append ".npz" to a bare path.
        with open(path, "wb") as fh:
            np.savez(
                fh,
                means=self.means_,
                variance=self.variance_,
                present=self.present_,
                in_channels=self.in_channels_,
            )

    def load(self, path: str) -> NearestClassMeanSegmenter:
        with np.load(path, allow_pickle=False) as f:
            self.means_ = f["means"]
            self.variance_ = f["variance"]
            self.present_ = f["present"]
            self.in_channels_ = int(f["in_channels"])
        self.n_classes_ = len(self.means_)
        return self


class _FixedRule(Segmenter):
    """A segmenter that needs no training: ``fit`` does nothing."""

    default_layer = "none"

    def __init__(self, n_classes: int) -> None:
        self.n_classes = n_classes
        self.calls: list[tuple[int, ...]] = []  # shapes handed to predict_proba

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def embed(self, images, layer=None):
        raise NotImplementedError

    def value_class(self, images: np.ndarray) -> np.ndarray:
        """Class encoded in band 0: ``floor(value * K)``, clipped to ``0..K-1``."""
        return np.clip((images[..., 0] * self.n_classes).astype(np.int64), 0, self.n_classes - 1)


class PixelRuleSegmenter(_FixedRule):
    """One-hot of the class encoded in band 0 (see ``encode_labels``): exact, position-free."""

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        self.calls.append(images.shape)
        return np.eye(self.n_classes, dtype=np.float32)[self.value_class(images)]


class TilePositionSegmenter(_FixedRule):
    """Probabilities that depend on the pixel's position in the tile, so that
    averaging overlapping tiles changes the result.

    ``p = 1/4 onehot(value class) + 3/8 onehot(row in tile mod K) + 3/8
    onehot(col in tile // 3 mod K)``: multiples of 1/8, so sums over a few
    tiles are exact in float32 and any summation order gives the same argmax.
    """

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        self.calls.append(images.shape)
        n, h, w = images.shape[:3]
        eye = np.eye(self.n_classes, dtype=np.float32)
        rows = eye[np.arange(h) % self.n_classes][None, :, None, :]
        cols = eye[(np.arange(w) // 3) % self.n_classes][None, None, :, :]
        return 0.25 * eye[self.value_class(images)] + 0.375 * rows + 0.375 * cols


def fit_recording_epochs(
    seg: Segmenter, images, labels, n_classes: int, ignore_index: int, seed: int = 0
) -> tuple[Segmenter, list[tuple[int, float]]]:
    """``seg.fit`` with an ``on_epoch`` that records its calls: what ``fit`` returned, and
    the ``(epoch, loss)`` of each call."""
    calls: list[tuple[int, float]] = []
    fitted = seg.fit(
        images,
        labels,
        n_classes=n_classes,
        ignore_index=ignore_index,
        seed=seed,
        on_epoch=lambda epoch, loss: calls.append((epoch, loss)),
    )
    return fitted, calls


def encode_labels(labels: np.ndarray, n_classes: int, bands: int = 3) -> np.ndarray:
    """An image whose band 0 encodes ``labels`` for the fixed-rule segmenters
    (``(label + 0.5) / K``); the other bands are constant."""
    image = np.full(labels.shape + (bands,), 0.5, dtype=np.float32)
    image[..., 0] = (labels.astype(np.float32) + 0.5) / n_classes
    return image


def textured_cells(
    n: int, size: int, rng: np.random.Generator, bands: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` cells of two classes with the same mean colour that differ only in texture.

    Each cell is split into two random rectangles: class 0 is a fine
    checkerboard (1 px squares), class 1 a coarse one (4 px squares). Both are
    unchanged by flips and 90-degree rotations (up to phase), so augmentation
    keeps the labels right; a per-pixel rule on band values cannot tell them
    apart, a convolutional network can.
    """
    yy, xx = np.mgrid[0:size, 0:size]
    boards = np.stack([(yy + xx) % 2, (yy // 4 + xx // 4) % 2]).astype(np.float32)
    images = np.empty((n, size, size, bands), dtype=np.float32)
    labels = np.empty((n, size, size), dtype=np.int64)
    for i in range(n):
        cut = int(rng.integers(size // 4, 3 * size // 4))
        lab = (xx >= cut).astype(np.int64) if i % 2 else (yy >= cut).astype(np.int64)
        if rng.random() < 0.5:
            lab = 1 - lab
        texture = np.take_along_axis(boards, lab[None], axis=0)[0]
        noise = 0.05 * rng.standard_normal((size, size, bands))
        images[i] = np.clip(0.3 + 0.4 * texture[..., None] + noise, 0, 1)
        labels[i] = lab
    return images, labels


class _NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")


class NearestMeanPlugin:
    """Registers ``NearestClassMeanSegmenter`` as the segmenter ``nearest_mean``."""

    @hookimpl
    def novelmap_register_segmenters(self, register):
        register("nearest_mean", NearestClassMeanSegmenter, _NoParams, "test: per-pixel rule")


def registry_with_nearest_mean():
    """novelmap's own plugins plus ``nearest_mean`` (no third-party autoload)."""
    from novelmap.registry import Registry, make_plugin_manager

    pm, provided = make_plugin_manager(autoload=False)
    pm.register(NearestMeanPlugin(), name="nearest-mean")
    return Registry(pm, provided)
