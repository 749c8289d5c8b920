"""The plugin conformance kit (``novelmap.testing``) over every built-in plugin, and
deliberately broken plugins that the kit must fail, naming the check."""

from __future__ import annotations

import atexit
import shutil
import sys
import tempfile
import types
from functools import cache
from pathlib import Path

import numpy as np
import pluggy
import pytest
from support_worlds import ramp_image, write_png, write_rit18_v5

from novelmap import hookspecs
from novelmap.geo.grid import Grid
from novelmap.interfaces import KINDS, PLUGIN_KINDS, Cell, MapData, World, WorldInfo, WorldSource
from novelmap.registry import BUILTIN_DISTRIBUTION, Registry, get_registry
from novelmap.testing import (
    PluginUnderTest,
    ToySegmenter,
    check_novelty_estimator,
    check_planner,
    check_segmenter,
    check_world,
    checks_for,
    parametrize_with_checks,
    plugin_checks,
    registered_plugins,
)
from novelmap_novelty_knn.estimator import KNNNovelty
from novelmap_planners.random_walk import RandomWalkPlanner

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "novelmap-mahalanobis"
sys.path.insert(0, str(EXAMPLE / "src"))

from novelmap_mahalanobis.estimator import MahalanobisNovelty  # noqa: E402

# Where the file-based worlds' tiny inputs go; written on first use.
FILES = Path(tempfile.mkdtemp(prefix="novelmap-conformance-"))
atexit.register(shutil.rmtree, FILES, ignore_errors=True)


@cache
def _write_files() -> None:
    write_rit18_v5(FILES / "rit18.mat")
    ids = np.zeros((48, 64), np.uint8)
    ids[:, 20:], ids[:, 40:] = 1, 2
    write_png(FILES / "image.png", ramp_image((48, 64), 3))
    write_png(FILES / "labels.png", ids)


WORLD_PARAMS = {
    "synthetic": {"height": 64, "width": 64},
    "rit18": {"path": str(FILES / "rit18.mat")},
    "orthomosaic": {
        "image": str(FILES / "image.png"),
        "labels": str(FILES / "labels.png"),
        "class_names": ["other", "grass", "water"],
    },
}
# Small enough to fit in a fraction of a second on the toy mosaics.
NOVELTY_PARAMS = {
    "knn": {"k": 5},
    "flow": {"transforms": 1, "hidden_features": 8, "hidden_layers": 1, "max_steps": 20},
    "mc_dropout": {"samples": 8},
}
NOVELTY_SKIP = {"random": {"novel_image_scores_higher": "the random control is blind to images"}}
ACQUISITION_PARAMS = {"bald": {"samples": 2}}
SEGMENTER_PARAMS = {
    "fcn": {"width": 0.0625, "epochs": 1, "batch_size": 2, "val_fraction": 0.0, "augment": False}
}


def _with_files(plugin: PluginUnderTest) -> PluginUnderTest:
    """``plugin`` with its factory writing the world files first."""
    build = plugin.factory

    def factory():
        _write_files()
        return build()

    return PluginUnderTest(plugin.kind, plugin.name, factory, plugin.skip, plugin.label)


BUILTINS = [
    *(
        _with_files(p)
        for p in registered_plugins("world", params=WORLD_PARAMS, distribution=BUILTIN_DISTRIBUTION)
    ),
    *registered_plugins("segmenter", params=SEGMENTER_PARAMS, distribution=BUILTIN_DISTRIBUTION),
    *registered_plugins(
        "novelty", params=NOVELTY_PARAMS, skip=NOVELTY_SKIP, distribution=BUILTIN_DISTRIBUTION
    ),
    *registered_plugins("planner", distribution=BUILTIN_DISTRIBUTION),
    *registered_plugins(
        "acquisition", params=ACQUISITION_PARAMS, distribution=BUILTIN_DISTRIBUTION
    ),
    # The kit's own stand-in segmenter is held to the same checks.
    PluginUnderTest("segmenter", "ToySegmenter", ToySegmenter),
    # The example third-party plugin, by class (it is not installed here).
    PluginUnderTest("novelty", "mahalanobis", MahalanobisNovelty),
]


@parametrize_with_checks(BUILTINS)
def test_builtin_plugins_conform(plugin, check):
    check(plugin)


def test_every_builtin_plugin_is_checked():
    expected = {
        "world": {"synthetic", "rit18", "orthomosaic"},
        "segmenter": {"fcn"},
        "novelty": {"knn", "flow", "softmax", "random", "mc_dropout"},
        "planner": {"ipp", "big_lawnmower", "small_lawnmower", "random_walk", "oracle", "tour"},
        "acquisition": {
            "novelty_diversity",
            "random",
            "entropy",
            "margin",
            "bald",
            "coreset",
            "class_balance",
            "badge",
        },
    }
    registry = get_registry()
    for kind, names in expected.items():
        builtin = {s.name for s in registry.specs(kind) if s.distribution == BUILTIN_DISTRIBUTION}
        assert names <= builtin, kind
        assert {p.name for p in BUILTINS if p.kind == kind} >= builtin, kind


def test_the_kit_reads_the_registrys_table_of_kinds():
    # Every kind of novelmap.interfaces.PLUGIN_KINDS has checks, and the kit knows no other.
    from novelmap.testing._base import infer_kind
    from novelmap.testing.api import CHECKS

    assert list(CHECKS) == list(KINDS)
    for kind in PLUGIN_KINDS:
        assert checks_for(kind.name)
        assert infer_kind(kind.interface) == kind.name
    with pytest.raises(ValueError, match=r"^kind must be one of world, segmenter, .*acquisition"):
        checks_for("planners")
    with pytest.raises(ValueError, match="kind must be one of"):
        PluginUnderTest("planners", "x", RandomWalkPlanner)
    with pytest.raises(TypeError, match=r"one of the interfaces \(WorldSource, Segmenter, "):
        infer_kind(object)


