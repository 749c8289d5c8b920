"""``docs/plugins.md`` documents every hook, and its examples work.

A hook added to ``novelmap.hookspecs`` (or to the experiment application's
``novelmap.experiments.hookspecs``) without a docstring, without a heading in
the hook reference, or without a working example fails here. The reference's
examples are complete plugin modules: they are executed, registered with
pluggy and run together as a small pipeline (the executor example runs tasks).
"""

from __future__ import annotations

import inspect
import logging
import re
import sys
import types
from pathlib import Path

import pluggy
import pytest

from novelmap import hookspecs
from novelmap.experiments import hookspecs as experiment_hookspecs
from novelmap.geo.grid import Grid
from novelmap.mission.run import run_pipeline
from novelmap.registry import Registry, new_plugin_manager

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "plugins.md"
EXAMPLE = ROOT / "examples" / "novelmap-mahalanobis"
REFERENCE = "Hook reference"


#: The modules that declare novelmap's hooks: the kernel's and the experiment application's.
HOOKSPEC_MODULES = (hookspecs, experiment_hookspecs)


def _hookspec_functions() -> dict[str, types.FunctionType]:
    """Functions of the hookspec modules that carry pluggy's hookspec marker."""
    marker = f"{hookspecs.PROJECT}_spec"
    return {
        name: obj
        for module in HOOKSPEC_MODULES
        for name, obj in vars(module).items()
        if name.startswith("novelmap_") and inspect.isfunction(obj) and hasattr(obj, marker)
    }


HOOKS = _hookspec_functions()


def _markdown() -> str:
    return DOC.read_text(encoding="utf-8")


def _headings(text: str) -> list[tuple[int, str, int]]:
    """``(level, title, line index)`` of every heading outside fenced code blocks."""
    out, fenced = [], False
    for i, line in enumerate(text.splitlines()):
        if line.startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"(#{1,6})\s+(.*?)\s*$", line)):
            out.append((len(m.group(1)), m.group(2), i))
    return out


def _section(text: str, title: str) -> str:
    """The text under the heading ``title`` up to the next heading of the same or a higher level."""
    lines = text.splitlines()
    heads = _headings(text)
    for n, (level, head, start) in enumerate(heads):
        if head.strip("`") == title:
            end = next((i for lv, _, i in heads[n + 1 :] if lv <= level), len(lines))
            return "\n".join(lines[start + 1 : end])
    raise AssertionError(f"docs/plugins.md has no heading {title!r}")


def _code_blocks(text: str, language: str = "python") -> list[tuple[int, str]]:
    """``(first line number, code)`` of every fenced block in ``language``."""
    blocks, current, start = [], None, 0
    for i, line in enumerate(text.splitlines(), start=1):
        if current is None and line.strip() == f"```{language}":
            current, start = [], i + 1
        elif current is not None and line.strip() == "```":
            blocks.append((start, "\n".join(current) + "\n"))
            current = None
        elif current is not None:
            current.append(line)
    return blocks


# -- every hook is documented ---------------------------------------------------------


def test_the_hookspec_discovery_finds_what_pluggy_finds():
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    for module in HOOKSPEC_MODULES:
        pm.add_hookspecs(module)
    known = {name for name in vars(pm.hook) if name.startswith("novelmap_")}
    assert set(HOOKS) == known
    assert len(HOOKS) >= 13


@pytest.mark.parametrize("name", sorted(HOOKS))
def test_every_hook_has_a_docstring(name):
    doc = inspect.getdoc(HOOKS[name])
    assert doc and doc.strip(), f"hookspec {name} has no docstring"


@pytest.mark.parametrize("name", sorted(HOOKS))
def test_every_hook_has_a_heading_with_its_signature_and_an_example(name):
    text = _markdown()
    titles = [title.strip("`") for _, title, _ in _headings(text)]
    assert name in titles, f"docs/plugins.md has no heading for hook {name}"
    section = _section(text, name)
    args = ", ".join(inspect.signature(HOOKS[name]).parameters)
    assert f"`{name}({args})`" in section, f"the {name} section does not show `{name}({args})`"
    assert _code_blocks(section), f"the {name} section has no python example"


