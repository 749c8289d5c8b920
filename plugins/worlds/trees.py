"""Trees: where they grow, and their crowns as a canopy height model.

Forests are patches of a fractal noise field above a quantile, so they are
connected stands with ragged edges; park trees stand alone or in loose
groups on the meadows; one road gets an avenue. Every crown is a lobed dome
stamped into the surface height map; the highest dome owns the pixel, which
gives packed canopies with visible crown boundaries.
"""

from __future__ import annotations

import numpy as np

from novelmap_worlds.noise import fractal_noise, smooth_noise, upsample
from novelmap_worlds.polylines import arc_length, normals
from novelmap_worlds.roads import Road
from novelmap_worlds.scene import Crowns
from novelmap_worlds.terrain import COARSE, coarse_shape

#: Crown radius ranges in px for the three kinds of trees.
FOREST_RADIUS = (9.0, 19.0)
PARK_RADIUS = (14.0, 26.0)
AVENUE_RADIUS = (11.0, 15.0)
N_SPECIES = 4


def forest_mask(
    rng: np.random.Generator, shape: tuple[int, int], allowed: np.ndarray, cover: float
) -> np.ndarray:
    """Forest stands covering about ``cover`` of the map, only where ``allowed``."""
    cshape = coarse_shape(shape)
    scale = float(np.clip(max(cshape) / 3.0, 6.0, 64.0))
    field = upsample(fractal_noise(rng, cshape, scale, octaves=3), shape, COARSE)
    edges = smooth_noise(rng, shape, scale=24.0)  # ragged stand edges
    edges *= np.float32(0.15)
    field += edges
    sampled, where = field[::4, ::4], allowed[::4, ::4]
    candidates = sampled[where]
    if candidates.size == 0:
        return np.zeros(shape, bool)
    share = min(cover * sampled.size / candidates.size, 1.0)
    return allowed & (field > np.quantile(candidates, 1.0 - share))


def _sample_in(rng, mask: np.ndarray, clearance: np.ndarray, n: int, radius: tuple[float, float]):
    """Up to ``n`` crowns with centres uniformly in ``mask`` whose crown fits
    inside the free space (``clearance`` = distance to the nearest obstacle).

    Centres are drawn from the mask's pixels on a 2 px lattice plus a random
    offset, which is uniform over the mask without listing every pixel.
    """
    cells = np.flatnonzero(mask[::2, ::2])
    if cells.size == 0 or n <= 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    pick = cells[rng.integers(cells.size, size=n)]
    w2 = mask[::2, ::2].shape[1]
    y = (pick // w2) * 2 + rng.uniform(0, 2, n)
    x = (pick % w2) * 2 + rng.uniform(0, 2, n)
    r = rng.uniform(*radius, n)
    h, w = mask.shape
    iy, ix = np.minimum(y.astype(int), h - 1), np.minimum(x.astype(int), w - 1)
    ok = mask[iy, ix] & (clearance[iy, ix] > 0.8 * r)
    return y[ok], x[ok], r[ok]


def _crowns(rng, y, x, r) -> Crowns:
    n = y.size
    return Crowns(
        y=y.astype(np.float32),
        x=x.astype(np.float32),
        radius=r.astype(np.float32),
        height=(r * rng.uniform(1.6, 2.4, n)).astype(np.float32),
        species=rng.choice(N_SPECIES, n, p=[0.4, 0.25, 0.2, 0.15]).astype(np.int16),
        phase=rng.uniform(0, 1, n).astype(np.float32),
    )


def concat(parts: list[Crowns]) -> Crowns:
    fields = ("y", "x", "radius", "height", "species", "phase")
    return Crowns(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))


