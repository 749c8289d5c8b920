"""``describe()`` of the built-in worlds: what ``load()`` gives, from metadata only.

Every world answers sizes, bands, classes and which maps exist without
painting or reading pixels, and rejects what ``load()`` would reject from its
parameters and the files' headers, before anything is read or scaled.
"""

from __future__ import annotations

import time

import cv2
import h5py
import numpy as np
import pytest
import scipy.io
import tifffile
from support_worlds import (
    RIT18_SHAPE,
    RIT18_VAL_SHAPE,
    class_thirds,
    ramp_image,
    rit18_arrays,
    write_huge_tiff,
    write_png,
    write_png_header,
    write_png_raw,
    write_rit18_v5,
    write_rit18_v73,
    write_tiff,
)
from support_worlds import THIRDS_NAMES as NAMES
from support_worlds import ortho_world as ortho

import novelmap_worlds.orthomosaic as ortho_module
import novelmap_worlds.raster as raster_module
import novelmap_worlds.rit18 as rit18_module
import novelmap_worlds.synthetic as synthetic_module
from novelmap.errors import UserError
from novelmap.interfaces import MapInfo, WorldInfo
from novelmap_worlds.raster import raster_header, read_raster, readers
from novelmap_worlds.rit18 import Rit18Params, Rit18World
from novelmap_worlds.scene import CLASS_NAMES
from novelmap_worlds.synthetic import SyntheticParams, SyntheticWorld

SHAPE = (40, 48)


def class_ids(shape=SHAPE) -> np.ndarray:
    return class_thirds(shape)


def rit18(path, **params) -> Rit18World:
    return Rit18World(**Rit18Params(path=str(path), **params).model_dump())


def no_pixels(monkeypatch) -> None:
    """Make every pixel reader of the worlds fail loudly."""

    def refuse(*args, **kwargs):
        raise AssertionError("pixels were read")

    monkeypatch.setattr(raster_module, "read_raster", refuse)
    monkeypatch.setattr(raster_module, "_read_tiff", refuse)
    monkeypatch.setattr(raster_module, "_read_opencv", refuse)
    monkeypatch.setattr(ortho_module, "read_raster", refuse)
    monkeypatch.setattr(cv2, "imread", refuse)
    monkeypatch.setattr(tifffile.TiffPageSeries, "asarray", refuse)
    monkeypatch.setattr(tifffile.TiffPage, "asarray", refuse)
    monkeypatch.setattr(scipy.io, "loadmat", refuse)
    monkeypatch.setattr(h5py.Dataset, "__getitem__", refuse)
    monkeypatch.setattr(h5py.Dataset, "read_direct", refuse)


def one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert "\n" not in text and len(err.value.lines) == 1
    return text


# -- synthetic ---------------------------------------------------------------


@pytest.mark.parametrize(
    "params",
    [
        {"height": 96, "width": 160},
        {"height": 64, "width": 80, "bands": 4, "calibration": False, "seed": 3},
    ],
)
def test_synthetic_describe_is_what_load_gives(params):
    world = SyntheticWorld(**SyntheticParams(**params).model_dump())
    assert world.describe() == WorldInfo.of(world.load())


