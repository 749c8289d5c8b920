"""What the synthetic generator knows about one epoch before it paints pixels.

The layout step decides *materials* (asphalt, roof, meadow, ...) and surface
heights; the label map is a fixed projection of materials onto the five
classes, and the renderer turns materials into colours. Keeping the two apart
is what lets one class (``other``) hold several looks (roads, roofs, paths,
bare soil) and one look (dark green) belong to two classes (shaded grass, tree).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from novelmap_worlds.strips import BoxedPlane

CLASS_NAMES: tuple[str, ...] = ("other", "grass", "tree", "sand", "water")
OTHER, GRASS, TREE, SAND, WATER = range(len(CLASS_NAMES))


class Material(IntEnum):
    """Surface materials the renderer knows how to paint."""

    GRASS = 0
    CANOPY = 1
    SAND = 2
    WATER = 3
    ASPHALT = 4
    MARKING = 5
    GRAVEL = 6
    SOIL = 7
    ROOF = 8
    VEHICLE = 9


#: Class id of each material (index = material value).
MATERIAL_CLASS = np.array(
    [GRASS, TREE, SAND, WATER, OTHER, OTHER, OTHER, OTHER, OTHER, OTHER], dtype=np.uint8
)


@dataclass(frozen=True)
class Crowns:
    """Tree crowns as parallel arrays: centre (row, col), radius and height in px,
    species index into the appearance's palette, and a phase in [0, 1) that
    decides how early in autumn the crown turns."""

    y: np.ndarray
    x: np.ndarray
    radius: np.ndarray
    height: np.ndarray
    species: np.ndarray
    phase: np.ndarray

    def __len__(self) -> int:
        return int(self.y.size)

    def subset(self, keep: np.ndarray) -> Crowns:
        return Crowns(
            *(a[keep] for a in (self.y, self.x, self.radius, self.height, self.species, self.phase))
        )


@dataclass(frozen=True)
class Painted:
    """An object with its own colours (a roof, a car), painted in its bounding
    box: ``mask`` and ``albedo`` ``(h, w, 4)`` (RGB + NIR) start at pixel
    ``(y0, x0)`` and apply where the scene's material is ``material``."""

    y0: int
    x0: int
    mask: np.ndarray
    albedo: np.ndarray
    material: Material


@dataclass
class Scene:
    """One epoch of the synthetic site, ready to render.

    ``material`` is ``(H, W)`` uint8 (``Material``); ``surface`` the height of
    trees and buildings above ground in px (for shading and shadows);
    ``crown_id`` the index into ``crowns`` of the crown that is on top
    (-1 elsewhere); ``water_depth`` in [0, 1] (0 on land); ``wet`` in [0, 1]
    marks sand that was lake bed or surf; ``painted`` the objects with their
    own colours. The planes are read by row ranges (``plane[y0:y1]``), which
    lets them be held as ``strips.RowBlocks`` or ``strips.BoxedPlane``.
    """

    material: np.ndarray
    surface: np.ndarray
    crown_id: np.ndarray
    crowns: Crowns
    water_depth: BoxedPlane
    wet: BoxedPlane
    painted: list[Painted] = field(default_factory=list)

    @property
    def shape(self) -> tuple[int, int]:
        return self.material.shape

    def labels(self) -> np.ndarray:
        return MATERIAL_CLASS[self.material]
