"""The built-in novelty plugins register through the hook with well-formed params."""

from __future__ import annotations

import importlib.metadata

import numpy as np
import pluggy
import pytest
from pydantic import ValidationError

from novelmap import hookspecs
from novelmap.interfaces import NoveltyEstimator
from novelmap.registry import Registry

PLUGINS = {
    "knn": "novelmap_novelty_knn.plugin",
    "flow": "novelmap_novelty_flow.plugin",
    "softmax": "novelmap_novelty_softmax.plugin",
    "random": "novelmap_novelty_random.plugin",
    "mc_dropout": "novelmap_novelty_mc_dropout.plugin",
}


@pytest.fixture(scope="module")
def registry() -> Registry:
    """A registry of just these plugins, so other plugins' state cannot interfere."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for module in PLUGINS.values():
        pm.register(importlib.import_module(module), name=module)
    return Registry(pm)


def test_each_estimator_is_registered_under_its_name(registry):
    assert registry.names("novelty") == sorted(PLUGINS)
    for name in PLUGINS:
        assert registry.get("novelty", name).description


@pytest.mark.parametrize("name", list(PLUGINS))
def test_defaults_build_an_unfitted_estimator(registry, name):
    est = registry.build("novelty", name)
    assert isinstance(est, NoveltyEstimator)
    assert not [a for a in vars(est) if a.endswith("_")]  # no fitted state before fit


@pytest.mark.parametrize("name", list(PLUGINS))
def test_params_forbid_unknown_keys_and_describe_every_field(registry, name):
    params = registry.get("novelty", name).params
    with pytest.raises(ValidationError):
        params.model_validate({"no_such_param": 1})
    for field_name, field in params.model_fields.items():
        assert field.description, f"{name}.{field_name} has no description"


def test_entry_points_point_at_these_modules():
    declared = {ep.name: ep.value for ep in importlib.metadata.entry_points(group="novelmap")}
    for name, module in PLUGINS.items():
        assert declared[f"novelty_{name}"] == module


# -- the patch grid shared by the embedding estimators ------------------------
def test_pool_patch_grid_takes_block_means_and_leaves_coarse_maps_alone():
    from novelmap.embedding import pool_patch_grid

    values = np.arange(2 * 4 * 6 * 1, dtype=np.float32).reshape(2, 4, 6, 1)
    pooled = pool_patch_grid(values, 2)
    assert pooled.shape == (2, 2, 2, 1)
    # Cell 0, top-left block: rows 0-1, columns 0-2 of a row-major 4 x 6 ramp.
    assert pooled[0, 0, 0, 0] == np.mean([0, 1, 2, 6, 7, 8])
    coarse = values[:, :2, :2]
    assert pool_patch_grid(coarse, 8) is coarse  # no side above the grid: untouched
    assert pool_patch_grid(values, None) is values
    assert pool_patch_grid(values, 3).shape == (2, 3, 3, 1)  # only the 6-wide side shrinks