def test_synthetic_describe_paints_nothing(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("painted")

    for name in ("build_site", "rasterise", "make_changes", "paint", "make_textures"):
        monkeypatch.setattr(synthetic_module, name, refuse)
    start = time.perf_counter()
    info = SyntheticWorld(height=16384, width=12000, bands=4).describe()
    assert time.perf_counter() - start < 1.0
    assert info == WorldInfo(MapInfo(16384, 12000, 4), CLASS_NAMES, MapInfo(16384, 12000, 4), None)


def test_synthetic_bad_params_are_one_line_each():
    with pytest.raises(UserError) as err:
        SyntheticWorld(height=10, bands=5)  # built in Python: checked as the config checks them
    height, bands = err.value.lines  # worded by novelmap.config.format_errors
    assert height == "SyntheticWorld.height: expected an integer >= 64 and <= 16384, got 10"
    assert bands == "SyntheticWorld.bands: expected 3 or 4, got 5"


def test_synthetic_load_uses_the_checked_params():
    world = SyntheticWorld(height=64.0, width=96)  # a float that is a whole number
    assert world.describe().survey == MapInfo(64, 96, 3)
    assert world.load().survey.shape == (64, 96)


# -- orthomosaic: describe agrees with load -----------------------------------


def test_orthomosaic_tiff_png_jpeg_pairs_of_other_sizes(tmp_path):
    write_tiff(tmp_path / "s.tif", ramp_image(SHAPE, 3, np.uint16))
    write_png(tmp_path / "s.png", class_ids())
    other = (56, 30)  # the calibration map is another size, kept as it is
    write_png(tmp_path / "c.png", ramp_image(other, 3))
    write_png(tmp_path / "c_l.png", class_ids(other))
    cv2.imwrite(str(tmp_path / "t.jpg"), ramp_image((24, 64), 3))
    write_tiff(tmp_path / "t_l.tif", class_ids((24, 64)))
    world = ortho(
        image=str(tmp_path / "s.tif"), labels=str(tmp_path / "s.png"), class_names=NAMES,
        calibration_image=str(tmp_path / "c.png"), calibration_labels=str(tmp_path / "c_l.png"),
        test_image=str(tmp_path / "t.jpg"), test_labels=str(tmp_path / "t_l.tif"),
        merge={"water": "water", "*": "land"},
    )  # fmt: skip
    info = world.describe()
    loaded = world.load()
    assert info == WorldInfo.of(loaded)
    assert info == WorldInfo(
        MapInfo(*SHAPE, 3), ("water", "land"), MapInfo(*other, 3), MapInfo(24, 64, 3)
    )
    assert loaded.calibration.image.shape == other + (3,)
    assert loaded.calibration.labels.shape == other


def test_orthomosaic_planar_tiff_band_choice_and_colour_mask(tmp_path):
    write_tiff(tmp_path / "ms.tif", ramp_image(SHAPE, 5, np.uint16), planar=True)
    mask = np.zeros(SHAPE + (4,), np.uint8)
    mask[..., 3] = 255
    mask[:, 20:, 1] = 200
    write_png(tmp_path / "mask.png", mask)  # RGBA colour mask
    write_tiff(tmp_path / "c.tif", ramp_image((32, 32), 5, np.uint16), planar=True)
    write_png(tmp_path / "c_mask.png", mask[:32, 8:40])
    world = ortho(
        image=str(tmp_path / "ms.tif"), labels=str(tmp_path / "mask.png"), class_names=NAMES,
        colours={"other": "#000000", "grass": [0, 200, 0]}, bands=[5, 1], normalise="percentile",
        calibration_image=str(tmp_path / "c.tif"), calibration_labels=str(tmp_path / "c_mask.png"),
    )  # fmt: skip
    assert world.describe() == WorldInfo.of(world.load())
    assert world.describe().survey == MapInfo(*SHAPE, 2)
    assert world.describe().calibration == MapInfo(32, 32, 2)


def test_orthomosaic_float_and_single_band_tiff(tmp_path):
    write_tiff(tmp_path / "f.tif", ramp_image(SHAPE, 1).astype(np.float32)[..., 0] / 300)
    tifffile.imwrite(tmp_path / "l.tif", class_ids()[None].astype(np.int16))  # (1, H, W)
    world = ortho(image=str(tmp_path / "f.tif"), labels=str(tmp_path / "l.tif"), class_names=NAMES)
    assert (
        world.describe()
        == WorldInfo.of(world.load())
        == WorldInfo(MapInfo(*SHAPE, 1), tuple(NAMES))
    )


def test_orthomosaic_describe_reads_no_pixels(tmp_path, monkeypatch):
    write_tiff(tmp_path / "s.tif", ramp_image(SHAPE, 4, np.uint16), planar=True)
    write_png(tmp_path / "s.png", class_ids())
    write_tiff(tmp_path / "c.tif", ramp_image((20, 24), 4), planar=True)
    cv2.imwrite(str(tmp_path / "c_l.jpg"), class_ids((20, 24)))
    cv2.imwrite(str(tmp_path / "t.jpg"), ramp_image((26, 18), 3))
    write_png(tmp_path / "t_l.png", class_ids((26, 18)))
    world = ortho(
        image=str(tmp_path / "s.tif"), labels=str(tmp_path / "s.png"), class_names=NAMES,
        calibration_image=str(tmp_path / "c.tif"), calibration_labels=str(tmp_path / "c_l.jpg"),
        test_image=str(tmp_path / "t.jpg"), test_labels=str(tmp_path / "t_l.png"), bands=[3, 2, 1],
    )  # fmt: skip
    no_pixels(monkeypatch)
    assert world.describe() == WorldInfo(
        MapInfo(*SHAPE, 3), tuple(NAMES), MapInfo(20, 24, 3), MapInfo(26, 18, 3)
    )


def test_orthomosaic_huge_tiff_header_is_described_instantly(tmp_path, monkeypatch):
    write_huge_tiff(tmp_path / "big.tif", 300_000, 200_000)  # 180 GB of RGB if read
    write_huge_tiff(tmp_path / "big_l.tif", 300_000, 200_000, bands=1)
    world = ortho(
        image=str(tmp_path / "big.tif"), labels=str(tmp_path / "big_l.tif"), class_names=NAMES
    )
    no_pixels(monkeypatch)
    start = time.perf_counter()
    info = world.describe()
    assert time.perf_counter() - start < 1.0
    # GDAL reads it too, and at 720 GB of float32 it is read window by window.
    lazy = MapInfo(300_000, 200_000, 3, image_in_memory=False, labels_in_memory=False)
    assert info == WorldInfo(lazy, tuple(NAMES))


def test_png_beyond_opencv_limits_is_one_line(tmp_path):
    write_png_header(tmp_path / "big.png", 40_000, 40_000)  # 1.6 G px: more than OpenCV reads
    write_png(tmp_path / "l.png", class_ids())
    world = ortho(
        image=str(tmp_path / "big.png"), labels=str(tmp_path / "l.png"), class_names=NAMES
    )
    for call in (world.describe, world.load):
        with pytest.raises(UserError) as err:
            call()
        assert one_line(err) == (
            f"orthomosaic image: cannot read {tmp_path / 'big.png'}: it is 40000 x 40000 px (width x height) and its "
            "pixel count 1600000000 is over OpenCV's limit 1073741824 "
            "(raise OPENCV_IO_MAX_IMAGE_PIXELS, or store it as TIFF)"
        )
    with pytest.raises(UserError, match="OpenCV could not decode it as PNG"):
        read_raster(tmp_path / "big.png", "img")  # no cv2.error traceback either


def test_png_header_claiming_a_big_map_is_described_instantly(tmp_path, monkeypatch):
    write_png_header(tmp_path / "big.png", 20_000, 30_000, colour_type=6)
    no_pixels(monkeypatch)
    start = time.perf_counter()
    header = raster_header(tmp_path / "big.png", "img")
    assert time.perf_counter() - start < 1.0
    assert header.shape == (20_000, 30_000, 4) and header.dtype == np.uint8


# -- the header parsers agree with the decoders ---------------------------------


def _png_cases():
    gray = (np.arange(6 * 7).reshape(6, 7) * 5 % 256).astype(np.uint8)
    rgb = np.stack([gray, gray[::-1], 255 - gray], axis=-1)
    palette = bytes(range(48))  # 16 RGB entries
    return {
        "grey1": (gray > 100, 0, 1, None, None),
        "grey8": (gray, 0, 8, None, None),
        "grey8_trns": (gray, 0, 8, b"\x00\x05", None),  # OpenCV adds no alpha to grey
        "grey16": (gray.astype(np.uint16) * 257, 0, 16, None, None),
        "rgb8": (rgb, 2, 8, None, None),
        "rgb8_trns": (rgb, 2, 8, b"\x00\x01\x00\x02\x00\x03", None),
        "rgb16": (rgb.astype(np.uint16) * 250, 2, 16, None, None),
        "palette": (gray % 16, 3, 8, None, palette),
        "palette_trns": (gray % 16, 3, 8, b"\x00\x80", palette),
        "grey_alpha": (np.stack([gray, 255 - gray], axis=-1), 4, 8, None, None),
        "grey_alpha16": (
            np.stack([gray, 255 - gray], axis=-1).astype(np.uint16) * 3,
            4,
            16,
            None,
            None,
        ),
        "rgba8": (np.concatenate([rgb, gray[..., None]], axis=-1), 6, 8, None, None),
        "rgba16": (
            np.concatenate([rgb, gray[..., None]], axis=-1).astype(np.uint16) * 200,
            6,
            16,
            None,
            None,
        ),
    }


@pytest.mark.parametrize("case", sorted(_png_cases()))
def test_png_header_agrees_with_opencv(tmp_path, monkeypatch, case):
    pixels, colour_type, depth, trns, palette = _png_cases()[case]
    path = tmp_path / f"{case}.png"
    write_png_raw(path, pixels, colour_type, depth, trns=trns, palette=palette)
    data = read_raster(path, "img")
    no_pixels(monkeypatch)  # from the IHDR (and tRNS) alone
    header = raster_header(path, "img")
    assert (header.shape, header.dtype) == (data.shape, data.dtype)


def test_jpeg_and_tiff_headers_agree_with_the_decoders(tmp_path, monkeypatch):
    image = ramp_image((30, 44), 3)
    files = {
        "grey.jpg": lambda p: cv2.imwrite(str(p), image[..., 0]),
        "colour.jpeg": lambda p: cv2.imwrite(str(p), image),
        "progressive.jpg": lambda p: cv2.imwrite(str(p), image, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]),
        "rgb.tif": lambda p: write_tiff(p, image),
        "planar.tiff": lambda p: write_tiff(p, ramp_image((30, 44), 6, np.uint16), planar=True),
        "grey.tif": lambda p: write_tiff(p, image[..., 0]),
        "float.tif": lambda p: write_tiff(p, image.astype(np.float64)),
        "bands_first_1.tif": lambda p: tifffile.imwrite(p, image[None, ..., 0]),
        "jpeg_named.png": lambda p: p.write_bytes((tmp_path / "colour.jpeg").read_bytes()),
        "bmp_named.png": lambda p: p.write_bytes(cv2.imencode(".bmp", image)[1].tobytes()),
    }
    decoded = {}
    for name, write in files.items():
        write(tmp_path / name)
        decoded[name] = read_raster(tmp_path / name, "img")
        header = raster_header(tmp_path / name, "img")
        assert (header.shape, header.dtype) == (decoded[name].shape, decoded[name].dtype), name
    no_pixels(monkeypatch)  # all but the BMP in disguise come from their headers alone
    for name in set(files) - {"bmp_named.png"}:
        header = raster_header(tmp_path / name, "img")
        assert (header.shape, header.dtype) == (decoded[name].shape, decoded[name].dtype), name


