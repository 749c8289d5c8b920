"""GeoTIFFs and other GDAL rasters in the orthomosaic world: georeferencing,
nodata from metadata, and reading window by window (``novelmap.geo.windowed``).

The GeoTIFFs are written here with rasterio: UTM zone 40N (EPSG:32640), 5 cm
pixels, tiled and compressed. ``NOVELMAP_WINDOWED_BYTES`` picks the reading:
0 reads every GDAL raster window by window, a huge value reads every one whole.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from support_worlds import (
    GEO_CRS,
    GEO_TRANSFORM,
    class_thirds,
    ramp_image,
    write_geotiff,
    write_png,
    write_tiff,
)
from support_worlds import THIRDS_NAMES as NAMES
from support_worlds import ortho_world as ortho

import novelmap.geo.windowed as windowed_module
from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.geo.windowed import WindowedRaster, any_labelled, blocks, is_lazy, thumbnail
from novelmap.interfaces import MapInfo, WorldInfo
from novelmap.plugin_checks import check_world
from novelmap.preflight import map_bytes

SHAPE = (150, 130)  # not a multiple of the cell size: the pad border has partial cells
LAZY, EAGER = "0", str(1 << 50)


def class_ids(shape=SHAPE) -> np.ndarray:
    """0 / 1 / 2 in vertical thirds, 255 (unlabelled) in row 3."""
    return class_thirds(shape, unlabelled_row=3)


def survey_image(shape=SHAPE, bands=4, dtype=np.uint16) -> np.ndarray:
    image = ramp_image(shape, bands, dtype) * (50 if dtype == np.uint16 else 1) + 1
    image[:, :7] = 0  # no data on the left edge (nodata = 0)
    return image.astype(dtype)


@pytest.fixture
def site(tmp_path):
    """A georeferenced 4-band uint16 survey with nodata 0 and class-id labels."""
    write_geotiff(tmp_path / "ortho.tif", survey_image(), nodata=0)
    write_geotiff(tmp_path / "labels.tif", class_ids())
    return {"image": str(tmp_path / "ortho.tif"), "labels": str(tmp_path / "labels.tif")}


def load(monkeypatch, mode: str, **params):
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", mode)
    world = ortho(**params)
    return world.describe(), world.load()


def every_cell_equal(lazy, eager, grid: Grid, ignore: int = 255) -> int:
    """Assert every cell's camera image and labels are the same bytes; the cell count."""
    n = 0
    for cell in grid.cells():
        a, b = grid.cell_image(lazy, cell), grid.cell_image(eager, cell)
        assert a.dtype == b.dtype == np.float32 and a.tobytes() == b.tobytes(), cell
        a, b = grid.cell_labels(lazy, cell, ignore), grid.cell_labels(eager, cell, ignore)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), cell
        n += 1
    return n


# -- describe, load and georeferencing ---------------------------------------------


@pytest.mark.parametrize("mode", [LAZY, EAGER])
def test_describe_is_the_info_of_load(site, monkeypatch, mode):
    info, world = load(monkeypatch, mode, **site, class_names=NAMES)
    assert info == WorldInfo.of(world)
    lazy = mode == LAZY
    expected = MapInfo(*SHAPE, 4, image_in_memory=not lazy, labels_in_memory=not lazy)
    assert info == WorldInfo(expected, tuple(NAMES))
    assert is_lazy(world.survey.image) is lazy and is_lazy(world.survey.labels) is lazy
    assert world.survey.in_memory is not lazy
    check_world(world, "world")


@pytest.mark.parametrize("mode", [LAZY, EAGER])
def test_crs_and_transform_come_back(site, monkeypatch, mode):
    _, world = load(monkeypatch, mode, **site, class_names=NAMES)
    assert world.crs == GEO_CRS
    assert world.transform == pytest.approx(GEO_TRANSFORM)
    assert world.class_colours is None


