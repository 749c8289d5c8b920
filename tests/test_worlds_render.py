"""The world picture: a PNG with image, labels, legend and grid; stable class colours."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from support_worlds import synthetic

from novelmap.errors import UserError
from novelmap.geo.world_render import FIXED_COLOURS, class_colours, render_world_png
from novelmap.interfaces import MapData, World

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_render_writes_a_png_with_three_panels(tmp_path):
    path = tmp_path / "world.png"
    render_world_png(synthetic(0, 256), str(path))
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    picture = cv2.imread(str(path))
    h, w = picture.shape[:2]
    assert w > 2.2 * h  # image, labels and the calibration image side by side (two would be 1.6)
    # Water blue appears: the label panel uses the class colours.
    assert np.any(np.all(picture == np.array(FIXED_COLOURS["water"][::-1]), axis=-1))


def test_render_calibration_epoch_and_errors(tmp_path):
    world = synthetic(0, 256)
    render_world_png(world, str(tmp_path / "cal.png"), cell_size=64, epoch="calibration")
    assert (tmp_path / "cal.png").read_bytes()[:8] == PNG_SIGNATURE
    with pytest.raises(UserError, match="has no test map"):
        render_world_png(world, str(tmp_path / "t.png"), epoch="test")
    with pytest.raises(UserError, match="epoch must be survey, calibration or test"):
        render_world_png(world, str(tmp_path / "t.png"), epoch="winter")
    assert not (tmp_path / "t.png").exists()


def test_render_false_colour_and_single_band_with_ignore(tmp_path):
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, (140, 150)).astype(np.uint8)
    labels[:10] = 255
    two = World(
        MapData(rng.random((140, 150, 2), dtype=np.float32), labels),
        ("a", "b", "c"),
        band_names=("x", "y"),
    )
    render_world_png(two, str(tmp_path / "two.png"))
    five = World(MapData(rng.random((140, 150, 5), dtype=np.float32), labels), ("a", "b", "c"))
    render_world_png(five, str(tmp_path / "five.png"))
    for name in ("two.png", "five.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG_SIGNATURE


def test_class_colours_fixed_for_common_names_and_stable_otherwise():
    colours = class_colours(["Water", "tree", "grass", "sand", "other", "zebra", "yak"])
    assert colours["Water"] == FIXED_COLOURS["water"]
    assert colours["sand"] == class_colours(["beach"])["beach"]
    assert colours == class_colours(["Water", "tree", "grass", "sand", "other", "zebra", "yak"])
    many = class_colours([f"class {i}" for i in range(30)])
    assert len(set(many.values())) == 30  # no two classes share a colour
    assert all(0 <= v <= 255 for rgb in many.values() for v in rgb)
    rit = class_colours(["water (lake)", "water (pond)", "road_markings"])
    assert (
        rit["water (lake)"] != rit["water (pond)"]
        and rit["road_markings"] == FIXED_COLOURS["road markings"]
    )


def test_render_uses_the_worlds_own_class_colours(tmp_path):
    rng = np.random.default_rng(0)
    labels = np.zeros((140, 150), np.uint8)
    labels[70:] = 1
    user = ((201, 13, 177), (17, 199, 61))
    world = World(
        MapData(rng.random((140, 150, 3), dtype=np.float32), labels),
        ("land", "water"),
        class_colours=user,
    )
    render_world_png(world, str(tmp_path / "own.png"))
    picture = cv2.imread(str(tmp_path / "own.png"))
    for rgb in user:
        assert np.any(np.all(picture == np.array(rgb[::-1]), axis=-1))
    assert class_colours(("land", "water"), user) == dict(zip(("land", "water"), user, strict=True))


def test_land_and_water_get_colours_that_look_different():
    from novelmap.geo.palette import MIN_DELTA_E, delta_e

    colours = class_colours(["land", "water"])
    assert delta_e(colours["land"], colours["water"]) >= MIN_DELTA_E
