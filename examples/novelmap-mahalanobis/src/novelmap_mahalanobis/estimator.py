"""The ``mahalanobis`` novelty estimator: one Gaussian over all labelled patch embeddings.

Every labelled cell is embedded with the segmenter (layer ``layer``, by
default the segmenter's ``default_layer``); each patch of the ``(h, w)``
patch grid gives one ``D``-dimensional vector. A single Gaussian, blind to
the classes, is fitted to all of them (see :mod:`novelmap_mahalanobis.gaussian`),
and a patch's novelty is the Mahalanobis distance of its embedding from that
Gaussian: 0 at the mean, growing as the patch looks less like anything
labelled so far. Higher is more novel, as ``NoveltyEstimator`` requires.

The novelmap glue (checking and embedding the images, batch by batch, and
turning per-vector distances into ``(N, h, w)`` heatmaps) is novelmap's
``PatchEmbeddingEstimator``: this class only says what to do with the vectors.
"""

from __future__ import annotations

import numpy as np
from novelmap.api import Configurable, PatchEmbeddingEstimator, UserError
from pydantic import BaseModel, ConfigDict, Field

from novelmap_mahalanobis.gaussian import Gaussian, fit_gaussian


class MahalanobisParams(BaseModel):
    """Parameters of the ``mahalanobis`` novelty estimator (``novelty.params``)."""

    model_config = ConfigDict(extra="forbid")

    layer: str | None = Field(
        None, description="segmenter layer to embed; null = the segmenter's default_layer"
    )
    shrinkage: float | None = Field(
        None,
        ge=0,
        le=1,
        description="weight of the scaled identity mixed into the covariance; null = Ledoit-Wolf",
    )
    max_vectors: int | None = Field(
        20_000,
        ge=2,
        description="cap on the patch vectors the Gaussian is fitted to, by seeded subsampling",
    )
    embed_batch_size: int = Field(32, ge=1, description="images per segmenter call when embedding")


class MahalanobisNovelty(Configurable, PatchEmbeddingEstimator):
    """Mahalanobis distance of each patch embedding from a Gaussian of the labelled ones."""

    # The one declaration of the parameters: Configurable derives the keyword-only
    # constructor from it, validates what it is given and keeps each as an attribute.
    Params = MahalanobisParams
    # Starts the error lines of the fit and score that PatchEmbeddingEstimator supplies:
    # fit embeds every labelled cell (layer ``layer``, ``embed_batch_size`` images per
    # call) and hands the patch vectors to fit_vectors, keeping the segmenter for score;
    # score embeds the images the same way and reshapes novelty() into heatmaps.
    who = "mahalanobis novelty"

    # -- on plain vectors (also what benchmarks and tests call) -----------------
    def fit_vectors(self, vectors: np.ndarray, *, seed: int = 0) -> MahalanobisNovelty:
        """Fit the Gaussian to embedding vectors ``(n, D)``, subsampled to ``max_vectors``."""
        vectors = np.asarray(vectors)
        if vectors.ndim != 2 or len(vectors) == 0:
            raise UserError(
                f"mahalanobis novelty: expected embedding vectors of shape (n >= 1, D), "
                f"got shape {vectors.shape}"
            )
        if not np.isfinite(vectors).all():
            raise UserError("mahalanobis novelty: embedding vectors hold NaN or infinite values")
        if self.max_vectors is not None and len(vectors) > self.max_vectors:
            rng = np.random.default_rng(seed)
            # Sorted, so the subsample keeps the pool's order (and summation order).
            keep = np.sort(rng.choice(len(vectors), size=self.max_vectors, replace=False))
            vectors = vectors[keep]
        self.gaussian_: Gaussian = fit_gaussian(vectors, self.shrinkage)
        self.n_vectors_ = len(vectors)
        return self

    def novelty(self, vectors: np.ndarray) -> np.ndarray:
        """Novelty ``(n,)`` float32 of embedding vectors ``(n, D)``: their distance."""
        return self.distance(vectors)

    def distance(self, vectors: np.ndarray) -> np.ndarray:
        """Mahalanobis distance ``(n,)`` float32 of embedding vectors ``(n, D)``."""
        if not hasattr(self, "gaussian_"):
            raise RuntimeError("MahalanobisNovelty.distance called before fit")
        vectors = np.asarray(vectors)
        dim = self.gaussian_.mean.shape[0]
        if vectors.ndim != 2 or vectors.shape[1] != dim:
            raise UserError(
                f"mahalanobis novelty: expected embedding vectors of shape (n, {dim}), "
                f"got shape {vectors.shape} (was the segmenter or layer changed after fit?)"
            )
        return self.gaussian_.distance(vectors).astype(np.float32)