def test_cmyk_jpeg_header_agrees_with_opencv(tmp_path):
    image_module = pytest.importorskip("PIL.Image")
    image_module.fromarray(ramp_image((20, 30), 3)).convert("CMYK").save(tmp_path / "cmyk.jpg")
    data, header = (
        read_raster(tmp_path / "cmyk.jpg", "img"),
        raster_header(tmp_path / "cmyk.jpg", "img"),
    )
    assert (header.shape, header.dtype) == (data.shape, data.dtype) == ((20, 30, 3), np.uint8)


# -- orthomosaic: bad input, found before any pixel is read -----------------------


@pytest.fixture
def survey(tmp_path):
    write_tiff(tmp_path / "s.tif", ramp_image(SHAPE, 3, np.uint16))
    write_png(tmp_path / "s.png", class_ids())
    return {
        "image": str(tmp_path / "s.tif"),
        "labels": str(tmp_path / "s.png"),
        "class_names": NAMES,
    }


@pytest.mark.parametrize("kind", ["calibration", "test"])
@pytest.mark.parametrize("bands", [4, 2])
def test_other_band_count_is_one_line_before_any_pixel(tmp_path, survey, monkeypatch, kind, bands):
    write_tiff(tmp_path / "o.tif", ramp_image((30, 30), bands, np.uint16), planar=True)
    write_png(tmp_path / "o.png", class_ids((30, 30)))
    world = ortho(
        **survey,
        **{f"{kind}_image": str(tmp_path / "o.tif"), f"{kind}_labels": str(tmp_path / "o.png")},
    )
    expected = (
        f"orthomosaic: {kind} image {tmp_path / 'o.tif'} has {bands} bands but the survey image "
        f"{survey['image']} has 3; expected the same bands (pick them with the bands parameter)"
    )
    no_pixels(monkeypatch)
    for call in (world.describe, world.load):
        with pytest.raises(UserError) as err:
            call()
        assert one_line(err) == expected


