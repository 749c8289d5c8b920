"""Georeferenced outputs of one mission, for GIS tools and ground stations.

``write_mission_geodata`` writes, for a world whose survey carries an affine
transform (``World.transform``, and usually ``World.crs``), into the
mission's folder ``missions/NNN/`` (see ``docs/outputs.md``):

``prediction.tif``
    The segmenter's class ids (uint8) over the grid's extent, in the survey's
    CRS and transform, with a colour table of the class colours
    (``novelmap.geo.palette``), nodata 255 (outside the map, with
    ``border: pad``), class names as ``class_<id>`` tags, and
    ``prediction.qml`` beside it: a QGIS style with the class names in the
    legend, which QGIS loads with the raster. Only when the map evaluated is
    the survey: the test map has no georeferencing of its own in ``World``.
``novelty.tif``
    The patch novelty field (float32, nodata NaN) under the model refitted
    after the mission, what the next mission plans on: ``rows * h`` x
    ``cols * w`` patches over the grid's extent, so its transform is the
    survey's scaled by ``cell_size / w`` across and ``cell_size / h`` down.
    The patch field rather than the cell means: it is what the estimators
    output, and the cell mean is its block average. Patches wholly outside the
    map are NaN.
``path.geojson``
    The flown path (a LineString through the cell centres; a Point for a path
    of one cell) and one Polygon footprint per collected cell, in the survey's
    CRS, named by a ``crs`` member as GeoJSON 2008 did: RFC 7946 allows WGS84
    lon/lat only, but a survey's projected coordinates are exact and are what
    the orthomosaic uses, and GDAL, QGIS and geopandas read the member.
``path.wgs84.geojson``, ``path.plan``
    The same features in RFC 7946 WGS84 lon/lat, and a QGroundControl mission
    (``novelmap.geo.qgc_plan``) through the same cell centres, when the CRS can be
    transformed to WGS84: skipped without a CRS or for a local (engineering)
    one. For the lawnmower baselines the plan is a flight to repeat for real;
    for adaptive planners it records what was flown, since their next move
    depends on what the camera sees.

Cell ``(r, c)`` covers pixel rows ``r*S .. (r+1)*S`` and columns
``c*S .. (c+1)*S`` (``S`` the cell size); its centre is pixel
``x = (c + 0.5) * S, y = (r + 0.5) * S``, mapped through the affine transform
(pixel corners, as in rasterio). Every file is written to a temporary name in
the folder and renamed into place (``novelmap.rundir.results.atomic_write``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.geo.palette import class_palette, ignore_colour
from novelmap.geo.qgc_plan import qgc_plan
from novelmap.interfaces import Cell, World
from novelmap.rundir.results import atomic_write, json_safe, write_json, write_text

NODATA_CLASS = 255
#: GeoTIFFs larger than this many pixels a side get internal overviews (faster in QGIS).
OVERVIEW_MIN_PX = 1024
WGS84 = "EPSG:4326"


# -- georeference ---------------------------------------------------------------------


def survey_affine(world: World):
    """The survey's transform as an ``affine.Affine``; ``None`` without one."""
    from affine import Affine

    if world.transform is None:
        return None
    try:
        values = [float(v) for v in world.transform]
    except (TypeError, ValueError):
        values = []
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise UserError(
            f"world {world.name!r}: transform must be six finite numbers (a, b, c, d, e, f), "
            f"got {world.transform!r}"
        )
    a, b, _, d, e, _ = values
    if a * e - b * d == 0:
        raise UserError(
            f"world {world.name!r}: transform {tuple(values)} is singular (a*e - b*d = 0)"
        )
    return Affine(*values)


def survey_crs(world: World):
    """The survey's CRS as a ``rasterio.crs.CRS``; ``None`` without one."""
    from rasterio.crs import CRS
    from rasterio.errors import CRSError

    if world.crs is None or not str(world.crs).strip():
        return None
    try:
        return CRS.from_user_input(world.crs)
    except CRSError as exc:
        raise UserError(
            f"world {world.name!r}: crs {str(world.crs)[:80]!r} is not a coordinate "
            f"reference system GDAL knows ({str(exc)[:120]})"
        ) from None


def _crs_member(crs) -> dict[str, Any]:
    """The GeoJSON 2008 ``crs`` member naming ``crs`` (an OGC URN where it has an EPSG code)."""
    epsg = crs.to_epsg()
    if epsg == 4326:
        name = "urn:ogc:def:crs:OGC:1.3:CRS84"  # lon/lat order, as the coordinates are
    elif epsg is not None:
        name = f"urn:ogc:def:crs:EPSG::{epsg}"
    else:
        name = crs.to_wkt()
    return {"type": "name", "properties": {"name": name}}


