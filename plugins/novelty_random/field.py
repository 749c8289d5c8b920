"""A smooth random field over the whole map, sampled on a patch grid.

White noise, one standard-normal value per patch, is smoothed with a Gaussian
of standard deviation ``length_scale`` cells (``length_scale * patch_grid``
patches) and min-max scaled to ``[0, 1]`` over the whole map. Because the
field is drawn for the map, not per cell, patches on either side of a cell
border are as correlated as any two neighbouring patches, and the heatmap of
a cell has gradients the planner can follow. Smoothing white noise with a
Gaussian of width ``s`` gives a stationary field with correlation
``exp(-r^2 / (4 s^2))`` at distance ``r`` (away from the map's edges).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

from novelmap.api import UserError


def random_field(
    grid_shape: tuple[int, int], patch_grid: int, length_scale: float, seed: int
) -> np.ndarray:
    """``(rows * patch_grid, cols * patch_grid)`` float64 field in ``[0, 1]``.

    A pure function of its arguments. ``length_scale`` 0 gives white noise. A
    field with a single value (one patch) is constant 0.5.
    """
    rows, cols = grid_shape
    if rows < 1 or cols < 1 or patch_grid < 1:
        raise UserError(
            f"random field: expected a grid of >= 1 x 1 cells and patch_grid >= 1, "
            f"got {rows} x {cols} cells, patch_grid {patch_grid}"
        )
    if not length_scale >= 0:
        raise UserError(f"random field: length_scale must be >= 0 cells, got {length_scale}")
    noise = np.random.default_rng(seed).standard_normal((rows * patch_grid, cols * patch_grid))
    # Reflecting (not wrapping) at the map's edges: opposite edges must not correlate.
    field = gaussian_filter(noise, sigma=length_scale * patch_grid, mode="reflect")
    lo, hi = field.min(), field.max()
    if hi - lo <= 0:
        return np.full(field.shape, 0.5)
    return (field - lo) / (hi - lo)
