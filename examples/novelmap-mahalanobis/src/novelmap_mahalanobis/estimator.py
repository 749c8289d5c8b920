"""The ``mahalanobis`` novelty estimator: one Gaussian over all labelled patch embeddings.

Every labelled cell is embedded with the segmenter (layer ``layer``, by
default the segmenter's ``default_layer``); each patch of the ``(h, w)``
patch grid gives one ``D``-dimensional vector. A single Gaussian, blind to
the classes, is fitted to all of them (see :mod:`novelmap_mahalanobis.gaussian`),
and a patch's novelty is the Mahalanobis distance of its embedding from that
Gaussian: 0 at the mean, growing as the patch looks less like anything
labelled so far. Higher is more novel, as ``NoveltyEstimator`` requires.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from novelmap.errors import UserError
from novelmap.grid import Grid
from novelmap.interfaces import Cell, LabelledPool, NoveltyEstimator, Segmenter
from novelmap.params import Configurable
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


class MahalanobisNovelty(Configurable, NoveltyEstimator):
    """Mahalanobis distance of each patch embedding from a Gaussian of the labelled ones."""

    # The one declaration of the parameters: Configurable derives the keyword-only
    # constructor from it, validates what it is given and keeps each as an attribute.
    Params = MahalanobisParams

    # -- NoveltyEstimator -------------------------------------------------------
    def fit(
        self, pool: LabelledPool, segmenter: Segmenter, *, grid: Grid, seed: int
    ) -> MahalanobisNovelty:
        """Embed every labelled cell and fit the Gaussian to its patch vectors."""
        images = _check_images(pool.images, None, "mahalanobis novelty fit")
        if len(images) == 0:
            raise UserError(
                "mahalanobis novelty fit: the labelled pool is empty; expected >= 1 cell"
            )
        self.layer_ = self.layer if self.layer is not None else segmenter.default_layer
        # Kept for score(): the pipeline scores with the segmenter the estimator was fitted on.
        self.segmenter_ = segmenter
        emb = self._embed(images)
        return self.fit_vectors(emb.reshape(-1, emb.shape[-1]), seed=seed)

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        """Heatmaps ``(N, h, w)`` float32: the distance of every patch embedding."""
        if not hasattr(self, "segmenter_"):
            raise RuntimeError("MahalanobisNovelty.score called before fit")
        images = _check_images(images, cells, "mahalanobis novelty score")
        emb = self._embed(images)
        n, h, w, d = emb.shape
        return self.distance(emb.reshape(-1, d)).reshape(n, h, w)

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

    # -- helpers ----------------------------------------------------------------
    def _embed(self, images: np.ndarray) -> np.ndarray:
        """``(N, h, w, D)`` float32 embeddings, ``embed_batch_size`` images per call."""
        parts = []
        for i in range(0, len(images), self.embed_batch_size):
            batch = images[i : i + self.embed_batch_size]
            out = np.asarray(self.segmenter_.embed(batch, self.layer_), dtype=np.float32)
            if out.ndim != 4 or out.shape[0] != len(batch):
                raise UserError(
                    f"mahalanobis novelty: segmenter.embed returned shape {out.shape} for "
                    f"{len(batch)} images; expected (N, h, w, D)"
                )
            parts.append(out)
        emb = np.concatenate(parts)
        if not np.isfinite(emb).all():
            raise UserError(
                f"mahalanobis novelty: the segmenter's embeddings of layer {self.layer_!r} hold "
                "NaN or infinite values (did its training diverge?)"
            )
        return emb


def _check_images(images: np.ndarray, cells: Sequence[Cell] | None, where: str) -> np.ndarray:
    """``images`` as an ``(N, H, W, C)`` array, with one cell per image if cells are given."""
    images = np.asarray(images)
    if images.ndim != 4:
        raise UserError(f"{where}: expected images of shape (N, H, W, C), got shape {images.shape}")
    if cells is not None and len(cells) != len(images):
        raise UserError(f"{where}: {len(images)} images but {len(cells)} cells; expected one each")
    return images
