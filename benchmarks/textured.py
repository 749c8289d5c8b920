"""A seeded textured test map for timing the segmenter (moved from ``novelmap_segmenter_fcn.benchmark``).

Classes differ mainly in texture (their mean colours are close), so a
segmenter has to learn texture, as it does on real aerial images. Nothing is
downloaded; the map is drawn from the seed.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData

N_CLASSES = 4


def textured_map(size: int, rng: np.random.Generator, blob: float = 48.0) -> MapData:
    """A ``size x size`` 3-band map with 4 classes in smooth blobs:
    0 smooth, 1 stripes, 2 speckle, 3 blocks; colours differ by only 0.05."""
    field = ndimage.gaussian_filter(rng.standard_normal((N_CLASSES, size, size)), (0, blob, blob))
    labels = field.argmax(axis=0).astype(np.int64)
    yy, xx = np.mgrid[0:size, 0:size]
    textures = np.stack(
        [
            0.03 * ndimage.gaussian_filter(rng.standard_normal((size, size)), 6) * 20,
            0.25 * np.sin(2 * np.pi * (xx + yy) / 12.0),
            0.25 * np.tanh(ndimage.gaussian_filter(rng.standard_normal((size, size)), 1.0) * 4),
            0.25 * np.sign(np.sin(2 * np.pi * xx / 24.0) * np.sin(2 * np.pi * yy / 24.0)),
        ]
    )
    texture = np.take_along_axis(textures, labels[None], axis=0)[0]
    base = 0.5 + 0.05 * (np.arange(N_CLASSES)[:, None] - 1.5) * np.array([1.0, -0.5, 0.3])
    image = base[labels] + texture[..., None] * np.array([1.0, 0.9, 0.8])
    image += 0.03 * rng.standard_normal(image.shape)
    return MapData(np.clip(image, 0, 1).astype(np.float32), labels)


def random_pool(
    grid: Grid, data: MapData, n: int, rng: np.random.Generator
) -> tuple[list[Cell], np.ndarray, np.ndarray]:
    """``n`` distinct random cells of ``grid``, their images and labels (ignore index 255)."""
    cells = list(grid.cells())
    pick = sorted(rng.choice(len(cells), size=min(n, len(cells)), replace=False))
    chosen = [cells[i] for i in pick]
    return chosen, grid.stack_images(data, chosen), grid.stack_labels(data, chosen, 255)