def test_other_band_count_is_caught_before_scaling_in_load(tmp_path, survey, monkeypatch):
    # Should a header ever disagree with the decoder, load still checks the
    # bands it read against the survey's scaling before applying it.
    write_tiff(tmp_path / "o.tif", ramp_image(SHAPE, 4, np.uint16), planar=True)
    world = ortho(
        **survey, calibration_image=str(tmp_path / "o.tif"), calibration_labels=survey["labels"]
    )
    real = raster_module.raster_header

    def header(path, what):
        h = real(path, what)
        return (
            raster_module.RasterHeader(h.shape[:2] + (3,), h.dtype)
            if str(path).endswith("o.tif")
            else h
        )

    monkeypatch.setattr(ortho_module, "raster_header", header)
    apply = raster_module.Scaling.apply

    def scale(self, image, valid=None):
        assert image.shape[2] == 3, "the 4-band calibration image was scaled"
        return apply(self, image, valid)

    monkeypatch.setattr(raster_module.Scaling, "apply", scale)
    with pytest.raises(UserError) as err:
        world.load()
    assert (
        "decodes to 40 x 48 x 4 (rows x cols x bands) but its header says 40 x 48 x 3"
        in one_line(err)
    )


def test_band_choice_fits_every_map(tmp_path, survey):
    write_tiff(tmp_path / "o.tif", ramp_image((30, 30), 4, np.uint16), planar=True)
    write_png(tmp_path / "o.png", class_ids((30, 30)))
    world = ortho(
        **survey,
        bands=[3, 1],
        calibration_image=str(tmp_path / "o.tif"),
        calibration_labels=str(tmp_path / "o.png"),
    )
    assert world.describe() == WorldInfo.of(world.load())  # two bands each: fine
    world = ortho(
        **survey,
        bands=[4],
        calibration_image=str(tmp_path / "o.tif"),
        calibration_labels=str(tmp_path / "o.png"),
    )
    with pytest.raises(UserError) as err:
        world.describe()
    assert (
        one_line(err)
        == f"orthomosaic: {survey['image']}: bands [4] do not exist; the image has 3 bands (1..3)"
    )


