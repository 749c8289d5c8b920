"""Axes of whole plugin sections, and the warning when only a plugin's name changes
(docs/matrix.md, "Dotted paths and set")."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from novelmap.errors import UserError
from novelmap.experiments.matrix_expand import resolve_runs
from novelmap.experiments.matrix_spec import parse_matrix

BASE = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "novelty": {"name": "knn", "params": {"k": 5}},
}
FIX = (
    "novelty.name gives softmax, random, but novelty.params {k: 5} stays the base's, written "
    "for knn: every run gets those params; give whole sections instead, each plugin with its "
    "own params: novelty: [{name: knn, params: {k: 5}}, {name: softmax}, {name: random}]"
)


def _matrix(tmp_path, axes, **more):
    return parse_matrix({"base": BASE, "axes": axes, "output": str(tmp_path / "m"), **more})


def test_an_axis_of_whole_sections_gives_each_plugin_its_own_params(tmp_path):
    sections = [{"name": "knn"}, {"name": "knn", "params": {"k": 10}}, {"name": "softmax"}]
    warned = []
    runs = resolve_runs(_matrix(tmp_path, {"novelty": sections}), warn=warned.append)
    assert warned == []
    got = [(r.config["novelty"]["name"], r.config["novelty"]["params"].get("k")) for r in runs]
    # The base's k: 5 went with the base's section: knn's default k, then the axis's.
    assert got == [("knn", 20), ("knn", 10), ("softmax", None)]


def test_changing_only_the_name_warns_once_with_the_fix(tmp_path):
    warned = []
    with pytest.raises(UserError) as err:
        resolve_runs(
            _matrix(tmp_path, {"novelty.name": ["knn", "softmax", "random"], "seed": [0, 1]}),
            warn=warned.append,
        )
    assert warned == [FIX]  # once, for six runs
    assert err.value.lines[0].startswith("novelty.params.k: unknown parameter")
    # Names whose params the axis gives too: nothing to warn about.
    warned.clear()
    entries = [{"novelty.name": "softmax", "novelty.params": {}}]
    resolve_runs(_matrix(tmp_path, {"seed": [0]}, include=entries), warn=warned.append)
    assert warned == []


def test_the_matrix_command_prints_the_warning_before_the_errors(tmp_path):
    path = tmp_path / "m.yaml"
    matrix = {"base": BASE, "axes": {"novelty.name": ["knn", "softmax", "random"]}}
    path.write_text(yaml.safe_dump({**matrix, "output": str(tmp_path / "out")}))
    cmd = [sys.executable, "-m", "novelmap", "matrix", str(path), "--dry-run"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    lines = out.stderr.splitlines()
    assert lines[0] == f"novelmap: warning: {FIX}"
    assert [line.split(": ")[1] for line in lines[1:]] == ["error", "error"]
    assert not (tmp_path / "out").exists()
