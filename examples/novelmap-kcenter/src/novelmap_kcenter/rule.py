"""The ``ranked_kcenter`` acquisition rule: k-center greedy on the segmenter's cell
embeddings, traded against its least confidence (:mod:`novelmap_kcenter.greedy`).

A cell is one vector: ``segmenter.embed(images, layer)`` gives a patch grid
``(h, w, D)`` per image and the cell's vector is the mean over its patches
(the core-set paper's image-level features are a global pooling of the last
feature map too). A cell's uncertainty is the mean over its pixels of
``1 - max_k p_k``, the least confidence of the segmenter's probabilities
(``predict_proba``; modAL's ``classifier_uncertainty``, which ranked batch
uses), in ``[0, 1 - 1 / n_classes]``. The candidates get both from one
forward pass (``predict_and_embed``), the labelled pool's cells, the
starting centres, only the embedding. Images are read ``batch_size`` cells
at a time, so a survey of thousands of candidates is never held at once.

The rule reads the trained segmenter (``needs_model``): in mission 1 the loop
spreads the budget along the flown cells instead. It draws nothing from
``rng``: ties go to the cell flown first.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from novelmap.api import (
    AcquisitionRule,
    AcquisitionTags,
    Candidates,
    Cell,
    Configurable,
    UserError,
    spread_along_path,
)
from pydantic import BaseModel, ConfigDict, Field

from novelmap_kcenter.greedy import ranked_k_center

WHO = "ranked_kcenter acquisition"


class RankedKCenterParams(BaseModel):
    """Parameters of the ``ranked_kcenter`` acquisition rule (``acquisition.params``)."""

    model_config = ConfigDict(extra="forbid")

    alpha: float | None = Field(
        None,
        ge=0,
        le=1,
        description="weight of coverage against uncertainty; null = |U| / (|U| + |L|) "
        "per pick (Cardoso et al.), 1 = plain k-center greedy, 0 = least confidence only",
    )
    layer: str | None = Field(
        None, description="segmenter layer embed() reads; null = the segmenter's default_layer"
    )
    batch_size: int = Field(32, ge=1, description="cells read and passed to the segmenter at once")


def _batches(cells: Sequence[Cell], size: int) -> list[list[Cell]]:
    cells = list(cells)
    return [cells[i : i + size] for i in range(0, len(cells), size)]


def _checked(array: object, images: np.ndarray, shape: str, what: str) -> np.ndarray:
    """``array`` as float64 of 4 axes, one row per image, finite; else a ``UserError``."""
    out = np.asarray(array, dtype=np.float64)
    if out.ndim != 4 or len(out) != len(images) or 0 in out.shape[1:]:
        raise UserError(
            f"{WHO}: the segmenter's {what} returned shape {out.shape} for images "
            f"{images.shape}; expected {shape}"
        )
    if not np.isfinite(out).all():
        raise UserError(f"{WHO}: the segmenter's {what} returned NaN or infinite values")
    return out


def cell_vector(features: np.ndarray) -> np.ndarray:
    """One vector per cell, the mean over its patches: ``(N, h, w, D)`` to ``(N, D)``."""
    return features.mean(axis=(1, 2))


def least_confidence(probs: np.ndarray) -> np.ndarray:
    """Each cell's mean pixel ``1 - max_k p_k``: ``(N, H, W, K)`` to ``(N,)``."""
    return 1.0 - probs.max(axis=-1).mean(axis=(1, 2))


class RankedKCenter(Configurable, AcquisitionRule):
    """Ranked batch-mode selection (Cardoso et al. 2017) on k-center greedy coverage of
    the segmenter's cell embeddings (Sener & Savarese 2018); see the module docstring."""

    # The one declaration of the parameters: Configurable derives the keyword-only
    # constructor from it, validates what it is given and keeps each as an attribute.
    Params = RankedKCenterParams
    # What the mission loop reads of the rule: it ranks by the trained segmenter.
    tags = AcquisitionTags(needs_model=True)

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        if candidates.segmenter is None:
            # The loop never asks before the first model; a direct call gets its choice.
            where = {c: i for i, c in enumerate(candidates.cells)}
            return sorted(where[c] for c in spread_along_path(list(candidates.cells), budget))
        vectors, uncertainty = self._candidate_features(candidates)
        centres = self._pool_vectors(candidates, vectors.shape[1])
        return sorted(ranked_k_center(vectors, centres, uncertainty, budget, self.alpha))

    def _candidate_features(self, candidates: Candidates) -> tuple[np.ndarray, np.ndarray]:
        """``(n, D)`` cell vectors and ``(n,)`` uncertainties of the candidates."""
        segmenter, vectors, uncertainty = candidates.segmenter, [], []
        for batch in _batches(candidates.cells, self.batch_size):
            images = candidates.read_images(batch)
            probs, features = segmenter.predict_and_embed(images, self.layer)
            probs = _checked(probs, images, "(N, H, W, n_classes)", "predict_proba")
            features = _checked(features, images, "(N, h, w, D)", "embed")
            vectors.append(cell_vector(features))
            uncertainty.append(least_confidence(probs))
        return np.concatenate(vectors), np.concatenate(uncertainty)

    def _pool_vectors(self, candidates: Candidates, dim: int) -> np.ndarray:
        """``(m, dim)`` cell vectors of the labelled pool, the starting centres."""
        vectors = [np.zeros((0, dim))]
        for batch in _batches(candidates.pool_cells, self.batch_size):
            images = candidates.read_images(batch)
            features = candidates.segmenter.embed(images, self.layer)
            features = _checked(features, images, "(N, h, w, D)", "embed")
            if features.shape[-1] != dim:
                raise UserError(
                    f"{WHO}: the segmenter's embed gave the pool {features.shape[-1]} "
                    f"dimensions and the candidates {dim}"
                )
            vectors.append(cell_vector(features))
        return np.concatenate(vectors)
