"""``novelmap.params.Configurable``: every plugin declares its parameters once.

The pydantic model ``Params`` is the only declaration: the constructor, its
signature, ``get_params``/``set_params``/``clone``/``repr`` and the registry's
params model all come from it, and a plugin built in Python is validated as a
config's plugin params are.
"""

from __future__ import annotations

import inspect
import pickle

import pluggy
import pytest
from pydantic import BaseModel, ConfigDict, Field

from novelmap import hookimpl, hookspecs
from novelmap.errors import UserError
from novelmap.params import Configurable, NoParams, clone
from novelmap.registry import Registry, get_registry
from novelmap_planners.ipp import IPPParams, IPPPlanner
from novelmap_segmenter_fcn import FCNParams, FCNSegmenter


class TinyParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    size: int = Field(8, ge=1, description="a size")
    names: list[str] = Field(["a"], description="some names")
    scale: float | None = Field(None, gt=0, description="a scale")


class Tiny(Configurable):
    Params = TinyParams

    def _after_init(self) -> None:
        self.area_ = None  # derived state belongs here, not in an __init__
        self.twice = 2 * self.size


# -- a tiny subclass -----------------------------------------------------------


def test_defaults_fill_in_and_become_attributes():
    tiny = Tiny()
    assert (tiny.size, tiny.names, tiny.scale, tiny.twice) == (8, ["a"], None, 16)
    assert tiny.get_params() == {"size": 8, "names": ["a"], "scale": None}
    assert Tiny().names is not tiny.names  # a mutable default is not shared


def test_values_are_validated_and_coerced():
    tiny = Tiny(size=3.0, names=("x", "y"))
    assert tiny.size == 3 and type(tiny.size) is int
    assert tiny.names == ["x", "y"]


def test_bad_values_are_one_line_each_naming_the_class_and_parameter():
    with pytest.raises(UserError) as err:
        Tiny(size=0, scale=-1.0)
    assert err.value.lines == (
        "Tiny.size: expected an integer >= 1, got 0",
        "Tiny.scale: expected a number > 0, got -1.0",
    )
    with pytest.raises(UserError) as err:
        Tiny(sise=3)
    assert err.value.lines == ("Tiny.sise: unknown parameter; did you mean 'size'?",)
    # Booleans are not numbers, as in a config.
    with pytest.raises(UserError, match=r"^Tiny\.size: expected an integer >= 1, got true$"):
        Tiny(size=True)


def test_parameters_are_keyword_only():
    with pytest.raises(TypeError):
        Tiny(3)  # type: ignore[misc]


def test_signature_lists_the_params_with_their_defaults():
    sig = inspect.signature(Tiny)
    assert list(sig.parameters) == ["size", "names", "scale"]
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in sig.parameters.values())
    assert [p.default for p in sig.parameters.values()] == [8, ["a"], None]
    assert sig.parameters["size"].annotation is int


def test_get_params_set_params_clone_and_repr():
    tiny = Tiny(size=4)
    assert repr(tiny) == "Tiny(size=4)"
    assert repr(Tiny()) == "Tiny()"
    assert tiny.set_params(scale=2.5) is tiny
    assert (tiny.size, tiny.scale, tiny.twice) == (4, 2.5, 8)
    assert repr(tiny) == "Tiny(size=4, scale=2.5)"
    tiny.area_ = 12.0  # fitted state
    copy = tiny.clone()
    assert type(copy) is Tiny and copy is not tiny
    assert copy.get_params() == tiny.get_params()
    assert copy.names is not tiny.names
    assert copy.area_ is None  # unfitted
    assert clone(tiny).get_params() == tiny.get_params()


def test_set_params_is_validated_and_changes_nothing_when_refused():
    tiny = Tiny(size=4)
    with pytest.raises(UserError, match=r"^Tiny\.size: expected an integer >= 1, got -2$"):
        tiny.set_params(size=-2)
    with pytest.raises(UserError, match="unknown parameter"):
        tiny.set_params(colour="red")
    assert tiny.get_params() == {"size": 4, "names": ["a"], "scale": None}


def test_required_fields_have_no_default_and_always_show():
    class NeedsParams(BaseModel):
        model_config = ConfigDict(extra="forbid")
        path: str = Field(description="a path")

    class Needs(Configurable):
        Params = NeedsParams

    assert inspect.signature(Needs).parameters["path"].default is inspect.Parameter.empty
    assert repr(Needs(path="x")) == "Needs(path='x')"
    with pytest.raises(UserError, match=r"^Needs\.path: required key is missing$"):
        Needs()


def test_params_must_forbid_extra_keys_and_not_shadow_the_methods():
    class Loose(BaseModel):
        size: int = 1

    with pytest.raises(TypeError, match="must forbid extra keys"):
        type("Bad", (Configurable,), {"Params": Loose})

    class Shadow(BaseModel):
        model_config = ConfigDict(extra="forbid")
        clone: int = 1

    with pytest.raises(TypeError, match="clone"):
        type("Bad", (Configurable,), {"Params": Shadow})


def test_without_params_nothing_is_accepted():
    class Plain(Configurable):
        pass

    assert Plain.Params is NoParams
    assert Plain().get_params() == {}
    assert repr(Plain()) == "Plain()"
    with pytest.raises(UserError, match="Plain.x: unknown parameter"):
        Plain(x=1)


def test_pickles_with_its_params():
    tiny = pickle.loads(pickle.dumps(Tiny(size=5)))
    assert tiny.get_params()["size"] == 5 and tiny.twice == 10


