"""A georeferenced survey gives georeferenced mission outputs from `novelmap run`."""

import json

import numpy as np
import rasterio
from rasterio.transform import from_origin

from novelmap.mission.run import run_pipeline

CRS = "EPSG:32640"  # UTM 40N (Dubai)
TRANSFORM = from_origin(500000.0, 2700000.0, 0.5, 0.5)  # 0.5 m pixels, north up


def _geotiff(path, array, count):
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        height=array.shape[-2],
        width=array.shape[-1],
        count=count,
        dtype=array.dtype,
        crs=CRS,
        transform=TRANSFORM,
    ) as dst:
        dst.write(array if count > 1 else array[None])


def test_a_run_on_a_geotiff_writes_geotiffs_geojson_and_a_flight_plan(tmp_path):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (3, 256, 256), dtype=np.uint8)
    labels = np.zeros((256, 256), np.uint8)
    labels[:, 128:] = 1
    _geotiff(tmp_path / "site.tif", image, 3)
    _geotiff(tmp_path / "labels.tif", labels, 1)
    config = {
        "world": {
            "name": "orthomosaic",
            "params": {
                "image": str(tmp_path / "site.tif"),
                "labels": str(tmp_path / "labels.tif"),
                "class_names": ["sand", "road"],
            },
        },
        "segmenter": {"name": "fcn", "params": {"width": 0.0625, "epochs": 1, "augment": False}},
        "planner": {"name": "small_lawnmower"},
        "missions": {"count": 1, "energy": 6, "cell_size": 64},
        "threads": 1,
    }
    result = run_pipeline(config, out=tmp_path / "run")
    mission = result.run_dir / "missions" / "001"
    with rasterio.open(mission / "prediction.tif") as src:
        assert src.crs.to_string() == CRS
        assert tuple(src.transform)[:6] == tuple(TRANSFORM)[:6]
        assert src.read(1).shape == (256, 256)
    with rasterio.open(mission / "novelty.tif") as src:
        assert src.crs.to_string() == CRS
    collected = json.loads((mission / "path.json").read_text())["collected"]
    features = json.loads((mission / "path.geojson").read_text())["features"]
    polygons = [f for f in features if f["geometry"]["type"] == "Polygon"]
    assert len(polygons) == len(collected)
    # The footprint of the first collected cell, corner by corner, from the transform.
    r, c = collected[0]
    x0, y0 = TRANSFORM * (c * 64, r * 64)
    ring = polygons[0]["geometry"]["coordinates"][0]
    assert [x0, y0] in ring and [x0 + 32.0, y0 - 32.0] in ring
    plan = json.loads((mission / "path.plan").read_text())
    path = json.loads((mission / "path.json").read_text())["path"]
    assert plan["fileType"] == "Plan" and len(plan["mission"]["items"]) == len(path) + 2
    assert not list(result.run_dir.rglob("*.tmp"))
