"""Small operations on boolean masks shared by the generator's steps."""

from __future__ import annotations

import cv2
import numpy as np

Box = tuple[slice, slice]


def bounding_box(mask: np.ndarray, pad: int = 0) -> Box | None:
    """Slices of the smallest box holding every True pixel, grown by ``pad``
    and clipped to the array; ``None`` for an empty mask."""
    return box_of_hits(mask.any(axis=1), mask.any(axis=0), pad)


def box_of_hits(row_hits: np.ndarray, col_hits: np.ndarray, pad: int = 0) -> Box | None:
    """``bounding_box`` of a mask given which of its rows and columns hold a True pixel."""
    rows = np.flatnonzero(row_hits)
    if rows.size == 0:
        return None
    cols = np.flatnonzero(col_hits)
    h, w = row_hits.size, col_hits.size
    return (
        slice(max(int(rows[0]) - pad, 0), min(int(rows[-1]) + pad + 1, h)),
        slice(max(int(cols[0]) - pad, 0), min(int(cols[-1]) + pad + 1, w)),
    )


def box_shape(box: Box) -> tuple[int, int]:
    return box[0].stop - box[0].start, box[1].stop - box[1].start


def largest_component(mask: np.ndarray) -> np.ndarray:
    """The biggest 8-connected component of ``mask`` (the mask itself if it has one or none)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        np.ascontiguousarray(mask).view(np.uint8), connectivity=8
    )
    if n <= 2:
        return mask
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == biggest


def disc(radius: float) -> np.ndarray:
    """A filled disc structuring element for OpenCV morphology."""
    k = 2 * int(round(radius)) + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
