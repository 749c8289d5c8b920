import json
import math

import numpy as np
import pytest

from novelmap.errors import UserError
from novelmap.rundir.results import RunStore, atomic_write, json_safe


def test_atomic_write_leaves_the_old_file_when_writing_fails(tmp_path):
    target = tmp_path / "metrics.jsonl"
    target.write_text("old\n")

    def explode(fh):
        fh.write("half")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError):
        atomic_write(target, explode)
    assert target.read_text() == "old\n"
    assert list(tmp_path.iterdir()) == [target]  # no temporary file left


def test_json_safe_turns_nan_into_null():
    assert json_safe({"a": [1.0, math.nan], "b": np.float32(0.5), "c": np.arange(2)}) == {
        "a": [1.0, None],
        "b": 0.5,
        "c": [0, 1],
    }


def _no_state(directory):
    (directory / "planners.json").write_text("{}")


def test_missions_round_trip_and_completion(tmp_path):
    store = RunStore(tmp_path / "run")
    store.claim()
    store.begin({"seed": 0}, "abc", "0.1")
    assert not store.is_complete
    store.commit_mission(
        {"mission": 1, "miou": 0.5}, [[0, 0]], [[0, 0]], {"m": np.eye(2)}, _no_state
    )
    store.commit_mission(
        {"mission": 2, "miou": float("nan")}, [[0, 0], [0, 1], [0, 0]], [[0, 1]], None, _no_state
    )
    assert [r["mission"] for r in store.records()] == [1, 2]
    assert store.records()[1]["miou"] is None
    assert store.read_path(2)["collected"] == [[0, 1]]
    assert np.array_equal(store.read_maps(1)["m"], np.eye(2))
    assert store.read_state_json(2, "planners.json") == {}
    # recommitting a mission replaces it and drops the later ones
    store.commit_mission({"mission": 1, "miou": 0.7}, [[0, 0]], [[0, 0]], None, _no_state)
    assert [r["miou"] for r in store.records()] == [0.7]
    store.finish()
    assert store.is_complete
    assert json.loads((store.root / "run.json").read_text())["status"] == "complete"


def test_only_the_last_two_missions_keep_their_state(tmp_path):
    store = RunStore(tmp_path / "run")
    store.claim()
    for m in (1, 2, 3):
        store.commit_mission({"mission": m}, [[0, 0]], [[0, 0]], None, _no_state)
    assert [store.state_dir(m).is_dir() for m in (1, 2, 3)] == [False, True, True]


def test_clear_refuses_a_directory_without_the_marker(tmp_path):
    (tmp_path / "metrics.jsonl").write_text("mine")
    with pytest.raises(UserError, match="not a novelmap run directory"):
        RunStore(tmp_path).clear()
    assert (tmp_path / "metrics.jsonl").read_text() == "mine"


def test_claim_refuses_a_non_empty_folder_and_writes_nothing(tmp_path):
    (tmp_path / "site.tif").write_bytes(b"x")
    with pytest.raises(UserError, match="not empty"):
        RunStore(tmp_path).claim()
    assert [p.name for p in tmp_path.iterdir()] == ["site.tif"]


def test_atomic_files_get_the_usual_permissions(tmp_path):
    import os
    import stat

    atomic_write(tmp_path / "a.txt", lambda fh: fh.write("x"))
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o666 & ~umask


def test_run_json_records_the_thread_count_the_run_computed_with(tmp_path):
    # With threads: null the config does not say it, and the numbers depend on it.
    import json

    import torch
    from support_experiments import TINY_PIPELINE

    from novelmap.mission.run import run_pipeline

    config = {**TINY_PIPELINE, "missions": {**TINY_PIPELINE["missions"], "count": 1}}
    result = run_pipeline(config, out=tmp_path / "run")
    assert json.loads((result.run_dir / "run.json").read_text())["torch_threads"] == 1
    before = torch.get_num_threads()
    result = run_pipeline({**config, "threads": None}, out=tmp_path / "run2")
    assert json.loads((result.run_dir / "run.json").read_text())["torch_threads"] == before