def _bad_inputs(tmp_path, survey):
    """(params, expected message) that describe and load must both reject."""
    write_png(tmp_path / "narrow.png", class_ids((40, 40)))
    write_png(tmp_path / "rgb.png", ramp_image(SHAPE, 3))
    write_tiff(tmp_path / "f16.tif", ramp_image(SHAPE, 3, np.uint16))
    (tmp_path / "bad.tif").write_bytes(b"not a tiff at all")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    (tmp_path / "map.bmpx").write_bytes(b"\x00" * 10)
    s, t = survey, tmp_path
    return [
        ({**s, "labels": str(t / "narrow.png")},
         f"orthomosaic: image {s['image']} is 48 x 40 px but labels {t / 'narrow.png'} are 40 x 40 px (width x height); expected the same size"),
        ({**s, "calibration_image": str(t / "missing.tif"), "calibration_labels": s["labels"]},
         f"orthomosaic image: file {t / 'missing.tif'} not found"),
        ({**s, "test_image": s["image"], "test_labels": str(t / "map.bmpx")},
         f"orthomosaic labels: {t / 'map.bmpx'} has an unreadable format ('.bmpx'); expected one of {', '.join(sorted(readers()))}"),
        ({**s, "image": str(t / "bad.png")},
         f"orthomosaic image: cannot read {t / 'bad.png'}: OpenCV could not decode it as PNG"),
        ({**s, "labels": str(t / "rgb.png")},
         f"orthomosaic: {t / 'rgb.png'}: labels have shape (40, 48, 3); expected one band of class ids, "
         "or give a colours table to read an RGB colour mask"),
        ({**s, "colours": {"grass": "#00ff00"}},
         f"orthomosaic: {s['labels']}: a colour mask needs 3 or 4 channels, found shape (40, 48)"),
        ({**s, "labels": str(t / "f16.tif"), "colours": {"grass": "#00ff00"}},
         f"orthomosaic: {t / 'f16.tif'}: a colour mask needs 8-bit channels, found uint16"),
        ({**s, "labels": str(t / "rgb.png"), "colours": {"lake": "#0000ff"}},
         f"orthomosaic: {t / 'rgb.png'}: colours name 'lake', not among class_names (other, grass, water)"),
        ({**s, "band_names": ["r", "g"]},
         "orthomosaic: 2 band_names for 3 bands; expected one name per band"),
        ({**s, "normalise": "fixed"},
         f"orthomosaic: {s['image']}: normalise 'fixed' needs max_value > 0, got None"),
        ({**s, "merge": {"lake": "water"}},
         "orthomosaic: merge table names 'lake', which is not among the classes (other, grass, water)"),
    ]  # fmt: skip


