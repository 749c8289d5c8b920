"""What the model-based rules share: reading candidates in batches, checking the
segmenter's answers, ranking scores, and the case without a model.

Every model-based rule reduces a cell's per-pixel output to one value per cell
by a plain mean over its pixels (or patches). The whole cell is annotated, so
what a cell is worth is the sum over its pixels; cells are the same size, so
the mean ranks them as the sum does and stays comparable across cell sizes.
A maximum would rank every cell by its most doubtful pixel, and class
boundaries make some pixel doubtful in almost every cell.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import numpy as np

from novelmap.api import (
    AcquisitionRule,
    AcquisitionTags,
    Candidates,
    Cell,
    UserError,
    spread_along_path,
)

#: Cells read and handed to the segmenter at a time: a survey of thousands of
#: candidates never holds more than this many cells' probabilities (32 cells of
#: 128 x 128 px and 8 classes are 34 MB as float64).
BATCH_CELLS = 32


def cell_batches(cells: Sequence[Cell], size: int = BATCH_CELLS) -> Iterator[list[Cell]]:
    """``cells`` in consecutive runs of at most ``size``."""
    cells = list(cells)
    for start in range(0, len(cells), size):
        yield cells[start : start + size]


def per_cell(
    read_images: Callable[[Sequence[Cell]], np.ndarray],
    cells: Sequence[Cell],
    reduce: Callable[[np.ndarray], np.ndarray],
    size: int = BATCH_CELLS,
) -> np.ndarray:
    """``reduce(images)`` (one row per image) over ``cells`` read ``size`` at a time,
    concatenated in the order of ``cells``."""
    parts = [np.asarray(reduce(read_images(batch))) for batch in cell_batches(cells, size)]
    return np.concatenate(parts) if parts else np.zeros(0)


def cell_means(values: np.ndarray) -> np.ndarray:
    """The mean of each cell's values: ``(N, ...)`` to ``(N,)`` float64."""
    values = np.asarray(values, dtype=np.float64)
    return values.reshape(len(values), -1).mean(axis=1)


def checked_proba(probs: object, images: np.ndarray, who: str) -> np.ndarray:
    """``predict_proba``'s answer as an ndarray ``(N, H, W, K)``, or a ``UserError``."""
    probs = np.asarray(probs)
    if probs.ndim != 4 or probs.shape[:3] != images.shape[:3] or probs.shape[3] < 1:
        raise UserError(
            f"{who}: the segmenter's predict_proba returned shape {probs.shape} for images "
            f"{images.shape}; expected (N, H, W, n_classes)"
        )
    return probs


def checked_embedding(features: object, images: np.ndarray, who: str) -> np.ndarray:
    """``embed``'s answer as an ndarray ``(N, h, w, D)``, or a ``UserError``."""
    features = np.asarray(features)
    if features.ndim != 4 or len(features) != len(images) or 0 in features.shape[1:]:
        raise UserError(
            f"{who}: the segmenter's embed returned shape {features.shape} for images "
            f"{images.shape}; expected (N, h, w, D)"
        )
    return features


def top_scores(scores: np.ndarray, budget: int) -> list[int]:
    """Indices (ascending) of the ``budget`` highest scores; ties go to the lower index,
    NaN scores come last."""
    scores = np.asarray(scores, dtype=np.float64)
    ranked = np.where(np.isnan(scores), -np.inf, scores)
    order = np.argsort(-ranked, kind="stable")
    return sorted(int(i) for i in order[:budget])


def without_model(candidates: Candidates, budget: int) -> list[int] | None:
    """Without a segmenter, the loop's own mission-1 choice (the budget spread evenly
    along the candidates); ``None`` when there is a segmenter. The loop never asks a
    rule that needs a model before there is one; this keeps a direct call sensible."""
    if candidates.segmenter is not None:
        return None
    where = {c: i for i, c in enumerate(candidates.cells)}
    return sorted(where[c] for c in spread_along_path(list(candidates.cells), budget))


def proba_values(
    candidates: Candidates, reduce: Callable[[np.ndarray], np.ndarray], who: str
) -> np.ndarray:
    """``reduce(probabilities)`` ``(N, H, W, K)`` to ``(N,)`` over every candidate, the
    segmenter's ``predict_proba`` read a batch at a time and checked."""
    segmenter = candidates.segmenter

    def scores(images: np.ndarray) -> np.ndarray:
        return reduce(checked_proba(segmenter.predict_proba(images), images, who))

    return per_cell(candidates.read_images, candidates.cells, scores)


class TopValues(AcquisitionRule):
    """A rule that annotates the ``budget`` candidates of highest ``cell_values`` (ties to
    the cell flown first, NaN last); before any model, the loop's own spread."""

    tags = AcquisitionTags(needs_model=True, cell_values=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        fallback = without_model(candidates, budget)
        if fallback is not None:
            return fallback
        return top_scores(self.cell_values(candidates, rng=rng), budget)
