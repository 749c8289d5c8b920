"""Core-set selection: k-center greedy on the segmenter's cell embeddings.

Sener & Savarese (2018, "Active Learning for Convolutional Neural Networks:
A Core-Set Approach", ICLR) choose the batch that best covers the unlabelled
data in the network's feature space: the greedy 2-approximation of the
k-center problem. The centres start as the labelled pool's cells; each step
takes the candidate farthest from its nearest centre and makes it a centre,
so a batch spreads over the kinds of terrain the pool does not yet cover.
With an empty pool the first pick is the candidate nearest the candidates'
mean (deterministic); ties go to the cell flown first.

A cell is one vector: ``segmenter.embed(images, layer)`` gives a patch grid
``(h, w, D)`` and the cell's vector is the mean over its patches, as the
paper's image-level features are a global pooling of the last feature map.
The mean keeps what terrain a cell shows and in what proportions and drops
where in the cell it lies, which annotation does not care about.

``metric`` ``euclidean`` (the default, the paper's distance) keeps the
features' magnitude, how strongly a post-ReLU pattern is present;
``cosine`` (``1 - cos``, a zero vector taken as orthogonal to every vector)
compares only their direction.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    AcquisitionRule,
    AcquisitionTags,
    Candidates,
    Cell,
    Configurable,
    Segmenter,
)
from novelmap_acquisition.common import checked_embedding, per_cell, without_model

Metric = Literal["euclidean", "cosine"]
#: Centres compared with every candidate at once (bounds the difference array).
_CENTRE_CHUNK = 32


def mean_patch_vectors(features: np.ndarray) -> np.ndarray:
    """One vector per cell, the mean over its patches: ``(N, h, w, D)`` to ``(N, D)`` float64."""
    return np.asarray(features, dtype=np.float64).mean(axis=(1, 2))


def unit_rows(vectors: np.ndarray) -> np.ndarray:
    """``vectors`` scaled to unit length, row by row; zero rows stay zero."""
    v = np.asarray(vectors, dtype=np.float64)
    norms = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, norms, out=np.zeros_like(v), where=norms > 0)


def nearest_distances(vectors: np.ndarray, centres: np.ndarray, metric: Metric) -> np.ndarray:
    """``(n,)`` distance of each of ``vectors`` to its nearest row of ``centres`` (``inf``
    without centres); ``cosine`` expects unit rows (:func:`unit_rows`)."""
    out = np.full(len(vectors), np.inf)
    for start in range(0, len(centres), _CENTRE_CHUNK):
        chunk = centres[start : start + _CENTRE_CHUNK]
        if metric == "cosine":
            d = 1.0 - vectors @ chunk.T
        else:  # direct differences: a point's distance to itself is exactly 0
            d = np.sqrt(((vectors[:, None, :] - chunk[None, :, :]) ** 2).sum(axis=-1))
        np.minimum(out, d.min(axis=1), out=out)
    return out


def k_center_greedy(
    vectors: np.ndarray, centres: np.ndarray, budget: int, metric: Metric = "euclidean"
) -> list[int]:
    """Indices of ``budget`` distinct rows of ``vectors`` ``(n, D)`` in the order k-center
    greedy picks them, starting from the rows of ``centres`` ``(m, D)`` (``m`` may be 0).

    Each pick is the unpicked row farthest from its nearest centre (ties: the lowest
    index), which then becomes a centre. Without centres the first pick is the row
    nearest the rows' mean. Rows that duplicate centres are picked last, lowest first.
    """
    v = np.asarray(vectors, dtype=np.float64)
    c = np.asarray(centres, dtype=np.float64).reshape(-1, v.shape[1])
    if not 0 <= budget <= len(v):
        raise ValueError(f"budget must be in 0..{len(v)}, got {budget}")
    if metric == "cosine":
        v, c = unit_rows(v), unit_rows(c)
    elif metric != "euclidean":
        raise ValueError(f"metric must be 'euclidean' or 'cosine', got {metric!r}")
    picked: list[int] = []
    if budget == 0:
        return picked
    if len(c) == 0:
        mean = v.mean(axis=0, keepdims=True)
        if metric == "cosine":
            mean = unit_rows(mean)
        first = int(np.argmin(nearest_distances(v, mean, metric)))
        picked.append(first)
        c = v[first : first + 1]
    nearest = nearest_distances(v, c, metric)
    while len(picked) < budget:
        gaps = nearest.copy()
        gaps[picked] = -np.inf
        i = int(np.argmax(gaps))
        picked.append(i)
        np.minimum(nearest, nearest_distances(v, v[i : i + 1], metric), out=nearest)
    return picked


def cell_vectors(
    segmenter: Segmenter,
    read_images: Callable[[Sequence[Cell]], np.ndarray],
    cells: Sequence[Cell],
    layer: str | None,
) -> np.ndarray:
    """``(len(cells), D)`` mean patch embeddings, the cells read in batches."""

    def vectors(images: np.ndarray) -> np.ndarray:
        features = segmenter.embed(images, layer)
        return mean_patch_vectors(checked_embedding(features, images, "coreset acquisition"))

    return per_cell(read_images, cells, vectors)


class CoreSetParams(BaseModel):
    """Parameters of the core-set rule."""

    model_config = ConfigDict(extra="forbid")

    layer: str | None = Field(
        None, description="segmenter layer embed() reads; null = the segmenter's default"
    )
    metric: Metric = Field(
        "euclidean",
        description="euclidean (the paper's; keeps feature magnitude) or cosine (direction only)",
    )


class CoreSet(Configurable, AcquisitionRule):
    """k-center greedy on mean patch embeddings, from the pool's cells (module docstring)."""

    Params = CoreSetParams
    tags = AcquisitionTags(needs_model=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        seg = candidates.segmenter
        vectors = cell_vectors(seg, candidates.read_images, candidates.cells, self.layer)
        if candidates.pool_cells:
            centres = cell_vectors(seg, candidates.read_images, candidates.pool_cells, self.layer)
        else:
            centres = np.zeros((0, vectors.shape[1]))
        return sorted(k_center_greedy(vectors, centres, budget, self.metric))
