"""The orthomosaic world and raster reading: formats, label kinds, scaling, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from support_worlds import THIRDS_NAMES as NAMES
from support_worlds import class_thirds, ortho_world, ramp_image, write_png, write_tiff

from novelmap.errors import UserError
from novelmap_worlds.orthomosaic import parse_colour
from novelmap_worlds.raster import fit_scaling, read_raster, readers

SHAPE = (40, 48)


def class_ids(shape=SHAPE) -> np.ndarray:
    """0 / 1 / 2 in vertical thirds, 255 (unlabelled) in the top row."""
    return class_thirds(shape, unlabelled_row=0)


def load(**params):
    return ortho_world(**params).load()


@pytest.fixture
def pair(tmp_path):
    image, labels = tmp_path / "site.tif", tmp_path / "site_labels.png"
    write_tiff(image, ramp_image(SHAPE, 3, np.uint16))
    write_png(labels, class_ids())
    return image, labels


def test_tiff_image_with_class_id_png(pair):
    image, labels = pair
    world = load(image=str(image), labels=str(labels), class_names=NAMES)
    raw = ramp_image(SHAPE, 3, np.uint16)
    assert world.survey.image.dtype == np.float32 and world.survey.image.shape == SHAPE + (3,)
    assert np.allclose(world.survey.image, raw / 65535.0)  # 'dtype' scaling
    assert np.array_equal(world.survey.labels, class_ids())
    assert world.class_names == tuple(NAMES) and world.band_names == ("red", "green", "blue")
    assert world.calibration is None and world.test is None and world.name == "site"


def test_png_image_is_read_as_rgb(tmp_path):
    rgb = np.zeros(SHAPE + (3,), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 10
    rgb[0, 0] = (1, 2, 3)  # no band may be constant
    write_png(tmp_path / "a.png", rgb)
    assert np.array_equal(read_raster(tmp_path / "a.png", "img"), rgb)  # BGR -> RGB undone
    write_png(tmp_path / "l.png", class_ids())
    world = load(image=str(tmp_path / "a.png"), labels=str(tmp_path / "l.png"), class_names=NAMES)
    assert world.survey.image[5, 5].tolist() == pytest.approx([200 / 255, 100 / 255, 10 / 255])


def test_planar_multiband_tiff_and_band_choice(tmp_path):
    raw = ramp_image(SHAPE, 5, np.uint16)
    write_tiff(tmp_path / "ms.tif", raw, planar=True)
    assert np.array_equal(read_raster(tmp_path / "ms.tif", "img"), raw)  # bands moved last
    write_png(tmp_path / "l.png", class_ids())
    world = load(
        image=str(tmp_path / "ms.tif"), labels=str(tmp_path / "l.png"), class_names=NAMES,
        bands=[5, 1], normalise="percentile", percentile=100.0,
    )  # fmt: skip
    assert world.band_names == ("band_5", "band_1")
    assert np.allclose(world.survey.image[..., 0], raw[..., 4] / raw[..., 4].max())
    assert np.allclose(world.survey.image[..., 1], raw[..., 0] / raw[..., 0].max())


def test_float_image_and_jpeg(tmp_path):
    image = ramp_image(SHAPE, 3).astype(np.float32) / 300.0
    write_tiff(tmp_path / "f.tif", image)
    write_png(tmp_path / "l.png", class_ids())
    world = load(image=str(tmp_path / "f.tif"), labels=str(tmp_path / "l.png"), class_names=NAMES)
    assert np.allclose(world.survey.image, image)
    import cv2

    cv2.imwrite(str(tmp_path / "p.jpg"), ramp_image(SHAPE, 3))
    assert read_raster(tmp_path / "p.jpg", "img").shape == SHAPE + (3,)


def test_colour_mask_with_merge_and_calibration_pair(tmp_path):
    colours = {"other": "#808080", "grass": [0, 200, 0], "water": "#0000ff"}
    palette = {0: (128, 128, 128), 1: (0, 200, 0), 2: (0, 0, 255), 255: (0, 0, 0)}
    mask = np.zeros(SHAPE + (3,), np.uint8)
    for k, c in palette.items():
        mask[class_ids() == k] = c
    for stem in ("s", "c"):
        write_tiff(tmp_path / f"{stem}.tif", ramp_image(SHAPE, 3))
        write_png(tmp_path / f"{stem}_mask.png", mask)
    world = load(
        image=str(tmp_path / "s.tif"), labels=str(tmp_path / "s_mask.png"), class_names=NAMES,
        colours=colours, ignore_colours=["#000000"], merge={"water": "water", "*": "land"},
        calibration_image=str(tmp_path / "c.tif"), calibration_labels=str(tmp_path / "c_mask.png"),
    )  # fmt: skip
    assert world.class_names == ("water", "land")
    expected = np.select([class_ids() == 2, class_ids() == 255], [0, 255], 1).astype(np.uint8)
    assert np.array_equal(world.survey.labels, expected)
    assert np.array_equal(world.calibration.labels, expected)
    assert world.calibration.image.shape == world.survey.image.shape


def test_nodata_pixels_are_ignored(tmp_path):
    image = ramp_image(SHAPE, 3, np.uint16) + 1
    image[:, :5] = 0
    write_tiff(tmp_path / "n.tif", image)
    write_png(tmp_path / "l.png", class_ids())
    world = load(
        image=str(tmp_path / "n.tif"), labels=str(tmp_path / "l.png"), class_names=NAMES, nodata=0
    )
    assert np.all(world.survey.labels[:, :5] == 255)
    assert np.all(world.survey.labels[1:, 5:16] == 0)


def test_parse_colour():
    assert parse_colour("#0a0B0c", "w") == (10, 11, 12)
    assert parse_colour([1, 2, 3], "w") == (1, 2, 3)
    with pytest.raises(UserError, match="is not '#rrggbb'"):
        parse_colour("#12345", "w")
    with pytest.raises(UserError, match="is not three values in 0..255"):
        parse_colour([1, 2, 300], "w")


def test_fit_scaling_modes_worked_by_hand():
    image = np.array([[[0, 10], [50, 20]], [[100, 30], [200, 40]]], np.uint8)
    assert fit_scaling(image, "dtype", "w").divisor.tolist() == [255, 255]
    assert fit_scaling(image, "percentile", "w", percentile=100).divisor.tolist() == [200, 40]
    assert fit_scaling(image, "fixed", "w", max_value=80).divisor.tolist() == [80, 80]
    scaled = fit_scaling(image, "fixed", "w", max_value=80).apply(image)
    assert scaled[..., 0].tolist() == [[0.0, 0.625], [1.0, 1.0]]  # clipped at 1
    with pytest.raises(UserError, match=r"values in \[-1, 2\]; expected \[0, 1\]"):
        fit_scaling(np.array([[[-1.0], [2.0]]]), "dtype", "w")


# -- bad input: one clear line each ----------------------------------------


def test_image_and_labels_of_different_sizes(tmp_path):
    write_tiff(tmp_path / "i.tif", ramp_image(SHAPE, 3))
    write_png(tmp_path / "l.png", class_ids((SHAPE[0], SHAPE[1] - 8)))
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "i.tif"), labels=str(tmp_path / "l.png"), class_names=NAMES)
    assert str(err.value) == (
        f"orthomosaic: image {tmp_path / 'i.tif'} is 48 x 40 px but labels {tmp_path / 'l.png'} "
        "are 40 x 40 px (width x height); expected the same size"
    )


def test_label_value_outside_the_class_table(pair):
    image, labels = pair
    with pytest.raises(UserError) as err:
        load(image=str(image), labels=str(labels), class_names=["other", "grass"])
    assert str(err.value) == (
        f"orthomosaic: {labels}: label values 2 are outside the class table (expected 0..1 or ignore 255)"
    )


def test_unknown_colour_in_colour_mask(tmp_path):
    mask = np.zeros(SHAPE + (3,), np.uint8)
    mask[:] = (0, 200, 0)
    mask[3, 7] = (255, 0, 255)
    write_tiff(tmp_path / "i.tif", ramp_image(SHAPE, 3))
    write_png(tmp_path / "m.png", mask)
    with pytest.raises(UserError) as err:
        load(
            image=str(tmp_path / "i.tif"),
            labels=str(tmp_path / "m.png"),
            class_names=NAMES,
            colours={"grass": "#00c800"},
        )
    assert str(err.value) == (
        f"orthomosaic: {tmp_path / 'm.png'}: colour (255, 0, 255) (#ff00ff) at row 3, col 7 is not in the "
        "colour table (1 pixels with unknown colours); expected one of: grass=#00c800"
    )


def test_nan_band(tmp_path, pair):
    _, labels = pair
    image = ramp_image(SHAPE, 3).astype(np.float32) / 255
    image[4, 4, 1] = np.nan
    write_tiff(tmp_path / "nan.tif", image)
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "nan.tif"), labels=str(labels), class_names=NAMES)
    assert (
        str(err.value)
        == f"orthomosaic: {tmp_path / 'nan.tif'}: band 2 has 1 NaN or infinite pixels; expected finite values"
    )


def test_constant_band(tmp_path, pair):
    _, labels = pair
    image = ramp_image(SHAPE, 3)
    image[..., 2] = 0
    write_tiff(tmp_path / "empty.tif", image)
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "empty.tif"), labels=str(labels), class_names=NAMES)
    assert str(err.value) == (
        f"orthomosaic: {tmp_path / 'empty.tif'}: band 3 is constant (0 everywhere); expected an image "
        "band with content (drop empty bands with the bands parameter)"
    )


def test_missing_file(tmp_path, pair):
    _, labels = pair
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "missing.tif"), labels=str(labels), class_names=NAMES)
    assert str(err.value) == f"orthomosaic image: file {tmp_path / 'missing.tif'} not found"


def test_unreadable_format(tmp_path, pair):
    _, labels = pair
    (tmp_path / "map.bmpx").write_bytes(b"\x00" * 10)
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "map.bmpx"), labels=str(labels), class_names=NAMES)
    assert str(err.value) == (
        f"orthomosaic image: {tmp_path / 'map.bmpx'} has an unreadable format ('.bmpx'); "
        f"expected one of {', '.join(sorted(readers()))}"
    )
    assert {".jpeg", ".jpg", ".png", ".tif", ".tiff", ".vrt"} <= set(readers())


def test_corrupt_files(tmp_path, pair):
    _, labels = pair
    (tmp_path / "bad.tif").write_bytes(b"not a tiff at all")
    with pytest.raises(UserError, match=r"^orthomosaic image: cannot read .*bad.tif as TIFF \("):
        load(image=str(tmp_path / "bad.tif"), labels=str(labels), class_names=NAMES)
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(UserError) as err:
        load(image=str(tmp_path / "bad.png"), labels=str(labels), class_names=NAMES)
    assert (
        str(err.value)
        == f"orthomosaic image: cannot read {tmp_path / 'bad.png'}: OpenCV could not decode it as PNG"
    )


def test_missing_params_and_half_a_pair(pair):
    image, labels = pair
    with pytest.raises(UserError) as err:
        load(class_names=NAMES)
    assert (
        str(err.value)
        == "orthomosaic: params image and labels required (paths to the survey rasters)"
    )
    with pytest.raises(UserError, match="class_names required"):
        load(image=str(image), labels=str(labels))
    with pytest.raises(UserError) as err:
        load(image=str(image), labels=str(labels), class_names=NAMES, calibration_image=str(image))
    assert str(err.value) == (
        "orthomosaic: calibration_image and calibration_labels go together; got only one of them"
    )


def test_colour_labels_without_table_and_bad_bands(tmp_path, pair):
    image, _ = pair
    write_png(tmp_path / "rgb.png", np.zeros(SHAPE + (3,), np.uint8))
    with pytest.raises(UserError, match="give a colours table to read an RGB colour mask"):
        load(image=str(image), labels=str(tmp_path / "rgb.png"), class_names=NAMES)
    write_png(tmp_path / "l.png", class_ids())
    with pytest.raises(UserError) as err:
        load(image=str(image), labels=str(tmp_path / "l.png"), class_names=NAMES, bands=[4])
    assert (
        str(err.value)
        == f"orthomosaic: {image}: bands [4] do not exist; the image has 3 bands (1..3)"
    )
