"""BALD: the cells where Monte-Carlo dropout passes of the segmenter disagree most.

Bayesian Active Learning by Disagreement (Houlsby, Huszar, Ghahramani &
Lengyel, 2011, "Bayesian Active Learning for Classification and Preference
Learning", arXiv:1112.5745) picks the points of highest mutual information
between the prediction and the model's weights; Gal, Islam & Ghahramani
(2017, "Deep Bayesian Active Learning with Image Data", ICML) estimate it
for deep networks with dropout kept on at test time (Gal & Ghahramani, 2016,
"Dropout as a Bayesian Approximation", ICML). With ``p_s`` the softmax of
pass ``s`` and ``p = mean_s p_s``, per pixel

    MI = H(p) - mean_s H(p_s)     (nats; ``H`` the entropy)

the part of the predictive entropy that comes from disagreement between the
passes, not from doubt every pass shares (a pixel on a class boundary that
every pass calls 50/50 scores 0). Per cell, the mean over its pixels (why
the mean: ``novelmap_acquisition.common``); the ``budget`` cells of highest
mean MI are annotated, ties to the cell flown first.

The segmenter must offer stochastic passes, as the ``mc_dropout`` novelty
estimator asks: ``predict_proba_moments(images, samples, *, seed)`` (running
means only, as the ``fcn`` segmenter has it; preferred) or
``predict_proba_samples(images, samples, *, seed)`` returning ``(S, N, H, W,
K)``, which holds every pass at once and so is called on ``32 // samples``
cells at a time (at least one), not 32. One seed is drawn from ``rng`` per
``select`` and used for every batch, so every cell sees the same dropout masks.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.special import entr

from novelmap.api import (
    Candidates,
    Configurable,
    Segmenter,
    UserError,
)
from novelmap_acquisition.common import BATCH_CELLS, TopValues, cell_means, per_cell

#: Seeds handed to the segmenter lie in this range (torch's generator seeds).
_SEED_RANGE = 2**63
_WHO = "bald acquisition"


def pixel_mutual_information(samples: np.ndarray) -> np.ndarray:
    """``H(mean_s p_s) - mean_s H(p_s)`` per pixel, nats, of ``(S, N, H, W, K)`` samples;
    rounding below 0 is clipped to 0."""
    s = np.asarray(samples, dtype=np.float64)
    predictive = entr(s.mean(axis=0)).sum(axis=-1)
    expected = entr(s).sum(axis=-1).mean(axis=0)
    return np.maximum(predictive - expected, 0.0)


def mean_mutual_information(samples: np.ndarray) -> np.ndarray:
    """Each cell's mean pixel mutual information: ``(S, N, H, W, K)`` to ``(N,)`` nats."""
    return cell_means(pixel_mutual_information(samples))


def has_stochastic_passes(segmenter: Segmenter) -> bool:
    """Whether ``segmenter`` offers ``predict_proba_moments`` or ``predict_proba_samples``."""
    return callable(getattr(segmenter, "predict_proba_moments", None)) or callable(
        getattr(segmenter, "predict_proba_samples", None)
    )


def cell_mutual_information(
    segmenter: Segmenter, images: np.ndarray, samples: int, seed: int
) -> np.ndarray:
    """``(N,)`` mean pixel mutual information of ``images`` over ``samples`` passes."""
    want = tuple(images.shape[:3])
    if callable(getattr(segmenter, "predict_proba_moments", None)):
        _, predictive, expected = segmenter.predict_proba_moments(images, samples, seed=seed)
        predictive, expected = np.asarray(predictive), np.asarray(expected)
        if predictive.shape != want or expected.shape != want:
            raise UserError(
                f"{_WHO}: predict_proba_moments returned entropies of shapes {predictive.shape} "
                f"and {expected.shape} for images {images.shape}; expected (N, H, W)"
            )
        mi = np.asarray(predictive, dtype=np.float64) - expected
        return cell_means(np.maximum(mi, 0.0))
    passes = np.asarray(segmenter.predict_proba_samples(images, samples, seed=seed))
    if passes.ndim != 5 or passes.shape[:4] != (samples, *want):
        raise UserError(
            f"{_WHO}: predict_proba_samples returned shape {passes.shape} for {samples} samples "
            f"of images {images.shape}; expected (samples, N, H, W, n_classes)"
        )
    return mean_mutual_information(passes)


class BALDParams(BaseModel):
    """Parameters of the BALD rule."""

    model_config = ConfigDict(extra="forbid")

    samples: int = Field(
        20, ge=2, le=1000, description="MC-dropout forward passes per cell (one cannot disagree)"
    )


class BALD(Configurable, TopValues):
    """The ``budget`` cells of highest mean MC-dropout mutual information (module docstring)."""

    Params = BALDParams

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's mean MC-dropout mutual information, in nats."""
        segmenter = candidates.segmenter
        if not has_stochastic_passes(segmenter):
            raise UserError(
                f"{_WHO}: the segmenter {type(segmenter).__name__} has no stochastic forward "
                "passes (predict_proba_samples(images, samples, *, seed)); use it with the fcn "
                "segmenter"
            )
        seed = int(rng.integers(_SEED_RANGE))
        # All samples are held at once without running moments: fewer cells per call.
        moments = callable(getattr(segmenter, "predict_proba_moments", None))
        size = BATCH_CELLS if moments else max(1, BATCH_CELLS // self.samples)
        return per_cell(
            candidates.read_images,
            candidates.cells,
            lambda images: cell_mutual_information(segmenter, images, self.samples, seed),
            size,
        )