def plant_trees(
    rng: np.random.Generator,
    forest: np.ndarray,
    meadow: np.ndarray,
    clearance: np.ndarray,
    avenue: Road | None,
) -> tuple[Crowns, np.ndarray]:
    """Forest crowns, park trees and an avenue; returns the crowns and a bool
    array marking the solitary ones (park and avenue), which may be felled."""
    mean_r = np.mean(FOREST_RADIUS)
    # ~1.6 crowns per crown area: closed canopy without a regular pattern.
    n_forest = int(1.6 * forest.sum() / (np.pi * mean_r**2)) + 1
    forest_xyr = _sample_in(rng, forest, clearance, n_forest, FOREST_RADIUS)
    # Park trees: one per ~220 x 220 px of meadow, in loose groups.
    groups = smooth_noise(rng, forest.shape, scale=160.0) > 0.4
    n_park = int(meadow.sum() / 220.0**2 * 4) + 1
    park_xyr = _sample_in(rng, meadow & groups, clearance, n_park, PARK_RADIUS)
    parts_y, parts_x, parts_r = (
        [forest_xyr[0], park_xyr[0]],
        [forest_xyr[1], park_xyr[1]],
        [forest_xyr[2], park_xyr[2]],
    )
    if avenue is not None:
        s = arc_length(avenue.points)
        at = np.arange(float(rng.uniform(10, 40)), s[-1], float(rng.uniform(45, 60)))
        idx = np.searchsorted(s, at).clip(0, len(s) - 1)
        for side in (-1.0, 1.0):
            pts = (
                avenue.points[idx] + side * (avenue.width / 2 + 14.0) * normals(avenue.points)[idx]
            )
            r = rng.uniform(*AVENUE_RADIUS, len(pts))
            h, w = forest.shape
            inside = (pts[:, 0] >= 0) & (pts[:, 0] < h) & (pts[:, 1] >= 0) & (pts[:, 1] < w)
            pts, r = pts[inside], r[inside]
            iy, ix = pts[:, 0].astype(int), pts[:, 1].astype(int)
            ok = meadow[iy, ix] & (clearance[iy, ix] > 0.7 * r)
            parts_y.append(pts[ok, 0])
            parts_x.append(pts[ok, 1])
            parts_r.append(r[ok])
    y, x, r = (np.concatenate(p) for p in (parts_y, parts_x, parts_r))
    solitary = np.zeros(y.size, bool)
    solitary[forest_xyr[0].size :] = True
    return _crowns(rng, y, x, r), solitary


def _template(reach: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Squared distance, cos(3 theta) and sin(3 theta) on a ``2 reach + 1`` square
    around its centre pixel; shared by every crown of that reach."""
    d = np.arange(-reach, reach + 1, dtype=np.float32)
    dy, dx = d[:, None], d[None, :]
    d2 = dy * dy + dx * dx
    # cos(3 theta) and sin(3 theta) without arctan: (dx + i dy)^3 / d^3.
    d3 = np.maximum(d2, 1e-6) ** 1.5
    return d2, (dx**3 - 3 * dx * dy * dy) / d3, (3 * dx * dx * dy - dy**3) / d3


def stamp_canopy(crowns: Crowns, surface: np.ndarray, crown_id: np.ndarray) -> None:
    """Stamp every crown's dome into ``surface`` (px) where it is higher than
    what is there; ``crown_id`` records which crown is on top. In place.

    A crown is ``height * sqrt(1 - (d / r)^2)`` with its radius modulated by
    three lobes, so crowns are irregular rather than perfect discs. The lobe
    orientation comes from the crown's phase, so it is the same every epoch.
    Crowns are centred on whole pixels so that the geometry of each size can
    be computed once.
    """
    h, w = surface.shape
    templates: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for i in range(len(crowns)):
        r, top = float(crowns.radius[i]), float(crowns.height[i])
        cy, cx = int(crowns.y[i]), int(crowns.x[i])
        reach = int(np.ceil(r * 1.15))
        y0, y1 = max(cy - reach, 0), min(cy + reach + 1, h)
        x0, x1 = max(cx - reach, 0), min(cx + reach + 1, w)
        if y0 >= y1 or x0 >= x1:
            continue
        if reach not in templates:
            templates[reach] = _template(reach)
        window = (slice(y0 - cy + reach, y1 - cy + reach), slice(x0 - cx + reach, x1 - cx + reach))
        d2, cos3, sin3 = (t[window] for t in templates[reach])
        angle = 2 * np.pi * float(crowns.phase[i])
        radius = r * (1 + 0.12 * (np.cos(angle) * cos3 + np.sin(angle) * sin3))
        dome = np.sqrt(np.maximum(1 - d2 / (radius * radius), 0)) * top
        win_s, win_id = surface[y0:y1, x0:x1], crown_id[y0:y1, x0:x1]
        higher = dome > win_s
        win_s[higher] = dome[higher]
        win_id[higher] = i
