"""Fake segmenters and synthetic colour mosaics for the novelty-estimator tests.

The estimators only see a segmenter through ``embed`` and ``predict_proba``,
so these stand-ins make their inputs exact and fast, with no network to train:

* ``PatchProjectionSegmenter``: embeddings are fixed random projections of
  ``patch x patch`` pixel blocks; probabilities come from the distance of
  each pixel's colour to class prototypes that ``fit`` learns as class mean
  colours. A class absent from training has no prototype, so its pixels get
  split between the known classes: that is the segmenter's doubt.
* ``IdentityEmbedder``: the "image" *is* the embedding grid, ``(N, h, w, D)``,
  for hand-worked kNN and flow cases.

Mosaics are images made of ``block x block`` squares, each one class colour
plus noise, so every embedding patch is pure and its class known.
"""

from __future__ import annotations

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import Cell, LabelledPool, Segmenter

#: Class colours: 0 "soil" (red), 1 "grass" (green), 2 "water" (blue). Blue is
#: equidistant from the other two, so a segmenter that knows only 0 and 1 is
#: torn between them on it.
CLASS_COLOURS = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9]])
NOVEL_CLASS = 2


class PatchProjectionSegmenter(Segmenter):
    """Random-projection patch embeddings and prototype-distance probabilities."""

    default_layer = "features"
    #: Layer name -> embedding dimension.
    LAYERS = {"features": 8, "wide": 16}

    def __init__(
        self, n_classes: int = 3, patch: int = 16, seed: int = 0, sharpness: float = 20.0
    ) -> None:
        self.n_classes = n_classes
        self.patch = patch
        self.seed = seed
        self.sharpness = sharpness
        self.embed_calls: list[tuple[int, str]] = []  # (batch size, layer) per call

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        """Learn each class's mean colour; classes without labelled pixels get none."""
        pixels = np.asarray(images).reshape(-1, images.shape[-1])
        flat = np.asarray(labels).ravel()
        self.prototypes_ = np.full((n_classes, pixels.shape[1]), np.nan)
        for k in range(n_classes):
            if (flat == k).any():
                self.prototypes_[k] = pixels[flat == k].mean(axis=0)
        return self

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        dist2 = ((images[..., None, :] - self.prototypes_) ** 2).sum(-1)
        logits = np.where(np.isnan(dist2), -np.inf, -self.sharpness * dist2)
        logits -= logits.max(axis=-1, keepdims=True)
        p = np.exp(logits)
        return (p / p.sum(axis=-1, keepdims=True)).astype(np.float32)

    def _projection(self, layer: str, n_in: int) -> np.ndarray:
        names = list(self.LAYERS)
        rng = np.random.default_rng([self.seed, names.index(layer)])
        return rng.standard_normal((n_in, self.LAYERS[layer])) / np.sqrt(n_in)

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        layer = self.default_layer if layer is None else layer
        if layer not in self.LAYERS:
            raise UserError(f"fake segmenter: unknown layer {layer!r}")
        self.embed_calls.append((len(images), layer))
        n, h, w, c = images.shape
        p = self.patch
        blocks = images.reshape(n, h // p, p, w // p, p, c).transpose(0, 1, 3, 2, 4, 5)
        flat = blocks.reshape(n, h // p, w // p, p * p * c)
        return (flat @ self._projection(layer, p * p * c)).astype(np.float32)


class IdentityEmbedder(Segmenter):
    """A segmenter whose embedding of an ``(N, h, w, D)`` array is the array itself."""

    default_layer = "identity"

    def __init__(self) -> None:
        self.layers_seen: list[str | None] = []

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        raise NotImplementedError("IdentityEmbedder has no classes")

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        self.layers_seen.append(layer)
        return np.asarray(images, dtype=np.float32)


class FixedProbaSegmenter(Segmenter):
    """A segmenter whose probabilities are the "image" itself, ``(N, H, W, K)``."""

    def fit(self, images, labels, *, n_classes, ignore_index, seed, on_epoch=None):
        return self

    def predict_proba(self, images: np.ndarray) -> np.ndarray:
        return np.asarray(images, dtype=np.float32)

    def embed(self, images: np.ndarray, layer: str | None = None) -> np.ndarray:
        raise NotImplementedError("FixedProbaSegmenter has no embeddings")


def mosaic(
    blocks: np.ndarray, rng: np.random.Generator, block: int = 16, noise: float = 0.05
) -> tuple[np.ndarray, np.ndarray]:
    """Images and labels from class ids ``(N, b, b)``: each id a ``block``-px square.

    Returns images ``(N, b*block, b*block, 3)`` float32 in [0, 1] and labels
    ``(N, b*block, b*block)`` int64.
    """
    blocks = np.asarray(blocks)
    labels = blocks.repeat(block, axis=1).repeat(block, axis=2)
    images = CLASS_COLOURS[labels] + noise * rng.standard_normal(labels.shape + (3,))
    return np.clip(images, 0.0, 1.0).astype(np.float32), labels.astype(np.int64)


def random_blocks(
    n: int, classes: list[int], rng: np.random.Generator, per_side: int = 8
) -> np.ndarray:
    """``(n, per_side, per_side)`` class ids drawn uniformly from ``classes``."""
    return rng.choice(np.asarray(classes), size=(n, per_side, per_side))


def unit(deg: float) -> list[float]:
    """The 2-d unit vector at ``deg`` degrees: embeddings whose distances are worked by hand."""
    rad = np.deg2rad(deg)
    return [np.cos(rad), np.sin(rad)]


def pool_of(images: np.ndarray, labels: np.ndarray) -> LabelledPool:
    """A labelled pool whose cells are numbered along the first grid row."""
    cells = tuple(Cell(0, i) for i in range(len(images)))
    return LabelledPool(cells=cells, images=images, labels=labels)


def unseen_class_case(
    seed: int = 0, n_pool: int = 12, n_query: int = 8
) -> tuple[PatchProjectionSegmenter, LabelledPool, np.ndarray, np.ndarray]:
    """A pool of soil and grass only, a fitted fake segmenter, and query images with water.

    Returns ``(segmenter, pool, query_images, is_novel)`` where ``is_novel``
    ``(n_query, 8, 8)`` marks the water patches.
    """
    rng = np.random.default_rng(seed)
    images, labels = mosaic(random_blocks(n_pool, [0, 1], rng), rng)
    pool = pool_of(images, labels)
    segmenter = PatchProjectionSegmenter(seed=seed).fit(
        images, labels, n_classes=3, ignore_index=255, seed=seed
    )
    query_blocks = random_blocks(n_query, [0, 1, 2], rng)
    query, _ = mosaic(query_blocks, rng)
    return segmenter, pool, query, query_blocks == NOVEL_CLASS
