"""The ``novelmap`` package has no import cycle.

Every module under ``core/`` (the folder ``pyproject.toml`` maps ``novelmap``
to, with ``experiments``, ``serve`` and ``testing``) is parsed with ``ast``;
its module-level imports of the package (``import novelmap.x``, ``from
novelmap.x import y``, relative imports; inside ``if``/``try``/``with`` and
class bodies too) are the edges of a graph, which must have no cycle. An
import inside a function runs only when called, and one under ``if
TYPE_CHECKING:`` never: neither is an edge. ``from package import name``
points at the submodule ``package.name`` where there is one, else at the
package.

A cycle that a function-level ("lazy") import closes is legal Python, but it
hides a dependency that points the wrong way; the second test fails on any
(``KNOWN_LAZY_CYCLES`` is empty, and a cycle added to it needs its reason).
"""

from __future__ import annotations

import ast
import tomllib
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "novelmap"

#: Cycles closed by an import inside a function, known and allowed, each with why it
#: is harmless. A cycle found must lie within one of these (fixing one is welcome).
KNOWN_LAZY_CYCLES: list[frozenset[str]] = []

Edges = dict[str, dict[str, int]]  # module -> imported module -> line of the import


def package_folder() -> Path:
    dirs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    return ROOT / dirs["package-dir"][PACKAGE]


def module_files(folder: Path, package: str) -> dict[str, Path]:
    """Every module of the package in ``folder`` by dotted name (a package by its
    ``__init__.py``)."""
    out = {}
    for path in sorted(folder.rglob("*.py")):
        parts = [package, *path.relative_to(folder).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def module_level_imports(body: list[ast.stmt]) -> Iterator[ast.Import | ast.ImportFrom]:
    """The imports a module runs when it is imported: not in functions, not under
    ``if TYPE_CHECKING:`` (its ``else`` runs)."""
    for node in body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.If):
            if not _is_type_checking(node.test):
                yield from module_level_imports(node.body)
            yield from module_level_imports(node.orelse)
        elif isinstance(node, ast.Try | ast.TryStar):
            for block in (node.body, node.orelse, node.finalbody):
                yield from module_level_imports(block)
            for handler in node.handlers:
                yield from module_level_imports(handler.body)
        elif isinstance(node, ast.With | ast.ClassDef):
            yield from module_level_imports(node.body)


