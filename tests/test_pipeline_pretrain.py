"""The pipeline pretrains the segmenter once before mission 1 (issue 14)."""

import copy

import pytest

from novelmap import hookimpl
from novelmap.errors import UserError
from novelmap.mission.run import run_pipeline
from novelmap.registry import get_registry


def _config(tmp_path, **pretrain):
    params = {
        "width": 0.0625,
        "epochs": 1,
        "augment": False,
        "pretrain_objective": "masked",
        "pretrain_steps": 5,
        "pretrain_batch_size": 4,
        "pretrain_cache_dir": str(tmp_path / "cache"),
        **pretrain,
    }
    return {
        "world": {"name": "synthetic", "params": {"height": 256, "width": 256, "seed": 1}},
        "segmenter": {"name": "fcn", "params": params},
        "missions": {"count": 2, "energy": 6, "cell_size": 64},
        "threads": 1,
    }


def _without_times(records):
    return [{k: v for k, v in r.items() if k != "seconds"} for r in records]


class _Killer:
    @hookimpl
    def novelmap_mission_finished(self, record):
        if record["mission"] == 1:
            raise KeyboardInterrupt


def test_pretraining_runs_once_before_mission_1_and_resume_matches(tmp_path):
    config = _config(tmp_path, warm_start=False)  # every fit starts from the pretrained encoder
    whole = run_pipeline(config, out=tmp_path / "whole")
    r1, r2 = whole.records
    assert r1["seconds"]["pretrain"] > 0 and "pretrain" not in r2["seconds"]
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1
    plain = run_pipeline(
        _config(tmp_path, warm_start=False, pretrain_objective="none"), out=tmp_path / "plain"
    )
    assert "pretrain" not in plain.records[0]["seconds"]
    assert _without_times(plain.records) != _without_times(whole.records)

    registry = get_registry()
    killer = _Killer()
    registry.pm.register(killer)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_pipeline(copy.deepcopy(config), out=tmp_path / "run")
    finally:
        registry.pm.unregister(killer)
    (cached,) = (tmp_path / "cache").glob("*.pt")
    cached.unlink()  # the resumed run must not need the cache
    resumed = run_pipeline(config, out=tmp_path / "run")
    assert "pretrain" not in resumed.records[1]["seconds"]
    assert _without_times(resumed.records) == _without_times(whole.records)
    assert not list((tmp_path / "cache").glob("*.pt"))  # nothing pretrained again


def test_the_survey_upper_bound_is_a_setting_of_its_own(tmp_path):
    config = _config(tmp_path, pretrain_source="survey_upper_bound")
    config["missions"]["count"] = 1
    record = run_pipeline(config, out=tmp_path / "upper").records[0]
    assert "pretrain" in record["seconds"]


def test_calibration_pretraining_without_a_calibration_map_is_refused_before_writing(tmp_path):
    config = _config(tmp_path)
    config["world"]["params"]["calibration"] = False
    with pytest.raises(UserError) as exc:
        run_pipeline(config, out=tmp_path / "run")
    assert len(exc.value.lines) == 1 and "calibration map" in str(exc.value)
    assert not (tmp_path / "run").exists() and not (tmp_path / "cache").exists()


def test_novelty_eval_pretrains_like_the_pipeline(tmp_path):
    from novelmap.config import load_config
    from novelmap.experiments.novelty_eval import evaluate_novelty

    data = _config(tmp_path)
    data["world"]["params"] = {"height": 512, "width": 512, "seed": 0}
    config = load_config(data)
    report = evaluate_novelty(config, ["knn"], held_out="water", pool_size=8)
    assert 0.0 <= report["results"][0]["auroc"] <= 1.0
    # The calibration map's cells were pretrained on and cached, as a run would.
    assert len(list((tmp_path / "cache").glob("*.pt"))) == 1
