"""What the pipeline derives from a heatmap for the planner: its mean and its gradient."""

from __future__ import annotations

import numpy as np


def cell_novelty(heatmap: np.ndarray) -> float:
    """The cell's novelty D: the mean of its heatmap (NaN patches are skipped)."""
    return float(np.nanmean(heatmap))


def heatmap_gradient(heatmap: np.ndarray) -> tuple[float, float]:
    """Mean finite-difference gradient ``(d_row, d_col)`` of a ``(h, w)`` heatmap.

    It points towards higher novelty: on a ramp rising to the east it is
    ``(0, +slope)``; positive ``d_row`` points south. Units are novelty per
    patch. A 1-pixel axis has no gradient along it (0).
    """
    h = np.asarray(heatmap, dtype=np.float64)
    d_row = float(np.nanmean(np.diff(h, axis=0))) if h.shape[0] > 1 else 0.0
    d_col = float(np.nanmean(np.diff(h, axis=1))) if h.shape[1] > 1 else 0.0
    return d_row, d_col