def test_module_clone_takes_any_get_params_object():
    class Legacy:
        def __init__(self, k=1):
            self.k = k

        def get_params(self):
            return {"k": self.k}

    assert clone(Legacy(k=3)).k == 3
    with pytest.raises(TypeError, match="no get_params"):
        clone(object())


# -- the built-ins ---------------------------------------------------------------


def test_fcn_built_in_python_is_validated():
    with pytest.raises(UserError) as err:
        FCNSegmenter(width=0)
    assert str(err.value) == "FCNSegmenter.width: expected a number > 0 and <= 1.0, got 0"
    with pytest.raises(UserError) as err:
        FCNSegmenter(widht=0.25)
    assert str(err.value) == "FCNSegmenter.widht: unknown parameter; did you mean 'width'?"
    with pytest.raises(UserError, match=r"^FCNSegmenter\.embedding_layer: expected 'conv1_1'"):
        FCNSegmenter(embedding_layer="fc7")


def test_fcn_params_methods_and_derived_state():
    seg = FCNSegmenter(width=0.25, epochs=3)
    assert FCNSegmenter.Params is FCNParams
    assert repr(seg) == "FCNSegmenter(width=0.25, epochs=3)"
    assert seg.get_params() == {**FCNParams().model_dump(), "width": 0.25, "epochs": 3}
    assert seg.default_layer == "conv1_2"
    seg.set_params(embedding_layer="conv2_1")
    assert (seg.embedding_layer, seg.default_layer) == ("conv2_1", "conv2_1")
    twin = seg.clone()
    assert twin.get_params() == seg.get_params() and not twin.is_fitted
    assert twin.default_layer == "conv2_1"
    # default_layer has one source, the embedding_layer parameter (on the class: its default).
    assert FCNSegmenter.default_layer == FCNParams().embedding_layer == "conv1_2"
    twin.default_layer = "conv3_1"
    assert (twin.embedding_layer, twin.default_layer) == ("conv3_1", "conv3_1")
    with pytest.raises(UserError, match=r"^FCNSegmenter\.embedding_layer: expected 'conv1_1'"):
        twin.default_layer = "fc7"
    assert twin.default_layer == "conv3_1"
    sig = inspect.signature(FCNSegmenter).parameters
    assert list(sig) == list(FCNParams.model_fields)
    assert sig["width"].default == 0.125 and sig["width"].kind is inspect.Parameter.KEYWORD_ONLY


def test_ipp_keeps_its_names():
    ipp = IPPPlanner(visited_penalty=3.0)
    assert IPPPlanner.Params is IPPParams
    assert (ipp.visited_penalty, ipp.border_width, ipp.name) == (3.0, 2, "ipp")
    assert repr(ipp) == "IPPPlanner(visited_penalty=3.0)"
    with pytest.raises(UserError, match=r"^IPPPlanner\.memory_decay: expected a number"):
        IPPPlanner(memory_decay=2.0)


def _specs():
    return [s for s in get_registry().specs() if s.distribution == "novelmap"]


@pytest.mark.parametrize("spec", _specs(), ids=lambda s: f"{s.kind}:{s.name}")
def test_every_configurable_plugin_declares_its_params_once(spec):
    assert spec.params is spec.factory.Params
    built = spec.build({})
    assert built.get_params() == spec.params().model_dump()
    sig = inspect.signature(spec.factory).parameters
    assert list(sig) == list(spec.params.model_fields)
    for name, field in spec.params.model_fields.items():
        assert sig[name].default == field.get_default(call_default_factory=True), name
        assert sig[name].kind is inspect.Parameter.KEYWORD_ONLY, name
    assert repr(built) == f"{spec.factory.__name__}()"
    assert built.clone().get_params() == built.get_params()
    with pytest.raises(UserError, match=f"^{spec.factory.__name__}.no_such_parameter: unknown"):
        spec.factory(no_such_parameter=1)


def test_every_built_in_is_configurable():
    plain = [
        f"{s.kind}:{s.name}"
        for s in _specs()
        if not (isinstance(s.factory, type) and issubclass(s.factory, Configurable))
    ]
    assert plain == [], plain


# -- the registry -------------------------------------------------------------------


def _registry(register_novelty):
    """A registry of one plugin whose novelty hook is ``register_novelty``."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    plugin = type(
        "Plugin", (), {"novelmap_register_novelty": staticmethod(hookimpl(register_novelty))}
    )
    pm.register(plugin(), name="p")
    return Registry(pm)


def test_registry_takes_params_from_a_configurable_class():
    def register_novelty(register):
        register("tiny", Tiny, description="d")
        register("same", Tiny, TinyParams, "d")  # the same model: accepted

    registry = _registry(register_novelty)
    assert registry.get("novelty", "tiny").params is TinyParams
    assert registry.build("novelty", "tiny", {"size": 2}).twice == 4


def test_registry_refuses_a_model_that_drifted_from_the_class():
    class Other(BaseModel):
        model_config = ConfigDict(extra="forbid")
        size: int = Field(8, description="a size")

    def register_novelty(register):
        register("tiny", Tiny, params=Other)

    with pytest.raises(RuntimeError, match="Tiny.Params is TinyParams; leave params out"):
        _registry(register_novelty)


def test_registry_without_params_for_a_plain_factory_is_noparams():
    def register_novelty(register):
        register("plain", dict)

    assert _registry(register_novelty).get("novelty", "plain").params is NoParams
