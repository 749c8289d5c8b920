"""Running a matrix: matrix.json, resume after a kill, failures that do not stop the matrix, the CLI."""

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support_experiments import (
    TINY_BASE,
    UNLUCKY_ENERGY,
    calls,
    fake_run,
    metrics_without_times,
    toy_registry,
)

from novelmap.errors import UserError
from novelmap.experiments.cli import add_commands
from novelmap.experiments.executors import FAILED, LocalExecutor
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix, run_status
from novelmap.rundir.results import COMPLETE, RunStore

REGISTRY = toy_registry()
AXES = {"planner.name": ["ipp", "small_lawnmower"], "seed": [0, 1]}


def _runs(tmp_path, **data):
    matrix = parse_matrix({"base": TINY_BASE, "axes": AXES, **data}, output=tmp_path / "m")
    return matrix, resolve_runs(matrix, REGISTRY)


def _run(matrix, runs, **kwargs):
    return run_matrix(matrix, runs, LocalExecutor(1), progress=False, run_fn=fake_run, **kwargs)


def test_every_run_is_written_and_listed_in_matrix_json(tmp_path):
    matrix, runs = _runs(tmp_path)
    outcome = _run(matrix, runs)
    assert outcome.ok and outcome.failed == []
    listing = json.loads((matrix.output / "matrix.json").read_text())
    assert listing["axes"] == AXES
    assert [(r["name"], r["status"]) for r in listing["runs"]] == [
        (r.name, "complete") for r in runs
    ]
    assert listing["runs"][0]["assignment"] == {"planner.name": "ipp", "seed": 0}
    assert listing["runs"][0]["config_hash"] == runs[0].config_hash
    for run in runs:
        assert (run.run_dir / COMPLETE).is_file()
        assert len(RunStore(run.run_dir).records()) == TINY_BASE["missions"]["count"]


def test_results_are_never_overwritten_without_resume(tmp_path):
    matrix, runs = _runs(tmp_path)
    _run(matrix, runs)
    with pytest.raises(UserError, match="already holds matrix results; pass --resume"):
        _run(matrix, runs)


