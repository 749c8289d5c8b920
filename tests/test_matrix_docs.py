"""docs/matrix.md documents every key of the matrix file, and its worked example
expands to the number of runs the page states."""

import re
from pathlib import Path

import pytest

from novelmap.experiments.matrix import MatrixSpec, expand, parse_matrix, resolve_runs, run_matrix
from novelmap.yaml_loading import load_yaml

PAGE = Path(__file__).parent.parent / "docs" / "matrix.md"


def _section(title: str) -> str:
    text = PAGE.read_text(encoding="utf-8")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end != -1 else None]


def test_every_field_of_the_schema_is_described_and_documented():
    rows = re.findall(r"^\| `([a-z_]+)` \| (.+)$", _section("Keys"), flags=re.MULTILINE)
    documented = [key for key, _ in rows]
    assert documented == list(MatrixSpec.model_fields)  # each once, in the schema's order
    for name, info in MatrixSpec.model_fields.items():
        assert info.description, f"MatrixSpec.{name} has no description"
    for key, rest in rows:
        type_, default, meaning = (cell.strip() for cell in rest.rstrip(" |").split(" | ", 2))
        assert type_ and default and meaning, f"docs/matrix.md: row {key} lacks a column"


def _example() -> tuple[dict, int]:
    section = _section("A worked example")
    (block,) = re.findall(r"```yaml\n(.*?)```", section, flags=re.DOTALL)
    (count,) = re.findall(r"expands to \*\*(\d+) runs\*\*", section)
    return load_yaml(block), int(count)


def test_the_worked_example_expands_to_the_stated_number_of_runs():
    data, count = _example()
    matrix = parse_matrix(data)
    runs = expand(matrix)
    assert len(runs) == count
    assert runs[-1] == {"planner.name": "big_lawnmower", "novelty.name": "knn"}


def test_the_worked_example_validates_with_the_built_in_plugins(tmp_path):
    from novelmap.registry import get_registry

    registry = get_registry()
    if not registry.names("world"):
        pytest.skip("the built-in worlds are not registered yet")
    data, count = _example()
    runs = resolve_runs(parse_matrix(data, output=tmp_path / "planners"), registry)
    assert len({r.config_hash for r in runs}) == len(runs) == count
    assert runs[-1].name.startswith("novelty.name=knn__planner.name=big_lawnmower__")


def test_the_executor_example_uses_the_plugin_api_and_runs_a_matrix(tmp_path):
    import ast
    import types

    import pluggy
    from support_experiments import TINY_BASE, fake_run, toy_registry

    from novelmap import hookspecs as kernel_hookspecs
    from novelmap.experiments import hookspecs
    from novelmap.experiments.executor_registry import executor_specs, make_executor

    (code,) = re.findall(r"```python\n(.*?)```", _section("Executors"), flags=re.DOTALL)
    imported = [
        node.module for node in ast.walk(ast.parse(code)) if isinstance(node, ast.ImportFrom)
    ]
    assert imported == ["novelmap.api"]
    module = types.ModuleType("docs_matrix_executor_example")
    exec(compile(code, "docs/matrix.md (Executors)", "exec"), vars(module))
    pm = pluggy.PluginManager(kernel_hookspecs.PROJECT)
    hookspecs.add_to(pm)
    pm.register(module, name="example")
    assert list(executor_specs(pm)) == ["local", "ray", "serial"]
    matrix = parse_matrix({"base": TINY_BASE, "axes": {"seed": [0, 1]}}, output=tmp_path / "m")
    runs = resolve_runs(matrix, toy_registry())
    outcome = run_matrix(
        matrix, runs, make_executor("serial", pm=pm), progress=False, run_fn=fake_run
    )
    assert outcome.ok and list(outcome.statuses) == [r.name for r in runs]
