"""Executors: the worker side (logs, failures, threads), the local pool, Ray."""

import builtins
import json
import os
import sys
from dataclasses import replace

import pytest
from support_experiments import (
    TINY_BASE,
    UNLUCKY_ENERGY,
    fake_run,
    metrics_without_times,
    toy_registry,
)

from novelmap.errors import UserError
from novelmap.experiments import builtin_executors
from novelmap.experiments.executor_registry import executor_specs, make_executor
from novelmap.experiments.executors import (
    FAILED,
    Executor,
    LocalExecutor,
    RayExecutor,
    RunTask,
    execute_run,
    record_failure,
    threads_per_run,
    worker_env,
)
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix
from novelmap.rundir.results import LOG, RUN_JSON, RunStore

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
    assert list((tmp_path / "r").glob(".*.tmp")) == []  # no temp file left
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
            # fake_run fails at run time, in the worker, for this energy.
            "include": [{"planner.name": "oracle", "seed": 1, "missions.energy": UNLUCKY_ENERGY}],
        },
        output=tmp_path / "pool",
    )
    runs = resolve_runs(matrix, REGISTRY)
    outcome = run_matrix(matrix, runs, LocalExecutor(workers=2), progress=False, run_fn=fake_run)
    (bad,) = [r for r in runs if "missions.energy" in r.assignment]
    assert outcome.failed == [bad.name] and "fake failure at run time" in outcome.errors[bad.name]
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


def test_every_executor_checks_workers_and_runs_nothing_without_tasks():
    class Refusing(Executor):
        def execute(self, tasks, run_fn):
            raise AssertionError("execute() is never called without tasks")

    for cls in (LocalExecutor, RayExecutor, Refusing):
        with pytest.raises(UserError, match="--workers: expected an integer >= 1, got 0"):
            cls(0)
        assert list(cls(2).run([], fake_run)) == []  # Ray is not even started


def test_the_built_in_executors_are_registered_through_the_hook():
    specs = executor_specs()
    assert list(specs) == ["local", "ray"]
    assert {s.plugin for s in specs.values()} == {builtin_executors.PLUGIN_NAME}
    assert all(s.description for s in specs.values())
    assert isinstance(specs["local"].build(workers=3), LocalExecutor)


@pytest.mark.slow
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


# -- ownership of the run directory ------------------------------------------------------------


def _listing(directory):
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*"))


def test_the_run_directory_is_claimed_before_the_log_is_written(tmp_path):
    outcome = execute_run(_task(tmp_path), fake_run)
    assert outcome.status == "complete", outcome.error
    run_dir = tmp_path / "r"
    assert RunStore(run_dir).is_run and (run_dir / LOG).is_file()


def test_a_directory_that_is_not_novelmaps_is_a_failed_run_left_untouched(tmp_path):
    run_dir = tmp_path / "r"
    run_dir.mkdir()
    (run_dir / "thesis.tex").write_text("mine")
    outcome = execute_run(_task(tmp_path), fake_run)
    assert outcome.status == "failed"
    assert (
        outcome.error.startswith("UserError: ") and "not a novelmap run directory" in outcome.error
    )
    assert _listing(run_dir) == ["thesis.tex"]  # no log, no FAILED, no marker


def test_a_run_directory_in_use_is_a_failed_run_and_the_matrix_says_so(tmp_path):
    matrix = parse_matrix({"base": TINY_BASE, "axes": {"seed": [0, 1]}}, output=tmp_path / "m")
    runs = resolve_runs(matrix, REGISTRY)
    busy = RunStore(runs[1].run_dir)
    busy.claim()
    with busy.locked():  # another process running it, as far as flock can tell
        before = _listing(runs[1].run_dir)
        outcome = run_matrix(
            matrix, runs, LocalExecutor(1), progress=False, run_fn=fake_run, resume=True
        )
        assert _listing(runs[1].run_dir) == before  # nothing written into it
    assert outcome.failed == [runs[1].name] and "in use by pid" in outcome.errors[runs[1].name]
    listing = json.loads((matrix.output / "matrix.json").read_text())
    assert [r["status"] for r in listing["runs"]] == ["complete", "failed"]


