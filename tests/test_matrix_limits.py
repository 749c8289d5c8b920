"""Hostile matrices and a hostile machine: a matrix too large to expand, a Ray that
cannot start, and SIGTERM to the matrix process (its pool workers must not outlive it)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from support_experiments import TINY_BASE, calls, fake_run, toy_registry

from novelmap.cli import main
from novelmap.errors import UserError
from novelmap.experiments.executors import RayExecutor, Terminated, sigterm_interrupts
from novelmap.experiments.matrix import (
    MAX_RUNS,
    Matrix,
    expand,
    parse_matrix,
    resolve_runs,
    run_matrix,
    run_status,
)
from novelmap.experiments.matrix_spec import run_count_bound
from novelmap.rundir.results import COMPLETE, FAILED

REGISTRY = toy_registry()


def _listing(directory: Path) -> list[str]:
    return sorted(str(p.relative_to(directory)) for p in directory.rglob("*"))


# -- 1. a matrix past MAX_RUNS runs is refused before it is expanded -----------------------------


def test_four_axes_of_1000_values_are_refused_in_one_line_fast_with_nothing_written(
    tmp_path, capsys
):
    path = tmp_path / "huge.yaml"
    axes = {f"planner.params.p{i}": list(range(1000)) for i in range(4)}
    path.write_text(yaml.safe_dump({"axes": axes, "output": str(tmp_path / "out")}))
    before = _listing(tmp_path)
    t0 = time.perf_counter()
    code = main(["matrix", str(path), "--dry-run"])
    seconds = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2
    assert err.splitlines() == [
        f"novelmap: error: {path}: axes: 1000 x 1000 x 1000 x 1000 values = "
        f"1,000,000,000,000 runs, past the limit of {MAX_RUNS:,} runs of a matrix; "
        "split it into smaller matrices"
    ]
    assert seconds < 1.0, f"refused after {seconds:.2f} s"  # expanding took minutes
    assert _listing(tmp_path) == before  # no output directory, nothing else
    # Without --dry-run the same: refused before anything is written.
    assert main(["matrix", str(path)]) == 2
    assert _listing(tmp_path) == before


def test_the_limit_counts_include_entries_and_is_inclusive(tmp_path):
    axes = {"seed": list(range(100)), "planner.params.gain": [float(i + 1) for i in range(100)]}
    assert MAX_RUNS == 100 * 100
    assert len(expand(parse_matrix({"axes": axes}))) == MAX_RUNS  # at the limit: fine
    with pytest.raises(UserError) as err:
        parse_matrix({"axes": axes, "include": [{"seed": 1000}]}, source=Path("m.yaml"))
    assert err.value.lines == (
        "m.yaml: include: 100 x 100 values = 10,000 combinations + 1 include entry = "
        "up to 10,001 runs, past the limit of 10,000 runs of a matrix; "
        "split it into smaller matrices",
    )
    # Exclude only removes runs: it is not counted, the bound stays product + includes.
    assert run_count_bound(axes, [{}] * 3) == (10_000, 10_003)


def test_an_astronomical_matrix_is_counted_without_big_numbers():
    axes = {f"planner.params.p{i}": [0, 1] for i in range(5000)}  # 2**5000 combinations
    t0 = time.perf_counter()
    with pytest.raises(UserError) as err:
        parse_matrix({"axes": axes})
    assert time.perf_counter() - t0 < 1.0
    assert err.value.lines == (
        "axes: 5000 axes = more than 1,000,000,000,000,000 runs, past the limit of "
        "10,000 runs of a matrix; split it into smaller matrices",
    )
    assert run_count_bound(axes, []) == (None, None)


def test_expand_refuses_a_matrix_built_by_hand_before_expanding():
    matrix = Matrix(base={}, axes={f"a{i}": list(range(1000)) for i in range(4)})
    with pytest.raises(UserError, match=r"^axes: 1000 x 1000 x 1000 x 1000 values = "):
        expand(matrix)


# -- 2. a Ray that cannot start is one line, with nothing written ------------------------------


def _timed_out(**kwargs):
    # What ray.init raises when the node does not come up in time (ray/_private/node.py).
    raise Exception(
        "The current node timed out during startup. This could happen because some of\n"
        "the raylet failed to startup or the GCS has become overloaded."
    )


def _no_cluster(**kwargs):
    raise ConnectionError("Could not find any running Ray instance.")


@pytest.fixture
def failing_ray(monkeypatch):
    ray = pytest.importorskip("ray")
    shutdowns = []
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "shutdown", lambda *a, **k: shutdowns.append(1))
    return ray, shutdowns


def test_a_ray_start_up_that_times_out_is_one_line_and_writes_nothing(
    tmp_path, failing_ray, monkeypatch
):
    ray, shutdowns = failing_ray
    monkeypatch.setattr(ray, "init", _timed_out)
    matrix = parse_matrix({"base": TINY_BASE, "axes": {"seed": [0, 1]}}, output=tmp_path / "m")
    runs = resolve_runs(matrix, REGISTRY)
    with pytest.raises(UserError) as err:
        run_matrix(matrix, runs, RayExecutor(workers=2), progress=False, run_fn=fake_run)
    assert err.value.lines == (
        "--executor ray: could not start Ray: Exception: The current node timed out during "
        "startup. This could happen because some of / the raylet failed to startup or the "
        "GCS has become overloaded.; run with --executor local --workers N for the process "
        "pool, or retry once the machine is less busy",
    )
    assert shutdowns  # whatever the failed start left running is shut down
    assert not matrix.output.exists()  # no matrix.json: a rerun needs no --resume
    # The executor used on its own says the same.
    with pytest.raises(UserError, match=r"^--executor ray: could not start Ray: Exception: "):
        list(RayExecutor(workers=1).run([runs[0].task()], fake_run))


def test_a_ray_cluster_that_is_not_there_is_one_line_through_the_command(
    tmp_path, failing_ray, monkeypatch, capsys
):
    ray, _ = failing_ray
    monkeypatch.setattr(ray, "init", _no_cluster)
    path = tmp_path / "m.yaml"
    out = tmp_path / "out"
    path.write_text(yaml.safe_dump({"base": TINY_BASE, "axes": {"seed": [0]}}))
    code = main(["matrix", str(path), "--executor", "ray", "--ray-address", "10.0.0.1:6379",
                 "--out", str(out), "-q"])  # fmt: skip
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        "novelmap: error: --ray-address: could not connect to the Ray cluster at "
        "10.0.0.1:6379: ConnectionError: Could not find any running Ray instance.; "
        "check the address, or run with --executor local"
    ]
    assert not out.exists()


# -- 3. SIGTERM stops the pool's workers; what finished is kept, the rest resumes --------------


@pytest.fixture
def default_sigterm():
    # An earlier test may leave a handler of its own (ray.init installs one in the
    # driver and keeps it after shutdown): with it, sigterm_interrupts rightly stands
    # aside, and the SIGTERM below would end pytest.
    previous = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_sigterm_raises_terminated_once_and_leaves_a_callers_handler_alone(default_sigterm):
    with sigterm_interrupts():
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL  # installed
        with pytest.raises(Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises here, at once
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # a second one kills
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

    def own(signum, frame):
        pass

    previous = signal.signal(signal.SIGTERM, own)
    try:
        with sigterm_interrupts():
            assert signal.getsignal(signal.SIGTERM) is own
        assert signal.getsignal(signal.SIGTERM) is own
    finally:
        signal.signal(signal.SIGTERM, previous)


def slow_run(config, run_dir):
    """``fake_run``, after ``$SLOW_RUN_SECONDS`` (default none) for every seed but 0."""
    if config["seed"] != 0:
        time.sleep(float(os.environ.get("SLOW_RUN_SECONDS", "0")))
    fake_run(config, run_dir)


def first_only(config, run_dir):
    """Seed 0 runs; the next run is interrupted as Ctrl-C would interrupt it."""
    if config["seed"] != 0:
        raise KeyboardInterrupt
    fake_run(config, run_dir)


# `python -m novelmap matrix ...`, with slow_run as the run function (the pool's workers
# import it from this file by name).
MATRIX_COMMAND = """
import sys
sys.path.insert(0, sys.argv[1])
import test_matrix_limits
from novelmap.cli import main
from novelmap.experiments.matrix import run_matrix

