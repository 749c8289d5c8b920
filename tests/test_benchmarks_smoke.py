"""Smoke test of the benchmark suite: it runs at tiny sizes and writes the figures it promises.

Times are never asserted (they are read in BENCHMARKS.md); what is checked
is that each cheap benchmark runs, that the JSON has its keys, and the
plumbing around it: benchmark selection, the child environment, the RSS
timeline and the Markdown tables.
"""

from __future__ import annotations

import json
import subprocess
import sys
from argparse import Namespace
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(BENCH))

import bench_knn  # noqa: E402
import bench_mission  # noqa: E402
import bench_planner  # noqa: E402
import bench_scale  # noqa: E402
import bench_scoring  # noqa: E402
import markdown  # noqa: E402
import run as suite  # noqa: E402


def quick_options(**changes) -> Namespace:
    """``--quick`` options; one thread, since in-process cases share pytest's
    process, where OpenMP spin-waiting is not switched off (see run.py)."""
    options = suite.parse_args(["--quick", "--repeats", "1", "--threads", "1"])
    for key, value in changes.items():
        setattr(options, key, value)
    return options


@pytest.fixture(scope="module")
def planner_report(tmp_path_factory) -> dict:
    """One end-to-end run of ``run.py`` in a subprocess (cases in their own subprocesses)."""
    out = tmp_path_factory.mktemp("bench") / "figures.json"
    cmd = [sys.executable, str(BENCH / "run.py"), "--quick", "--only", "planner", "--repeats", "1"]
    proc = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


def test_run_py_writes_machine_command_and_planner_figures(planner_report):
    assert {"command", "date", "machine", "benchmarks", "loadavg_end"} <= planner_report.keys()
    assert {"nproc", "cpu", "memory_gib", "loadavg"} <= planner_report["machine"].keys()
    rows = planner_report["benchmarks"]["planner"]
    assert [r["case"]["planner"] for r in rows] == list(bench_planner.PLANNERS)
    for row in rows:
        assert "error" not in row, row
        assert row["peak_rss_mb"] > 0 and row["omp_wait_policy"] == "PASSIVE"
        assert set(row["grids"]) == {"10", "40"}
        for grid in row["grids"].values():
            assert grid["steps"] >= 1 and grid["step_median_s"] > 0
        assert row["grids"]["10"]["step_vs_smallest_grid"] == 1.0
    boxed = {r["case"]["planner"]: r["grids"]["40"]["boxed_in_step_s"] for r in rows}
    assert boxed["ipp"] is not None and boxed["oracle"] is None


def test_knn_case_reports_exact_and_approximate_backends():
    row = bench_knn.run({"dim": 8, "pool": 400}, quick_options())
    for key in ("bound", "torch", "faiss_flat", "ivf_nprobe8", "ivf_nprobe32", "hnsw"):
        assert row[key]["median_s"] > 0
    # Exact backends find the bound's neighbours (random floats: no ties).
    assert row["torch_recall_vs_bound"] == 1.0 and row["faiss_flat_recall"] == 1.0
    assert 0.0 <= row["ivf_nprobe8"]["recall_at_20"] <= 1.0
    # 400 vectors leave IVF at most 400 // 39 = 10 lists; nprobe 32 then searches all.
    assert row["ivf_nprobe32"]["nlist"] == 10 and row["ivf_nprobe32"]["recall_at_20"] == 1.0


def test_knn_skips_what_does_not_fit_and_says_why():
    options = quick_options(hnsw_max_pool=100)
    row = bench_knn.run({"dim": 8, "pool": 400}, options)
    assert "hnsw" not in row and row["hnsw_skipped"] == "pool 400 > --hnsw-max-pool 100"


def test_clustered_vectors_are_non_negative_float32_and_seeded():
    a = bench_knn.clustered_vectors(1000, 4, __import__("numpy").random.default_rng(1), chunk=300)
    b = bench_knn.clustered_vectors(1000, 4, __import__("numpy").random.default_rng(1), chunk=300)
    assert a.dtype == "float32" and a.shape == (1000, 4) and (a >= 0).all()
    assert (a == b).all()


