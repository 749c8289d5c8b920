"""Georeferenced mission outputs: GeoTIFFs, GeoJSON in the survey's CRS and in WGS84, .plan."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import rasterio
from rasterio.enums import ColorInterp
from rasterio.warp import transform as warp_transform
from test_qgc_plan import check_plan_structure

from novelmap.errors import UserError
from novelmap.geo.geo_output import write_mission_geodata
from novelmap.geo.grid import Grid
from novelmap.geo.palette import class_palette
from novelmap.interfaces import Cell, MapData, World
from novelmap.rundir import results

H, W, S = 40, 56, 16  # not square, and not a multiple of the cell: the padded border shows
# 0.5 m across, 0.25 m down (non-square pixels catch swapped axes), UTM zone 40N.
TRANSFORM = (0.5, 0.0, 500000.0, 0.0, -0.25, 2700000.0)
CLASSES = ("land", "water", "tree")
PATH = [Cell(0, 0), Cell(0, 1), Cell(0, 2), Cell(1, 2), Cell(1, 1), Cell(1, 0), Cell(0, 0)]
COLLECTED = [Cell(0, 0), Cell(0, 1), Cell(0, 2), Cell(1, 2)]


def make_world(crs="EPSG:32640", transform=TRANSFORM, class_colours=None) -> World:
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, (H, W)).astype(np.uint8)
    image = rng.random((H, W, 3), dtype=np.float32)
    return World(
        MapData(image, labels),
        CLASSES,
        crs=crs,
        transform=transform,
        class_colours=class_colours,
        name="tiny",
    )


GRID = Grid.for_map(H, W, S, border="pad")  # 3 rows x 4 cols, 48 x 64 px


@pytest.fixture
def maps():
    rng = np.random.default_rng(1)
    return {
        "prediction": rng.integers(0, 3, (GRID.rows * S, GRID.cols * S)).astype(np.int32),
        "cell_novelty": rng.random(GRID.shape),
        "patch_novelty": rng.random((GRID.rows * 8, GRID.cols * 8)).astype(np.float16),
    }


def write(tmp_path, maps, world=None, evaluated="survey", **kwargs):
    return write_mission_geodata(
        tmp_path / "missions" / "001",
        world or make_world(),
        GRID,
        maps["prediction"],
        maps["cell_novelty"],
        maps["patch_novelty"],
        PATH,
        COLLECTED,
        "small_lawnmower",
        1,
        evaluated,
        **kwargs,
    )


def test_writes_every_file_and_nothing_else(tmp_path, maps):
    written = write(tmp_path, maps)
    folder = tmp_path / "missions" / "001"
    names = [p.name for p in written]
    # Exactly the names resume and --fresh own (novelmap.rundir.results), nothing else.
    assert names == list(results.GEODATA_FILES)
    assert sorted(p.name for p in folder.iterdir()) == sorted(names)  # no temp files left


def test_every_file_is_renamed_into_place_from_a_temporary_name(tmp_path, maps, monkeypatch):
    renames = []
    real = results.os.replace

    def replace(src, dst):
        renames.append((str(src), str(dst)))
        real(src, dst)

    monkeypatch.setattr(results.os, "replace", replace)
    written = write(tmp_path, maps)
    assert [dst for _, dst in renames] == [str(p) for p in written]
    for src, dst in renames:
        src_name, dst_name = src.rsplit("/", 1)[1], dst.rsplit("/", 1)[1]
        assert src.rsplit("/", 1)[0] == dst.rsplit("/", 1)[0]  # the same directory
        assert src_name.startswith(f".{dst_name}.") and src_name.endswith(".tmp")


def test_prediction_geotiff(tmp_path, maps):
    write(tmp_path, maps)
    with rasterio.open(tmp_path / "missions/001/prediction.tif") as src:
        assert src.crs.to_epsg() == 32640
        assert tuple(src.transform)[:6] == TRANSFORM
        assert (src.width, src.height) == (GRID.cols * S, GRID.rows * S)
        assert src.dtypes == ("uint8",) and src.nodata == 255
        assert src.colorinterp == (ColorInterp.palette,)
        values = src.read(1)
        colormap = src.colormap(1)
        tags = src.tags()
    inside = maps["prediction"][:H, :W]
    np.testing.assert_array_equal(values[:H, :W], inside)
    assert (values[H:, :] == 255).all() and (values[:, W:] == 255).all()  # the padded border
    for i, rgb in enumerate(class_palette(CLASSES)):
        assert colormap[i][:3] == rgb
    assert [tags[f"class_{i}"] for i in range(3)] == list(CLASSES)
    assert tags["mission"] == "1" and tags["planner"] == "small_lawnmower"
    qml = (tmp_path / "missions/001/prediction.qml").read_text()
    assert 'type="paletted"' in qml and 'label="water"' in qml
    r, g, b = class_palette(CLASSES)[1]
    assert f'value="1" color="#{r:02x}{g:02x}{b:02x}"' in qml


def test_the_users_class_colours_go_into_the_colour_table(tmp_path, maps):
    colours = ((10, 20, 30), (40, 50, 60), (70, 80, 90))
    write(tmp_path, maps, world=make_world(class_colours=colours))
    with rasterio.open(tmp_path / "missions/001/prediction.tif") as src:
        assert [src.colormap(1)[i][:3] for i in range(3)] == list(colours)


def test_novelty_geotiff_is_the_patch_field_on_a_scaled_transform(tmp_path, maps):
    write(tmp_path, maps)
    with rasterio.open(tmp_path / "missions/001/novelty.tif") as src:
        assert src.crs.to_epsg() == 32640
        # 8 x 8 patches per 16 px cell: 2 px a patch, so 1.0 m across and 0.5 m down.
        assert tuple(src.transform)[:6] == (1.0, 0.0, 500000.0, 0.0, -0.5, 2700000.0)
        assert (src.width, src.height) == (GRID.cols * 8, GRID.rows * 8)
        assert src.dtypes == ("float32",) and math.isnan(src.nodata)
        values = src.read(1)
    field = maps["patch_novelty"].astype(np.float32)
    # Patch rows from 20 (40 px) and columns from 28 (56 px) lie outside the map.
    np.testing.assert_array_equal(values[:20, :28], field[:20, :28])
    assert np.isnan(values[20:, :]).all() and np.isnan(values[:, 28:]).all()


def test_cell_novelty_when_the_patch_field_does_not_tile_the_grid(tmp_path, maps):
    write(tmp_path, {**maps, "patch_novelty": None})
    with rasterio.open(tmp_path / "missions/001/novelty.tif") as src:
        assert tuple(src.transform)[:6] == (8.0, 0.0, 500000.0, 0.0, -4.0, 2700000.0)
        values = src.read(1)
    # Row 2 starts at 32 px (< 40) and column 3 at 48 px (< 56): every cell is in the map.
    np.testing.assert_array_equal(values, maps["cell_novelty"].astype(np.float32))


def test_geojson_in_the_surveys_crs(tmp_path, maps):
    write(tmp_path, maps)
    data = json.loads((tmp_path / "missions/001/path.geojson").read_text())
    assert data["type"] == "FeatureCollection"
    assert data["crs"] == {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32640"}}
    features = data["features"]
    assert len(features) == 1 + len(COLLECTED)
    line = features[0]
    assert line["geometry"]["type"] == "LineString"
    assert len(line["geometry"]["coordinates"]) == len(PATH)
    assert line["properties"]["moves"] == len(PATH) - 1 and line["properties"]["mission"] == 1
    # Cell (1, 2): centre at pixel x = 2.5 * 16 = 40, y = 1.5 * 16 = 24,
    # so x = 500000 + 0.5 * 40 and y = 2700000 - 0.25 * 24.
    assert line["geometry"]["coordinates"][3] == [500020.0, 2699994.0]
    foot = features[4]
    assert foot["properties"] == {
        "kind": "footprint",
        "row": 1,
        "col": 2,
        "order": 4,
        "mission": 1,
        "planner": "small_lawnmower",
        "novelty_after": pytest.approx(float(maps["cell_novelty"][1, 2])),
    }
    ring = foot["geometry"]["coordinates"][0]
    assert foot["geometry"]["type"] == "Polygon" and len(ring) == 5 and ring[0] == ring[-1]
    # Pixels x 32..48, y 16..32: x 500016..500024, y 2699992..2699996.
    assert {p[0] for p in ring} == {500016.0, 500024.0}
    assert {p[1] for p in ring} == {2699992.0, 2699996.0}
    assert [f["properties"]["order"] for f in features[1:]] == [1, 2, 3, 4]


def _signed_area(ring):
    return sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(ring, ring[1:], strict=False))


def test_wgs84_geojson_matches_rasterio_and_rfc7946(tmp_path, maps):
    write(tmp_path, maps)
    projected = json.loads((tmp_path / "missions/001/path.geojson").read_text())["features"]
    data = json.loads((tmp_path / "missions/001/path.wgs84.geojson").read_text())
    assert "crs" not in data  # RFC 7946: WGS84 lon/lat, no crs member
    assert len(data["features"]) == len(projected)
    for mine, theirs in zip(data["features"], projected, strict=True):
        assert mine["properties"] == theirs["properties"]
        polygon = mine["geometry"]["type"] == "Polygon"
        got = mine["geometry"]["coordinates"][0] if polygon else mine["geometry"]["coordinates"]
        pts = theirs["geometry"]["coordinates"][0] if polygon else theirs["geometry"]["coordinates"]
        lons, lats = warp_transform(
            "EPSG:32640", "EPSG:4326", [p[0] for p in pts], [p[1] for p in pts]
        )
        expected = np.column_stack([lons, lats])
        if polygon:
            assert got[0] == got[-1] and _signed_area(got) > 0  # closed, counter-clockwise
            if not np.allclose(got, expected, rtol=0, atol=1e-9):
                expected = expected[::-1]  # reversed for RFC 7946's right-hand rule
        np.testing.assert_allclose(np.array(got), expected, rtol=0, atol=1e-9)
    # UTM 40N at easting 500 km is its central meridian, 57 degrees east.
    lon, lat = data["features"][0]["geometry"]["coordinates"][0]
    assert lon == pytest.approx(57.0, abs=1e-3) and 24 < lat < 25


def test_plan_flies_the_wgs84_path(tmp_path, maps):
    write(tmp_path, maps, altitude_m=35.0)
    plan = json.loads((tmp_path / "missions/001/path.plan").read_text())
    check_plan_structure(plan)
    items = plan["mission"]["items"]
    assert len(items) == len(PATH) + 2
    line = json.loads((tmp_path / "missions/001/path.wgs84.geojson").read_text())["features"][0]
    for (lon, lat), item in zip(line["geometry"]["coordinates"], items[1:-1], strict=True):
        assert item["params"][4:] == [lat, lon, 35.0]
    assert plan["mission"]["plannedHomePosition"][:2] == items[1]["params"][4:6]


def test_nothing_without_a_transform(tmp_path, maps):
    assert write(tmp_path, maps, world=make_world(transform=None)) == []
    assert not (tmp_path / "missions").exists()


def test_test_map_evaluation_writes_no_prediction(tmp_path, maps):
    names = [p.name for p in write(tmp_path, maps, evaluated="test")]
    assert "prediction.tif" not in names and "prediction.qml" not in names
    assert names[0] == "novelty.tif" and "path.plan" in names
    with pytest.raises(ValueError, match="evaluated must be 'survey' or 'test'"):
        write(tmp_path, maps, evaluated="calibration")


def test_no_crs_or_a_local_one_writes_no_wgs84_and_no_plan(tmp_path, maps):
    names = [p.name for p in write(tmp_path / "none", maps, world=make_world(crs=None))]
    assert names == ["prediction.tif", "prediction.qml", "novelty.tif", "path.geojson"]
    with rasterio.open(tmp_path / "none/missions/001/prediction.tif") as src:
        assert src.crs is None and tuple(src.transform)[:6] == TRANSFORM
    data = json.loads((tmp_path / "none/missions/001/path.geojson").read_text())
    assert "crs" not in data

    local = 'LOCAL_CS["site grid",UNIT["metre",1]]'
    names = [p.name for p in write(tmp_path / "local", maps, world=make_world(crs=local))]
    assert "path.wgs84.geojson" not in names and "path.plan" not in names
    data = json.loads((tmp_path / "local/missions/001/path.geojson").read_text())
    assert "site grid" in data["crs"]["properties"]["name"]  # no EPSG code: the WKT


@pytest.mark.parametrize(
    ("world", "match"),
    [
        (make_world(crs="EPSG:999999"), "is not a coordinate reference system"),
        (make_world(transform=(0.5, 0.0, 1.0, 1.0, 0.0)), "six finite numbers"),
        (make_world(transform=(1.0, 2.0, 0.0, 2.0, 4.0, 0.0)), "singular"),
    ],
)
def test_bad_georeference_is_one_line_and_writes_nothing(tmp_path, maps, world, match):
    with pytest.raises(UserError, match=match):
        write(tmp_path, maps, world=world)
    assert not (tmp_path / "missions").exists()


def test_wrong_shapes_and_cells_are_refused(tmp_path, maps):
    with pytest.raises(
        ValueError, match=r"does not cover the grid's 64 x 48 px \(width x height\)"
    ):
        write(tmp_path, {**maps, "prediction": maps["prediction"][:40]})
    with pytest.raises(
        ValueError, match=r"cell \(3, 0\) \(row, col\) is outside the grid of 4 x 3"
    ):
        write_mission_geodata(
            tmp_path, make_world(), GRID, None, maps["cell_novelty"], None,
            [Cell(3, 0)], [], "p", 1, "survey",
        )  # fmt: skip
