"""The planners plugin registers its five planners with validated, documented parameters."""

from __future__ import annotations

import importlib.metadata

import pluggy
import pytest
from pydantic import ValidationError

import novelmap_planners.plugin as planners_plugin
from novelmap import hookspecs
from novelmap.interfaces import Planner
from novelmap.registry import Registry

NAMES = ["big_lawnmower", "ipp", "oracle", "random_walk", "small_lawnmower", "tour"]


@pytest.fixture(scope="module")
def registry():
    # Only this plugin, so the test does not depend on the other built-ins.
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    pm.register(planners_plugin, name="planners")
    return Registry(pm)


def test_entry_point_is_declared():
    eps = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="novelmap")}
    assert eps["planners"] == "novelmap_planners.plugin"


def test_all_planners_are_registered_and_build_with_defaults(registry):
    assert registry.names("planner") == NAMES
    for name in NAMES:
        spec = registry.get("planner", name)
        assert spec.description
        assert isinstance(spec.build(), Planner)


@pytest.mark.parametrize("name", NAMES)
def test_every_parameter_has_a_default_and_a_description(registry, name):
    params = registry.get("planner", name).params
    for field_name, info in params.model_fields.items():
        assert info.description, f"{name}.{field_name}"
        assert not info.is_required(), f"{name}.{field_name}"
    with pytest.raises(ValidationError):
        params.model_validate({"no_such_parameter": 1})


def test_parameters_reach_the_planner(registry):
    ipp = registry.build("planner", "ipp", {"visited_penalty": 3.0, "border_width": 0})
    assert (ipp.visited_penalty, ipp.border_width, ipp.gradient_gain) == (3.0, 0, 1.0)
    mower = registry.build("planner", "big_lawnmower", {"corner": "se", "axis": "cols"})
    assert (mower.corner, mower.axis) == ("se", "cols")
    with pytest.raises(ValidationError):
        registry.build("planner", "ipp", {"visited_penalty": -1.0})
    with pytest.raises(ValidationError):
        registry.build("planner", "small_lawnmower", {"axis": "diagonal"})
