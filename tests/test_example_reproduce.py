"""examples/reproduce.py: a finished run re-run with today's code stores the same things."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

from support_experiments import TINY_PIPELINE

from novelmap.mission.run import run_pipeline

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


def test_a_run_from_other_cpu_kernels_is_named_as_such(tmp_path):
    from novelmap.threads import compute_platform

    here = compute_platform()
    assert here["capability"] and here["machine"]
    assert reproduce.platform_note({"platform": here}, here) == ""
    other = {**here, "capability": "AVX512" if here["capability"] != "AVX512" else "AVX2"}
    note = reproduce.platform_note({"platform": other}, here)
    assert f"computed with {other['capability']}" in note and "without any change of code" in note
    # A run resumed on other kernels is judged by the kernels its first missions used.
    assert reproduce.platform_note({"platform": here, "platform_earlier": other}, here) == note
    assert "records no CPU" in reproduce.platform_note({}, here)


def test_run_json_records_the_platform_and_keeps_an_earlier_one_on_resume(tmp_path):
    from novelmap.rundir.results import RunStore

    store = RunStore(tmp_path / "r")
    store.claim()
    first = {"capability": "AVX512", "machine": "x86_64", "model": "A", "torch": "2"}
    store.begin({"seed": 0}, "h", "0", platform=first)
    assert store.run_info()["platform"] == first and "platform_earlier" not in store.run_info()
    second = {**first, "capability": "AVX2", "model": "B"}
    store.begin({"seed": 0}, "h", "0", platform=second)
    assert store.run_info()["platform"] == second
    assert store.run_info()["platform_earlier"] == first
    store.begin({"seed": 0}, "h", "0", platform=second)  # a third attempt keeps the first CPU
    assert store.run_info()["platform_earlier"] == first
