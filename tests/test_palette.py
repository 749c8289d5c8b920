"""Class colours: the user's where given, otherwise colours a person tells apart."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from novelmap.errors import UserError
from novelmap.geo.palette import (
    FIXED_COLOURS,
    IGNORE_COLOUR,
    MIN_DELTA_E,
    class_palette,
    colour_lookup,
    delta_e,
    delta_e_lab,
    ignore_colour,
)
from novelmap_worlds.rit18 import CLASSES as RIT18_CLASSES
from novelmap_worlds.scene import CLASS_NAMES as SYNTHETIC_CLASSES


def _closest_pair(colours) -> float:
    return min(delta_e(a, b) for a, b in itertools.combinations(colours, 2))


def test_delta_e_is_ciede2000():
    # Test pairs 1, 17 and 25 of Sharma, Wu and Dalal (2005), Table 1.
    assert delta_e_lab([50, 2.6772, -79.7751], [50, 0, -82.7485]) == pytest.approx(2.0425, abs=1e-4)
    assert delta_e_lab([50, 2.5, 0], [73, 25, -18]) == pytest.approx(27.1492, abs=1e-4)
    assert delta_e_lab([60.2574, -34.0099, 36.2677], [60.4626, -34.1751, 39.4387]) == pytest.approx(
        1.2644, abs=1e-4
    )
    assert delta_e((10, 20, 30), (10, 20, 30)) == 0.0


def test_land_and_water_no_longer_two_blues():
    # The old palette gave an unknown "land" tab20's first blue next to water's blue.
    assert delta_e((31, 119, 180), FIXED_COLOURS["water"]) < 10
    land, water = class_palette(["land", "water"])
    assert water == FIXED_COLOURS["water"]
    assert delta_e(land, water) >= MIN_DELTA_E


@pytest.mark.parametrize("n", [2, 5, 10, 16, 24])
def test_any_two_palette_colours_differ_by_at_least_the_minimum(n):
    palette = class_palette([f"class {i}" for i in range(n)])
    assert len(palette) == n
    assert _closest_pair([*palette, IGNORE_COLOUR]) >= MIN_DELTA_E
    assert all(len(c) == 3 and all(0 <= v <= 255 for v in c) for c in palette)


def test_many_classes_still_distinct_and_stable():
    names = [f"class {i}" for i in range(40)]
    palette = class_palette(names)
    assert len(set(palette)) == 40
    assert (
        _closest_pair(palette) > 10
    )  # beyond 24 classes the minimum cannot hold, but no near-twins
    assert class_palette(names) == palette  # deterministic


@pytest.mark.parametrize("names", [SYNTHETIC_CLASSES, RIT18_CLASSES], ids=["synthetic", "rit18"])
def test_built_in_worlds_keep_their_fixed_colours_and_stay_apart(names):
    palette = class_palette(names)
    assert _closest_pair([*palette, IGNORE_COLOUR]) >= MIN_DELTA_E
    for name, colour in zip(names, palette, strict=True):
        if name in FIXED_COLOURS:
            assert colour == FIXED_COLOURS[name], name


def test_fixed_colour_too_close_to_an_earlier_one_goes_to_the_palette():
    lake, water = class_palette(["lake", "water"])  # both fixed to the same blue
    assert lake == FIXED_COLOURS["lake"] and delta_e(lake, water) >= MIN_DELTA_E


def test_user_colours_are_used_exactly_and_the_rest_kept_apart():
    user = ((0, 114, 178), (30, 100, 200))  # two blues: the user's choice, kept
    assert class_palette(["a", "b"], user) == [(0, 114, 178), (30, 100, 200)]
    palette = class_palette(["a", "water", "c"], [(250, 10, 10), None])
    assert palette[0] == (250, 10, 10) and palette[1] == FIXED_COLOURS["water"]
    assert min(delta_e(palette[2], c) for c in palette[:2]) >= MIN_DELTA_E
    assert class_palette(["a", "b"], {"b": (1, 2, 3)})[1] == (1, 2, 3)
    assert class_palette(["a", "b"], [np.array([1, 2, 3])])[0] == (1, 2, 3)


@pytest.mark.parametrize(
    ("colours", "match"),
    [
        ([(0, 0, 256)], "three integers 0-255"),
        ([(0, 0)], "three integers 0-255"),
        ([(0.5, 0, 0)], "three integers 0-255"),
        (["red"], "three integers 0-255"),
        ([(0, 0, 0)] * 3, "3 colours for 2 classes"),
        ({"zebra": (0, 0, 0)}, "'zebra' not among the classes"),
    ],
)
def test_bad_user_colours_are_one_line(colours, match):
    with pytest.raises(UserError, match=match):
        class_palette(["a", "b"], colours)


def test_ignore_colour_moves_away_from_a_black_class():
    assert ignore_colour(class_palette(["a", "b"])) == IGNORE_COLOUR
    moved = ignore_colour([(0, 0, 0), (255, 255, 255)])
    assert min(delta_e(moved, c) for c in [(0, 0, 0), (255, 255, 255)]) >= MIN_DELTA_E
    lut = colour_lookup([(200, 20, 30), (40, 50, 160)])
    assert lut.shape == (256, 3) and lut.dtype == np.uint8
    assert tuple(lut[1]) == (40, 50, 160) and tuple(lut[2]) == tuple(lut[255]) == IGNORE_COLOUR
    assert tuple(colour_lookup([(0, 0, 0)])[255]) == ignore_colour([(0, 0, 0)]) != IGNORE_COLOUR
