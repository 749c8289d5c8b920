"""examples/reproduce.py: a finished run re-run with today's code stores the same things."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

from support_experiments import TINY_PIPELINE

from novelmap.pipeline import run_pipeline

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "reproduce.py"
spec = importlib.util.spec_from_file_location("reproduce", SCRIPT)
reproduce = importlib.util.module_from_spec(spec)
spec.loader.exec_module(reproduce)


def test_a_rerun_is_identical_and_a_changed_copy_is_not(tmp_path, capsys):
    config = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "count": 1}}
    run = run_pipeline(config, out=tmp_path / "original").run_dir
    assert reproduce.main([str(run), "--out", str(tmp_path / "again")]) == 0
    assert capsys.readouterr().out == "original: identical\n"

    changed = tmp_path / "changed"
    shutil.copytree(run, changed)
    lines = (changed / "metrics.jsonl").read_text().splitlines()
    record = json.loads(lines[0])
    record["seconds"] = {"train": -1.0}  # wall-clock times may differ
    (changed / "metrics.jsonl").write_text(json.dumps(record) + "\n")
    assert reproduce.differences(run, changed) == []
    record["miou"] += 1e-12
    (changed / "metrics.jsonl").write_text(json.dumps(record) + "\n")
    path = changed / "missions" / "001" / "path.json"
    path.write_text(path.read_text().replace("[", "[ ", 1))
    assert reproduce.differences(run, changed) == [
        "metrics.jsonl records",
        "missions/001/path.json",
    ]