def test_describe_rejects_what_load_rejects_with_the_same_line(tmp_path, survey):
    for params, expected in _bad_inputs(tmp_path, survey):
        world = ortho(**params)
        for call in (world.describe, world.load):
            with pytest.raises(UserError) as err:
                call()
            assert one_line(err) == expected, call.__name__
    (tmp_path / "bad.tif").write_bytes(b"not a tiff at all")
    for call in ("describe", "load"):
        with pytest.raises(
            UserError, match=r"^orthomosaic image: cannot read .*bad.tif as TIFF \("
        ):
            getattr(ortho(**{**survey, "image": str(tmp_path / "bad.tif")}), call)()


# -- rit18 ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mats(tmp_path_factory):
    root = tmp_path_factory.mktemp("rit18")
    write_rit18_v5(root / "v5.mat")
    write_rit18_v73(root / "v73.mat")
    return root / "v5.mat", root / "v73.mat"


@pytest.mark.parametrize("version", [0, 1])
@pytest.mark.parametrize(
    "params",
    [
        {},
        {"survey": "val", "bands": [3, 2, 1], "merge": "six"},
        {"calibration": False, "merge": "none"},
    ],
)
def test_rit18_describe_is_what_load_gives(mats, version, params):
    world = rit18(mats[version], **params)
    assert world.describe() == WorldInfo.of(world.load())


def test_rit18_flights_keep_their_own_sizes(mats):
    info = rit18(mats[0]).describe()
    assert info.survey == MapInfo(*RIT18_SHAPE, 6) and info.calibration == MapInfo(
        *RIT18_VAL_SHAPE, 6
    )
    assert info.test is None and info.class_names == ("grass", "tree", "beach", "other")
    # A calibration flight larger than the survey is loaded as it is, too.
    assert rit18(mats[1], survey="val", bands=[1]).describe().calibration == MapInfo(
        *RIT18_SHAPE, 1
    )


def test_rit18_larger_calibration_flight_is_loaded_as_is(tmp_path):
    train_data, train_labels = rit18_arrays((40, 50), 0)
    val_data, val_labels = rit18_arrays((64, 36), 1)
    path = tmp_path / "sizes.mat"
    scipy.io.savemat(str(path), {"train_data": train_data, "train_labels": train_labels,
                                 "val_data": val_data, "val_labels": val_labels})  # fmt: skip
    world = rit18(path).load()
    assert world.survey.image.shape == (40, 50, 6)
    assert world.calibration.image.shape == (64, 36, 6)
    assert world.calibration.labels.shape == (64, 36)


@pytest.mark.parametrize("version", [0, 1])
def test_rit18_describe_reads_no_data(mats, monkeypatch, version):
    world = rit18(mats[version])
    expected = world.describe()
    no_pixels(monkeypatch)
    assert world.describe() == expected


