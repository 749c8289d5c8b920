"""Conformance checks of world plugins: what ``load()`` gives and what ``describe()`` says.

The world's own parameters decide its size, so check worlds with small ones
(``registered_plugins("world", params={...})``).
"""

from __future__ import annotations

import numpy as np

from novelmap.interfaces import MapData, World, WorldInfo, WorldSource
from novelmap.plugin_checks import check_world as host_check_world
from novelmap.testing._base import Check, PluginUnderTest, checks_of


def _load(plugin: PluginUnderTest) -> tuple[WorldSource, World]:
    source = plugin.build()
    return source, host_check_world(source.load(), None)


def check_loads(plugin: PluginUnderTest) -> None:
    """``load()`` gives a ``World`` the host accepts (``plugin_checks.check_world``): float32
    images in [0, 1], integer labels holding class ids or the ignore index, matching bands."""
    _load(plugin)


def check_describe_matches_load(plugin: PluginUnderTest) -> None:
    """``describe()`` says what ``load()`` gives: ``WorldInfo.of(load())``."""
    source = plugin.build()
    info = source.describe()
    assert isinstance(info, WorldInfo), (
        f"describe() returned {type(info).__name__}; expected a WorldInfo"
    )
    loaded = WorldInfo.of(host_check_world(source.load(), None))
    assert info == loaded, f"describe() gave {info}, load() {loaded}"


def check_metadata(plugin: PluginUnderTest) -> None:
    """Names, band names, class colours and georeferencing agree with the maps."""
    _, world = _load(plugin)
    assert isinstance(world.name, str) and world.name, f"name is {world.name!r}"
    bands = world.survey.bands
    assert not world.band_names or len(world.band_names) == bands, (
        f"band_names {world.band_names} for {bands} bands"
    )
    if world.class_colours is not None:
        colours = world.class_colours
        assert len(colours) == world.n_classes, (
            f"{len(colours)} class_colours for {world.n_classes} classes"
        )
        assert all(len(c) == 3 and all(0 <= int(v) <= 255 for v in c) for c in colours), (
            f"class_colours {colours} are not RGB triples in 0..255"
        )
    if world.transform is not None:
        assert len(world.transform) == 6, f"transform {world.transform} is not (a, b, c, d, e, f)"
    assert world.crs is None or isinstance(world.crs, str), f"crs is {world.crs!r}"


def _same_map(a: MapData | None, b: MapData | None, role: str) -> None:
    assert (a is None) == (b is None), f"the {role} map is there in one load only"
    if a is None or b is None:
        return
    for what in ("image", "labels"):
        x, y = np.asarray(getattr(a, what)), np.asarray(getattr(b, what))
        assert x.shape == y.shape and np.array_equal(x, y), f"the {role} {what} differ"


def check_load_is_deterministic(plugin: PluginUnderTest) -> None:
    """Two sources with the same parameters load the same maps (randomness is seeded)."""
    _, first = _load(plugin)
    _, second = _load(plugin)
    assert first.class_names == second.class_names, "the class names differ"
    for role in ("survey", "calibration", "test"):
        _same_map(getattr(first, role), getattr(second, role), role)


CHECKS: tuple[Check, ...] = checks_of(
    "world",
    check_loads,
    check_describe_matches_load,
    check_metadata,
    check_load_is_deterministic,
)