def test_resume_skips_complete_runs_and_redoes_a_killed_one(tmp_path):
    matrix, runs = _runs(tmp_path)
    _run(matrix, runs)
    reference = {r.name: metrics_without_times(r.run_dir) for r in runs}
    # Simulate a kill: one run lost its marker after mission 1, another never started.
    killed, never = runs[1], runs[2]
    store = RunStore(killed.run_dir)
    (killed.run_dir / COMPLETE).unlink()
    first = store.records()[:1]
    (killed.run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in first))
    for path in sorted(never.run_dir.rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    never.run_dir.rmdir()
    assert [run_status(r.run_dir) for r in runs] == ["complete", "partial", "pending", "complete"]

    outcome = _run(matrix, runs, resume=True)
    assert outcome.skipped == [runs[0].name, runs[3].name]
    assert [calls(r.run_dir) for r in runs] == [1, 2, 1, 1]  # complete runs were not called again
    assert {r.name: metrics_without_times(r.run_dir) for r in runs} == reference
    assert all(s == "complete" for s in outcome.statuses.values())


def test_a_failing_run_is_recorded_and_the_matrix_goes_on(tmp_path):
    # fake_run fails at run time for this energy.
    matrix, runs = _runs(tmp_path, include=[{"seed": 1, "missions.energy": UNLUCKY_ENERGY}])
    lines = []
    outcome = _run(matrix, runs, echo=lines.append)
    bad = [r.name for r in runs if r.assignment["seed"] == 1]
    assert sorted(outcome.failed) == sorted(bad)
    assert outcome.errors[bad[0]] == "UserError: fake failure at run time (energy 13)"
    for run in runs:
        if run.name in bad:
            trace = (run.run_dir / FAILED).read_text()
            assert (
                trace.startswith("Traceback (most recent call last):")
                and "fake failure at run time" in trace
            )
            assert json.loads((run.run_dir / "run.json").read_text())["status"] == "failed"
        else:
            assert run_status(run.run_dir) == "complete"
    listing = json.loads((matrix.output / "matrix.json").read_text())
    assert sorted(r["name"] for r in listing["runs"] if r["status"] == "failed") == sorted(bad)
    assert lines[0] == f"4 runs: 2 complete, 2 failed; {lines[0].rsplit('; ', 1)[1]}"
    assert f"  failed: {bad[0]}: UserError: fake failure at run time (energy 13)" in lines


def test_resume_redoes_a_failed_run(tmp_path):
    matrix, runs = _runs(tmp_path, include=[{"seed": 1, "missions.energy": UNLUCKY_ENERGY}])
    _run(matrix, runs)
    failed = next(r for r in runs if r.assignment["seed"] == 1)
    outcome = _run(matrix, runs, resume=True)
    assert calls(failed.run_dir) == 2  # tried again, failed again, the traceback is fresh
    assert failed.name in outcome.failed and (failed.run_dir / FAILED).is_file()
    assert "failed after" in (failed.run_dir / "log.txt").read_text()


KILL_SCRIPT = """
import sys, time
sys.path.insert(0, sys.argv[1])
import support_experiments as s
from novelmap.experiments.executors import LocalExecutor
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix

def slow_run(config, run_dir):
    time.sleep(0.3 if config["seed"] == 0 else 60)
    s.fake_run(config, run_dir)

matrix = parse_matrix({"base": s.TINY_BASE, "axes": {"seed": [0, 1]}}, output=sys.argv[2])
runs = resolve_runs(matrix, s.toy_registry())
run_matrix(matrix, runs, LocalExecutor(1), progress=False, run_fn=slow_run, resume=True)
"""


def test_killing_the_matrix_loses_no_finished_run(tmp_path):
    out = tmp_path / "m"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILL_SCRIPT, str(Path(__file__).parent), str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while not any(out.glob("seed=0__*/COMPLETE")) and time.monotonic() < deadline:
            time.sleep(0.05)
        while not any(out.glob("seed=1__*/log.txt")) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    matrix = parse_matrix({"base": TINY_BASE, "axes": {"seed": [0, 1]}}, output=out)
    runs = resolve_runs(matrix, REGISTRY)
    assert [run_status(r.run_dir) for r in runs] == ["complete", "partial"]
    outcome = _run(matrix, runs, resume=True)
    assert outcome.skipped == [runs[0].name] and outcome.ok
    assert calls(runs[0].run_dir) == 1


# -- the command line ----------------------------------------------------------------------


def _parser():
    parser = argparse.ArgumentParser(prog="novelmap")
    add_commands(parser.add_subparsers(dest="command", required=True))
    return parser


def test_cli_arguments():
    args = _parser().parse_args(
        ["matrix", "m.yaml", "--executor", "ray", "--workers", "3", "--resume", "-q"]
    )
    assert (args.config, args.executor, args.workers, args.resume, args.quiet) == (
        "m.yaml",
        "ray",
        3,
        True,
        True,
    )
    assert args.func.__name__ == "cmd_matrix"
    args = _parser().parse_args(["summarize", "runs/x", "--target", "0.6"])
    assert (args.matrix_dir, args.target, args.func.__name__) == ("runs/x", 0.6, "cmd_summarize")
    args = _parser().parse_args(["report", "runs/x", "--mission", "2", "--out", "o"])
    assert (args.dir, args.mission, args.out, args.func.__name__) == (
        "runs/x",
        2,
        "o",
        "cmd_report",
    )
    with pytest.raises(SystemExit):
        _parser().parse_args(["matrix", "m.yaml", "--workers", "0"])
    with pytest.raises(SystemExit):
        _parser().parse_args(["summarize", "x", "--target", "2"])


def test_cli_matrix_refuses_a_bad_file_before_running(tmp_path, capsys):
    path = tmp_path / "m.yaml"
    path.write_text("axes: {planner.name: ipp}\n")
    args = _parser().parse_args(["matrix", str(path), "--dry-run"])
    with pytest.raises(UserError, match=r"axes.planner.name: expected a list of values, got 'ipp'"):
        args.func(args)
