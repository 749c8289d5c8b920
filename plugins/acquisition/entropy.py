"""Uncertainty sampling by predictive entropy: the cells whose pixels the segmenter is
least sure of.

Per pixel, the entropy of the segmenter's class probabilities (Shannon, 1948,
"A Mathematical Theory of Communication", Bell System Technical Journal),
``H(p) = -sum_k p_k log p_k`` in nats (``0 log 0 = 0``); per cell, the mean
over its pixels (why the mean: ``novelmap_acquisition.common``). The
``budget`` cells of highest mean entropy are annotated, ties to the cell
flown first. Uncertainty sampling is Lewis & Gale (1994, "A Sequential
Algorithm for Training Text Classifiers", SIGIR); entropy as its measure is
the first of the uncertainty measures of Settles (2009, "Active Learning
Literature Survey", Computer Sciences Technical Report 1648, University of
Wisconsin-Madison, section 3.1). Cells are ranked independently, so a batch
may be several images of the same doubtful terrain.
"""

from __future__ import annotations

import numpy as np
from scipy.special import entr

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, Configurable
from novelmap_acquisition.common import (
    cell_means,
    checked_proba,
    per_cell,
    top_scores,
    without_model,
)


def pixel_entropy(probs: np.ndarray) -> np.ndarray:
    """``-sum_k p_k log p_k`` over the last axis, in nats, float64 (``0 log 0 = 0``)."""
    return entr(np.asarray(probs, dtype=np.float64)).sum(axis=-1)


def mean_entropy(probs: np.ndarray) -> np.ndarray:
    """Each cell's mean pixel entropy: ``(N, H, W, K)`` probabilities to ``(N,)`` nats."""
    return cell_means(pixel_entropy(probs))


class PredictiveEntropy(Configurable, AcquisitionRule):
    """The ``budget`` cells of highest mean pixel entropy (module docstring)."""

    tags = AcquisitionTags(needs_model=True, cell_values=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        return top_scores(self.cell_values(candidates, rng=rng), budget)

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's mean pixel entropy, in nats."""
        segmenter = candidates.segmenter

        def scores(images: np.ndarray) -> np.ndarray:
            probs = segmenter.predict_proba(images)
            return mean_entropy(checked_proba(probs, images, "entropy acquisition"))

        return per_cell(candidates.read_images, candidates.cells, scores)
