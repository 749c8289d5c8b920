"""docs/architecture.md stays true to the code: every module is placed on it, on one page."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
NAMED = set(re.findall(r"`([A-Za-z_][\w]*)`", PAGE))


def _modules(folder: Path) -> set[str]:
    return {p.stem for p in folder.glob("*.py")}


def test_every_kernel_module_is_placed():
    assert _modules(ROOT / "core") - NAMED == set()


def test_every_module_of_the_kernels_subpackages_is_placed():
    folders = sorted(p.parent for p in (ROOT / "core").glob("*/__init__.py"))
    assert {f.name for f in folders} >= {"experiments", "testing", "serve", "mission"}
    for folder in folders:
        assert f"core/{folder.name}/" in PAGE, folder.name
        missing = _modules(folder) - NAMED - {"__init__"}
        assert missing == set(), folder.name


def test_every_plugin_folder_is_placed():
    folders = {p.name for p in (ROOT / "plugins").iterdir() if (p / "plugin.py").exists()}
    named = set(re.findall(r"novelty_\{([\w,]+)\}", PAGE))
    expanded = {f"novelty_{n}" for group in named for n in group.split(",")}
    assert folders - NAMED - expanded == set()


def test_the_page_is_one_page():
    # A screenful or two: the layout and the flow, not a module-by-module manual.
    assert len(PAGE.splitlines()) <= 90


def test_import_names_follow_the_folders():
    # One rule a reader (and an editor's "go to definition" through pyproject)
    # can follow: plugins/<folder> is novelmap_<folder>, core is novelmap.
    import tomllib

    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    dirs = setuptools["package-dir"]
    assert dirs.pop("novelmap") == "core"
    assert dirs == {f"novelmap_{Path(folder).name}": folder for folder in dirs.values()}
    assert all(folder.startswith("plugins/") for folder in dirs.values())
    on_disk = {p.name for p in (ROOT / "plugins").iterdir() if (p / "__init__.py").exists()}
    assert {Path(folder).name for folder in dirs.values()} == on_disk
