"""The kernel never pulls in the experiment application.

``novelmap.experiments`` (matrices, executors, summaries, reports, novelty
evaluation) is built on the kernel; the kernel must not import it at module
level. Every kernel module (``core/*.py``, ``novelmap.serve``,
``novelmap.testing``) and every built-in plugin is imported in a fresh
interpreter, and after each one ``sys.modules`` must hold no
``novelmap.experiments`` module. ``novelmap.cli`` adds the experiment commands
from inside ``build_parser``, so importing it stays clean too.

Plugins, built in or example, import from the ``novelmap`` package only the
plugin API, ``novelmap.api`` (their tests also ``novelmap.testing``), and only
names in its ``__all__``, each documented in ``docs/plugins.md``.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "core"
PLUGINS = [
    "novelmap_worlds.plugin",
    "novelmap_segmenter_fcn.plugin",
    "novelmap_novelty_knn.plugin",
    "novelmap_novelty_flow.plugin",
    "novelmap_novelty_softmax.plugin",
    "novelmap_novelty_random.plugin",
    "novelmap_novelty_mc_dropout.plugin",
    "novelmap_planners.plugin",
    "novelmap_acquisition.plugin",
]

SCRIPT = """
import importlib, sys
for name in sys.argv[1:]:
    importlib.import_module(name)
    leaked = sorted(m for m in sys.modules if m.startswith("novelmap.experiments"))
    assert not leaked, f"importing {name} imported {', '.join(leaked)}"
print("ok", len(sys.argv) - 1)
"""


def kernel_modules() -> list[str]:
    """Every module of the kernel: ``core/`` and its packages but the experiments'."""
    names = ["novelmap"]
    for path in sorted(CORE.rglob("*.py")):
        parts = path.relative_to(CORE).with_suffix("").parts
        if parts[0] == "experiments" or parts == ("__main__",):  # __main__ runs the CLI
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts:
            names.append(".".join(("novelmap", *parts)))
    return names


