"""End-to-end runs of the mission loop on a tiny built-in world."""

import json

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE as TINY
from support_experiments import interrupted_run, without_times
from support_segmenters import registry_with_nearest_mean

from novelmap.mission.run import run_pipeline


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return run_pipeline(TINY, out=tmp_path_factory.mktemp("tiny") / "run")


def test_two_missions_leave_a_complete_run_directory(tiny_run):
    root = tiny_run.run_dir
    assert (root / "COMPLETE").is_file()
    r1, r2 = tiny_run.records
    assert r1["planner"] == "small_lawnmower"  # no model yet: ipp falls back
    assert r2["planner"] == "ipp"
    assert [r["mission"] for r in tiny_run.records] == [1, 2]
    assert r1["start"] != r2["start"]  # spread starts
    assert r2["labelled_images"] == r1["labelled_images"] + r2["new_images"]
    for r in tiny_run.records:
        assert 0.0 <= r["miou"] <= 1.0
        assert r["alpha"] <= r["beta"]
        assert r["calibration"] == "calibration map (256 x 256 px, 4 x 4 cells)"
        assert r["path_length"] <= 6
        assert set(r["iou"]) == {"other", "grass", "tree", "sand", "water"}
        assert np.asarray(r["confusion"]).shape == (5, 5)
        path = json.loads((root / "missions" / f"{r['mission']:03d}" / "path.json").read_text())
        assert path["path"][0] == path["path"][-1] == r["start"]
        assert len(path["collected"]) == r["new_images"]
    # Distinct cells flown that an earlier mission had annotated.
    paths = [json.loads((root / "missions" / f"{m:03d}" / "path.json").read_text()) for m in (1, 2)]
    assert r1["revisited_cells"] == 0
    flown_again = {tuple(c) for c in paths[1]["path"]} & {tuple(c) for c in paths[0]["collected"]}
    assert r2["revisited_cells"] == len(flown_again)
    maps = np.load(root / "missions" / "002" / "maps.npz")
    assert maps["prediction"].shape == (256, 256)
    assert maps["cell_novelty"].shape == (4, 4)
    assert maps["patch_novelty"].shape == (4 * 8, 4 * 8)  # 4 x 4 cells of 8 x 8 patches
    saved = json.loads((root / "run.json").read_text())
    assert saved["status"] == "complete"
    # ipp, knn and the default acquisition rule declare none
    assert saved["roles"] == {"planner": None, "novelty": None, "acquisition": None}


def test_same_config_and_seed_give_the_same_numbers(tiny_run, tmp_path):
    again = run_pipeline(TINY, out=tmp_path / "again")
    assert without_times(again.records) == without_times(tiny_run.records)


def test_a_finished_run_is_returned_not_redone(tiny_run):
    before = (tiny_run.run_dir / "metrics.jsonl").stat().st_mtime_ns
    result = run_pipeline(TINY, out=tiny_run.run_dir)
    assert (tiny_run.run_dir / "metrics.jsonl").stat().st_mtime_ns == before
    assert result.records == tiny_run.records


def test_an_interrupted_run_resumes_and_loses_nothing(tiny_run, tmp_path):
    interrupted_run(TINY, tmp_path / "run", after=1)
    assert not (tmp_path / "run" / "COMPLETE").exists()
    assert len((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()) == 1
    resumed = run_pipeline(TINY, out=tmp_path / "run")
    assert without_times(resumed.records) == without_times(tiny_run.records)


def test_another_segmenter_runs_the_whole_pipeline(tmp_path):
    registry = registry_with_nearest_mean()
    config = {**TINY, "segmenter": {"name": "nearest_mean"}, "novelty": {"name": "knn"}}
    result = run_pipeline(config, out=tmp_path / "run", registry=registry)
    assert [r["planner"] for r in result.records] == ["small_lawnmower", "ipp"]
    assert result.records[-1]["miou"] > 0.1


def test_without_a_calibration_map_cells_the_model_did_not_train_on_calibrate(tmp_path):
    world = {"name": "synthetic", "params": {**TINY["world"]["params"], "calibration": False}}
    # Mission 1 collects 6 or 7 cells: 10 % held out is none, so unflown cells calibrate.
    result = run_pipeline({**TINY, "world": world}, out=tmp_path / "run")
    assert result.records[0]["calibration"].startswith("survey cells outside the pool (")
    # With 70 % held out for early stopping, those cells calibrate.
    segmenter = {"name": "fcn", "params": {**TINY["segmenter"]["params"], "val_fraction": 0.7}}
    config = {**TINY, "world": world, "segmenter": segmenter}
    result = run_pipeline(config, out=tmp_path / "held")
    assert result.records[0]["calibration"].startswith("held-out pool cells (4 ")


def test_the_return_leg_can_stay_unannotated(tmp_path):
    config = {**TINY, "missions": {**TINY["missions"], "count": 1, "collect_return_path": False}}
    full = {**TINY, "missions": {**TINY["missions"], "count": 1}}
    less = run_pipeline(config, out=tmp_path / "less").records[0]
    more = run_pipeline(full, out=tmp_path / "more").records[0]
    assert less["new_images"] < more["new_images"]


def test_a_resumed_oracle_run_plans_on_the_restored_novelty(tmp_path):
    config = {**TINY, "planner": {"name": "oracle"}}
    uninterrupted = run_pipeline(config, out=tmp_path / "whole")
    interrupted_run(config, tmp_path / "run", after=1)
    resumed = run_pipeline(config, out=tmp_path / "run")
    assert resumed.records[1]["planner"] == "oracle"
    assert without_times(resumed.records) == without_times(uninterrupted.records)
