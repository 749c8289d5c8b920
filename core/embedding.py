"""Helpers for estimators that work on a segmenter's embeddings.

They live in the core because several plugins need them and plugins do not
import each other; plugins import them from ``novelmap.api``.
:class:`PatchEmbeddingEstimator` is the plumbing every estimator shares that
scores each patch embedding on its own (``knn``, ``flow``, the example's
``mahalanobis``).
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from typing import ClassVar, Self

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from novelmap.errors import UserError
from novelmap.interfaces import Cell, LabelledPool, NoveltyEstimator, Segmenter


def check_images(images: np.ndarray, cells: Sequence[Cell] | None, where: str) -> np.ndarray:
    """``images`` as an ``(N, H, W, C)`` array, with one cell per image if cells are given."""
    images = np.asarray(images)
    if images.ndim != 4:
        raise UserError(f"{where}: expected images of shape (N, H, W, C), got shape {images.shape}")
    if len(images) == 0:
        raise UserError(f"{where}: no images; expected at least one")
    if cells is not None and len(cells) != len(images):
        raise UserError(f"{where}: {len(images)} images but {len(cells)} cells; expected one each")
    return images


def pool_patch_grid(values: np.ndarray, patch_grid: int | None) -> np.ndarray:
    """Average ``(N, h, w, D)`` values into at most ``patch_grid x patch_grid`` patches.

    ``torch.nn.functional.adaptive_avg_pool2d``: exact block means when ``h``
    and ``w`` are multiples of ``patch_grid``, overlapping bins of near-equal
    size otherwise. A side already at or below ``patch_grid`` keeps its size
    (a coarse layer is not upsampled), and a map that needs no pooling, or
    ``patch_grid`` None, is returned unchanged, bit for bit.
    """
    if patch_grid is None:
        return values
    n, h, w, d = values.shape
    size = (min(h, patch_grid), min(w, patch_grid))
    if size == (h, w):
        return values
    x = torch.from_numpy(np.ascontiguousarray(values)).permute(0, 3, 1, 2)
    pooled = torch.nn.functional.adaptive_avg_pool2d(x, size)
    return pooled.permute(0, 2, 3, 1).contiguous().numpy()


def embed_patches(
    segmenter: Segmenter,
    images: np.ndarray,
    layer: str | None,
    batch_size: int,
    who: str,
    patch_grid: int | None = None,
) -> np.ndarray:
    """``(N, h, w, D)`` float32 embeddings of ``images``, ``batch_size`` images per call.

    With ``patch_grid`` the layer's map is average-pooled to ``patch_grid x
    patch_grid`` patches batch by batch (see :func:`pool_patch_grid`), so a
    fine layer such as ``conv1_2`` never holds its full-resolution map for
    more than one batch. ``who`` names the caller in error messages (e.g.
    ``"knn novelty"``).
    """
    parts = []
    for i in range(0, len(images), batch_size):
        batch = images[i : i + batch_size]
        out = np.asarray(segmenter.embed(batch, layer), dtype=np.float32)
        if out.ndim != 4 or out.shape[0] != len(batch):
            raise UserError(
                f"{who}: segmenter.embed returned shape {out.shape} for {len(batch)} "
                "images; expected (N, h, w, D)"
            )
        parts.append(pool_patch_grid(out, patch_grid))
    emb = np.concatenate(parts)
    if not np.isfinite(emb).all():
        raise UserError(
            f"{who}: the segmenter's embeddings of layer {layer!r} hold NaN or "
            "infinite values (did its training diverge?)"
        )
    return emb


class EmbeddingParams(BaseModel):
    """The parameters :class:`PatchEmbeddingEstimator` reads; an estimator's
    ``Params`` may derive from this model instead of declaring them again."""

    model_config = ConfigDict(extra="forbid")

    layer: str | None = Field(
        None, description="segmenter layer to embed; null = the segmenter's default_layer"
    )
    embed_batch_size: int = Field(32, ge=1, description="images per segmenter call when embedding")


class PooledEmbeddingParams(EmbeddingParams):
    """:class:`EmbeddingParams` and ``patch_grid``, for estimators that pool the heatmap."""

    patch_grid: int | None = Field(
        8,
        ge=1,
        description="embeddings average-pooled to patch_grid x patch_grid patches per cell; "
        "null = the layer's own resolution",
    )


class PatchEmbeddingEstimator(NoveltyEstimator):
    """Base of novelty estimators that score every patch embedding on its own.

    ``fit`` checks the pool's images, embeds them with the segmenter (layer
    ``layer``, ``None`` meaning the segmenter's ``default_layer``;
    ``embed_batch_size`` images per call; average-pooled to ``patch_grid``,
    see :func:`embed_patches`) and hands the ``(N * h * w, D)`` patch vectors
    to :meth:`fit_vectors`; then it keeps ``segmenter_`` and ``layer_`` (the
    resolved layer). ``score`` checks and embeds the images the same way with
    that segmenter and reshapes :meth:`novelty` of their vectors into ``(N, h,
    w)`` heatmaps; before ``fit`` it raises ``RuntimeError``.

    A subclass sets :attr:`who` and implements ``fit_vectors`` and ``novelty``
    on plain vectors (which tests and benchmarks can call without a
    segmenter). It has the parameters ``layer`` and ``embed_batch_size``, and
    ``patch_grid`` where the heatmap is pooled (without that parameter the
    layer's own resolution is kept).
    """

    #: Names the estimator at the start of its error lines, e.g. ``"knn novelty"``.
    who: ClassVar[str] = "patch-embedding novelty"
    #: Parameters the subclass declares (in its ``Params``): the layer to embed
    #: (``None``: the segmenter's ``default_layer``) and images per segmenter call.
    layer: str | None
    embed_batch_size: int
    #: Patches per side the embeddings are pooled to; ``None``: the layer's own
    #: resolution. Subclasses with a ``patch_grid`` parameter override it.
    patch_grid: int | None = None

    @abstractmethod
    def fit_vectors(self, vectors: np.ndarray, *, seed: int) -> Self:
        """Learn what is familiar from raw patch embedding vectors ``(n, D)``; return self."""

    @abstractmethod
    def novelty(self, vectors: np.ndarray) -> np.ndarray:
        """Novelty ``(n,)`` of raw embedding vectors ``(n, D)``, higher = more novel."""

    def patch_embeddings(self, segmenter: Segmenter, images: np.ndarray, layer: str) -> np.ndarray:
        """``(N, h, w, D)`` float32 embeddings of ``images``, as ``fit`` and ``score`` take them."""
        return embed_patches(
            segmenter, images, layer, self.embed_batch_size, self.who, self.patch_grid
        )

    def fit(self, pool: LabelledPool, segmenter: Segmenter, *, seed: int) -> Self:
        images = check_images(pool.images, None, f"{self.who} fit (labelled pool)")
        layer = self.layer if self.layer is not None else segmenter.default_layer
        emb = self.patch_embeddings(segmenter, images, layer)
        self.fit_vectors(emb.reshape(-1, emb.shape[-1]), seed=seed)
        self.segmenter_ = segmenter
        self.layer_ = layer
        return self

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        if not hasattr(self, "segmenter_"):
            raise RuntimeError(f"{type(self).__name__}.score called before fit")
        images = check_images(images, cells, f"{self.who} score")
        emb = self.patch_embeddings(self.segmenter_, images, self.layer_)
        n, h, w, d = emb.shape
        return self.novelty(emb.reshape(-1, d)).reshape(n, h, w)
