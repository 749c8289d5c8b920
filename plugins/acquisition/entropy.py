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

from novelmap.api import Candidates, Configurable
from novelmap_acquisition.common import TopValues, cell_means, proba_values


def pixel_entropy(probs: np.ndarray) -> np.ndarray:
    """``-sum_k p_k log p_k`` over the last axis, in nats, float64 (``0 log 0 = 0``)."""
    return entr(np.asarray(probs, dtype=np.float64)).sum(axis=-1)


def mean_entropy(probs: np.ndarray) -> np.ndarray:
    """Each cell's mean pixel entropy: ``(N, H, W, K)`` probabilities to ``(N,)`` nats."""
    return cell_means(pixel_entropy(probs))


class PredictiveEntropy(Configurable, TopValues):
    """The ``budget`` cells of highest mean pixel entropy (module docstring)."""

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's mean pixel entropy, in nats."""
        return proba_values(candidates, mean_entropy, "entropy acquisition")