def test_no_heading_documents_a_hook_that_does_not_exist():
    reference = _section(_markdown(), REFERENCE)
    documented = {
        t.strip("`") for _, t, _ in _headings(reference) if t.strip("`").startswith("novelmap_")
    }
    assert documented <= set(HOOKS), f"stale hook headings: {sorted(documented - set(HOOKS))}"


def test_every_interface_method_a_plugin_implements_is_documented():
    from novelmap import interfaces

    interfaces_section = _section(_markdown(), "The interfaces")
    for cls in (
        interfaces.WorldSource,
        interfaces.Segmenter,
        interfaces.NoveltyEstimator,
        interfaces.Planner,
    ):
        assert f"`{cls.__name__}`" in interfaces_section
        for method in cls.__abstractmethods__:
            assert f"`{method}(" in interfaces_section, f"{cls.__name__}.{method} is undocumented"


# -- the examples are real code ---------------------------------------------------------


def test_every_python_block_compiles():
    for line, code in _code_blocks(_markdown()):
        compile(code, f"docs/plugins.md:{line}", "exec")


def test_walkthrough_blocks_marked_with_a_path_are_verbatim_from_the_example():
    marked = 0
    for line, code in _code_blocks(_markdown()):
        first, _, rest = code.partition("\n")
        if m := re.fullmatch(r"# (src/\S+\.py)", first):
            source = (EXAMPLE / m.group(1)).read_text(encoding="utf-8")
            assert rest in source, f"docs/plugins.md:{line} differs from {m.group(1)}"
            marked += 1
    assert marked >= 2


@pytest.fixture
def doc_registry(monkeypatch) -> Registry:
    """A registry holding only the plugin modules of the hook reference."""
    pm = new_plugin_manager()  # calls each example's novelmap_addhooks as it is registered
    experiment_hookspecs.add_to(pm)
    for i, (_, code) in enumerate(_code_blocks(_section(_markdown(), REFERENCE))):
        module = types.ModuleType(f"docs_plugins_example_{i}")
        # pydantic resolves annotations through sys.modules[cls.__module__].
        monkeypatch.setitem(sys.modules, module.__name__, module)
        exec(
            compile(code, f"docs/plugins.md (hook reference, block {i + 1})", "exec"), vars(module)
        )
        pm.register(module, name=module.__name__)
    pm.check_pending()
    return Registry(pm)


def test_every_hook_has_a_working_example_implementation(doc_registry):
    for name in HOOKS:
        assert getattr(doc_registry.pm.hook, name).get_hookimpls(), f"no example implements {name}"
    assert {
        kind: doc_registry.names(kind)
        for kind in ("world", "segmenter", "novelty", "planner", "acquisition")
    } == {
        "world": ["checkerboard"],
        "segmenter": ["mean_colour"],
        "novelty": ["mean_distance"],
        "planner": ["gradient_climber"],
        "acquisition": ["least_confident"],
    }


def test_the_example_world_loads_as_documented(doc_registry):
    world = doc_registry.build("world", "checkerboard", {"size": 64, "square": 16}).load()
    assert world.survey.shape == (64, 64) and world.calibration.shape == (64, 64)
    assert world.class_names == ("light", "dark")
    assert world.survey.labels[0, 0] == 0 and world.survey.labels[0, 16] == 1
    assert world.survey.labels[16, 16] == 0


def test_the_example_planner_obeys_the_flight_rules_on_every_energy(doc_registry):
    from novelmap.interfaces import Cell, MissionSpec, Observation
    from novelmap.mission.flight import fly_mission

    planner = doc_registry.build("planner", "gradient_climber")
    grid = Grid(rows=4, cols=5)
    for energy in range(0, 13):
        for start in (Cell(0, 0), Cell(2, 3), Cell(3, 4)):
            spec = MissionSpec(grid_shape=grid.shape, start=start, energy=energy)
            # A ramp rising to the east: the climber should head east when it can.
            path = fly_mission(
                planner, spec, lambda cell, left: Observation(cell, left, gradient=(0.0, 1.0))
            )
            assert path[0] == path[-1] == start
            assert len(path) - 1 <= energy
    spec = MissionSpec(grid_shape=grid.shape, start=Cell(2, 0), energy=6)
    path = fly_mission(
        planner, spec, lambda cell, left: Observation(cell, left, gradient=(0.0, 1.0))
    )
    assert path[:4] == [Cell(2, 0), Cell(2, 1), Cell(2, 2), Cell(2, 3)]


