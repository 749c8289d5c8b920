"""Executors: the worker side (logs, failures, threads), the local pool, Ray."""

import builtins
import os
import sys
from dataclasses import replace

import pytest
from support_experiments import TINY_BASE, fake_run, metrics_without_times, toy_registry

from novelmap.errors import UserError
from novelmap.executors import (
    FAILED,
    LOG,
    LocalExecutor,
    RayExecutor,
    RunTask,
    execute_run,
    make_executor,
    threads_per_run,
)
from novelmap.matrix import parse_matrix, resolve_runs, run_matrix

REGISTRY = toy_registry()


def _task(tmp_path, name="r", **config):
    (run,) = resolve_runs(
        parse_matrix({"base": TINY_BASE, "set": config}, output=tmp_path), REGISTRY
    )
    return RunTask(name, run.config, str(tmp_path / name))


def noisy_run(config, run_dir):
    import logging
    import warnings

    print("to stdout")
    print("to stderr", file=sys.stderr)
    logging.getLogger("novelmap.test").warning("through logging")
    warnings.warn("a warning", UserWarning, stacklevel=1)
    os.write(1, b"from a file descriptor\n")


def broken_run(config, run_dir):
    raise ValueError("the segmenter exploded\nsecond line")


def interrupted_run(config, run_dir):
    raise KeyboardInterrupt


def thread_count_run(config, run_dir):
    import torch

    with open(os.path.join(run_dir, "threads.txt"), "w") as fh:
        fh.write(str(torch.get_num_threads()))


def test_everything_a_run_prints_goes_to_its_log(tmp_path, capsys):
    outcome = execute_run(_task(tmp_path), noisy_run, isolated=True)
    assert outcome.status == "complete" and outcome.error is None
    log = (tmp_path / "r" / LOG).read_text()
    for text in (
        "run r started",
        "to stdout",
        "to stderr",
        "through logging",
        "UserWarning: a warning",
    ):
        assert text in log
    assert "from a file descriptor" in log  # isolated: descriptors 1 and 2 are redirected too
    assert log.rstrip().splitlines()[-1].endswith("s") and "run finished in" in log
    captured = capsys.readouterr()
    assert "to stdout" not in captured.out and "to stderr" not in captured.err


def test_a_failure_writes_its_traceback_atomically(tmp_path):
    task = _task(tmp_path)
    outcome = execute_run(task, broken_run)
    assert outcome.status == "failed"
    assert outcome.error == "ValueError: the segmenter exploded / second line"
    trace = (tmp_path / "r" / FAILED).read_text()
    assert trace.startswith("Traceback") and trace.rstrip().endswith("second line")
    assert [
        p.name for p in (tmp_path / "r").iterdir() if p.name.startswith(".")
    ] == []  # no temp file left
    # Running it again clears the marker first.
    assert execute_run(task, fake_run).status == "complete"
    assert not (tmp_path / "r" / FAILED).exists()


def test_an_interrupt_is_not_a_failure(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        execute_run(_task(tmp_path), interrupted_run)
    assert not (tmp_path / "r" / FAILED).exists()


def test_threads_are_divided_between_workers():
    assert threads_per_run(16, 4) == 4
    assert threads_per_run(16, 3) == 5
    assert threads_per_run(2, 8) == 1
    assert threads_per_run(8, 1) == 8


def test_an_in_process_run_gets_its_threads_and_gives_them_back(tmp_path):
    import torch

    before = torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")
    task = replace(_task(tmp_path), threads=before[0] + 1)
    assert execute_run(task, thread_count_run).status == "complete"
    assert (tmp_path / "r" / "threads.txt").read_text() == str(before[0] + 1)
    assert (torch.get_num_threads(), os.environ.get("OMP_NUM_THREADS")) == before


def test_pool_workers_get_their_share_of_threads_and_configs_keep_their_own(tmp_path):
    tasks = [_task(tmp_path, "a"), _task(tmp_path, "b", threads=3)]
    outcomes = list(LocalExecutor(workers=2, cores=4).run(tasks, thread_count_run))
    assert sorted(o.status for o in outcomes) == ["complete", "complete"]
    assert (tmp_path / "a" / "threads.txt").read_text() == "2"  # 4 cores // 2 workers
    assert (tmp_path / "b" / "threads.txt").read_text() == "3"


def test_the_pool_gives_in_process_results_and_records_failures(tmp_path):
    matrix = parse_matrix(
        {
            "base": TINY_BASE,
            "axes": {"planner.name": ["ipp", "oracle"], "seed": [0, 1]},
            # A start outside the 4 x 4 grid fails at run time, in the worker.
            "include": [{"planner.name": "oracle", "seed": 1, "missions.start": [[7, 7]]}],
        },
        output=tmp_path / "pool",
    )
    runs = resolve_runs(matrix, REGISTRY)
    outcome = run_matrix(matrix, runs, LocalExecutor(workers=2), progress=False, run_fn=fake_run)
    (bad,) = [r for r in runs if "missions.start" in r.assignment]
    assert outcome.failed == [bad.name] and "outside the 4 x 4 grid" in outcome.errors[bad.name]
    assert (bad.run_dir / FAILED).is_file()
    for run in runs:
        if run is bad:
            continue
        alone = tmp_path / "alone" / run.name
        assert execute_run(RunTask(run.name, run.config, str(alone)), fake_run).status == "complete"
        assert metrics_without_times(alone) == metrics_without_times(run.run_dir)


def test_executor_names_and_missing_ray(monkeypatch):
    assert isinstance(make_executor("local", 2), LocalExecutor)
    with pytest.raises(UserError, match="--executor: expected one of local, ray, got 'dask'"):
        make_executor("dask")
    with pytest.raises(UserError, match="--ray-address: only used with --executor ray"):
        make_executor("local", ray_address="auto")
    with pytest.raises(UserError, match="--workers: expected an integer >= 1, got 0"):
        LocalExecutor(0)
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real_import(name, *args, **kwargs)

    monkeypatch.delitem(sys.modules, "ray", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(UserError) as err:
        make_executor("ray")
    assert err.value.lines == ("the ray executor needs ray: pip install 'novelmap[ray]'",)


@pytest.mark.ray
def test_ray_gives_the_local_executors_results(tmp_path):
    ray = pytest.importorskip("ray")
    import support_experiments

    # Ray's workers do not see the tests folder: send the fake run function by value.
    ray.cloudpickle.register_pickle_by_value(support_experiments)
    axes = {"planner.name": ["ipp", "small_lawnmower"], "seed": [0, 1]}
    results = {}
    for name, executor in (("local", LocalExecutor(1)), ("ray", RayExecutor(workers=2, cores=2))):
        matrix = parse_matrix({"base": TINY_BASE, "axes": axes}, output=tmp_path / name)
        runs = resolve_runs(matrix, REGISTRY)
        outcome = run_matrix(matrix, runs, executor, progress=False, run_fn=fake_run)
        assert outcome.ok, outcome.errors
        results[name] = {r.name: metrics_without_times(r.run_dir) for r in runs}
        assert "fake run of" in (runs[0].run_dir / LOG).read_text()
    assert results["ray"] == results["local"]
    assert not ray.is_initialized()  # the local instance was shut down