def test_rit18_compressed_v5_describe_reads_headers_only(tmp_path, monkeypatch):
    train_data, train_labels = rit18_arrays(RIT18_SHAPE, 0)
    path = tmp_path / "zipped.mat"
    scipy.io.savemat(
        str(path), {"train_data": train_data, "train_labels": train_labels}, do_compression=True
    )
    no_pixels(monkeypatch)
    assert rit18(path, calibration=False).describe().survey == MapInfo(*RIT18_SHAPE, 6)


@pytest.mark.parametrize("h5", [False, True])
def test_rit18_band_count_mismatch_between_flights_before_scaling(tmp_path, monkeypatch, h5):
    train_data, train_labels = rit18_arrays((20, 30), 0)
    val_data, val_labels = rit18_arrays((24, 28), 1)
    arrays = {"train_data": train_data, "train_labels": train_labels,
              "val_data": val_data[:6], "val_labels": val_labels}  # fmt: skip
    path = tmp_path / "bands.mat"
    if h5:
        with h5py.File(path, "w", userblock_size=512) as f:
            for name, a in arrays.items():
                f.create_dataset(name, data=a.T)
    else:
        scipy.io.savemat(str(path), arrays)
    world = rit18(path)
    expected = f"rit18: {path} variable val_data has shape (6, 24, 28); expected (7, height, width)"
    monkeypatch.setattr(rit18_module, "fit_scaling", lambda *a, **k: pytest.fail("scaled"))
    monkeypatch.setattr(rit18_module, "read_flight", lambda *a, **k: pytest.fail("read"))
    for call in (world.describe, world.load):
        with pytest.raises(UserError) as err:
            call()
        assert one_line(err) == expected


def test_rit18_header_checks(tmp_path):
    path = tmp_path / "float_labels.mat"
    scipy.io.savemat(str(path), {"train_data": np.ones((7, 4, 5), np.uint16),
                                 "train_labels": np.zeros((4, 5), np.float64)})  # fmt: skip
    for call in ("describe", "load"):
        with pytest.raises(UserError) as err:
            getattr(rit18(path, calibration=False), call)()
        assert one_line(err) == (
            f"rit18: {path} variable train_labels is float64; expected integer class ids"
        )
    path = tmp_path / "train_only.mat"
    scipy.io.savemat(
        str(path), dict(zip(("train_data", "train_labels"), rit18_arrays((4, 5), 0), strict=True))
    )
    with pytest.raises(UserError) as err:
        rit18(path).describe()  # the calibration flight is missing
    assert one_line(err) == (
        f"rit18: {path} has no variable 'val_data', 'val_labels'; expected train_data, "
        "train_labels, val_data, val_labels, found: train_data, train_labels"
    )
    with pytest.raises(UserError) as err:
        rit18(tmp_path / "nope.mat").describe()
    assert one_line(err) == f"rit18: file {tmp_path / 'nope.mat'} not found"


def test_rit18_params_checked_without_the_config(mats):
    # Built in Python, the world checks its parameters as the config does ...
    refused = [
        (
            {"bands": [7]},
            "Rit18World.bands: bands [7] do not exist; RIT-18 has spectral bands 1..6",
        ),
        ({"bands": [1, 1]}, "Rit18World.bands: bands [1, 1] repeat a band"),
        ({"survey": "test"}, "Rit18World.survey: expected 'train' or 'val', got 'test'"),
        (
            {"normalise": "fixed", "max_value": 0.0},
            "Rit18World.max_value: expected a number > 0.0, got 0.0",
        ),
    ]
    for params, expected in refused:
        with pytest.raises(UserError) as err:
            Rit18World(path=str(mats[0]), **params)
        assert one_line(err) == expected
    # ... and what only the world knows is refused by describe and load.
    cases = [
        (
            {"merge": "paper5"},
            "rit18: unknown merge preset 'paper5'; expected one of paper4, six, none or a table",
        ),
    ]
    for params, expected in cases:
        world = Rit18World(path=str(mats[0]), **params)
        for call in (world.describe, world.load):
            with pytest.raises(UserError) as err:
                call()
            assert one_line(err) == expected