def test_record_failure_never_makes_run_json_claim_more(tmp_path):
    run_dir = tmp_path / "r"
    store = RunStore(run_dir)
    store.claim()
    # No run.json yet: FAILED only, no run.json invented.
    assert record_failure(run_dir, "boom")
    assert (run_dir / FAILED).read_text() == "boom\n" and not (run_dir / RUN_JSON).exists()
    # A damaged run.json is left as it is (and does not stop the failure being recorded).
    (run_dir / RUN_JSON).write_text('{"config_hash": ')
    assert record_failure(run_dir, "boom again")
    assert (run_dir / RUN_JSON).read_text() == '{"config_hash": '
    assert (run_dir / FAILED).read_text() == "boom again\n"
    # A readable one only changes its status (begin reads run.json: the damaged one goes first).
    (run_dir / RUN_JSON).unlink()
    store.begin({"seed": 0}, "abc", "test")
    assert record_failure(run_dir, "third")
    assert store.run_info() == {
        "config_hash": "abc",
        "novelmap_version": "test",
        "status": "failed",
    }
    assert not store.is_complete


def test_record_failure_writes_nothing_into_a_directory_that_is_not_novelmaps(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    assert not record_failure(tmp_path, "boom")
    assert _listing(tmp_path) == ["notes.txt"]


# -- concurrency and the workers' environment ------------------------------------------------


def interval_run(config, run_dir):
    """Records when it ran; long enough for runs that overlap to be seen overlapping."""
    import time

    start = time.time()
    time.sleep(1.0)
    with open(os.path.join(run_dir, "interval.txt"), "w") as fh:
        fh.write(f"{start} {time.time()}")


def env_run(config, run_dir):
    with open(os.path.join(run_dir, "env.txt"), "w") as fh:
        fh.write(os.environ.get("OMP_WAIT_POLICY", "<unset>"))


def _most_at_once(run_dirs):
    events = []
    for run_dir in run_dirs:
        start, end = map(float, (run_dir / "interval.txt").read_text().split())
        events += [(start, 1), (end, -1)]
    most = now = 0
    for _, step in sorted(events):  # an end sorts before a start at the same time
        now += step
        most = max(most, now)
    return most


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_bound_the_runs_at_once_even_when_configs_set_threads(tmp_path, workers):
    # One thread per run would fit 4 runs on 4 cores at once; --workers says fewer.
    tasks = [_task(tmp_path, f"t{i}", threads=1, seed=i) for i in range(4)]
    outcomes = list(LocalExecutor(workers=workers, cores=4).run(tasks, interval_run))
    assert [o.status for o in outcomes] == ["complete"] * 4, [o.error for o in outcomes]
    assert _most_at_once([tmp_path / t.name for t in tasks]) <= workers


def test_pool_workers_wait_passively_unless_told_otherwise(tmp_path, monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    tasks = [_task(tmp_path, "a"), _task(tmp_path, "b")]
    assert all(o.status == "complete" for o in LocalExecutor(workers=2).run(tasks, env_run))
    assert [(tmp_path / n / "env.txt").read_text() for n in "ab"] == ["PASSIVE", "PASSIVE"]
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the user's choice is kept
    assert all(o.status == "complete" for o in LocalExecutor(workers=2).run(tasks, env_run))
    assert [(tmp_path / n / "env.txt").read_text() for n in "ab"] == ["ACTIVE", "ACTIVE"]
    assert worker_env() == {"OMP_WAIT_POLICY": "ACTIVE"}


@pytest.mark.slow
@pytest.mark.ray
def test_ray_runs_at_most_workers_tasks_at_once_with_a_passive_wait_policy(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    import support_experiments

    ray.cloudpickle.register_pickle_by_value(support_experiments)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)

    def both(config, run_dir):
        interval_run(config, run_dir)
        env_run(config, run_dir)

    # threads=1 makes each task need one CPU: two fit the 2 cores, but --workers is 1.
    tasks = [_task(tmp_path, f"t{i}", threads=1, seed=i) for i in range(3)]
    outcomes = list(RayExecutor(workers=1, cores=2).run(tasks, both))
    assert [o.status for o in outcomes] == ["complete"] * 3, [o.error for o in outcomes]
    assert [o.name for o in outcomes] == ["t0", "t1", "t2"]  # one at a time, in order
    assert _most_at_once([tmp_path / t.name for t in tasks]) == 1
    assert {(tmp_path / t.name / "env.txt").read_text() for t in tasks} == {"PASSIVE"}
