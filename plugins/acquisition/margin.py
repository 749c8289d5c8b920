"""Margin sampling: the cells whose pixels sit closest to a tie between two classes.

Per pixel, ``1 - (p_top1 - p_top2)``, one minus the margin between the two
most probable classes (1 at a tie, 0 when one class has all the mass; with
a single class the margin is 1 and the score 0); per cell, the mean over
its pixels (why the mean: ``novelmap_acquisition.common``). The ``budget``
cells of highest mean score (smallest margins) are annotated, ties to the
cell flown first. Margin sampling is Scheffer, Decomain & Wrobel (2001,
"Active Hidden Markov Models for Information Extraction", Advances in
Intelligent Data Analysis, IDA 2001, LNCS 2189). Unlike entropy it ignores
the classes beyond the top two: doubt between two terrains counts, a spread
over many does not more.
"""

from __future__ import annotations

import numpy as np

from novelmap.api import Candidates, Configurable
from novelmap_acquisition.common import TopValues, cell_means, proba_values


def pixel_margin_score(probs: np.ndarray) -> np.ndarray:
    """``1 - (p_top1 - p_top2)`` over the last axis, float64 (``p_top2 = 0`` for one class)."""
    p = np.asarray(probs, dtype=np.float64)
    if p.shape[-1] == 1:
        return 1.0 - p[..., 0]
    top2 = np.partition(p, p.shape[-1] - 2, axis=-1)[..., -2:]  # a copy: p is not touched
    return 1.0 - (top2[..., 1] - top2[..., 0])


def mean_margin_score(probs: np.ndarray) -> np.ndarray:
    """Each cell's mean ``1 - margin``: ``(N, H, W, K)`` probabilities to ``(N,)``."""
    return cell_means(pixel_margin_score(probs))


class SmallestMargin(Configurable, TopValues):
    """The ``budget`` cells of highest mean ``1 - margin`` (module docstring)."""

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's mean ``1 - margin``."""
        return proba_values(candidates, mean_margin_score, "margin acquisition")
