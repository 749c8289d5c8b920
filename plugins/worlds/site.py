"""The synthetic site: everything that stays put between epochs, and what changes.

``build_site`` lays out the park once: relief and lake, beach, roads, a
lakeside footpath, buildings, bare patches and trees. ``rasterise`` turns the
site plus one epoch's ``Changes`` (water level, new bare ground, felled trees)
into a ``Scene``. Both epochs come from the same site, so they are aligned
pixel for pixel and differ only where the site really changed.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from novelmap_worlds import polylines
from novelmap_worlds.buildings import Building, place_buildings, rasterise_building
from novelmap_worlds.masks import bounding_box, box_shape, disc
from novelmap_worlds.noise import smooth_noise, upsample
from novelmap_worlds.parking import place_lots, rasterise_lot
from novelmap_worlds.roads import (
    ROUTE_STEP,
    Road,
    cheapest_path,
    lakeside_path,
    lattice_graph,
    plan_roads,
    route_cost,
    smooth_route,
)
from novelmap_worlds.scene import Crowns, Material, Painted, Scene
from novelmap_worlds.strips import BoxedPlane
from novelmap_worlds.terrain import COARSE, Terrain, make_terrain, shore_distance, water_depth
from novelmap_worlds.trees import forest_mask, plant_trees, stamp_canopy

NOTHING = 255  # "no built material here" in Site.built

#: Share of the map that is bare soil in both epochs (trampled spots, dirt lots).
BARE_SOIL_SHARE = 0.02
#: Share of the solitary trees felled between the epochs.
FELLED_SHARE = 0.15


@dataclass
class Site:
    """The static layout. ``built`` holds the material of paved and built
    pixels (paths, roads, markings, parking lots, cars, roofs; ``NOTHING``
    elsewhere) and ``built_surface`` the height of buildings and cars."""

    shape: tuple[int, int]
    terrain: Terrain
    water: np.ndarray
    shore: np.ndarray  # distance to the water, px (``terrain.shore_distance``)
    soil: np.ndarray
    built: np.ndarray
    built_surface: np.ndarray
    painted: list[Painted]
    roads: list[Road]
    buildings: list[Building]
    crowns: Crowns
    solitary: np.ndarray


@dataclass(frozen=True)
class Changes:
    """What differs in another epoch: the lake's level (height units), new bare
    ground, and which crowns are gone."""

    level_shift: float = 0.0
    new_soil: np.ndarray | None = None
    felled: np.ndarray | None = None


def _slope(terrain: Terrain) -> np.ndarray:
    gy, gx = np.gradient(terrain.height)
    return upsample(np.hypot(gy, gx).astype(np.float32), terrain.shape, COARSE)


def _connector(rng, cost: np.ndarray, path: Road, roads: list[Road]) -> Road | None:
    """A footpath from a point of ``path`` to the nearest road."""
    lattice = cost.shape
    start_px = path.points[int(rng.integers(len(path.points)))]

    def node(p) -> int:
        r = int(np.clip(p[0] // ROUTE_STEP, 0, lattice[0] - 1))
        c = int(np.clip(p[1] // ROUTE_STEP, 0, lattice[1] - 1))
        return r * lattice[1] + c

    targets = np.unique([node(p) for road in roads for p in road.points[::4]])
    nodes = cheapest_path(lattice_graph(cost), lattice, node(start_px), targets)
    if len(nodes) < 3:
        return None
    pts = np.vstack([start_px, smooth_route(nodes, lattice, sigma_px=24.0)[1:]])
    return Road(pts, width=float(rng.uniform(5, 7)), kind="path")


def _draw_ways(shape, roads: list[Road], paths: list[Road]) -> np.ndarray:
    """Paths, then roads and their markings, into a ``built`` material layer."""
    built = np.full(shape, NOTHING, np.uint8)
    for p in paths:
        polylines.draw(built, p.points, p.width, Material.GRAVEL)
    for road in roads:
        polylines.draw(built, road.points, road.width, Material.ASPHALT)
    for road in roads:
        for dash in polylines.dashes(road.points, dash=24.0, gap=24.0):
            polylines.draw(built, dash, 2, Material.MARKING)
        if road.kind == "main":  # solid edge lines on the main road
            for side in (-1, 1):
                polylines.draw(
                    built,
                    polylines.offset(road.points, side * (road.width / 2 - 3)),
                    2,
                    Material.MARKING,
                )
    return built


def _put_up_buildings(
    rng: np.random.Generator, roads: list[Road], occupied: np.ndarray, built: np.ndarray
) -> tuple[list[Building], np.ndarray, list[Painted]]:
    """Parking lots first (few, and they need the kerb), then buildings, drawn
    into ``built`` in place; returns the buildings, the surface height of
    everything built and the painted objects (roofs, cars)."""
    lots = place_lots(rng, roads, occupied)
    buildings = place_buildings(rng, roads, occupied)
    surface = np.zeros(built.shape, np.float32)
    painted: list[Painted] = []
    for b in buildings:
        drawn = rasterise_building(b, built.shape)
        if drawn is None:
            continue
        (y0, y1, x0, x1), mask, height, roof = drawn
        built[y0:y1, x0:x1][mask] = Material.ROOF
        np.maximum(surface[y0:y1, x0:x1], height, out=surface[y0:y1, x0:x1])
        painted.append(roof)
    for lot in lots:
        drawn = rasterise_lot(lot, built.shape)
        if drawn is None:
            continue
        (y0, y1, x0, x1), material, height, cars = drawn
        window = built[y0:y1, x0:x1]
        window[material != NOTHING] = material[material != NOTHING]
        np.maximum(surface[y0:y1, x0:x1], height, out=surface[y0:y1, x0:x1])
        painted.append(cars)
    return buildings, surface, painted


def build_site(
    rngs: dict[str, np.random.Generator],
    shape: tuple[int, int],
    water_fraction: float,
    tree_cover: float,
) -> Site:
    """Lay out the park; ``rngs`` holds one generator per part (terrain,
    roads, buildings, trees, soil) so that the parts do not shift each other."""
    terrain = make_terrain(rngs["terrain"], shape, water_fraction)
    water = terrain.water()
    dist = shore_distance(water)
    beach_max = float(terrain.beach_width.max())
    lakeside = dist < beach_max + 60.0
    # Forest first: roads prefer open ground, and later crowns keep off the roads.
    forest_allowed = dist > beach_max + 20.0
    forest = forest_mask(rngs["trees"], shape, forest_allowed, tree_cover * 1.1)
    cost = route_cost(rngs["roads"], shape, lakeside, forest, _slope(terrain))
    n_branches = int(round(max(shape) / 1100.0))
    roads = plan_roads(rngs["roads"], shape, cost, n_branches)
    paths = []
    promenade = lakeside_path(rngs["roads"], dist, beach_max + 28.0)
    if promenade is not None:
        paths.append(promenade)
        link = _connector(rngs["roads"], cost, promenade, roads)
        if link is not None:
            paths.append(link)
    built = _draw_ways(shape, roads, paths)
    sand = ~water & (dist < terrain.beach_width)
    occupied = cv2.dilate(((built != NOTHING) | water | sand).view(np.uint8), disc(4))
    buildings, built_surface, painted = _put_up_buildings(rngs["buildings"], roads, occupied, built)

    free = (built == NOTHING) & ~water & ~sand
    soil = _bare_soil(rngs["soil"], free & ~forest, BARE_SOIL_SHARE)
    obstacles = ~free | soil
    clearance = cv2.distanceTransform((~obstacles).view(np.uint8), cv2.DIST_L2, 5)
    avenue = next((r for r in roads if r.kind == "branch"), roads[0])
    crowns, solitary = plant_trees(
        rngs["trees"], forest & free, free & ~forest & ~soil, clearance, avenue
    )
    return Site(
        shape,
        terrain,
        water,
        dist,
        soil,
        built,
        built_surface,
        painted,
        roads,
        buildings,
        crowns,
        solitary,
    )


def _bare_soil(rng, allowed: np.ndarray, share: float) -> np.ndarray:
    """Irregular bare patches covering about ``share`` of the map inside ``allowed``."""
    field = smooth_noise(rng, allowed.shape, scale=14.0)
    field *= np.float32(0.35)
    field += smooth_noise(rng, allowed.shape, scale=70.0)
    return allowed & (field > _quantile_threshold(field, allowed, share))


def _quantile_threshold(field: np.ndarray, allowed: np.ndarray, share: float) -> float:
    """The value that about ``share`` of the *map* exceeds inside ``allowed``,
    estimated on every 4th row and column (the fields are smooth)."""
    values = field[::4, ::4][allowed[::4, ::4]]
    if values.size == 0:
        return float("inf")
    q = 1.0 - min(share * allowed[::4, ::4].size / values.size, 1.0)
    return float(np.quantile(values, q))


def make_changes(
    rng: np.random.Generator, site: Site, lake_change: float, bare_change: float
) -> Changes:
    """The other epoch: the lake grows or shrinks by ``lake_change`` of its area,
    about ``bare_change`` of the map turns from meadow to bare ground (a few
    blobs, like construction sites), trees inside them and a share of the
    solitary trees are felled."""
    h, w = site.shape
    shift = site.terrain.level_shift_for(lake_change) if lake_change else 0.0
    meadow = (site.built == NOTHING) & ~site.water & ~site.soil
    candidates = meadow & (site.shore > site.terrain.beach_width.max() + 40)
    new_soil = np.zeros(site.shape, bool)
    # Blob centres lie on every 8th pixel: candidates that all miss it (tiny maps) get none.
    ys, xs = np.nonzero(candidates[::8, ::8])
    if bare_change > 0 and ys.size:
        n_blobs = int(np.clip(round(h * w / 1024**2), 1, 4))
        radius = np.sqrt(bare_change * h * w / n_blobs / np.pi)
        wobble = smooth_noise(rng, site.shape, scale=max(radius / 2, 4.0))
        for _ in range(n_blobs):
            k = int(rng.integers(ys.size))
            cy, cx = ys[k] * 8 + 4, xs[k] * 8 + 4
            y0, y1 = max(int(cy - 2 * radius), 0), min(int(cy + 2 * radius) + 1, h)
            x0, x1 = max(int(cx - 2 * radius), 0), min(int(cx + 2 * radius) + 1, w)
            yy, xx = np.ogrid[y0:y1, x0:x1]
            d = np.sqrt((yy - cy) ** 2 + (xx - cx) ** 2) / radius
            new_soil[y0:y1, x0:x1] |= (d + 0.3 * wobble[y0:y1, x0:x1]) < 1.0
        new_soil &= meadow
    iy = site.crowns.y.astype(int).clip(0, h - 1)
    ix = site.crowns.x.astype(int).clip(0, w - 1)
    felled = new_soil[iy, ix] | (site.solitary & (rng.random(len(site.crowns)) < FELLED_SHARE))
    return Changes(level_shift=shift, new_soil=new_soil, felled=felled)


def _wetness(sand: np.ndarray, exposed: np.ndarray, dist: np.ndarray) -> BoxedPlane:
    """0.85 on the lake bed fallen dry, surf near the waterline, 0 elsewhere:
    only sand is ever wet, so only the box around the sand is stored."""
    box = bounding_box(sand)
    if box is None:
        return BoxedPlane(sand.shape, None, np.zeros((0, 0), np.float32))
    wet = np.zeros(box_shape(box), np.float32)
    wet[exposed[box]] = 0.85
    near = dist[box]
    surf = sand[box] & (near < 6.0)
    wet[surf] = np.maximum(wet[surf], 0.6 * np.exp(-near[surf] / 3.0))
    return BoxedPlane(sand.shape, box, wet)


def rasterise(site: Site, changes: Changes = Changes()) -> Scene:
    """The site as it looks in one epoch: materials, surface heights, crowns.

    Each full-size temporary is dropped as soon as it has served: two epochs'
    scenes and the site are held at once, so this step sets the peak memory.
    """
    terrain = site.terrain
    if changes.level_shift:
        water = terrain.water(changes.level_shift)
        dist = shore_distance(water)
    else:
        water, dist = site.water, site.shore
    exposed = site.water & ~water  # lake bed fallen dry
    sand = dist < terrain.beach_width
    sand |= exposed
    sand &= ~water
    wet = _wetness(sand, exposed, dist)
    del exposed, dist

    material = np.full(site.shape, Material.GRASS, np.uint8)
    material[site.soil] = Material.SOIL
    if changes.new_soil is not None:
        material[changes.new_soil] = Material.SOIL
    material[sand] = Material.SAND
    del sand
    material[water] = Material.WATER
    built = site.built != NOTHING
    material[built] = site.built[built]

    crowns = site.crowns if changes.felled is None else site.crowns.subset(~changes.felled)
    surface = site.built_surface.copy()
    crown_id = np.full(site.shape, -1, np.int32)
    stamp_canopy(crowns, surface, crown_id)
    # Small gaps between crowns are mapped as canopy, as an annotator would.
    closed = cv2.morphologyEx((crown_id >= 0).view(np.uint8), cv2.MORPH_CLOSE, disc(3)).view(bool)
    np.logical_not(built, out=built)  # now: not built
    closed &= built
    del built
    closed &= ~water
    material[closed] = Material.CANOPY
    del closed
    return Scene(
        material=material,
        surface=surface,
        crown_id=crown_id,
        crowns=crowns,
        water_depth=water_depth(water, terrain.lake_radius_px),
        wet=wet,
        painted=site.painted,
    )
