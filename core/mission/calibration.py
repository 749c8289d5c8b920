"""Novelty thresholds alpha and beta (the planner's three regimes) and novelty in their units."""

from __future__ import annotations

import numpy as np


def novelty_thresholds(
    cell_novelty: np.ndarray, quantiles: tuple[float, float] = (0.25, 0.75)
) -> tuple[float, float]:
    """``(alpha, beta)``: the given quantiles (default lower and upper quartile)
    of the cells' mean novelty, NaNs skipped. ``alpha <= beta`` always."""
    lo, hi = quantiles
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"quantiles must satisfy 0 <= low <= high <= 1, got {quantiles}")
    values = np.asarray(cell_novelty, dtype=np.float64).ravel()
    values = values[np.isfinite(values)]
    if values.size == 0:
        raise ValueError("no finite cell novelty to calibrate thresholds on")
    alpha, beta = np.quantile(values, [lo, hi])
    return float(alpha), float(beta)


def threshold_units(novelty: float, thresholds: tuple[float, float]) -> float:
    """``novelty`` in threshold units, ``(D - alpha) / (beta - alpha)``: alpha is 0,
    beta is 1; with ``beta == alpha`` the scale is taken as 1 (so ``D - alpha``).

    The one conversion: the mission memory, the acquisition candidates and
    ``ipp`` all measure novelty with it. Plugins reach it as
    ``MissionMemory.threshold_units`` (``novelmap.api``)."""
    alpha, beta = (float(t) for t in thresholds)
    scale = beta - alpha if beta > alpha else 1.0
    return (float(novelty) - alpha) / scale