def test_scoring_case_reports_every_estimator_against_the_forward_pass():
    torch.set_num_threads(1)
    options = quick_options()
    row = bench_scoring.run(bench_scoring.cases(options)[0], options)
    # 8 x 8 patches of the default layer (conv1_2, 8 channels at width 0.125).
    assert (row["layer"], row["vectors_per_cell"], row["dim"]) == ("conv1_2", 64, 8)
    assert row["flow_fit_vectors"] == 8 * 64 and 1 <= row["flow_fit_steps"] <= 5
    assert row["knn_pool_vectors"] == 8 * 64
    for key in (
        "flow_added_vs_forward",
        "flow_added_vs_full_forward",
        "knn_added_vs_forward",
        "softmax_score_vs_forward",
    ):
        assert row[key] > 0
    assert "flow adds" in bench_scoring.summary({**row, "peak_rss_mb": 1.0})


def test_mission_case_reads_the_pipeline_phase_times():
    options = quick_options()
    row = bench_mission.run(bench_mission.cases(options)[0], options)
    assert [m["mission"] for m in row["missions"]] == [1, 2]
    assert [m["planner"] for m in row["missions"]] == ["small_lawnmower", "ipp"]
    for m in row["missions"]:
        assert {"fly_s", "train_s", "refit_s", "evaluate_s", "cycle_s"} <= m.keys()
        assert m["cycle_s"] == pytest.approx(sum(m[f"{p}_s"] for p in bench_mission.PHASES))
    assert row["missions"][-1]["cycle_vs_train"] == pytest.approx(
        row["missions"][-1]["cycle_s"] / row["missions"][-1]["train_s"]
    )


