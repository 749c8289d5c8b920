"""Polylines in pixel coordinates ``(row, col)``: resampling, smoothing, offsets, drawing."""

from __future__ import annotations

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d

# cv2 draws with fixed-point coordinates: 4 fractional bits keep curves smooth.
_SHIFT = 4


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative length along ``points`` ``(n, 2)``, starting at 0."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` px along the polyline (both ends kept)."""
    s = arc_length(points)
    if s[-1] <= 0:
        return points[:1].copy()
    n = max(int(np.ceil(s[-1] / spacing)), 1) + 1
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def smooth(points: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of the coordinates over ``sigma`` samples; the ends stay put."""
    if len(points) < 3 or sigma <= 0:
        return points.copy()
    out = gaussian_filter1d(points, sigma, axis=0, mode="nearest")
    out[0], out[-1] = points[0], points[-1]
    return out


def normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (tangent turned 90 degrees to the left), one per point."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    return np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)


def offset(points: np.ndarray, distance: float) -> np.ndarray:
    """The parallel polyline ``distance`` px to the left (negative: right)."""
    return points + distance * normals(points)


def dashes(points: np.ndarray, dash: float, gap: float, phase: float = 0.0) -> list[np.ndarray]:
    """Cut a densely sampled polyline into dashes of ``dash`` px every ``dash + gap`` px."""
    s = arc_length(points) + phase
    on = (s % (dash + gap)) < dash
    pieces, start = [], None
    for i, flag in enumerate(on):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if i - start >= 2:
                pieces.append(points[start:i])
            start = None
    if start is not None and len(points) - start >= 2:
        pieces.append(points[start:])
    return pieces


def draw(mask: np.ndarray, points: np.ndarray, thickness: float, value: int = 1) -> None:
    """Draw the polyline into a uint8 ``mask`` in place, ``thickness`` px wide
    (rounded to an odd width: a centre pixel and equal sides)."""
    if len(points) < 2:
        return
    xy = np.round(points[:, ::-1] * (1 << _SHIFT)).astype(np.int32)
    cv2.polylines(
        mask,
        [xy],
        isClosed=False,
        color=int(value),
        thickness=_cv2_thickness(thickness),
        lineType=cv2.LINE_8,
        shift=_SHIFT,
    )


def _cv2_thickness(width: float) -> int:
    """OpenCV draws ``thickness`` t >= 2 as ``2 * (t // 2) + 1`` px across, so
    an odd width ``w`` needs ``t = w - 1``."""
    half = int(np.floor((width - 1) / 2 + 0.5))
    return 1 if half < 1 else 2 * half