def test_the_reference_examples_run_a_pipeline_together(doc_registry, tmp_path, caplog):
    config = {
        "world": {"name": "checkerboard", "params": {"size": 128, "square": 32}},
        "segmenter": {"name": "mean_colour", "params": {"patch": 8}},
        "novelty": {"name": "mean_distance"},
        "planner": {"name": "gradient_climber"},
        "acquisition": {"name": "least_confident"},
        "missions": {
            "count": 2,
            "energy": 6,
            "cell_size": 32,
            "bootstrap_planner": "gradient_climber",
            "annotation_budget": 2,
        },
    }
    with (
        caplog.at_level(logging.INFO, logger="novelmap_mission_log"),
        caplog.at_level(logging.INFO, logger="novelmap_run_log"),
    ):
        result = run_pipeline(config, out=tmp_path / "run", registry=doc_registry)
    assert [r["mission"] for r in result.records] == [1, 2]
    # The budget: 2 of each mission's new cells, mission 2's by the example rule.
    assert [r["new_images"] for r in result.records] == [2, 2]
    # Cells of 32 px on squares of 32 px: each cell is one class, neighbours alternate,
    # so the first mission sees both classes and the mean colours separate them.
    assert result.records[-1]["miou"] > 0.95
    logged = [r.getMessage() for r in caplog.records if r.name == "novelmap_mission_log"]
    assert len(logged) == 2 and logged[0].startswith("mission 1 (gradient_climber): ")
    # The reporter examples, in the order the hooks are called.
    run_log = [r.getMessage() for r in caplog.records if r.name == "novelmap_run_log"]
    phases = ["training", "refitting novelty", "evaluating"]
    assert run_log == [
        f"run in {result.run_dir}: 2 of 2 missions to fly",
        "mission 1: gradient_climber flies",
        *(f"mission 1: {phase}" for phase in phases),
        "mission 2: gradient_climber flies",
        *(f"mission 2: {phase}" for phase in phases),
        f"run in {result.run_dir}: complete",
    ]
    (steps,) = doc_registry.pm.hook.novelmap_flight_step.get_hookimpls()
    assert set(steps.plugin.images_taken) == {1, 2}
    assert all(n >= 1 for n in steps.plugin.images_taken.values())
    (epochs,) = doc_registry.pm.hook.novelmap_training_epoch.get_hookimpls()
    assert epochs.plugin.losses == {}  # mean_colour trains in closed form: no epochs


def test_the_example_plugin_declares_its_own_hook(doc_registry):
    hook = doc_registry.pm.hook.novelmap_dashboard_alerts
    assert hook.has_spec() and hook.get_hookimpls() == []


def test_the_example_executor_is_registered_and_runs_tasks(doc_registry, tmp_path):
    from novelmap.experiments.executor_registry import executor_specs, make_executor
    from novelmap.experiments.executors import RunTask
    from novelmap.rundir.results import LOG

    assert list(executor_specs(doc_registry.pm)) == ["local", "ray", "serial"]
    executor = make_executor("serial", pm=doc_registry.pm)
    seen = []

    def run_fn(config, run_dir):
        seen.append(Path(run_dir).name)
        print("running", config["name"])

    tasks = [RunTask(name, {"name": name}, str(tmp_path / name)) for name in ("a", "b")]
    outcomes = list(executor.run(tasks, run_fn))
    assert [(o.name, o.status) for o in outcomes] == [("a", "complete"), ("b", "complete")]
    assert seen == ["a", "b"]
    assert "running b" in (tmp_path / "b" / LOG).read_text()
