"""Helpers for estimators that work on a segmenter's embeddings.

They live in the core because several plugins need them and plugins do not
import each other.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from novelmap.errors import UserError
from novelmap.interfaces import Cell, Segmenter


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