def all_imports(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import in the module, functions and ``TYPE_CHECKING`` blocks included."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node


def _known(name: str, modules: dict[str, Path]) -> str | None:
    """``name`` or its longest prefix that is a module of the package."""
    parts = name.split(".")
    while parts:
        if ".".join(parts) in modules:
            return ".".join(parts)
        parts.pop()
    return None


def import_graph(folder: Path, package: str, *, lazy: bool = False) -> Edges:
    """The package's import graph (module-level imports only, unless ``lazy``)."""
    modules = module_files(folder, package)
    graph: Edges = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        nodes = all_imports(tree) if lazy else module_level_imports(tree.body)
        here = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: dict[str, int] = {}
        for node in nodes:
            targets = []
            if isinstance(node, ast.Import):
                targets = [_known(alias.name, modules) for alias in node.names]
            else:
                if node.level:
                    base = here.split(".")
                    base = base[: len(base) - (node.level - 1)]
                    module = ".".join(base + ([node.module] if node.module else []))
                else:
                    module = node.module or ""
                for alias in node.names:
                    sub = f"{module}.{alias.name}"
                    targets.append(sub if sub in modules else _known(module, modules))
            for target in targets:
                if target is not None and target != name:
                    edges.setdefault(target, node.lineno)
        graph[name] = edges
    return graph


def cycles(graph: Edges) -> list[list[str]]:
    """One cycle ``[a, b, ..., a]`` through each strongly connected group of modules
    (Tarjan's algorithm, then a shortest way back to the group's first module)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    out = []
    for group in groups:
        members, start = set(group), group[0]
        came_from: dict[str, str] = {}
        frontier = [start]
        while start not in came_from:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w in members and w not in came_from:
                        came_from[w] = v
                        nxt.append(w)
            frontier = nxt
        path = [start]
        while len(path) == 1 or path[-1] != start:
            path.append(came_from[path[-1]])
        out.append(path[::-1])
    return out


def describe(cycle: list[str], graph: Edges, folder: Path, package: str) -> str:
    """``a -> b (core/b_file.py:12 imports ...)`` for a report."""
    files = module_files(folder, package)
    steps = [
        f"{a} -> {b} ({files[a].relative_to(folder.parent).as_posix()}:{graph[a][b]})"
        for a, b in zip(cycle, cycle[1:], strict=False)
    ]
    return "import cycle: " + " -> ".join(cycle) + "\n  " + "\n  ".join(steps)


# -- the package ------------------------------------------------------------------------


def test_the_package_has_no_import_cycle():
    folder = package_folder()
    assert folder == ROOT / "core"
    graph = import_graph(folder, PACKAGE)
    # Not vacuous: every subpackage is parsed, and the edges of issue 25's cycle are seen.
    assert {"novelmap.experiments.matrix", "novelmap.serve.app", "novelmap.testing._base"} <= set(
        graph
    )
    assert "novelmap.registry" in graph["novelmap.config"]
    assert "novelmap.params" in graph["novelmap.registry"]
    assert "novelmap.validation" in graph["novelmap.params"]
    found = cycles(graph)
    assert found == [], "\n".join(describe(c, graph, folder, PACKAGE) for c in found)


def test_lazy_imports_close_only_the_known_cycles():
    folder = package_folder()
    graph = import_graph(folder, PACKAGE, lazy=True)
    # The config, the registry and Configurable's validation: no cycle, not even a lazy one.
    assert "novelmap.config" not in graph["novelmap.params"]
    unknown = [c for c in cycles(graph) if not any(set(c) <= known for known in KNOWN_LAZY_CYCLES)]
    assert unknown == [], "\n".join(describe(c, graph, folder, PACKAGE) for c in unknown)


# -- the graph itself -------------------------------------------------------------------


def _write(folder: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def test_a_cycle_is_found_and_printed_and_lazy_imports_are_no_edges(tmp_path):
    pkg = tmp_path / "pkg"
    _write(
        pkg,
        {
            "__init__.py": "",
            "a.py": "from pkg import b\n",
            "b.py": (
                "from typing import TYPE_CHECKING\n"
                "from . import c\n"
                "if TYPE_CHECKING:\n"
                "    from pkg.d import D\n"
                "def f():\n"
                "    from pkg.d import D\n"
            ),
            "c.py": "try:\n    import pkg.sub.e\nexcept ImportError:\n    pass\n",
            "d.py": "from pkg.a import x\n",
            "sub/__init__.py": "",
            "sub/e.py": "class E:\n    from ..a import y\n",
        },
    )
    graph = import_graph(pkg, "pkg")
    assert graph["pkg.b"] == {"pkg.c": 2}
    assert graph["pkg.sub.e"] == {"pkg.a": 2}
    [cycle] = cycles(graph)
    assert cycle == ["pkg.a", "pkg.b", "pkg.c", "pkg.sub.e", "pkg.a"]
    text = describe(cycle, graph, pkg, "pkg")
    assert "pkg.a -> pkg.b -> pkg.c -> pkg.sub.e -> pkg.a" in text
    assert "pkg.c -> pkg.sub.e (pkg/c.py:2)" in text
    # The function-level import closes a second cycle only in the lazy graph.
    lazy = import_graph(pkg, "pkg", lazy=True)
    assert lazy["pkg.b"] == {"pkg.c": 2, "pkg.d": 4}
    (tmp_path / "pkg" / "sub" / "e.py").write_text("class E:\n    pass\n", encoding="utf-8")
    assert cycles(import_graph(pkg, "pkg")) == []
    assert cycles(import_graph(pkg, "pkg", lazy=True)) == [["pkg.a", "pkg.b", "pkg.d", "pkg.a"]]