run_matrix.__kwdefaults__["run_fn"] = test_matrix_limits.slow_run
sys.exit(main(sys.argv[2:]))
"""


def _stat(pid: int) -> tuple[int, str, int] | None:
    """(parent pid, state, start time) of a process, from /proc; None when it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return int(fields[1]), fields[0], int(fields[19])


def _children(pid: int) -> dict[int, int]:
    """The live children of ``pid``: pid -> start time."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat and stat[0] == pid and stat[1] != "Z":
                found[int(entry.name)] = stat[2]
    return found


def _alive(pid: int, started: int) -> bool:
    stat = _stat(pid)
    return stat is not None and stat[1] != "Z" and stat[2] == started


def _starts(run_dir: Path) -> int:
    """How many times a worker started the run (its log's start lines)."""
    log = run_dir / "log.txt"
    return log.read_text().count(" started (pid ") if log.is_file() else 0


def _pool_running(args: list[str], ready, stderr: Path) -> tuple[subprocess.Popen, dict[int, int]]:
    """The matrix command with ``args`` and ``--workers 2``, its runs sleeping, once
    ``ready()``; and its children then (pid -> start time). Its stderr goes to a file:
    a pipe would stay open as long as any orphaned worker lives."""
    command = [sys.executable, "-c", MATRIX_COMMAND, str(Path(__file__).parent), *args,
               "--workers", "2"]  # fmt: skip
    env = {**os.environ, "SLOW_RUN_SECONDS": "120", "OMP_WAIT_POLICY": "PASSIVE"}
    with stderr.open("w") as err:
        proc = subprocess.Popen(command, env=env, stderr=err, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while not ready():
            assert proc.poll() is None, stderr.read_text()
            assert time.monotonic() < deadline, "the runs did not start"
            time.sleep(0.05)
        children = _children(proc.pid)
        assert len(children) >= 2  # the two workers (and multiprocessing's resource tracker)
    except BaseException:
        _end(proc)
        raise
    return proc, children


def _end(proc: subprocess.Popen, children: dict[int, int] | None = None) -> None:
    """Kill the command if it still runs, and whatever of its children outlived it."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for pid, started in (children or {}).items():
        if _alive(pid, started):
            os.kill(pid, signal.SIGKILL)


def _left_running(children: dict[int, int], seconds: float = 5.0) -> list[int]:
    """The processes of ``children`` still running after up to ``seconds``."""
    deadline = time.monotonic() + seconds
    while any(_alive(p, t) for p, t in children.items()) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p, t in children.items() if _alive(p, t)]


NEEDS_PROC = pytest.mark.skipif(
    not Path("/proc/self/stat").is_file(), reason="reads processes from /proc"
)


@pytest.mark.slow
@NEEDS_PROC
def test_sigterm_stops_the_pool_workers_keeps_finished_runs_and_resumes(
    tmp_path, monkeypatch, capsys
):
    path = tmp_path / "m.yaml"
    out = tmp_path / "out"
    path.write_text(yaml.safe_dump({"base": TINY_BASE, "axes": {"seed": [0, 1, 2]}}))
    args = ["matrix", str(path), "--out", str(out), "-q"]
    # Ctrl-C in the second run: seed 0 is complete, seed 1 cut short, seed 2 never started.
    monkeypatch.setitem(run_matrix.__kwdefaults__, "run_fn", first_only)
    assert main([*args, "--workers", "1"]) == 130
    assert capsys.readouterr().err.splitlines() == [
        f"novelmap: interrupted; the complete runs in {out} are kept, "
        "run the same command with --resume to continue the others"
    ]
    dirs = [next(out.glob(f"seed={seed}__*")) for seed in range(2)]
    assert not any(out.glob("seed=2__*"))
    finished = (dirs[0] / COMPLETE).stat().st_mtime_ns

    # Resumed in a pool of two, where both runs left start (and sleep); then SIGTERM.
    stderr = tmp_path / "stderr.txt"
    proc, children = _pool_running(
        [*args, "--resume"],
        lambda: _starts(dirs[1]) == 2 and sum(map(_starts, out.glob("seed=2__*"))) == 1,
        stderr,
    )
    try:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=20)
        # The workers went with the matrix, instead of sleeping out their runs as orphans.
        assert _left_running(children) == []
    finally:
        _end(proc, children)
    assert code == 130, stderr.read_text()
    assert stderr.read_text().splitlines() == [
        f"novelmap: terminated (SIGTERM); the complete runs in {out} are kept, "
        "run the same command with --resume to continue the others"
    ]
    dirs.append(next(out.glob("seed=2__*")))
    # The finished run is intact; the two cut short are resumable, not failed.
    assert [run_status(d) for d in dirs] == ["complete", "partial", "partial"]
    assert not any((d / FAILED).exists() for d in dirs)
    listing = json.loads((out / "matrix.json").read_text())
    assert [r["status"] for r in listing["runs"]] == ["complete", "partial", "partial"]

    monkeypatch.setitem(run_matrix.__kwdefaults__, "run_fn", slow_run)
    monkeypatch.delenv("SLOW_RUN_SECONDS", raising=False)
    assert main([*args, "--resume", "--workers", "1"]) == 0
    assert [run_status(d) for d in dirs] == ["complete"] * 3
    assert calls(dirs[0]) == 1  # the finished run was not run again
    assert (dirs[0] / COMPLETE).stat().st_mtime_ns == finished


@pytest.mark.slow
@NEEDS_PROC
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_pool_workers_die_with_a_matrix_that_is_killed(tmp_path):
    # SIGKILL cannot be handled: the kernel ends the workers (their parent-death signal).
    path = tmp_path / "m.yaml"
    out = tmp_path / "out"
    path.write_text(yaml.safe_dump({"base": TINY_BASE, "axes": {"seed": [1, 2]}}))
    proc, children = _pool_running(
        ["matrix", str(path), "--out", str(out), "-q"],
        lambda: sum(map(_starts, out.glob("seed=*"))) == 2,
        tmp_path / "stderr.txt",
    )
    try:
        proc.kill()
        assert proc.wait(timeout=20) == -signal.SIGKILL
        assert _left_running(children) == []
    finally:
        _end(proc, children)
    assert [run_status(d) for d in sorted(out.glob("seed=*"))] == ["partial", "partial"]
