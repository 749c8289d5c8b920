"""The novelty quality report: held-out protocol, NAME@LAYER specs, several seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support_segmenters import registry_with_nearest_mean

from novelmap.config import load_config
from novelmap.errors import UserError
from novelmap.experiments.novelty_eval import evaluate_novelty, evaluate_novelty_seeds, save_report


@pytest.fixture(scope="module")
def registry():
    return registry_with_nearest_mean()


@pytest.fixture(scope="module")
def config(registry):
    data = {
        "world": {"name": "synthetic", "params": {"height": 768, "width": 768, "seed": 0}},
        "segmenter": {"name": "nearest_mean"},
        "missions": {"cell_size": 64},
        "novelty": {"name": "knn", "params": {"k": 5}},
    }
    return load_config(data, registry=registry)


def test_an_estimator_spec_with_a_layer_sets_that_layer(config, registry):
    report = evaluate_novelty(
        config, ["knn", "knn@bands", "random"], held_out="water", pool_size=40, registry=registry
    )
    rows = {r["estimator"]: r for r in report["results"]}
    assert list(rows) == ["knn", "knn@bands", "random"]
    # "bands" is the segmenter's default layer: the same estimator, the same scores.
    assert rows["knn"]["auroc"] == rows["knn@bands"]["auroc"]
    assert report["held_out_class"] == "water" and report["novel_cells"] >= 3
    for r in rows.values():
        assert 0.0 <= r["auroc"] <= 1.0 and 0.0 <= r["fpr95"] <= 1.0


def test_a_layer_for_a_plugin_without_one_is_a_one_line_error(config, registry):
    with pytest.raises(
        UserError, match=r"'random@conv5_1': novelty plugin 'random' has no 'layer'"
    ):
        evaluate_novelty(config, ["random@conv5_1"], held_out="water", registry=registry)


def test_several_seeds_are_summarised_by_mean_and_range(config, registry, tmp_path):
    report = evaluate_novelty_seeds(
        config, ["knn", "random"], [0, 3], held_out="water", pool_size=40, registry=registry
    )
    assert report["seeds"] == [0, 3] and [r["seed"] for r in report["runs"]] == [0, 3]
    # The random control's field follows the seed: two seeds, two fields.
    random_scores = [(r["results"][1]["auroc"], r["results"][1]["aupr"]) for r in report["runs"]]
    assert random_scores[0] != random_scores[1]
    for i, row in enumerate(report["summary"]):
        values = [run["results"][i]["auroc"] for run in report["runs"]]
        assert row["auroc"]["mean"] == pytest.approx(np.mean(values))
        assert (row["auroc"]["min"], row["auroc"]["max"]) == (min(values), max(values))
    out = save_report(report, tmp_path / "eval")
    markdown = (out / "novelty_eval.md").read_text()
    assert "seeds 0, 3" in markdown and "### Seed 3" in markdown
    assert json.loads((out / "novelty_eval.json").read_text())["seeds"] == [0, 3]
    with pytest.raises(UserError, match="at least one seed"):
        evaluate_novelty_seeds(config, ["knn"], [], registry=registry)


def test_a_pool_as_large_as_the_clean_cells_is_one_line_naming_the_option(registry):
    # 64 cells of 64 px: the default --pool 200 would take every cell without the
    # held-out class, leaving none to test "seen" on (was a ValueError traceback).
    small = load_config(
        {
            "world": {"name": "synthetic", "params": {"height": 512, "width": 512, "seed": 0}},
            "segmenter": {"name": "nearest_mean"},
            "missions": {"cell_size": 64},
        },
        registry=registry,
    )
    with pytest.raises(UserError) as info:
        evaluate_novelty(small, ["knn"], held_out="water", pool_size=200, registry=registry)
    (line,) = info.value.lines
    assert line.startswith("--pool 200: the survey has ") and "at most" in line
    with pytest.raises(UserError, match="--pool 0: the pool needs at least one cell"):
        evaluate_novelty(small, ["knn"], held_out="water", pool_size=0, registry=registry)