def test_a_custom_crs_is_kept_as_wkt(tmp_path, monkeypatch):
    wkt = 'LOCAL_CS["site grid",UNIT["metre",1]]'
    write_geotiff(tmp_path / "i.tif", survey_image(), crs=wkt, nodata=0)
    write_geotiff(tmp_path / "l.tif", class_ids(), crs=wkt)
    _, world = load(monkeypatch, LAZY, image=str(tmp_path / "i.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES)  # fmt: skip
    assert world.crs is not None and not world.crs.startswith("EPSG:") and "site grid" in world.crs


def test_the_world_keeps_the_survey_georeferencing(site, tmp_path, monkeypatch):
    other = (0.1, 0.0, 400_000.0, 0.0, -0.1, 2_700_000.0)
    write_geotiff(tmp_path / "c.tif", survey_image((90, 100)), nodata=0, crs="EPSG:32639", transform=other)  # fmt: skip
    write_geotiff(tmp_path / "c_l.tif", class_ids((90, 100)), crs="EPSG:32639", transform=other)
    for mode in (LAZY, EAGER):
        info, world = load(
            monkeypatch, mode, **site, class_names=NAMES,
            calibration_image=str(tmp_path / "c.tif"), calibration_labels=str(tmp_path / "c_l.tif"),
        )  # fmt: skip
        assert info == WorldInfo.of(world) and world.calibration.shape == (90, 100)
        assert world.crs == GEO_CRS and world.transform == pytest.approx(GEO_TRANSFORM)


def test_files_without_georeferencing_and_png_worlds(tmp_path, monkeypatch):
    write_tiff(
        tmp_path / "plain.tif", survey_image(dtype=np.uint8)[..., :3]
    )  # tifffile: no GeoTIFF tags
    write_png(tmp_path / "l.png", class_ids())
    write_png(tmp_path / "i.png", survey_image(dtype=np.uint8)[..., :3])
    for image in ("plain.tif", "i.png"):
        for mode in (LAZY, EAGER):
            info, world = load(monkeypatch, mode, image=str(tmp_path / image), labels=str(tmp_path / "l.png"), class_names=NAMES)  # fmt: skip
            assert world.crs is None and world.transform is None
            assert info == WorldInfo.of(world)
            assert not is_lazy(world.survey.labels)  # PNG labels are always decoded whole
            # a PNG image is always read whole; a TIFF without GDAL tags may be windowed
            assert is_lazy(world.survey.image) is (image == "plain.tif" and mode == LAZY)


def test_a_png_with_a_world_file_is_georeferenced(tmp_path, monkeypatch):
    write_png(tmp_path / "i.png", survey_image(dtype=np.uint8)[..., :3])
    write_png(tmp_path / "l.png", class_ids())
    # a world file gives the centre of the top-left pixel
    (tmp_path / "i.pgw").write_text("0.05\n0\n0\n-0.05\n326000.025\n2785999.975\n")
    _, world = load(monkeypatch, LAZY, image=str(tmp_path / "i.png"), labels=str(tmp_path / "l.png"), class_names=NAMES)  # fmt: skip
    assert isinstance(world.survey.image, np.ndarray) and world.crs is None
    assert world.transform == pytest.approx((0.05, 0.0, 326_000.0, 0.0, -0.05, 2_786_000.0))


# -- windowed reads are the eager reads ----------------------------------------------


@pytest.mark.parametrize(
    "params",
    [
        {"normalise": "dtype"},
        {"normalise": "fixed", "max_value": 4000.0, "bands": [4, 2]},
        {"normalise": "dtype", "nodata": 51},  # the parameter replaces the file's nodata
    ],
    ids=["dtype", "fixed-bands", "nodata-param"],
)
@pytest.mark.parametrize("border,margin", [("pad", 16), ("drop", 0)])
def test_every_cell_reads_the_same_bytes_lazy_and_eager(site, monkeypatch, params, border, margin):
    _, lazy = load(monkeypatch, LAZY, **site, class_names=NAMES, **params)
    _, eager = load(monkeypatch, EAGER, **site, class_names=NAMES, **params)
    assert is_lazy(lazy.survey.image) and isinstance(eager.survey.image, np.ndarray)
    grid = Grid.for_map(*SHAPE, cell_size=32, border=border, margin=margin)
    assert every_cell_equal(lazy.survey, eager.survey, grid) == len(grid)
    assert np.asarray(lazy.survey.image).tobytes() == eager.survey.image.tobytes()
    assert np.array_equal(np.asarray(lazy.survey.labels), eager.survey.labels)


def test_colour_mask_geotiff_with_merge_and_calibration(tmp_path, monkeypatch):
    palette = {0: (128, 128, 128), 1: (0, 200, 0), 2: (0, 0, 255), 255: (0, 0, 0)}
    mask = np.zeros(SHAPE + (3,), np.uint8)
    for k, c in palette.items():
        mask[class_ids() == k] = c
    for stem in ("s", "c"):
        write_geotiff(tmp_path / f"{stem}.tif", survey_image(), nodata=0)
        write_geotiff(tmp_path / f"{stem}_mask.tif", mask)
    params = dict(
        image=str(tmp_path / "s.tif"), labels=str(tmp_path / "s_mask.tif"), class_names=NAMES,
        colours={"other": "#808080", "grass": [0, 200, 0], "water": "#0000ff"},
        ignore_colours=["#000000"], merge={"water": "water", "*": "land"},
        calibration_image=str(tmp_path / "c.tif"), calibration_labels=str(tmp_path / "c_mask.tif"),
    )  # fmt: skip
    info, lazy = load(monkeypatch, LAZY, **params)
    assert info == WorldInfo.of(lazy) and is_lazy(lazy.calibration.labels)
    _, eager = load(monkeypatch, EAGER, **params)
    assert lazy.class_names == eager.class_names == ("water", "land")
    # class colours in class-id order: water's, then the first class merged into land (other)
    assert lazy.class_colours == eager.class_colours == ((0, 0, 255), (128, 128, 128))
    grid = Grid.for_map(*SHAPE, cell_size=40, border="pad", margin=8)
    for role in ("survey", "calibration"):
        every_cell_equal(getattr(lazy, role), getattr(eager, role), grid)
    labels = np.asarray(lazy.survey.labels)
    assert np.all(labels[:, :7] == 255)  # the image's no data
    assert np.all(labels[3] == 255) and np.all(labels[10:, 7 : SHAPE[1] // 3] == 1)


def test_class_colours_from_a_label_palette(tmp_path, monkeypatch):
    write_geotiff(tmp_path / "i.tif", survey_image(), nodata=0)
    palette = {0: (10, 20, 30), 1: (0, 200, 0), 2: (0, 0, 255)}
    write_geotiff(tmp_path / "l.tif", class_ids(), colormap=palette)
    for mode in (LAZY, EAGER):
        _, world = load(monkeypatch, mode, image=str(tmp_path / "i.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES)  # fmt: skip
        assert world.class_colours == ((10, 20, 30), (0, 200, 0), (0, 0, 255))


def test_percentile_scaling_is_estimated_on_a_decimated_sample(site, monkeypatch):
    import novelmap_worlds.lazy as lazy_module

    monkeypatch.setattr(lazy_module, "SAMPLE_PIXELS", 2_000)  # force decimation
    params = {**site, "class_names": NAMES, "normalise": "percentile", "percentile": 90.0}
    _, lazy = load(monkeypatch, LAZY, **params)
    _, eager = load(monkeypatch, EAGER, **params)
    raw = survey_image()
    valid = ~np.all(raw == 0, axis=2)
    exact = [np.percentile(raw[..., k][valid], 90.0) for k in range(4)]
    assert lazy.survey.image.decode.divisor == pytest.approx(exact, rel=0.05)
    assert np.allclose(np.asarray(lazy.survey.image), eager.survey.image, atol=0.06)


def test_a_vrt_is_read_through_gdal(site, tmp_path, monkeypatch):
    import rasterio.shutil

    rasterio.shutil.copy(site["image"], tmp_path / "ortho.vrt", driver="VRT")
    params = {"image": str(tmp_path / "ortho.vrt"), "labels": site["labels"], "class_names": NAMES}
    info_l, lazy = load(monkeypatch, LAZY, **params)
    info_e, eager = load(monkeypatch, EAGER, **params)
    assert info_l == WorldInfo.of(lazy) and info_e == WorldInfo.of(eager)
    assert is_lazy(lazy.survey.image) and isinstance(eager.survey.image, np.ndarray)
    assert eager.crs == GEO_CRS
    every_cell_equal(lazy.survey, eager.survey, Grid.for_map(*SHAPE, 32, "pad", 4))


# -- no data ------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [LAZY, EAGER])
def test_nodata_from_the_files_metadata(tmp_path, monkeypatch, mode):
    image = survey_image()
    write_geotiff(tmp_path / "i.tif", image, nodata=0)
    labels = class_ids()
    labels[100:110, 60:70] = 7  # the label raster's own no data
    write_geotiff(tmp_path / "l.tif", labels, nodata=7)
    _, world = load(monkeypatch, mode, image=str(tmp_path / "i.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES)  # fmt: skip
    got_labels, got_image = np.asarray(world.survey.labels), np.asarray(world.survey.image)
    assert np.all(got_labels[:, :7] == 255) and np.all(got_image[:, :7] == 0)
    assert np.all(got_labels[100:110, 60:70] == 255)
    assert np.all(got_image[100:110, 60:70] > 0)  # the image keeps its pixels there
    expected = class_ids()
    expected[:, :7] = 255
    expected[100:110, 60:70] = 255
    assert np.array_equal(got_labels, expected)


@pytest.mark.parametrize("mode", [LAZY, EAGER])
def test_nan_nodata_of_a_float_image(tmp_path, monkeypatch, mode):
    image = survey_image().astype(np.float32) / 20_000
    image[20:30, 40:50] = np.nan
    write_geotiff(tmp_path / "f.tif", image, nodata=float("nan"))
    write_geotiff(tmp_path / "l.tif", class_ids())
    _, world = load(monkeypatch, mode, image=str(tmp_path / "f.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES)  # fmt: skip
    got = np.asarray(world.survey.image)
    assert not np.isnan(got).any() and np.all(got[20:30, 40:50] == 0)
    assert np.all(np.asarray(world.survey.labels)[20:30, 40:50] == 255)


def test_an_alpha_band_masks_pixels(tmp_path, monkeypatch):
    rgba = np.concatenate([survey_image(bands=3, dtype=np.uint8) + 1, np.full(SHAPE + (1,), 255, np.uint8)], axis=2)  # fmt: skip
    rgba[50:60, :, 3] = 0
    import rasterio
    from affine import Affine

    with rasterio.open(
        tmp_path / "rgba.tif", "w", driver="GTiff", height=SHAPE[0], width=SHAPE[1], count=4,
        dtype="uint8", crs=GEO_CRS, transform=Affine(*GEO_TRANSFORM), photometric="RGB", alpha="YES",
    ) as dst:  # fmt: skip
        dst.write(np.moveaxis(rgba, -1, 0))
    write_geotiff(tmp_path / "l.tif", class_ids())
    for mode in (LAZY, EAGER):
        _, world = load(monkeypatch, mode, image=str(tmp_path / "rgba.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES, bands=[1, 2, 3])  # fmt: skip
        assert np.all(np.asarray(world.survey.labels)[50:60] == 255)
        assert np.all(np.asarray(world.survey.image)[50:60] == 0)


# -- errors ---------------------------------------------------------------------------


def test_bad_label_values_in_the_sample_fail_load(site, tmp_path, monkeypatch):
    labels = class_ids()
    labels[60:80, 40:60] = 9
    write_geotiff(tmp_path / "bad.tif", labels)
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", LAZY)
    world = ortho(image=site["image"], labels=str(tmp_path / "bad.tif"), class_names=NAMES)
    world.describe()  # headers are fine
    with pytest.raises(UserError) as err:
        world.load()
    assert str(err.value).startswith(f"orthomosaic: {tmp_path / 'bad.tif'}")
    assert "label values 9 are outside the class table" in str(err.value)


def test_a_bad_label_value_the_sample_missed_names_its_window(site, tmp_path, monkeypatch):
    import novelmap_worlds.orthomosaic as ortho_module

    labels = class_ids()
    labels[141, 101] = 9  # one pixel: not in a sample of 6 x 6 px
    write_geotiff(tmp_path / "bad.tif", labels)
    monkeypatch.setattr(ortho_module, "SAMPLE_LABELS", 36)
    _, world = load(monkeypatch, LAZY, image=site["image"], labels=str(tmp_path / "bad.tif"), class_names=NAMES)  # fmt: skip
    grid = Grid.for_map(*SHAPE, cell_size=32, border="pad")
    assert grid.cell_labels(world.survey, (0, 0), 255).shape == (32, 32)
    with pytest.raises(UserError) as err:
        grid.cell_labels(world.survey, (4, 3), 255)
    assert str(err.value) == (
        f"orthomosaic: {tmp_path / 'bad.tif'} (window rows 128..149, cols 96..127): "
        "label values 9 are outside the class table (expected 0..2 or ignore 255)"
    )


def test_an_unreadable_gdal_file_is_one_line(site, tmp_path):
    (tmp_path / "bad.vrt").write_text("<VRTDataset>not really</VRTDataset>")
    world = ortho(image=str(tmp_path / "bad.vrt"), labels=site["labels"], class_names=NAMES)
    with pytest.raises(UserError, match=r"^orthomosaic image: cannot read .*bad\.vrt with GDAL \("):
        world.describe()


def test_no_labelled_pixel_in_a_windowed_survey(site, tmp_path, monkeypatch):
    write_geotiff(tmp_path / "empty.tif", np.full(SHAPE, 255, np.uint8))
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", LAZY)
    world = ortho(image=site["image"], labels=str(tmp_path / "empty.tif"), class_names=NAMES)
    with pytest.raises(UserError, match="no pixel is labelled"):
        world.load()


# -- the lazy array, preflight and checks ----------------------------------------------


def test_windowed_raster_indexing(site, monkeypatch):
    _, lazy = load(monkeypatch, LAZY, **site, class_names=NAMES)
    _, eager = load(monkeypatch, EAGER, **site, class_names=NAMES)
    a, e = lazy.survey.image, eager.survey.image
    assert (a.shape, a.dtype, a.ndim, len(a)) == (e.shape, e.dtype, 3, SHAPE[0])
    for key in [
        (slice(3, 40), slice(5, 77)),
        (slice(None), slice(None)),
        (slice(-20, None), slice(100, 500)),  # clipped like an ndarray
        (slice(1, 149, 7), slice(0, None, 3)),  # steps
        (5, slice(10, 20)),
        (slice(10, 20), -1),
        (7, 9, 2),
        (slice(0, 30), slice(0, 30), 1),
        (slice(10, 10), slice(0, 5)),  # empty
    ]:
        assert np.array_equal(a[key], e[key]), key
    assert np.array_equal(thumbnail(a, 9), e[::9, ::9])
    assert np.array_equal(lazy.survey.labels[4:9], eager.survey.labels[4:9])
    assert np.array_equal(lazy.survey.labels != 255, eager.survey.labels != 255)
    assert np.array_equal(lazy.survey.labels == 1, eager.survey.labels == 1)
    with pytest.raises(IndexError):
        a[SHAPE[0], 0]
    with pytest.raises(TypeError):
        a[..., 0]
    joined = np.concatenate([b for _, b in blocks(lazy.survey.labels, rows=16)])
    assert np.array_equal(joined, eager.survey.labels)
    assert any_labelled(lazy.survey.labels, 255) and any_labelled(eager.survey.labels, 255)
    copy = pickle.loads(pickle.dumps(lazy.survey))  # what a worker process gets
    assert np.array_equal(copy.image[10:20, 10:20], e[10:20, 10:20])


def test_lazy_maps_count_only_what_stays_in_memory():
    eager = MapInfo(1000, 2000, 4)
    assert map_bytes(eager) == 1000 * 2000 * 17
    assert map_bytes(MapInfo(1000, 2000, 4, image_in_memory=False)) == 1000 * 2000
    assert map_bytes(MapInfo(1000, 2000, 4, False, False)) == 0


def test_preflight_counts_only_what_stays_in_memory(site, monkeypatch):
    import novelmap.preflight as preflight_module
    from novelmap.config import load_config
    from novelmap.registry import Registry, make_plugin_manager

    registry = Registry(*make_plugin_manager(autoload=False))
    config = {
        "world": {"name": "orthomosaic", "params": {**site, "class_names": NAMES}},
        "missions": {"cell_size": 32, "start": "spread"},
    }
    cfg = load_config(config, [], registry)
    extent = 128 * 128  # the grid's 4 x 4 cells: the evaluation's prediction and truth
    eager = SHAPE[0] * SHAPE[1] * (4 * 4 + 1) + extent * 5
    monkeypatch.setattr(preflight_module, "physical_memory", lambda: eager - 1)
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", EAGER)
    with pytest.raises(
        UserError, match=r"world: its maps \(130 x 150 px survey, 4 bands\) need about"
    ):
        preflight_module.preflight(cfg, registry)
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", LAZY)
    plan = preflight_module.preflight(cfg, registry)  # only the evaluation's arrays count
    assert not plan.info.survey.image_in_memory
    monkeypatch.setattr(preflight_module, "physical_memory", lambda: extent * 5 - 1)
    with pytest.raises(UserError, match="not counting rasters read window by window"):
        preflight_module.preflight(cfg, registry)


def test_check_world_never_reads_a_lazy_map_whole(site, monkeypatch):
    _, world = load(monkeypatch, LAZY, **site, class_names=NAMES)
    windows: list[tuple] = []
    read = WindowedRaster.read

    def spy(self, y0, y1, x0, x1):
        windows.append((y1 - y0) * (x1 - x0))
        return read(self, y0, y1, x0, x1)

    def refuse(*args, **kwargs):
        raise AssertionError("the whole map was read")

    monkeypatch.setattr(WindowedRaster, "read", spy)
    monkeypatch.setattr(WindowedRaster, "__array__", refuse)
    monkeypatch.setattr(WindowedRaster, "strips", refuse)
    check_world(world, "world")
    assert len(windows) == 2 and max(windows) <= 256 * 256  # one window of image and labels


def test_check_world_finds_bad_values_in_a_lazy_window(site, monkeypatch):
    from novelmap.errors import PluginError
    from novelmap.interfaces import MapData, World

    _, world = load(monkeypatch, LAZY, **site, class_names=NAMES)
    image = world.survey.image
    hot = WindowedRaster(image.source, image.shape, np.float32, _Times(image.decode, 10.0), image.validity)  # fmt: skip
    bad = World(MapData(hot, world.survey.labels), world.class_names)
    with pytest.raises(PluginError, match=r"the survey image holds values in \[0, 1\.\d+\]"):
        check_world(bad, "world")


class _Times:
    """A decoder that scales another's output (a world plugin gone wrong)."""

    def __init__(self, decode, factor):
        self.decode, self.factor = decode, factor

    def __call__(self, raw, valid, window):
        return (self.decode(raw, valid, window) * self.factor).astype(np.float32)


def test_windowed_bytes_setting(monkeypatch):
    monkeypatch.delenv("NOVELMAP_WINDOWED_BYTES", raising=False)
    assert windowed_module.windowed_min_bytes() == 1 << 30
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", "12345")
    assert windowed_module.windowed_min_bytes() == 12345
    monkeypatch.setenv("NOVELMAP_WINDOWED_BYTES", "lots")
    with pytest.raises(UserError, match="NOVELMAP_WINDOWED_BYTES: expected an integer"):
        windowed_module.windowed_min_bytes()


# -- a survey larger than the memory it may use -----------------------------------------

#: Address space the reading process may use (RLIMIT_AS), and the survey it reads:
#: 8192 x 8192 px of 8 uint8 bands is 2 GiB as float32, twice the cap.
CAP = 1 << 30
BIG_SIDE, BIG_BANDS, BIG_CELL = 8192, 8, 512

_BIG_READER = textwrap.dedent(
    """
    import resource, sys
    cap, image, labels, cell, mode = int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    import numpy as np
    from novelmap.geo.grid import Grid
    from novelmap.interfaces import WorldInfo
    from novelmap.plugin_checks import check_world
    from novelmap_worlds.orthomosaic import OrthomosaicWorld

    source = OrthomosaicWorld(image=image, labels=labels, class_names=["a", "b", "c"])
    if mode == "eager":
        try:
            source.load()
        except Exception as exc:  # MemoryError, or a reader's own way of saying it
            print(type(exc).__name__, str(exc)[:200])
        sys.exit(0)
    info = source.describe()
    world = source.load()
    check_world(world, "world")
    assert WorldInfo.of(world) == info and not info.survey.image_in_memory, info
    assert (world.survey.labels != 255).any()  # the pipeline's own check: 1 byte a pixel
    grid = Grid.for_map(*info.survey.shape, cell_size=cell, border="pad", margin=16)
    counts = np.zeros(256, np.int64)
    total = 0.0
    for c in grid.cells():
        img = grid.cell_image(world.survey, c)
        lab = grid.cell_labels(world.survey, c, 255)
        assert img.dtype == np.float32 and 0 <= img.min() and img.max() <= 1
        counts += np.bincount(lab[16:-16, 16:-16].ravel(), minlength=256)
        total += float(img[16:-16, 16:-16].sum(dtype=np.float64))
    # VmHWM belongs to this process's own memory map (new at exec); ru_maxrss
    # would carry over the peak of the parent that forked it (the test runner).
    hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0]
    peak = int(hwm.split()[1]) * 1024
    print(len(grid), counts[0], counts[1], counts[2], counts[255], total, peak, world.crs)
    """
)


def _write_big_survey(tmp_path: Path) -> tuple[Path, Path]:
    """A mostly constant, tiled, compressed GeoTIFF pair: 2 GiB of float32 in a few MB.

    Every band is 100 except a ramp in the top-left 1024 x 1024 px; the top
    128 rows of the right half are no data (0). Labels are vertical stripes of
    2048 px: classes 0, 1, 2, 0."""
    import rasterio
    from affine import Affine
    from rasterio.windows import Window

    side, bands = BIG_SIDE, BIG_BANDS
    common = dict(driver="GTiff", height=side, width=side, crs=GEO_CRS,
                  transform=Affine(*GEO_TRANSFORM), tiled=True, blockxsize=512,
                  blockysize=512, compress="deflate")  # fmt: skip
    image, labels = tmp_path / "big.tif", tmp_path / "big_labels.tif"
    strip = 1024
    yy, xx = np.mgrid[0:strip, 0:side]
    with rasterio.open(image, "w", count=bands, dtype="uint8", nodata=0, **common) as dst:
        for y0 in range(0, side, strip):
            block = np.full((bands, strip, side), 100, np.uint8)
            if y0 == 0:
                for b in range(bands):
                    block[b, :, :1024] = 1 + (xx[:, :1024] + yy[:, :1024] + 7 * b) % 250
                block[:, :128, side // 2 :] = 0
            dst.write(block, window=Window(0, y0, side, strip))
    stripes = np.array([0, 1, 2, 0], np.uint8)[xx // 2048]
    with rasterio.open(labels, "w", count=1, dtype="uint8", **common) as dst:
        for y0 in range(0, side, strip):
            dst.write(stripes[None], window=Window(0, y0, side, strip))
    return image, labels


def _run_capped(image: Path, labels: Path, mode: str) -> str:
    env = {
        "PATH": "/usr/bin:/bin",
        "OPENBLAS_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "OMP_WAIT_POLICY": "PASSIVE",
        "GDAL_CACHEMAX": "64",  # MB: GDAL's block cache counts against the cap too
        "NOVELMAP_WINDOWED_BYTES": str(1 << 50) if mode == "eager" else "",
    }
    args = [sys.executable, "-c", _BIG_READER, str(CAP), str(image), str(labels), str(BIG_CELL), mode]  # fmt: skip
    out = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip()


@pytest.mark.slow
def test_a_survey_larger_than_the_memory_cap(tmp_path):
    image, labels = _write_big_survey(tmp_path)
    assert image.stat().st_size < 64 << 20
    assert BIG_SIDE**2 * BIG_BANDS * 4 >= 2 * CAP  # its float32 image: twice the cap
    # The same read whole does not fit: the cap binds.
    assert _run_capped(image, labels, "eager").startswith("MemoryError")
    cells, c0, c1, c2, ignored, total, peak, crs = _run_capped(image, labels, "lazy").split()
    side, nodata = BIG_SIDE, 128 * (BIG_SIDE // 2)
    assert int(cells) == (side // BIG_CELL) ** 2
    assert int(c0) == 2 * 2048 * side - 2048 * 128 and int(c1) == 2048 * side
    assert int(c2) == 2048 * side - 2048 * 128
    assert int(ignored) == nodata  # margins and the pad border are ignored; no data is
    constant = side * side - 1024 * 1024 - nodata
    ramp = sum(
        float(((np.arange(1024)[:, None] + np.arange(1024)[None] + 7 * b) % 250 + 1).sum())
        for b in range(BIG_BANDS)
    )
    expected = (constant * BIG_BANDS * 100 + ramp) / 255
    assert float(total) == pytest.approx(expected, rel=1e-6)
    assert int(peak) < CAP and crs == GEO_CRS
