"""Parking lots beside the roads: asphalt, stall lines and parked cars.

Cars are small (8 x 17 px), numerous and every colour, so the ``other`` class
gets objects that are neither roads nor roofs, like the vehicles of RIT-18.
They stand 6 px tall, so they are shaded and cast short shadows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from novelmap_worlds.buildings import (
    claim,
    footprint,
    frontage,
    local_coordinates,
    rectangle_corners,
)
from novelmap_worlds.roads import Road
from novelmap_worlds.scene import Material, Painted

STALL_WIDTH = 11.0
STALL_DEPTH = 20.0
CAR_WIDTH, CAR_LENGTH, CAR_HEIGHT = 7.5, 16.5, 6.0
#: Car paints (RGB + NIR): white, silver, black, dark grey, red, blue, green.
CAR_PAINT = np.array(
    [
        [0.85, 0.85, 0.85, 0.70],
        [0.62, 0.63, 0.65, 0.52],
        [0.08, 0.08, 0.09, 0.08],
        [0.30, 0.31, 0.33, 0.24],
        [0.62, 0.10, 0.10, 0.45],
        [0.14, 0.22, 0.48, 0.20],
        [0.18, 0.32, 0.22, 0.20],
    ],
    dtype=np.float32,
)


@dataclass(frozen=True)
class Lot:
    """A lot along a road: centre, unit ``axis`` along the road, size in px,
    and the seed of which stalls are taken by which cars."""

    centre: tuple[float, float]
    axis: tuple[float, float]
    length: float
    depth: float
    seed: int

    def corners(self) -> np.ndarray:
        return rectangle_corners(self.centre, self.axis, self.length, self.depth)


def place_lots(
    rng: np.random.Generator, roads: list[Road], occupied: np.ndarray, spacing: float = 900.0
) -> list[Lot]:
    """About one lot every ``spacing`` px of road, touching the kerb."""
    out = []
    for road, point, normal, axis in frontage(rng, roads, spacing):
        stalls = int(rng.integers(5, 14))
        depth = 2 * STALL_DEPTH + 14.0  # two rows of stalls and an aisle
        centre = point + normal * (road.width / 2 + depth / 2 - 1)
        lot = Lot(
            (float(centre[0]), float(centre[1])),
            (float(axis[0]), float(axis[1])),
            stalls * STALL_WIDTH,
            depth,
            int(rng.integers(2**31)),
        )
        # The side touching the road overlaps it on purpose: no clearance test there.
        inner = rectangle_corners(lot.centre + normal * 6, lot.axis, lot.length, lot.depth - 12)
        if claim(occupied, inner, 2.0):
            out.append(lot)
    return out


def rasterise_lot(lot: Lot, shape: tuple[int, int]):
    """``(box, material patch, surface patch, car paint)`` or ``None`` off the map.

    The material patch holds ``Material`` values inside the lot and 255 outside.
    """
    fp = footprint(lot.corners(), 0.0, shape)
    if fp is None:
        return None
    box, inside = fp
    inside = inside.astype(bool)
    u, v = local_coordinates(box, lot.centre, lot.axis)
    u = u + np.float32(lot.length / 2)  # 0 .. length along the road
    half = lot.depth / 2
    material = np.where(inside, np.uint8(Material.ASPHALT), np.uint8(255))
    in_row = np.abs(v) > half - STALL_DEPTH
    line = (np.abs(np.remainder(u + 0.5, STALL_WIDTH) - 0.5) < 0.6) & in_row & inside
    material[line] = Material.MARKING
    surface = np.zeros(inside.shape, np.float32)
    paint = np.zeros(inside.shape + (4,), np.float32)
    rng = np.random.default_rng(lot.seed)
    n_stalls = int(round(lot.length / STALL_WIDTH))
    for row in (-1.0, 1.0):
        for k in range(n_stalls):
            if rng.random() < 0.45:
                continue  # empty stall
            cu = (k + 0.5) * STALL_WIDTH + rng.uniform(-1, 1)
            cv = row * (half - STALL_DEPTH / 2) + rng.uniform(-1, 1)
            car = (np.abs(u - cu) < CAR_WIDTH / 2) & (np.abs(v - cv) < CAR_LENGTH / 2) & inside
            colour = CAR_PAINT[int(rng.integers(len(CAR_PAINT)))]
            # Windscreen and rear window: dark glass bands either side of the roof.
            glass = car & (np.abs(np.abs(v - cv) - CAR_LENGTH / 4) < 1.5)
            material[car] = Material.VEHICLE
            surface[car] = CAR_HEIGHT
            paint[car] = colour
            paint[glass] = (0.10, 0.12, 0.14, 0.10)
    y0, _, x0, _ = box
    cars = Painted(int(y0), int(x0), material == Material.VEHICLE, paint, Material.VEHICLE)
    return box, material, surface, cars
