"""Buildings along the roads: rotated footprints with gable, hip or flat roofs.

Each building faces the road it stands by (its long side parallel to the
road), is set back from the kerb, and is rejected if its footprint touches
anything already placed (water, beach, roads, paths, other buildings). Roofs
are painted in their own bounding boxes, so a map with a hundred buildings
costs a hundred small arrays, not a hundred full-size ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from novelmap_worlds import polylines
from novelmap_worlds.roads import Road
from novelmap_worlds.scene import Material, Painted

#: Roof colours (RGB + NIR). Tiles, slate, bitumen, concrete, weathered copper:
#: the last one is green-grey on purpose, close to some vegetation.
ROOF_ALBEDO = np.array(
    [
        [0.62, 0.30, 0.22, 0.42],
        [0.52, 0.27, 0.20, 0.38],
        [0.30, 0.30, 0.33, 0.25],
        [0.22, 0.21, 0.22, 0.16],
        [0.64, 0.63, 0.60, 0.48],
        [0.40, 0.48, 0.42, 0.30],
    ],
    dtype=np.float32,
)
ROOF_KINDS = ("gable", "hip", "flat")


@dataclass(frozen=True)
class Building:
    """A rectangular building: centre ``(row, col)``, unit ``axis`` along its
    length, ``length`` x ``depth`` px, wall ``height`` px, roof kind and colour,
    and the seed of its roof details (so both epochs paint the same roof)."""

    centre: tuple[float, float]
    axis: tuple[float, float]
    length: float
    depth: float
    height: float
    roof: str
    colour: int
    seed: int

    def corners(self) -> np.ndarray:
        return rectangle_corners(self.centre, self.axis, self.length, self.depth)


def footprint(corners: np.ndarray, grow: float, shape: tuple[int, int]):
    """Bounding box ``(y0, y1, x0, x1)`` and the filled footprint (uint8) inside it,
    enlarged by about ``grow`` px; ``None`` if any corner leaves the map."""
    centre = corners.mean(axis=0)
    half_diagonal = max(float(np.linalg.norm(corners - centre, axis=1).min()), 1.0)
    c = centre + (corners - centre) * (1 + grow / half_diagonal)
    if (
        c[:, 0].min() < 0
        or c[:, 1].min() < 0
        or c[:, 0].max() >= shape[0]
        or c[:, 1].max() >= shape[1]
    ):
        return None
    y0, x0 = np.floor(c.min(axis=0)).astype(int)
    y1, x1 = np.minimum(np.ceil(c.max(axis=0)).astype(int) + 1, shape)
    patch = np.zeros((y1 - y0, x1 - x0), np.uint8)
    local = np.round((c - [y0, x0])[:, ::-1] * 16).astype(np.int32)
    cv2.fillConvexPoly(patch, local, 1, lineType=cv2.LINE_8, shift=4)
    return (y0, y1, x0, x1), patch


def rectangle_corners(centre, axis, length: float, depth: float) -> np.ndarray:
    """Corners of a ``length`` x ``depth`` rectangle whose long side runs along ``axis``."""
    (cy, cx), (ty, tx) = centre, axis
    ny, nx = -tx, ty
    hl, hd = length / 2, depth / 2
    return np.array(
        [
            [cy + sl * hl * ty + sd * hd * ny, cx + sl * hl * tx + sd * hd * nx]
            for sl, sd in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
    )


def frontage(rng: np.random.Generator, roads: list[Road], spacing: float):
    """Candidate plots along the roads (not footpaths), about every ``spacing``
    px on a random side: yields ``(road, point, outward normal, axis along the road)``."""
    for road in roads:
        if road.kind == "path":
            continue
        s = polylines.arc_length(road.points)
        normal = polylines.normals(road.points)
        pos = float(rng.uniform(0, spacing))
        while pos < s[-1]:
            i = min(int(np.searchsorted(s, pos)), len(s) - 1)
            side = 1.0 if rng.random() < 0.5 else -1.0
            n = normal[i] * side
            yield road, road.points[i], n, np.array([-normal[i][1], normal[i][0]])
            pos += float(rng.uniform(0.6, 1.4)) * spacing


def claim(occupied: np.ndarray, corners: np.ndarray, clearance: float) -> bool:
    """Mark the footprint plus ``clearance`` in ``occupied`` if it is inside
    the map and free; return whether it was."""
    fp = footprint(corners, clearance, occupied.shape)
    if fp is None:
        return False
    (y0, y1, x0, x1), ring = fp
    if (occupied[y0:y1, x0:x1] & ring).any():
        return False
    occupied[y0:y1, x0:x1] |= ring
    return True


def place_buildings(
    rng: np.random.Generator, roads: list[Road], occupied: np.ndarray, spacing: float = 110.0
) -> list[Building]:
    """Buildings along every road, one candidate every ~``spacing`` px.

    ``occupied`` (uint8, full map) is updated in place with each footprint and
    a clearance ring, so later buildings keep their distance.
    """
    out: list[Building] = []
    for road, point, normal, axis in frontage(rng, roads, spacing):
        length, depth = float(rng.uniform(50, 120)), float(rng.uniform(40, 80))
        setback = road.width / 2 + float(rng.uniform(14, 34)) + depth / 2
        centre = point + normal * setback
        building = Building(
            (float(centre[0]), float(centre[1])),
            (float(axis[0]), float(axis[1])),
            length,
            depth,
            float(rng.uniform(22, 40)),
            ROOF_KINDS[int(rng.choice(3, p=[0.45, 0.3, 0.25]))],
            int(rng.integers(len(ROOF_ALBEDO))),
            int(rng.integers(2**31)),
        )
        if claim(occupied, building.corners(), 10.0):
            out.append(building)
    return out


def local_coordinates(box, centre, axis) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres of ``box`` in a rectangle's own frame: ``u`` along
    ``axis`` and ``v`` across it, both from ``centre``, in px."""
    y0, y1, x0, x1 = box
    dy = np.arange(y0, y1, dtype=np.float32)[:, None] + np.float32(0.5 - centre[0])
    dx = np.arange(x0, x1, dtype=np.float32)[None, :] + np.float32(0.5 - centre[1])
    u = dy * np.float32(axis[0]) + dx * np.float32(axis[1])
    v = dx * np.float32(axis[0]) - dy * np.float32(axis[1])
    return u, v


