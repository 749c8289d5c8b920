"""The ground: a fractal height field with one lake carved into it, and its beach.

Smooth fields live on a coarse lattice (``COARSE`` px per node) and are
upsampled; only the shoreline gets pixel-scale detail. The lake is the
connected low region around one seeded basin, with its water level chosen so
that it covers the requested share of the map, so water is rare *and* in one
place, as the lake in the RIT-18 survey is.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from novelmap_worlds.masks import bounding_box, box_shape, largest_component
from novelmap_worlds.noise import fractal_noise, smooth_noise, upsample
from novelmap_worlds.strips import BoxedPlane

COARSE = 8
#: Shoreline wiggle, in px: how far pixel-scale noise moves the waterline.
SHORE_WIGGLE_PX = 4.0
#: Distances to the shore are exact up to this many px and capped beyond:
#: nothing the generator does looks further from the water than that.
SHORE_REACH = 320
#: Distance of the water level from a spill point, in relief units (std 1).
SADDLE_MARGIN = 0.03


def coarse_shape(shape: tuple[int, int], step: int = COARSE) -> tuple[int, int]:
    return -(-shape[0] // step), -(-shape[1] // step)


def _component(mask: np.ndarray, seed: tuple[int, int]) -> np.ndarray:
    """The 8-connected component of ``mask`` that holds ``seed`` (empty if off)."""
    if not mask[seed]:
        return np.zeros_like(mask)
    labels, _ = ndimage.label(mask, structure=np.ones((3, 3), bool))
    return labels == labels[seed]


@dataclass
class Terrain:
    """The site's relief and its lake.

    ``lake_field`` is coarse, positive under water and negative on land, and
    only the lake's own basin is ever positive: other hollows of the height
    field are folded up so that they stay dry at any water level.
    """

    shape: tuple[int, int]
    height: np.ndarray  # coarse relief, unit std
    lake_field: np.ndarray  # coarse, > 0 under water
    shore_noise: np.ndarray  # full resolution, in height units
    beach_width: np.ndarray  # full resolution, px
    lake_radius_px: float

    def water(self, level_shift: float = 0.0) -> np.ndarray:
        """Full-resolution lake mask with the water level raised by ``level_shift``
        (height units; negative lowers it). Always one connected lake."""
        return _lake_mask(self.lake_field, self.shore_noise, self.shape, level_shift)

    def level_shift_for(self, area_change: float) -> float:
        """Level shift that changes the lake's area by the relative ``area_change``
        (``-0.3``: a third smaller), found by bisection on the coarse field."""
        area = float((self.lake_field > 0).sum())
        target = max(area * (1.0 + area_change), 1.0)
        lo, hi = -float(self.lake_field.max()), float(-self.lake_field.min())
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if float((self.lake_field + mid > 0).sum()) < target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)


def _lake_mask(
    lake_field: np.ndarray, shore_noise: np.ndarray, shape: tuple[int, int], level_shift: float
) -> np.ndarray:
    """Full-resolution lake at ``level_shift``: the coarse field is upsampled
    only in a box around the lake (2 coarse cells of margin keep the box edge
    out of the interpolation), the shore noise added, and the largest
    connected piece kept, so there is exactly one lake."""
    water = np.zeros(shape, bool)
    coarse = lake_field + np.float32(level_shift)
    box = bounding_box(coarse > 0, pad=2)
    if box is None:
        return water
    crop = upsample(coarse[box], (box_shape(box)[0] * COARSE, box_shape(box)[1] * COARSE), COARSE)
    y0, x0 = box[0].start * COARSE, box[1].start * COARSE
    y1, x1 = min(y0 + crop.shape[0], shape[0]), min(x0 + crop.shape[1], shape[1])
    crop = crop[: y1 - y0, : x1 - x0] + shore_noise[y0:y1, x0:x1]
    water[y0:y1, x0:x1] = largest_component(crop > 0)
    return water


def _carve_lake(
    rng: np.random.Generator, height: np.ndarray, area_fraction: float
) -> tuple[np.ndarray, float]:
    """Coarse lake field and its radius in coarse cells.

    A Gaussian basin at a seeded spot in the middle half of the map pulls the
    relief down; the lake is the connected region below the water level that
    holds the basin's deepest point, and bisection picks the level that gives
    ``area_fraction`` of the map.
    """
    ch, cw = height.shape
    cy, cx = rng.uniform(0.3, 0.7) * ch, rng.uniform(0.3, 0.7) * cw
    radius = max(np.sqrt(area_fraction * ch * cw / np.pi), 1.0)
    yy, xx = np.ogrid[0:ch, 0:cw]
    d2 = (yy - cy) ** 2 + (xx - cx) ** 2
    relief = height - 3.0 * np.exp(-d2 / (2.0 * (1.3 * radius) ** 2)).astype(np.float32)
    inside = np.where(d2 <= radius**2, relief, np.inf)
    seed = np.unravel_index(int(np.argmin(inside)), relief.shape)
    target = area_fraction * ch * cw
    lo, hi = float(relief[seed]), float(relief.max()) + 1e-3
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if _component(relief < mid, seed).sum() < target:
            lo = mid
        else:
            hi = mid
    # The area jumps where the lake spills over a saddle into the next hollow.
    # Take the side of the jump closer to the target, and stay a little away
    # from the saddle so that shoreline noise cannot open or close the spill.
    below, above = _component(relief < lo, seed).sum(), _component(relief < hi, seed).sum()
    level = lo - SADDLE_MARGIN if abs(below - target) <= abs(above - target) else hi + SADDLE_MARGIN
    level = max(level, float(relief[seed]) + 1e-3)
    lake = _component(relief < level, seed)
    depth = (level - relief).astype(np.float32)
    # Fold every other hollow up: positive only in the lake, continuous at its shore.
    return np.where(lake, depth, -np.abs(depth)).astype(np.float32), float(radius)


def _shore_slope(lake_field: np.ndarray) -> float:
    """Typical steepness of the lake field at the shore, per full-res px."""
    gy, gx = np.gradient(lake_field)
    steep = np.hypot(gy, gx)
    shore = np.abs(lake_field) < np.quantile(np.abs(lake_field), 0.05)
    return float(np.median(steep[shore])) / COARSE if shore.any() else 1.0 / COARSE


def make_terrain(
    rng: np.random.Generator, shape: tuple[int, int], water_fraction: float
) -> Terrain:
    cshape = coarse_shape(shape)
    # Landforms about half the map across, but never finer than ~100 px or
    # coarser than ~1.5 km-ish (1536 px): small maps still get a real basin.
    scale = float(np.clip(max(cshape) / 2.0, 12.0, 192.0))
    height = fractal_noise(rng, cshape, scale, octaves=4)
    lake_field, radius = _carve_lake(rng, height, water_fraction)
    slope = _shore_slope(lake_field)
    shore_noise = smooth_noise(rng, shape, scale=10.0)
    shore_noise *= np.float32(SHORE_WIGGLE_PX * slope)
    radius_px = radius * COARSE
    # Beaches: widest where a smooth modulation peaks, absent along part of the
    # shore, always present somewhere (the modulation is normalised on the
    # shore). Only the box around the lake can hold sand, so only it is drawn;
    # its margin leaves room for a lake that doubles in another epoch.
    base = float(np.clip(0.25 * radius_px, 8.0, 110.0))
    water = _lake_mask(lake_field, shore_noise, shape, 0.0)
    beach_width = np.zeros(shape, np.float32)
    box = bounding_box(water, pad=int(1.4 * base + 0.5 * radius_px) + 2)
    if box is not None:
        modulation = smooth_noise(rng, box_shape(box), scale=max(radius_px, 16.0))
        local = np.ascontiguousarray(water[box]).view(np.uint8)
        ring = cv2.dilate(local, np.ones((5, 5), np.uint8)).view(bool) & ~water[box]
        lo, hi = (
            (float(modulation[ring].min()), float(modulation[ring].max()))
            if ring.any()
            else (0.0, 1.0)
        )
        u = (modulation - np.float32(lo)) / np.float32(max(hi - lo, 1e-6))
        beach_width[box] = np.float32(base) * np.clip(-0.2 + 1.6 * u, 0.0, 1.4)
    return Terrain(shape, height, lake_field, shore_noise, beach_width, radius_px)


def shore_distance(water: np.ndarray) -> np.ndarray:
    """Distance in px of every land pixel to the nearest water (0 in water),
    capped at ``SHORE_REACH``. Computed in a box that holds the lake plus the
    reach: every water pixel is inside, so distances in the box are exact."""
    out = np.full(water.shape, np.float32(SHORE_REACH))
    box = bounding_box(water, pad=SHORE_REACH)
    if box is None:
        return out
    land = np.ascontiguousarray(~water[box])
    out[box] = np.minimum(cv2.distanceTransform(land.view(np.uint8), cv2.DIST_L2, 5), SHORE_REACH)
    return out


def water_depth(water: np.ndarray, lake_radius_px: float) -> BoxedPlane:
    """Relative depth in [0, 1): shallow at the shore, deep in the middle
    (0 on land, so only the lake's box is stored)."""
    box = bounding_box(water, pad=1)
    if box is None:
        return BoxedPlane(water.shape, None, np.zeros((0, 0), np.float32))
    inner = cv2.distanceTransform(np.ascontiguousarray(water[box]).view(np.uint8), cv2.DIST_L2, 5)
    scale = np.float32(max(0.35 * lake_radius_px, 4.0))
    return BoxedPlane(water.shape, box, 1.0 - np.exp(-inner / scale))
