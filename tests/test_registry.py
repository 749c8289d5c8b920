import types

import pluggy
import pytest
from pydantic import BaseModel, ConfigDict, Field

from novelmap import hookimpl, hookspecs, registry
from novelmap.errors import UserError
from novelmap.registry import Registry


class Params(BaseModel):
    model_config = ConfigDict(extra="forbid")
    gain: float = Field(1.0, description="a gain")


class Loose(BaseModel):
    gain: float = 1.0


def _plugin(**hooks):
    """A plugin object (hashable, as pluggy needs) carrying the given hook implementations."""
    return type(
        "FakePlugin", (), {name: staticmethod(hookimpl(fn)) for name, fn in hooks.items()}
    )()


def _registry(*plugins, provided_by=None):
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for i, plugin in enumerate(plugins):
        pm.register(plugin, name=f"p{i}")
    return Registry(pm, provided_by)


def test_each_spec_knows_the_distribution_that_registered_it():
    a = _plugin(novelmap_register_planners=lambda register: register("zigzag", dict, Params, "a"))
    b = _plugin(novelmap_register_novelty=lambda register: register("odd", dict, Params, "b"))
    reg = _registry(a, b, provided_by={"p0": "dist-a", "p1": "dist-b"})
    assert reg.get("planner", "zigzag").distribution == "dist-a"
    assert reg.get("novelty", "odd").distribution == "dist-b"
    assert reg.names("world") == []
    assert reg.build("planner", "zigzag", {"gain": 2}) == {"gain": 2.0}


def test_a_name_registered_twice_is_refused():
    a = _plugin(novelmap_register_planners=lambda register: register("zigzag", dict, Params))
    b = _plugin(novelmap_register_planners=lambda register: register("zigzag", dict, Params))
    with pytest.raises(RuntimeError, match="registered twice"):
        _registry(a, b)


def test_params_must_forbid_extra_keys():
    a = _plugin(novelmap_register_planners=lambda register: register("zigzag", dict, Loose))
    with pytest.raises(RuntimeError, match="must forbid extra keys"):
        _registry(a)


def test_unknown_name_lists_the_known_ones_with_a_hint():
    a = _plugin(novelmap_register_planners=lambda register: register("zigzag", dict, Params))
    with pytest.raises(UserError) as err:
        _registry(a).get("planner", "zigzog", where="planner.name")
    assert err.value.lines == (
        "planner.name: unknown planner plugin 'zigzog'; did you mean 'zigzag'? (registered: zigzag)",
    )


class _EntryPoint:
    def __init__(self, name, obj, dist):
        self.name, self._obj = name, obj
        self.dist = types.SimpleNamespace(name=dist)

    def load(self):
        if isinstance(self._obj, Exception):
            raise self._obj
        return self._obj


def _fake_entry_points(monkeypatch, eps):
    monkeypatch.setattr(registry.importlib.metadata, "entry_points", lambda group: eps)


def test_a_misspelt_hook_is_caught(monkeypatch):
    bad = _plugin(novelmap_register_planner=lambda register: None)
    _fake_entry_points(monkeypatch, [_EntryPoint("typo", bad, "novelmap-typo")])
    with pytest.raises(UserError, match="plugin 'typo' from distribution 'novelmap-typo'"):
        registry.make_plugin_manager(autoload=True)


def test_a_plugin_that_fails_to_import_names_itself(monkeypatch):
    _fake_entry_points(monkeypatch, [_EntryPoint("broken", ImportError("no module x"), "dist-x")])
    with pytest.raises(
        UserError, match="plugin 'broken' from distribution 'dist-x' failed to import"
    ):
        registry.make_plugin_manager(autoload=True)


def test_autoload_off_keeps_only_the_builtins(monkeypatch):
    own = _plugin(novelmap_register_planners=lambda register: register("own", dict, Params))
    other = _plugin(novelmap_register_planners=lambda register: register("other", dict, Params))
    _fake_entry_points(
        monkeypatch,
        [_EntryPoint("own", own, "novelmap"), _EntryPoint("other", other, "third-party")],
    )
    pm, provided = registry.make_plugin_manager(autoload=False)
    assert provided == {"own": "novelmap"}
    pm, provided = registry.make_plugin_manager(autoload=True)
    assert provided == {"own": "novelmap", "other": "third-party"}


def test_builtins_register_through_entry_points():
    reg = registry.get_registry()
    for spec in reg.specs():
        assert spec.distribution == "novelmap"
        assert spec.params.model_config.get("extra") == "forbid"
        for name, field in spec.params.model_fields.items():
            assert field.description, (
                f"{spec.kind} {spec.name}: parameter {name} has no description"
            )