def test_parametrize_gives_one_test_per_plugin_and_check_with_skips():
    [planner] = registered_plugins("planner", names=["ipp"])
    [control] = registered_plugins("novelty", names=["random"], skip=NOVELTY_SKIP)
    mark = parametrize_with_checks([planner, control, RandomWalkPlanner])
    ids = [p.id for p in mark.args[1]]
    names = [c.name for c in checks_for("planner")]
    assert ids[: len(names)] == [f"planner:ipp-{n}" for n in names]
    assert "novelty:random-novel_image_scores_higher" in ids
    assert "planner:RandomWalkPlanner-stays_on_grid" in ids
    skipped = {p.id: p.marks for p in mark.args[1] if p.marks}
    assert list(skipped) == ["novelty:random-novel_image_scores_higher"]
    assert len(plugin_checks([planner])) == len(names)


def test_the_checks_name_the_plugin_and_pass_on_builtins_in_one_call():
    assert check_planner(RandomWalkPlanner) == [c.name for c in checks_for("planner")]
    assert "novel_image_scores_higher" not in check_novelty_estimator(
        KNNNovelty, skip=["novel_image_scores_higher"]
    )
    registry = get_registry()
    assert "loads" in check_world(
        registry.get("world", "synthetic"), params=WORLD_PARAMS["synthetic"]
    )


def test_the_documented_example_plugins_conform(monkeypatch):
    # The complete plugin modules of docs/plugins.md's hook reference, as test_hook_docs runs them.
    from test_hook_docs import REFERENCE, _code_blocks, _markdown, _section

    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for i, (_, code) in enumerate(_code_blocks(_section(_markdown(), REFERENCE))):
        module = types.ModuleType(f"conformance_docs_example_{i}")
        monkeypatch.setitem(sys.modules, module.__name__, module)
        exec(
            compile(code, f"docs/plugins.md (hook reference, block {i + 1})", "exec"), vars(module)
        )
        pm.register(module, name=module.__name__)
    registry = Registry(pm)
    small = {"checkerboard": {"size": 64, "square": 16}, "mean_colour": {"patch": 4}}
    for kind in KINDS:
        [plugin] = registered_plugins(kind, params=small, registry=registry)
        for check in checks_for(kind):
            check(plugin)


def test_the_docs_show_the_examples_conformance_test_verbatim():
    from test_hook_docs import _code_blocks, _markdown, _section

    [(_, code)] = _code_blocks(_section(_markdown(), "Testing your plugin"))
    first, _, rest = code.partition("\n")
    assert first == "# tests/test_novelmap_conformance.py"
    assert rest in (EXAMPLE / "tests" / "test_novelmap_conformance.py").read_text(encoding="utf-8")


# -- broken plugins fail, naming the check ------------------------------------------------


class Eastbound(RandomWalkPlanner):
    """Flies east whatever the grid: it leaves the grid."""

    def step(self, observation):
        super().step(observation)
        return Cell(observation.cell.row, observation.cell.col + 1)


class Tireless(RandomWalkPlanner):
    """Shuttles between home and a neighbour and never ends the mission: it ignores the energy."""

    def step(self, observation):
        super().step(observation)
        options = Grid(*self.spec_.grid_shape).neighbours(observation.cell)
        return options[0] if options else None


class Scribbler(RandomWalkPlanner):
    """Makes the memory it was handed writable and marks its home in it."""

    def reset(self, spec):
        super().reset(spec)
        if spec.memory is not None:
            spec.memory.annotated.setflags(write=True)
            spec.memory.annotated[spec.start] = True


class Reversed(KNNNovelty):
    """Familiar patches score high: the wrong way round."""

    def score(self, images, cells):
        return -super().score(images, cells)


class Unnormalised(ToySegmenter):
    def predict_proba(self, images):
        return 2 * super().predict_proba(images)


class Boastful(WorldSource):
    """Its describe() promises a bigger map than load() gives."""

    def load(self):
        labels = np.zeros((8, 8), np.uint8)
        return World(MapData(np.zeros((8, 8, 3), np.float32), labels), ("a", "b"))

    def describe(self):
        info = WorldInfo.of(self.load())
        return WorldInfo(info.survey.__class__(16, 16, 3), info.class_names)


def _run(kind: str, name: str, factory) -> None:
    [check] = [c for c in checks_for(kind) if c.name == name]
    check(PluginUnderTest(kind, factory.__name__, factory))


@pytest.mark.parametrize(
    "factory, check",
    [(Eastbound, "stays_on_grid"), (Tireless, "respects_energy"), (Tireless, "returns_home")],
)
def test_broken_planners_fail_the_named_check(factory, check):
    with pytest.raises(
        AssertionError, match=f"planner plugin '{factory.__name__}' failed check '{check}'"
    ):
        _run("planner", check, factory)


def test_check_planner_stops_at_the_first_broken_rule():
    with pytest.raises(AssertionError, match="failed check 'stays_on_grid': left the grid"):
        check_planner(Eastbound)
    with pytest.raises(AssertionError, match="failed check 'memory_read_only': .*memory.annotated"):
        check_planner(Scribbler)


def test_broken_estimator_segmenter_and_world_fail_the_named_check():
    with pytest.raises(AssertionError, match="'Reversed' failed check 'novel_image_scores_higher'"):
        check_novelty_estimator(Reversed)
    with pytest.raises(AssertionError, match="failed check 'predict_proba': predict_proba"):
        check_segmenter(Unnormalised)
    with pytest.raises(AssertionError, match="failed check 'describe_matches_load'"):
        check_world(Boastful())
