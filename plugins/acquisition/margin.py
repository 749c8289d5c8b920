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

from novelmap.api import AcquisitionRule, AcquisitionTags, Candidates, Configurable
from novelmap_acquisition.common import (
    cell_means,
    checked_proba,
    per_cell,
    top_scores,
    without_model,
)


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


class SmallestMargin(Configurable, AcquisitionRule):
    """The ``budget`` cells of highest mean ``1 - margin`` (module docstring)."""

    tags = AcquisitionTags(needs_model=True, cell_values=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        return top_scores(self.cell_values(candidates, rng=rng), budget)

    def cell_values(self, candidates: Candidates, *, rng: np.random.Generator) -> np.ndarray:
        """Each candidate's mean ``1 - margin``."""
        segmenter = candidates.segmenter

        def scores(images: np.ndarray) -> np.ndarray:
            probs = segmenter.predict_proba(images)
            return mean_margin_score(checked_proba(probs, images, "margin acquisition"))

        return per_cell(candidates.read_images, candidates.cells, scores)