def _to_wgs84(crs, xs: list[float], ys: list[float]) -> tuple[list[float], list[float]] | None:
    """``(lons, lats)`` of the points, or ``None`` when ``crs`` has no way to WGS84."""
    from rasterio.warp import transform

    if crs is None or not (crs.is_geographic or crs.is_projected):
        return None
    try:
        lons, lats = transform(crs, WGS84, xs, ys)
    except Exception:  # noqa: BLE001  (PROJ finds no operation: a CRS with no tie to the Earth)
        return None
    lons, lats = np.asarray(lons, dtype=np.float64), np.asarray(lats, dtype=np.float64)
    ok = np.isfinite(lons) & np.isfinite(lats) & (np.abs(lons) <= 180) & (np.abs(lats) <= 90)
    return (lons.tolist(), lats.tolist()) if ok.all() else None


# -- cell geometry ----------------------------------------------------------------------------


def _apply(affine, x: float, y: float) -> tuple[float, float]:
    """Map coordinates of pixel position ``(x, y)`` (columns, rows from the top-left corner)."""
    return (
        float(affine.a * x + affine.b * y + affine.c),
        float(affine.d * x + affine.e * y + affine.f),
    )


def _scaled(affine, sx: float, sy: float):
    """``affine`` for pixels ``sx`` x ``sy`` times as large (width x height)."""
    from affine import Affine

    a, b, c, d, e, f = tuple(affine)[:6]
    return Affine(a * sx, b * sy, c, d * sx, e * sy, f)


def cell_centre(affine, cell: tuple[int, int], cell_size: int) -> tuple[float, float]:
    """Map coordinates ``(x, y)`` of a cell's centre."""
    r, c = cell
    return _apply(affine, (c + 0.5) * cell_size, (r + 0.5) * cell_size)


def cell_ring(affine, cell: tuple[int, int], cell_size: int) -> list[tuple[float, float]]:
    """A cell's footprint as a closed ring in map coordinates (5 points)."""
    r, c = cell
    s = cell_size
    corners = [
        (c * s, r * s),
        ((c + 1) * s, r * s),
        ((c + 1) * s, (r + 1) * s),
        (c * s, (r + 1) * s),
    ]
    ring = [_apply(affine, x, y) for x, y in corners]
    return [*ring, ring[0]]  # type: ignore[list-item]


def _counter_clockwise(ring: list[list[float]]) -> list[list[float]]:
    """The ring with its points counter-clockwise (RFC 7946's right-hand rule)."""
    area = sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:], strict=False))
    return ring if area >= 0 else ring[::-1]


def _features(
    affine,
    grid: Grid,
    path: Sequence[tuple[int, int]],
    collected: Sequence[tuple[int, int]],
    cell_novelty: np.ndarray | None,
    planner: str,
    mission: int,
) -> list[dict[str, Any]]:
    s = grid.cell_size
    centres = [list(cell_centre(affine, c, s)) for c in path]
    if len(centres) > 1:
        line: dict[str, Any] = {"type": "LineString", "coordinates": centres}
    else:
        line = {"type": "Point", "coordinates": centres[0]}
    features = [
        {
            "type": "Feature",
            "geometry": line,
            "properties": {
                "kind": "path",
                "mission": mission,
                "planner": planner,
                "moves": len(path) - 1,
                "cells_visited": len({tuple(c) for c in path}),
                "start_row": int(path[0][0]),
                "start_col": int(path[0][1]),
            },
        }
    ]
    for order, cell in enumerate(collected, 1):
        r, c = int(cell[0]), int(cell[1])
        novelty = None
        if cell_novelty is not None and np.shape(cell_novelty) == grid.shape:
            novelty = float(cell_novelty[r, c])
        ring = _counter_clockwise([list(p) for p in cell_ring(affine, (r, c), s)])
        features.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [ring]},
                "properties": {
                    "kind": "footprint",
                    "row": r,
                    "col": c,
                    "order": order,
                    "mission": mission,
                    "planner": planner,
                    "novelty_after": novelty,
                },
            }
        )
    return features


