"""Softmax-confidence novelty (Hendrycks & Gimpel, 2017): the segmenter's own doubt.

Per pixel, from ``segmenter.predict_proba`` over ``K`` classes:

``max_softmax``
    ``1 - max_k p_k``, in ``[0, 1 - 1/K]``.
``entropy``
    ``-sum_k p_k log p_k / log K``, normalised to ``[0, 1]`` (0 for ``K == 1``).

The pixel map is average-pooled to ``patch_grid x patch_grid`` patches (with
``torch.nn.functional.adaptive_avg_pool2d``: exact block means when the cell
size is divisible by ``patch_grid``, overlapping bins of near-equal size
otherwise; a smaller image keeps its size), or kept per pixel with
``patch_grid: null``. The labelled pool plays no role: ``fit`` only keeps
the segmenter.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    Cell,
    Configurable,
    LabelledPool,
    NoveltyEstimator,
    Segmenter,
    UserError,
    check_images,
    pool_patch_grid,
)

Measure = Literal["max_softmax", "entropy"]


class SoftmaxParams(BaseModel):
    """Parameters of the softmax-confidence novelty estimator."""

    model_config = ConfigDict(extra="forbid")

    measure: Measure = Field(
        "max_softmax", description="max_softmax: 1 - max p; entropy: entropy / log K"
    )
    patch_grid: int | None = Field(
        8, ge=1, description="heatmap of patch_grid x patch_grid patch means; null = per pixel"
    )
    batch_size: int = Field(32, ge=1, description="images per segmenter call")


def pixel_novelty(proba: np.ndarray, measure: Measure) -> np.ndarray:
    """Per-pixel novelty ``(..., )`` from class probabilities ``(..., K)``."""
    p = np.asarray(proba, dtype=np.float64)
    if p.shape[-1] < 1:
        raise UserError("softmax novelty: probabilities have no class axis")
    if measure == "max_softmax":
        return 1.0 - p.max(axis=-1)
    if measure == "entropy":
        k = p.shape[-1]
        if k == 1:
            return np.zeros(p.shape[:-1])
        # xlogy gives 0 log 0 = 0; clipping keeps rounding from leaving [0, 1].
        entropy = -torch.special.xlogy(torch.from_numpy(p), torch.from_numpy(p)).sum(-1).numpy()
        return np.clip(entropy / np.log(k), 0.0, 1.0)
    raise UserError(f"softmax novelty: measure must be 'max_softmax' or 'entropy', got {measure!r}")


def pool_patches(pixels: np.ndarray, patch_grid: int | None) -> np.ndarray:
    """Average ``(N, H, W)`` pixel values into ``(N, patch_grid, patch_grid)`` patches."""
    return pool_patch_grid(pixels[..., None], patch_grid)[..., 0]


class SoftmaxNovelty(Configurable, NoveltyEstimator):
    """One minus the maximum softmax probability, or normalised entropy, per patch."""

    Params = SoftmaxParams

    def fit(self, pool: LabelledPool, segmenter: Segmenter, *, seed: int) -> SoftmaxNovelty:
        self.segmenter_ = segmenter
        return self

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        if not hasattr(self, "segmenter_"):
            raise RuntimeError("SoftmaxNovelty.score called before fit")
        images = check_images(images, cells, "softmax novelty score")
        heatmaps = []
        for i in range(0, len(images), self.batch_size):
            batch = images[i : i + self.batch_size]
            proba = np.asarray(self.segmenter_.predict_proba(batch))
            if proba.ndim != 4 or proba.shape[:3] != batch.shape[:3]:
                raise UserError(
                    f"softmax novelty: predict_proba returned shape {proba.shape} for images "
                    f"{batch.shape}; expected (N, H, W, n_classes)"
                )
            heatmaps.append(pool_patches(pixel_novelty(proba, self.measure), self.patch_grid))
        return np.concatenate(heatmaps).astype(np.float32)