def _python(script: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    """``python -c script args`` in a fresh interpreter; it must succeed."""
    environ = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", **env}
    out = subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        env=environ,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_the_kernel_modules_are_all_listed():
    names = kernel_modules()
    for expected in (
        "novelmap.mission.run",
        "novelmap.config",
        "novelmap.rundir.results",
        "novelmap.cli",
    ):
        assert expected in names
    assert not any(name.startswith("novelmap.experiments") for name in names)


def test_importing_the_kernel_and_the_plugins_does_not_import_the_experiments():
    names = kernel_modules() + PLUGINS
    out = _python(SCRIPT, *names, NOVELMAP_DISABLE_PLUGIN_AUTOLOAD="1")
    assert out.stdout.strip() == f"ok {len(names)}"


def test_the_experiments_still_import():
    # The other direction is allowed: the application is built on the kernel.
    script = (
        "import novelmap.experiments.cli, novelmap.experiments.matrix, "
        "novelmap.experiments.executors, novelmap.experiments.summary, "
        "novelmap.experiments.report, novelmap.experiments.novelty_eval"
    )
    _python(script)


def test_plugins_never_import_each_other():
    """Each built-in plugin imports only the kernel and its own package."""
    root = Path(__file__).parents[1]
    dirs = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    plugins = {name: root / folder for name, folder in dirs.items() if name != "novelmap"}
    found = []
    for name, folder in plugins.items():
        for path in folder.rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                modules = []
                if isinstance(node, ast.Import):
                    modules = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                    modules = [node.module]
                for module in modules:
                    top = module.split(".")[0]
                    if top in plugins and top != name:
                        found.append(f"{path.relative_to(root)} imports {module}")
    assert found == []


# -- the plugin API ---------------------------------------------------------------------

#: What a plugin module may import from the novelmap package; a test module also the kit.
PLUGIN_MAY_IMPORT = {"novelmap.api"}
TEST_MAY_IMPORT = PLUGIN_MAY_IMPORT | {"novelmap.testing"}


def plugin_sources() -> list[tuple[Path, bool]]:
    """``(path, is_test)`` of every module of the built-in plugins (``plugins/``, as
    ``pyproject.toml`` maps them) and of the example plugins (``examples/*/src`` and
    their ``tests``)."""
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = [ROOT / f for name, f in dirs["package-dir"].items() if name != "novelmap"]
    folders += sorted(ROOT.glob("examples/*/src")) + sorted(ROOT.glob("examples/*/tests"))
    return [
        (path, "tests" in path.relative_to(ROOT).parts)
        for folder in folders
        for path in sorted(folder.rglob("*.py"))
    ]


def novelmap_imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """``(line, module, names)`` of every import of the novelmap package in ``path``
    (``names`` empty for ``import novelmap...``), wherever it stands in the module
    (``TYPE_CHECKING`` blocks and function bodies included)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "novelmap":
                    found.append((node.lineno, alias.name, []))
        elif (
            isinstance(node, ast.ImportFrom)
            and not node.level
            and (node.module or "").split(".")[0] == "novelmap"
        ):
            found.append((node.lineno, node.module, [a.name for a in node.names]))
    return found


def test_plugins_import_novelmap_only_through_the_plugin_api():
    import novelmap.api

    sources = plugin_sources()
    names = {p.relative_to(ROOT).as_posix() for p, _ in sources}
    # Not vacuous: the built-ins and the example plugin are all scanned.
    assert "plugins/novelty_knn/estimator.py" in names
    assert "plugins/worlds/orthomosaic.py" in names
    assert "examples/novelmap-mahalanobis/src/novelmap_mahalanobis/estimator.py" in names
    assert "examples/novelmap-mahalanobis/tests/test_novelmap_conformance.py" in names
    api = set(novelmap.api.__all__)
    found = []
    for path, is_test in sources:
        allowed = TEST_MAY_IMPORT if is_test else PLUGIN_MAY_IMPORT
        where = path.relative_to(ROOT).as_posix()
        for line, module, imported in novelmap_imports(path):
            if module not in allowed:
                found.append(f"{where}:{line} imports {module}")
            elif module == "novelmap.api" and not set(imported) <= api:
                others = ", ".join(sorted(set(imported) - api))
                found.append(f"{where}:{line} imports {others}, not in novelmap.api.__all__")
    assert found == []


def _api_section() -> str:
    """The "The plugin API" section of ``docs/plugins.md``, up to the next ``##`` heading."""
    text = (ROOT / "docs" / "plugins.md").read_text(encoding="utf-8")
    start = text.index("\n## The plugin API\n")
    end = text.find("\n## ", start + 1)
    return text[start : end if end != -1 else len(text)]


def test_every_plugin_api_name_exists_and_is_documented():
    import novelmap.api

    names = novelmap.api.__all__
    assert len(names) == len(set(names)), "novelmap.api.__all__ lists a name twice"
    assert "__all__" in novelmap.api.__doc__ and "internal" in novelmap.api.__doc__
    missing = [name for name in names if not hasattr(novelmap.api, name)]
    assert missing == [], f"novelmap.api.__all__ names what it does not hold: {missing}"
    section = _api_section()
    undocumented = [n for n in names if not re.search(rf"`{re.escape(n)}[`(]", section)]
    assert undocumented == [], f"docs/plugins.md, The plugin API, does not list {undocumented}"


def test_importing_the_plugin_api_does_not_import_torch():
    # Planner and world plugins import novelmap.api; torch loads only with the names needing it.
    script = (
        "import sys, novelmap.api\n"
        "assert 'torch' not in sys.modules, 'novelmap.api imported torch'\n"
        "novelmap.api.embed_patches\n"
        "assert 'torch' in sys.modules\n"
    )
    _python(script)


def test_the_docs_plugin_examples_use_only_the_plugin_api():
    # What a plugin author copies from docs/plugins.md must keep to the declared API,
    # executor plugins included (novelmap.api holds the executors' names).
    allowed = ("novelmap.api", "novelmap.testing", "novelmap_")
    text = (Path(__file__).parents[1] / "docs" / "plugins.md").read_text(encoding="utf-8")
    found = []
    for block in re.findall(r"```python\n(.*?)```", text, flags=re.S):
        for node in ast.walk(ast.parse(block)):
            modules = []
            if isinstance(node, ast.Import):
                modules = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module]
            found += [m for m in modules if m.startswith("novelmap") and not m.startswith(allowed)]
    assert found == []
