"""End to end with the built-in plugins: a tiny matrix through the real pipeline,
then ``summarize`` and ``report`` on what it wrote, all through the command functions."""

import argparse
import json

import pytest
import yaml
from support_worlds import write_png_header

from novelmap.experiments.cli import add_commands
from novelmap.mission.run import run_pipeline
from novelmap.rundir.results import FAILED, LOG, RunStore

pytestmark = pytest.mark.slow

TINY = {
    "world": {"name": "synthetic", "params": {"height": 256, "width": 256}},
    "segmenter": {
        "name": "fcn",
        "params": {
            "width": 0.0625,
            "epochs": 1,
            "val_fraction": 0.0,
            "augment": False,
            "batch_size": 4,
        },
    },
    "novelty": {"name": "knn", "params": {"k": 3}},
    "missions": {"count": 2, "energy": 6, "cell_size": 64},
    "evaluation": {"batch_size": 16},
    # Equal thread counts everywhere, so that results do not depend on where a run executes.
    "threads": 1,
}


def _cli(*argv):
    parser = argparse.ArgumentParser(prog="novelmap")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args([str(a) for a in argv])
    return args.func(args)


@pytest.fixture(scope="module")
def matrix(tmp_path_factory):
    root = tmp_path_factory.mktemp("e2e")
    path = root / "tiny.yaml"
    write_png_header(root / "broken.png", 256, 256)
    write_png_header(root / "broken_labels.png", 256, 256, colour_type=0)
    broken = {
        "name": "orthomosaic",
        "params": {
            "image": str(root / "broken.png"),
            "labels": str(root / "broken_labels.png"),
            "class_names": ["a", "b"],
        },
    }
    spec = {
        "description": "tiny end-to-end matrix",
        "base": TINY,
        "axes": {"planner.name": ["ipp", "small_lawnmower"], "seed": [0]},
        # Seed 1 is no value of the axis, so this becomes a run of its own, which
        # fails at run time: its image has a valid PNG header but no decodable pixels,
        # which only reading the pixels finds out.
        "include": [{"planner.name": "small_lawnmower", "seed": 1, "world": broken}],
        "output": str(root / "out"),
    }
    path.write_text(yaml.safe_dump(spec))
    code = _cli("matrix", path, "--workers", "2", "-q")
    return path, root / "out", code


def _runs(out):
    return {r["name"]: r for r in json.loads((out / "matrix.json").read_text())["runs"]}


def test_the_matrix_runs_and_records_the_failure(matrix):
    _, out, code = matrix
    assert code == 3  # one run failed; the others ran
    runs = _runs(out)
    failed = [n for n, r in runs.items() if r["status"] == "failed"]
    assert failed == [n for n in runs if "seed=1" in n]
    assert "broken.png" in (out / failed[0] / FAILED).read_text()
    for name, run in runs.items():
        if run["status"] == "complete":
            records = RunStore(out / name).records()
            assert [r["mission"] for r in records] == [1, 2]
            assert 0.0 <= records[-1]["miou"] <= 1.0
            assert "mission 2 (" in (out / name / LOG).read_text()  # one line per mission


def test_a_pool_run_equals_the_same_run_in_this_process(matrix, tmp_path):
    _, out, _ = matrix
    name = next(n for n in _runs(out) if n.startswith("planner.name=ipp"))
    config = yaml.safe_load((out / name / "config.yaml").read_text())
    alone = run_pipeline(config, out=tmp_path / "alone")
    strip = lambda records: [{k: v for k, v in r.items() if k != "seconds"} for r in records]  # noqa: E731
    assert strip(alone.records) == strip(RunStore(out / name).records())


def test_resume_skips_complete_runs_and_retries_the_failed_one(matrix):
    path, out, _ = matrix
    logs = {n: (out / n / LOG).read_text().count(" started ") for n in _runs(out)}
    assert _cli("matrix", path, "--resume", "--workers", "1", "-q") == 3
    after = {n: (out / n / LOG).read_text().count(" started ") for n in _runs(out)}
    for name, run in _runs(out).items():
        assert after[name] == logs[name] + (run["status"] == "failed")


def test_summarize_and_report_what_the_matrix_wrote(matrix):
    _, out, _ = matrix
    assert _cli("summarize", out, "--target", "0.2") == 0
    text = (out / "summary.md").read_text()
    assert "| planner=ipp | 1 |" in text and "| planner=small_lawnmower | 1 |" in text
    assert "Left out, not complete (1)" in text
    assert _cli("report", out, "--mission", "2") == 0
    for name in ("report.md", "miou.png", "maps_mission2.png", "novel_cell_mission2.png"):
        assert (out / "report" / name).stat().st_size > 0
