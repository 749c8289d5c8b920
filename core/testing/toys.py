"""Tiny deterministic stand-ins for estimator and segmenter checks: colour mosaics and a
numpy segmenter.

Mosaic images are made of ``BLOCK x BLOCK`` px squares, each one class colour
plus a little noise, so every embedding patch is pure and its class known.
The toy pool holds only the classes 0 (red) and 1 (green); the novel image
is all class 2 (blue), a colour no labelled cell shows.
"""

from __future__ import annotations

import numpy as np

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, LabelledPool, Segmenter

#: Class colours: 0 red, 1 green, 2 blue. Blue is equidistant from the other two.
COLOURS = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9]], dtype=np.float32)
N_CLASSES = 3
NOVEL_CLASS = 2
IGNORE_INDEX = 255
#: Cell side in px, and the side of one mosaic square.
SIZE, BLOCK = 32, 8
#: The grid the toy cells lie on; the novelty checks ``prepare`` estimators with its shape.
GRID = Grid(rows=4, cols=4, cell_size=SIZE)


def mosaic(classes: np.ndarray, seed: int, noise: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """Images ``(N, SIZE, SIZE, 3)`` float32 in [0, 1] and labels ``(N, SIZE, SIZE)`` int64
    from class ids ``(N, b, b)``, each id one ``SIZE // b`` px square."""
    classes = np.asarray(classes)
    scale = SIZE // classes.shape[1]
    labels = classes.repeat(scale, axis=1).repeat(scale, axis=2).astype(np.int64)
    rng = np.random.default_rng(seed)
    images = COLOURS[labels] + rng.normal(0.0, noise, labels.shape + (3,))
    return np.clip(images, 0.0, 1.0).astype(np.float32), labels


def pool(n: int = 6, seed: int = 0) -> LabelledPool:
    """``n`` labelled mosaics of classes 0 and 1 only, on distinct cells of :data:`GRID`;
    the top-left pixel of every label map is the ignore index, as padding would leave it."""
    rng = np.random.default_rng(seed)
    b = SIZE // BLOCK
    classes = rng.integers(0, 2, size=(n, b, b))
    classes[:, 0, 0], classes[:, 0, 1] = 0, 1  # every image shows both known classes
    images, labels = mosaic(classes, seed + 1)
    labels[:, 0, 0] = IGNORE_INDEX
    cells = tuple(Cell(i // GRID.cols, i % GRID.cols) for i in range(n))
    return LabelledPool(cells, images, labels)


def novel_images(n: int = 1, seed: int = 7) -> np.ndarray:
    """``n`` images of the novel class only (blue)."""
    b = SIZE // BLOCK
    images, _ = mosaic(np.full((n, b, b), NOVEL_CLASS), seed)
    return images


def cells_for(n: int, offset: int = 0) -> list[Cell]:
    """``n`` distinct cells of :data:`GRID`, starting ``offset`` cells in."""
    return [Cell((offset + i) // GRID.cols % GRID.rows, (offset + i) % GRID.cols) for i in range(n)]


class ToySegmenter(Segmenter):
    """A numpy segmenter: per-pixel nearest class mean colour, per-patch band-mean embeddings.

    ``fit`` learns each class's mean colour (classes without labelled pixels
    get none, and probability 0); ``predict_proba`` is a softmax of
    ``-sharpness * squared distance`` to those means, so a colour between two
    means is a doubt between them. ``embed`` (layer ``"bands"``) is the mean
    colour of each ``patch x patch`` block, ``(N, H / patch, W / patch, C)``.
    ``predict_proba_samples`` are stochastic passes (per-band multiplicative
    Gaussian noise on the pixels, "Gaussian dropout") drawn from ``seed``, for
    estimators such as ``mc_dropout``. Deterministic, no training loop.
    """

    default_layer = "bands"

    def __init__(self, patch: int = 4, sharpness: float = 20.0, noise: float = 0.25) -> None:
        self.patch = patch
        self.sharpness = sharpness
        self.noise = noise

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        # The signature is Segmenter.fit's (novelmap.interfaces), types and all.
        pixels = np.asarray(images, dtype=np.float64).reshape(-1, images.shape[-1])
        flat = np.asarray(labels).ravel()
        self.means_ = np.full((n_classes, pixels.shape[1]), np.nan)
        for k in range(n_classes):
            if (flat == k).any():
                self.means_[k] = pixels[flat == k].mean(axis=0)
        if on_epoch is not None:
            on_epoch(0, 0.0)
        return self

    def _proba(self, images: np.ndarray) -> np.ndarray:
        if not hasattr(self, "means_"):
            raise RuntimeError("ToySegmenter: call fit() or load() first")
        x = np.asarray(images, dtype=np.float64)
        dist2 = ((x[..., None, :] - self.means_) ** 2).sum(-1)
        logits = np.where(np.isnan(dist2), -np.inf, -self.sharpness * dist2)
        logits -= logits.max(axis=-1, keepdims=True)
        p = np.exp(logits)
        return p / p.sum(axis=-1, keepdims=True)

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        return self._proba(images).astype(np.float32)

    def predict_proba_samples(self, images: np.ndarray, samples: int, *, seed: int) -> np.ndarray:
        """``(samples, N, H, W, K)`` probabilities of noisy passes; the same noise for every
        image and call with the same seed."""
        x = np.asarray(images, dtype=np.float64)
        rng = np.random.default_rng(seed)
        factors = 1.0 + self.noise * rng.standard_normal((samples, x.shape[-1]))
        return np.stack([self._proba(x * f) for f in factors]).astype(np.float32)

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        if layer not in (None, self.default_layer):
            raise ValueError(f"ToySegmenter has one layer, 'bands', not {layer!r}")
        n, h, w, c = images.shape
        p = self.patch
        blocks = np.asarray(images)[:, : h // p * p, : w // p * p]
        blocks = blocks.reshape(n, h // p, p, w // p, p, c)
        return blocks.mean(axis=(2, 4)).astype(np.float32)

    def save(self, path: str) -> None:
        with open(path, "wb") as f:  # a file object: np.savez would append ".npz" to a name
            np.savez(f, means=self.means_)

    def load(self, path: str) -> ToySegmenter:
        with np.load(path, allow_pickle=False) as data:
            self.means_ = data["means"]
        return self


def fitted_toy_segmenter(data: LabelledPool | None = None) -> ToySegmenter:
    """A :class:`ToySegmenter` fitted on ``data`` (default: :func:`pool`)."""
    data = pool() if data is None else data
    return ToySegmenter().fit(
        data.images, data.labels, n_classes=N_CLASSES, ignore_index=IGNORE_INDEX, seed=0
    )
