"""Monte-Carlo dropout novelty (Gal & Ghahramani, 2016): the spread of the segmenter's
predictions over dropout masks kept active at scoring time.

The segmenter runs ``samples`` stochastic forward passes per image, each
with fresh dropout masks (for the ``fcn`` segmenter: its dropout after fc6
and fc7) and everything else in eval mode. With ``p_s`` the softmax of pass
``s`` and ``p = mean_s p_s``, per pixel over ``K`` classes:

``entropy``
    the predictive entropy ``H(p) = -sum_k p_k log p_k``: every kind of doubt,
    also the one a deterministic network would show;
``mutual_information``
    BALD, ``H(p) - mean_s H(p_s)``: the part of that entropy that comes from
    disagreement between the passes, the model's (epistemic) uncertainty. It
    is 0 where every pass agrees, and everywhere with dropout 0.

Both are divided by ``log K``, so that they lie in ``[0, 1]`` (0 for
``K == 1``). The pixel map is average-pooled to ``patch_grid x patch_grid``
patches with ``novelmap.api.pool_patch_grid``, like the other
estimators' heatmaps, or kept per pixel with ``patch_grid: null``.

The segmenter must offer stochastic passes: ``predict_proba_moments(images,
samples, *, seed)`` (the running means, as the ``fcn`` segmenter has it) or
``predict_proba_samples(images, samples, *, seed)`` returning ``(S, N, H, W,
K)``. The masks are drawn from the seed ``fit`` was given, the same for every
image and call, so scores are deterministic for a fit seed and do not
depend on batching. The labelled pool plays no role: ``fit`` only keeps the
segmenter and the seed.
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

Measure = Literal["entropy", "mutual_information"]
#: Seeds handed to the segmenter are reduced to this range (torch's generator seeds).
_SEED_RANGE = 2**63


class MCDropoutParams(BaseModel):
    """Parameters of the Monte-Carlo dropout novelty estimator."""

    model_config = ConfigDict(extra="forbid")

    samples: int = Field(50, ge=1, description="stochastic forward passes per image")
    # Named like the softmax estimator's parameter: ``score`` is the estimator's method.
    measure: Measure = Field(
        "mutual_information",
        description="mutual_information: BALD, disagreement between passes; "
        "entropy: entropy of the mean softmax (both / log K)",
    )
    patch_grid: int | None = Field(
        8, ge=1, description="heatmap of patch_grid x patch_grid patch means; null = per pixel"
    )
    batch_size: int = Field(8, ge=1, description="images per segmenter call")


def entropy(p: np.ndarray) -> np.ndarray:
    """``-sum_k p_k log p_k`` over the last axis, in nats (``0 log 0 = 0``)."""
    t = torch.from_numpy(np.asarray(p, dtype=np.float64))
    return (-torch.special.xlogy(t, t).sum(-1)).numpy()


def moments_from_samples(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(mean_proba, predictive_entropy, expected_entropy)`` of ``(S, N, H, W, K)`` samples."""
    s = np.asarray(samples, dtype=np.float64)
    mean = s.mean(axis=0)
    return mean, entropy(mean), entropy(s).mean(axis=0)


def pixel_novelty(
    predictive_entropy: np.ndarray, expected_entropy: np.ndarray, n_classes: int, measure: Measure
) -> np.ndarray:
    """Per-pixel novelty in ``[0, 1]`` from the two entropies (nats) over ``n_classes``."""
    if measure == "entropy":
        value = np.asarray(predictive_entropy, dtype=np.float64)
    elif measure == "mutual_information":
        value = np.asarray(predictive_entropy, dtype=np.float64) - expected_entropy
    else:
        raise UserError(
            f"mc_dropout novelty: measure must be 'entropy' or 'mutual_information', got {measure!r}"
        )
    if n_classes <= 1:
        return np.zeros(value.shape)
    # Rounding can leave [0, log K] by a hair (a mutual information of -1e-8).
    return np.clip(value / np.log(n_classes), 0.0, 1.0)


class MCDropoutNovelty(Configurable, NoveltyEstimator):
    """Predictive entropy or BALD mutual information over MC-dropout passes, per patch."""

    Params = MCDropoutParams

    def fit(self, pool: LabelledPool, segmenter: Segmenter, *, seed: int) -> MCDropoutNovelty:
        if not (
            callable(getattr(segmenter, "predict_proba_moments", None))
            or callable(getattr(segmenter, "predict_proba_samples", None))
        ):
            raise UserError(
                f"mc_dropout novelty: the segmenter {type(segmenter).__name__} has no stochastic "
                "forward passes (predict_proba_samples(images, samples, *, seed)); use it with "
                "the fcn segmenter"
            )
        self.segmenter_ = segmenter
        self.seed_ = int(seed) % _SEED_RANGE
        return self

    def _moments(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seg = self.segmenter_
        if callable(getattr(seg, "predict_proba_moments", None)):
            mean, pred, expected = seg.predict_proba_moments(batch, self.samples, seed=self.seed_)
            mean, pred, expected = np.asarray(mean), np.asarray(pred), np.asarray(expected)
        else:
            samples = np.asarray(seg.predict_proba_samples(batch, self.samples, seed=self.seed_))
            if samples.ndim != 5 or samples.shape[:4] != (self.samples, *batch.shape[:3]):
                raise UserError(
                    f"mc_dropout novelty: predict_proba_samples returned shape {samples.shape} "
                    f"for {self.samples} samples of images {batch.shape}; expected "
                    "(samples, N, H, W, n_classes)"
                )
            mean, pred, expected = moments_from_samples(samples)
        if mean.ndim != 4 or mean.shape[:3] != batch.shape[:3] or pred.shape != batch.shape[:3]:
            raise UserError(
                f"mc_dropout novelty: the segmenter's MC-dropout statistics have shapes "
                f"{mean.shape} and {pred.shape} for images {batch.shape}; expected "
                "(N, H, W, n_classes) and (N, H, W)"
            )
        return mean, pred, expected

    def score_pixels(self, images: np.ndarray) -> np.ndarray:
        """Per-pixel novelty ``(N, H, W)`` float64 in ``[0, 1]``, before pooling."""
        if not hasattr(self, "segmenter_"):
            raise RuntimeError("MCDropoutNovelty.score called before fit")
        parts = []
        for i in range(0, len(images), self.batch_size):
            batch = images[i : i + self.batch_size]
            mean, pred, expected = self._moments(batch)
            parts.append(pixel_novelty(pred, expected, mean.shape[-1], self.measure))
        return np.concatenate(parts)

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        images = check_images(images, cells, "mc_dropout novelty score")
        pixels = self.score_pixels(images)
        heat = pool_patch_grid(pixels[..., None], self.patch_grid)[..., 0]
        return heat.astype(np.float32)
