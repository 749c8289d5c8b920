"""The kernel never pulls in the experiment application.

``novelmap.experiments`` (matrices, executors, summaries, reports, novelty
evaluation) is built on the kernel; the kernel must not import it at module
level. Every kernel module (``core/*.py``, ``novelmap.serve``,
``novelmap.testing``) and every built-in plugin is imported in a fresh
interpreter, and after each one ``sys.modules`` must hold no
``novelmap.experiments`` module. ``novelmap.cli`` adds the experiment commands
from inside ``build_parser``, so importing it stays clean too.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "core"
PLUGINS = [
    "novelmap_worlds.plugin",
    "novelmap_segmenter_fcn.plugin",
    "novelmap_novelty_knn.plugin",
    "novelmap_novelty_flow.plugin",
    "novelmap_novelty_softmax.plugin",
    "novelmap_novelty_random.plugin",
    "novelmap_novelty_mc_dropout.plugin",
    "novelmap_planners.plugin",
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
    names = ["novelmap"]
    for path in sorted(CORE.glob("*.py")):
        if path.stem not in ("__init__", "__main__"):  # __main__ runs the CLI
            names.append(f"novelmap.{path.stem}")
    for package in ("serve", "testing"):
        names.append(f"novelmap.{package}")
        for path in sorted((CORE / package).glob("*.py")):
            if path.stem != "__init__":
                names.append(f"novelmap.{package}.{path.stem}")
    return names


def test_the_kernel_modules_are_all_listed():
    names = kernel_modules()
    for expected in ("novelmap.pipeline", "novelmap.config", "novelmap.results", "novelmap.cli"):
        assert expected in names
    assert not any(name.startswith("novelmap.experiments") for name in names)


def test_importing_the_kernel_and_the_plugins_does_not_import_the_experiments():
    names = kernel_modules() + PLUGINS
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD": "1"}
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, *names],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == f"ok {len(names)}"


def test_the_experiments_still_import():
    # The other direction is allowed: the application is built on the kernel.
    script = (
        "import novelmap.experiments.cli, novelmap.experiments.matrix, "
        "novelmap.experiments.executors, novelmap.experiments.summary, "
        "novelmap.experiments.report, novelmap.experiments.novelty_eval"
    )
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE"}
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]


def test_plugins_never_import_each_other():
    """Each built-in plugin imports only the kernel and its own package."""
    import ast
    import tomllib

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