def rasterise_building(
    b: Building, shape: tuple[int, int]
) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray, Painted] | None:
    """Bounding box, footprint mask, surface height and roof patch of ``b``.

    Roof height over the footprint: gable = ridge along the length, hip = the
    ridge also falls towards both ends, flat = level with a few roof units
    (vents, air handlers) that cast their own little shadows.
    """
    fp = footprint(b.corners(), 0.0, shape)
    if fp is None:
        return None
    (y0, y1, x0, x1), mask = fp
    mask = mask.astype(bool)
    rng = np.random.default_rng(b.seed)
    u, v = local_coordinates((y0, y1, x0, x1), b.centre, b.axis)
    half_l, half_d = b.length / 2, b.depth / 2
    across = np.clip(1 - np.abs(v) / half_d, 0, 1)
    colour = ROOF_ALBEDO[b.colour]
    if b.roof == "flat":
        height = np.full(mask.shape, b.height, np.float32)
        shade = 1 + 0.04 * rng.standard_normal(mask.shape).astype(np.float32)
        for _ in range(int(rng.integers(1, 4))):  # roof units
            cu, cv = rng.uniform(-0.6, 0.6) * half_l, rng.uniform(-0.5, 0.5) * half_d
            su, sv = rng.uniform(3, 8), rng.uniform(3, 6)
            unit = (np.abs(u - cu) < su) & (np.abs(v - cv) < sv)
            height[unit] += 3.0
            shade[unit] = 1.15
        albedo = colour * shade[..., None]
    else:
        rise = across * (0.35 * b.depth)
        if b.roof == "hip":
            rise = np.minimum(rise, np.clip((half_l - np.abs(u)), 0, None) * 0.7)
        height = (b.height + rise).astype(np.float32)
        # Tile courses run parallel to the eaves: stripes across the slope.
        tiles = 1 + 0.07 * np.sin(2 * np.pi * np.abs(v) / 4.5).astype(np.float32)
        ridge = np.where(np.abs(v) < 1.5, 0.85, 1.0).astype(np.float32)
        albedo = colour * (tiles * ridge)[..., None]
    height = np.where(mask, height, 0).astype(np.float32)
    patch = Painted(int(y0), int(x0), mask, albedo.astype(np.float32), Material.ROOF)
    return (y0, y1, x0, x1), mask, height, patch