@pytest.fixture(scope="module")
def variants_report(tmp_path_factory) -> dict:
    """``run.py --quick --only mission --mission-segmenters default,frozen``: two cases,
    each in its own subprocess, the ratios to ``default`` added by the parent."""
    out = tmp_path_factory.mktemp("bench") / "variants.json"
    cmd = [sys.executable, str(BENCH / "run.py"), "--quick", "--only", "mission"]
    cmd += ["--mission-segmenters", "default,frozen", "--repeats", "1", "--threads", "1"]
    proc = subprocess.run(cmd + ["--out", str(out)], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    return json.loads(out.read_text())


@pytest.mark.slow
def test_mission_segmenter_variants_report_pretraining_and_ratios_to_default(variants_report):
    default, frozen = variants_report["benchmarks"]["mission"]
    assert "error" not in default and "error" not in frozen, (default, frozen)
    assert (default["variant"], frozen["variant"]) == ("default", "frozen")
    assert "variant" not in default["case"]  # the default case is today's case
    assert "segmenter.params.freeze=encoder" in frozen["case"]["overrides"]
    assert "segmenter.params.pretrain_steps=2" in frozen["case"]["overrides"]
    # Pretraining ran (a fresh cache) in mission 1 only, and is not part of a cycle.
    assert default["pretrain_s"] is None and frozen["pretrain_s"] > 0
    assert frozen["missions"][0]["pretrain_s"] == frozen["pretrain_s"]
    assert frozen["missions"][1]["pretrain_s"] is None
    for m in frozen["missions"]:
        assert m["cycle_s"] == pytest.approx(sum(m[f"{p}_s"] for p in bench_mission.PHASES))
    assert [m["cycle_vs_default"] for m in default["missions"]] == [1.0, 1.0]
    for m, base in zip(frozen["missions"], default["missions"], strict=True):
        assert m["cycle_vs_default"] == pytest.approx(m["cycle_s"] / base["cycle_s"])
    first = default["missions"][0]["cycle_s"]
    assert frozen["pretrain_vs_default_cycle"] == pytest.approx(frozen["pretrain_s"] / first)
    assert default["pretrain_vs_default_cycle"] is None
    text = markdown.render(variants_report)
    assert "| world | variant | mission | labelled | train s |" in text
    assert "| 4 x 4 | frozen | 1 | " in text and "| 4 x 4 | default | 2 | " in text


def test_mission_variant_ratios_are_none_without_a_default_case():
    def row(variant, cycles, pretrain):
        missions = [
            {"mission": i + 1, "cycle_s": c, "pretrain_s": pretrain if i == 0 else None}
            for i, c in enumerate(cycles)
        ]
        return {"grid": "4x4", "variant": variant, "missions": missions, "pretrain_s": pretrain}

    rows = bench_mission.combine([row("frozen", [2.0, 1.0], 3.0), row("finetuned", [2.0], 3.0)])
    for r in rows:
        assert r["pretrain_vs_default_cycle"] is None
        assert all(m["cycle_vs_default"] is None for m in r["missions"])
    rows = bench_mission.combine(
        [{"case": {"grid": "4x4"}, "error": "exit 1: boom"}, row("frozen", [2.0], 3.0)]
    )
    assert rows[1]["missions"][0]["cycle_vs_default"] is None  # the default case failed
    rows = bench_mission.combine([row("default", [4.0, 2.0], None), row("frozen", [2.0, 1.0], 3.0)])
    assert [m["cycle_vs_default"] for m in rows[1]["missions"]] == [0.5, 0.5]
    assert rows[1]["pretrain_vs_default_cycle"] == 0.75


def test_mission_segmenters_default_to_todays_cases_and_refuse_unknown_names(capsys):
    assert suite.parse_args([]).mission_segmenters == "default"
    (case,) = bench_mission.cases(quick_options())
    assert "variant" not in case and not any("pretrain" in o for o in case["overrides"])
    cases = bench_mission.cases(quick_options(mission_segmenters="default,finetuned"))
    assert [c.get("variant", "default") for c in cases] == ["default", "finetuned"]
    with pytest.raises(SystemExit):
        suite.parse_args(["--mission-segmenters", "default,nope"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "unknown segmenter variant(s) nope; known: default, frozen, finetuned" in err


def test_selection_keeps_scale_out_of_quick_unless_named():
    assert "scale" not in suite.selected(quick_options(only=""))
    assert suite.selected(quick_options(only="scale,knn")) == ["scale", "knn"]
    with pytest.raises(SystemExit, match="unknown benchmark"):
        suite.selected(quick_options(only="knn,nope"))


def test_child_environment_sets_passive_waiting_unless_told_otherwise(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    assert suite.child_environment(quick_options())["OMP_WAIT_POLICY"] == "PASSIVE"
    assert "OMP_WAIT_POLICY" not in suite.child_environment(
        quick_options(omp_wait_policy="default")
    )
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the user's setting wins
    assert suite.child_environment(quick_options())["OMP_WAIT_POLICY"] == "ACTIVE"


def test_a_failing_case_becomes_an_error_row(monkeypatch):
    row = suite.run_case("planner", {"planner": "no_such_planner"}, quick_options())
    assert row["case"] == {"planner": "no_such_planner"}
    assert row["error"].startswith("exit 1:") and "no_such_planner" in row["error"]
    assert bench_planner.summary(row).endswith(row["error"])


def test_timeline_peaks_are_per_window():
    timeline = bench_scale.Timeline()
    timeline.samples = [(0.5, 100.0), (1.5, 300.0), (2.5, 200.0), (2.7, 250.0)]
    timeline.marks = [("start", 0.0), ("world", 1.0), ("mission 1", 2.0), ("mission 2", 3.0)]
    assert timeline.peaks() == {
        "start": 0.0,
        "world": 100.0,
        "mission 1": 300.0,
        "mission 2": 250.0,
    }


def test_six_bands_appends_two_derived_bands():
    import numpy as np

    from novelmap.interfaces import MapData

    image = np.full((3, 2, 4), 0.5, np.float32)
    image[..., 3] = 0.9  # NIR
    six = bench_scale.six_bands(MapData(image, np.zeros((3, 2), np.uint8)))
    assert six.image.shape == (3, 2, 6) and six.image.dtype == np.float32
    np.testing.assert_array_equal(six.image[..., :4], image)
    np.testing.assert_allclose(six.image[..., 4], 0.7)  # (red + nir) / 2
    np.testing.assert_allclose(six.image[..., 5], 0.8 * 0.5 + 0.2 * 0.5 - 0.3 * 0.9 + 0.3)


def test_markdown_tables_render_rows_and_errors(planner_report):
    text = markdown.render(planner_report)
    assert text.startswith("### planner\n\n| planner | grid |")
    assert "| ipp | 40 x 40 |" in text
    errored = {"benchmarks": {"knn": [{"case": {"dim": 8, "pool": 10}, "error": "exit 1: boom"}]}}
    assert "| 8 | 10 | error: exit 1: boom |" in markdown.render(errored)
