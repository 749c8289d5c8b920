"""The worlds plugin registers three worlds, each building a WorldSource from its params."""

from __future__ import annotations

import numpy as np
import pluggy

import novelmap_worlds.plugin
from novelmap import hookspecs
from novelmap.interfaces import World, WorldSource
from novelmap.registry import Registry


def registry() -> Registry:
    """A registry with this plugin alone, so the test does not depend on the others."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(novelmap_worlds.plugin, name="worlds")
    return Registry(pm)


def test_three_worlds_registered_with_documented_params():
    reg = registry()
    assert reg.names("world") == ["orthomosaic", "rit18", "synthetic"]
    for name in ("synthetic", "rit18", "orthomosaic"):
        spec = reg.get("world", name)
        assert spec.description and "\n" not in spec.description
        assert spec.params.model_config["extra"] == "forbid"
        for field_name, field in spec.params.model_fields.items():
            assert field.description, f"{name}.{field_name} has no description"
        assert isinstance(spec.build({}), WorldSource)  # every param has a default


def test_synthetic_through_the_registry():
    world = (
        registry()
        .build("world", "synthetic", {"height": 128, "width": 192, "seed": 3, "bands": 4})
        .load()
    )
    assert isinstance(world, World)
    assert world.survey.image.shape == (128, 192, 4)
    assert world.survey.labels.dtype == np.uint8
