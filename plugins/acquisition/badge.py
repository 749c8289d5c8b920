"""BADGE: k-means++ seeding on gradient embeddings, uncertain and diverse at once.

Ash, Zhang, Krishnamurthy, Langford & Agarwal (2020, "Deep Batch Active
Learning by Diverse, Uncertain Gradient Lower Bounds", ICLR) embed each
point as the gradient of the cross-entropy loss, under the model's own
prediction ``y = argmax p`` as label, with respect to the last layer's
weights: ``g = (p - onehot(y)) (x) h``, ``h`` the penultimate features. Its
norm is small where the model is sure (``p`` near the one-hot) and its
direction says what the point looks like; k-means++ seeding (Arthur &
Vassilvitskii, 2007, "k-means++: The Advantages of Careful Seeding", SODA)
on these vectors then picks points that are both.

Adapted to segmentation per patch of the ``embed`` grid: ``h`` is the
patch's feature vector from ``segmenter.embed(images, layer)`` ``(h, w,
D)``, ``p`` the mean of ``predict_proba`` over the pixels the patch covers
(the image cut into ``h x w`` near-equal blocks), and the cell's embedding
is the mean over its patches of the per-patch outer products, flattened to
``K * D``. The mean is the gradient of the cell's mean patch loss, the loss
the cell would add to training (up to the pixel count), so the cell's norm
is large when many of its patches are doubtful, not just one.

Seeding: the first pick is the cell of largest norm (as BADGE's code does,
ties to the cell flown first), then each next pick is drawn from ``rng``
with probability proportional to its squared distance to the nearest pick.
When every unpicked cell coincides with a pick (all distances 0), the
unpicked cell flown first is taken.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, Configurable, UserError
from novelmap_acquisition.common import checked_embedding, checked_proba, per_cell, without_model

_WHO = "badge acquisition"


def block_edges(size: int, blocks: int) -> np.ndarray:
    """``blocks + 1`` edges cutting ``0 .. size`` into near-equal blocks, each non-empty."""
    if not 1 <= blocks <= size:
        raise ValueError(f"cannot cut {size} pixels into {blocks} blocks")
    return (np.arange(blocks + 1) * size) // blocks


def patch_means(values: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """``(N, H, W, K)`` values averaged over ``grid = (h, w)`` near-equal blocks:
    ``(N, h, w, K)`` float64."""
    v = np.asarray(values, dtype=np.float64)
    rows, cols = block_edges(v.shape[1], grid[0]), block_edges(v.shape[2], grid[1])
    sums = np.add.reduceat(np.add.reduceat(v, rows[:-1], axis=1), cols[:-1], axis=2)
    areas = np.diff(rows)[:, None] * np.diff(cols)[None, :]
    return sums / areas[None, :, :, None]


def gradient_embeddings(patch_probs: np.ndarray, features: np.ndarray) -> np.ndarray:
    """``(N, K * D)`` cell embeddings: the patch mean of ``(p - onehot(argmax p)) (x) h``,
    from patch probabilities ``(N, h, w, K)`` and patch features ``(N, h, w, D)``; row
    ``k * D + d`` is class ``k``, feature ``d``."""
    p = np.asarray(patch_probs, dtype=np.float64)
    h = np.asarray(features, dtype=np.float64)
    n, rows, cols, k = p.shape
    residual = p - np.eye(k)[p.argmax(axis=-1)]
    g = np.einsum("nijk,nijd->nkd", residual, h) / (rows * cols)
    return g.reshape(n, -1)


def kmeans_pp(vectors: np.ndarray, budget: int, rng: np.random.Generator) -> list[int]:
    """Indices of ``budget`` distinct rows of ``vectors`` ``(n, D)``, in pick order: the
    row of largest norm (ties: the lowest index), then D^2 sampling from ``rng``
    (the lowest-index unpicked row when every squared distance is 0)."""
    v = np.asarray(vectors, dtype=np.float64)
    if not 0 <= budget <= len(v):
        raise ValueError(f"budget must be in 0..{len(v)}, got {budget}")
    picked: list[int] = []
    if budget == 0:
        return picked
    first = int(np.argmax((v**2).sum(axis=1)))
    picked.append(first)
    taken = np.zeros(len(v), dtype=bool)
    taken[first] = True
    nearest = ((v - v[first]) ** 2).sum(axis=1)
    while len(picked) < budget:
        weights = np.where(taken, 0.0, nearest)
        cumulative = np.cumsum(weights)
        total = cumulative[-1]
        if not (np.isfinite(total) and total > 0):
            i = int(np.flatnonzero(~taken)[0])
        else:
            # The first index whose running sum passes the draw has a positive weight.
            i = int(np.searchsorted(cumulative, rng.random() * total, side="right"))
            i = min(i, int(np.flatnonzero(weights > 0)[-1]))  # a draw rounded up to total
        picked.append(i)
        taken[i] = True
        np.minimum(nearest, ((v - v[i]) ** 2).sum(axis=1), out=nearest)
    return picked


class BADGEParams(BaseModel):
    """Parameters of the BADGE rule."""

    model_config = ConfigDict(extra="forbid")

    layer: str | None = Field(
        None, description="segmenter layer whose patch features are h; null = its default"
    )


class BADGE(Configurable, AcquisitionRule):
    """k-means++ seeding on per-patch gradient embeddings (module docstring)."""

    Params = BADGEParams
    tags = AcquisitionTags(needs_model=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        segmenter = candidates.segmenter

        def embeddings(images: np.ndarray) -> np.ndarray:
            probs, features = segmenter.predict_and_embed(images, self.layer)
            probs = checked_proba(probs, images, _WHO)
            features = checked_embedding(features, images, _WHO)
            grid = features.shape[1:3]
            if grid[0] > images.shape[1] or grid[1] > images.shape[2]:
                raise UserError(
                    f"{_WHO}: the segmenter's embed grid {grid} is finer than the images "
                    f"{images.shape[1:3]}"
                )
            return gradient_embeddings(patch_means(probs, grid), features)

        vectors = per_cell(candidates.read_images, candidates.cells, embeddings)
        return sorted(kmeans_pp(vectors, budget, rng))