def _wgs84_features(crs, features: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
    """``features`` with every coordinate in WGS84 lon/lat; ``None`` when impossible."""
    flat: list[list[float]] = []
    for f in features:
        g = f["geometry"]
        if g["type"] == "Point":
            flat.append(g["coordinates"])
        elif g["type"] == "LineString":
            flat.extend(g["coordinates"])
        else:
            flat.extend(p for ring in g["coordinates"] for p in ring)
    moved = _to_wgs84(crs, [p[0] for p in flat], [p[1] for p in flat])
    if moved is None:
        return None
    points = iter(zip(*moved, strict=True))
    out = []
    for f in features:
        g = f["geometry"]
        if g["type"] == "Point":
            geometry = {"type": "Point", "coordinates": list(next(points))}
        elif g["type"] == "LineString":
            coords = [list(next(points)) for _ in g["coordinates"]]
            geometry = {"type": "LineString", "coordinates": coords}
        else:
            rings = [
                _counter_clockwise([list(next(points)) for _ in ring]) for ring in g["coordinates"]
            ]
            geometry = {"type": "Polygon", "coordinates": rings}
        out.append({**f, "geometry": geometry})
    return out


# -- rasters --------------------------------------------------------------------------------


def _write_geotiff(
    path: Path,
    array: np.ndarray,
    *,
    crs,
    affine,
    nodata: float,
    tags: dict[str, Any],
    description: str,
    colormap: dict[int, tuple[int, int, int, int]] | None = None,
    resampling: str = "nearest",
) -> Path:
    """One band to ``path``: built in memory, then renamed into place (``atomic_write``)."""
    from rasterio.enums import Resampling
    from rasterio.io import MemoryFile

    height, width = array.shape
    profile: dict[str, Any] = {
        "driver": "GTiff",
        "height": height,
        "width": width,
        "count": 1,
        "dtype": array.dtype.name,
        "crs": crs,
        "transform": affine,
        "nodata": nodata,
        "compress": "deflate",
    }
    if min(height, width) >= 256:
        profile.update(tiled=True, blockxsize=256, blockysize=256)
    with MemoryFile() as memfile:
        with memfile.open(**profile) as dst:
            dst.write(array, 1)
            if colormap is not None:
                dst.write_colormap(1, colormap)
            dst.set_band_description(1, description)
            dst.update_tags(**{k: str(v) for k, v in tags.items()})
            factors = [f for f in (2, 4, 8, 16, 32) if max(height, width) / f >= 256]
            if max(height, width) > OVERVIEW_MIN_PX and factors:
                dst.build_overviews(factors, getattr(Resampling, resampling))
                dst.update_tags(ns="rio_overview", resampling=resampling)
        data = memfile.read()
    atomic_write(path, lambda fh: fh.write(data), mode="wb")
    return path


def _qml(palette: Sequence[tuple[int, int, int]], class_names: Sequence[str]) -> str:
    """A QGIS style: a paletted renderer with the class names as the legend's labels."""
    entries = "\n".join(
        f'        <paletteEntry value="{i}" color="#{r:02x}{g:02x}{b:02x}" alpha="255" '
        f"label={quoteattr(name)}/>"
        for i, (name, (r, g, b)) in enumerate(zip(class_names, palette, strict=True))
    )
    return (
        "<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>\n"
        '<qgis version="3.28" styleCategories="Symbology">\n'
        "  <pipe>\n"
        '    <rasterrenderer type="paletted" band="1" opacity="1" alphaBand="-1" nodataColor="">\n'
        "      <colorPalette>\n"
        f"{entries}\n"
        "      </colorPalette>\n"
        "    </rasterrenderer>\n"
        "  </pipe>\n"
        "</qgis>\n"
    )


def _patch_field(
    grid: Grid, patch_novelty: np.ndarray | None, cell_novelty: np.ndarray
) -> tuple[np.ndarray, int, int]:
    """The field to write and its patches per cell ``(h, w)``: the patch field when it
    tiles the grid, else the cell novelty (one value per cell)."""
    if patch_novelty is not None and np.ndim(patch_novelty) == 2:
        fh, fw = np.shape(patch_novelty)
        if fh and fw and fh % grid.rows == 0 and fw % grid.cols == 0:
            return np.asarray(patch_novelty, dtype=np.float32), fh // grid.rows, fw // grid.cols
    if np.shape(cell_novelty) != grid.shape:
        raise ValueError(
            f"geodata: cell novelty of shape {np.shape(cell_novelty)} does not match the "
            f"{grid.cols} x {grid.rows} grid (width x height)"
        )
    return np.asarray(cell_novelty, dtype=np.float32), 1, 1


# -- the mission ---------------------------------------------------------------------------------


def write_mission_geodata(
    mission_dir: Path,
    world: World,
    grid: Grid,
    prediction: np.ndarray | None,
    cell_novelty: np.ndarray,
    patch_novelty: np.ndarray | None,
    path: list[Cell],
    collected: list[Cell],
    planner: str,
    mission: int,
    evaluated: str,
    *,
    altitude_m: float = 50.0,
) -> list[Path]:
    """Write the mission's georeferenced files (module docstring); returns their paths.

    ``prediction`` is the evaluated map's ``(rows * S, cols * S)`` class ids,
    ``cell_novelty`` ``(rows, cols)`` and ``patch_novelty`` the patch field of
    the survey (both under the model refitted after the mission), ``path`` the
    flown cells and ``collected`` the cells annotated, in order; ``evaluated``
    is ``"survey"`` or ``"test"``. ``altitude_m`` is the plan's flight height
    above home. Without ``world.transform`` nothing is written and the list is
    empty. Raises ``UserError`` for a transform or CRS that does not read.
    """
    if evaluated not in ("survey", "test"):
        raise ValueError(f"geodata: evaluated must be 'survey' or 'test', got {evaluated!r}")
    affine = survey_affine(world)
    if affine is None:
        return []
    crs = survey_crs(world)
    if len(path) == 0:
        raise ValueError("geodata: the path is empty; expected at least the start cell")
    for cell in [*path, *collected]:
        if not grid.contains(cell):
            raise ValueError(
                f"geodata: cell {tuple(cell)} (row, col) is outside the grid of "
                f"{grid.cols} x {grid.rows} cells (width x height)"
            )
    mission_dir = Path(mission_dir)
    s = grid.cell_size
    height, width = world.survey.shape
    written: list[Path] = []

    if evaluated == "survey" and prediction is not None:
        expected = (grid.rows * s, grid.cols * s)
        if np.shape(prediction) != expected:
            raise ValueError(
                f"geodata: prediction of {np.shape(prediction)[1::-1]} px does not cover the "
                f"grid's {expected[1]} x {expected[0]} px (width x height)"
            )
        ids = np.asarray(prediction)
        classes = np.full(ids.shape, NODATA_CLASS, dtype=np.uint8)
        known = (ids >= 0) & (ids < min(world.n_classes, NODATA_CLASS))
        classes[known] = ids[known]
        classes[height:, :] = NODATA_CLASS  # a padded border lies outside the map
        classes[:, width:] = NODATA_CLASS
        palette = class_palette(world.class_names, world.class_colours)
        blank = ignore_colour(palette)
        colormap = {i: (*blank, 255) for i in range(256)}
        colormap.update({i: (*rgb, 255) for i, rgb in enumerate(palette[:NODATA_CLASS])})
        colormap[NODATA_CLASS] = (*blank, 0)
        tags = {f"class_{i}": name for i, name in enumerate(world.class_names)}
        tags.update(mission=mission, planner=planner, map="survey", content="predicted class id")
        target = mission_dir / "prediction.tif"
        written.append(
            _write_geotiff(
                target,
                classes,
                crs=crs,
                affine=affine,
                nodata=NODATA_CLASS,
                tags=tags,
                description="class id",
                colormap=colormap,
            )
        )
        qml = mission_dir / "prediction.qml"
        write_text(qml, _qml(palette, world.class_names))
        written.append(qml)

    field, ph, pw = _patch_field(grid, patch_novelty, cell_novelty)
    field = field.copy()
    patch_h, patch_w = s / ph, s / pw  # survey pixels per patch
    outside_rows = np.arange(field.shape[0]) * patch_h >= height
    outside_cols = np.arange(field.shape[1]) * patch_w >= width
    field[outside_rows, :] = np.nan
    field[:, outside_cols] = np.nan
    target = mission_dir / "novelty.tif"
    written.append(
        _write_geotiff(
            target,
            field,
            crs=crs,
            affine=_scaled(affine, patch_w, patch_h),
            nodata=float("nan"),
            tags={
                "mission": mission,
                "planner": planner,
                "content": f"novelty of every patch under the model refitted after mission "
                f"{mission} (higher = more novel); what mission {mission + 1} plans on",
                "patches_per_cell": f"{pw} x {ph} (width x height)",
                "cell_size_px": s,
            },
            description="novelty",
            resampling="average",
        )
    )

    features = _features(affine, grid, path, collected, cell_novelty, planner, mission)
    collection: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if crs is not None:
        collection = {"type": "FeatureCollection", "crs": _crs_member(crs), "features": features}
    target = mission_dir / "path.geojson"
    write_json(target, json_safe(collection))
    written.append(target)

    wgs84 = _wgs84_features(crs, features)
    if wgs84 is not None:
        target = mission_dir / "path.wgs84.geojson"
        write_json(target, json_safe({"type": "FeatureCollection", "features": wgs84}))
        written.append(target)
        line = wgs84[0]["geometry"]
        coords = line["coordinates"] if line["type"] == "LineString" else [line["coordinates"]]
        plan = qgc_plan([(p[0], p[1]) for p in coords], altitude_m=altitude_m)
        target = mission_dir / "path.plan"
        write_json(target, json_safe(plan))
        written.append(target)
    return written
