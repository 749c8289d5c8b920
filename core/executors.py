"""Where a matrix's runs execute: in this process, in a local process pool, or on Ray.

A run travels as plain data (:class:`RunTask`: its name, resolved config dict
and run directory), so it pickles to any worker. :func:`execute_run` is what
the worker does with it: it limits torch's threads, sends everything the run
prints (stdout, stderr, warnings, logging, one line per finished mission) to
``RUN_DIR/log.txt``, calls the run function and records a run that raises as
failed, with its traceback in ``RUN_DIR/FAILED``. An interrupt (Ctrl-C, a
kill) is not a failure: the run directory is left as it is and resuming the
matrix continues it.

Threads: each run gets ``max(1, cores // workers)`` torch threads, where
``workers`` is the number of runs executing at once, so parallel runs do not
oversubscribe the cores; a config that sets ``threads`` keeps its own.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import re
import signal
import sys
import time
import traceback
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any, TextIO

import novelmap
from novelmap.errors import UserError
from novelmap.results import write_text

FAILED = "FAILED"
LOG = "log.txt"
EXECUTORS = ("local", "ray")

RunFunction = Callable[[dict[str, Any], str], Any]
"""Runs one pipeline: takes the resolved config dict and the run directory."""

_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")
# Thread pools of the numeric libraries, read when they are first imported.
_THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass(frozen=True)
class RunTask:
    """One run as plain, picklable data."""

    name: str
    config: dict[str, Any]
    run_dir: str
    #: torch threads for the run; ``None`` leaves them as they are.
    threads: int | None = None


@dataclass(frozen=True)
class RunOutcome:
    name: str
    status: str  # "complete" or "failed"
    seconds: float
    error: str | None = None  # the exception's one-line summary


# -- the run function -------------------------------------------------------------------


class _MissionLog:
    """A hook implementation that prints one line per finished mission (into the run's log)."""

    @novelmap.hookimpl
    def novelmap_mission_finished(self, record: dict) -> None:
        secs = record.get("seconds") or {}
        timing = ", ".join(f"{k} {v:.1f} s" for k, v in secs.items() if isinstance(v, int | float))
        miou = record.get("miou")
        miou_text = f"{miou:.3f}" if isinstance(miou, int | float) else "n/a"
        print(
            f"{_now()} mission {record['mission']} ({record.get('planner')}): "
            f"{record.get('labelled_images')} labelled images, mIoU {miou_text}"
            + (f" [{timing}]" if timing else ""),
            flush=True,
        )


def pipeline_run(config: dict[str, Any], run_dir: str) -> None:
    """The default run function: ``run_pipeline`` into ``run_dir`` (resuming what is there)."""
    from novelmap.pipeline import run_pipeline
    from novelmap.registry import get_registry

    registry = get_registry()
    logger = _MissionLog()
    registry.pm.register(logger)
    try:
        run_pipeline(config, out=run_dir, registry=registry)
    finally:
        registry.pm.unregister(logger)


# -- in the worker -------------------------------------------------------------------------


def _now() -> str:
    return datetime.now().strftime("%Y-%m-%d %H:%M:%S")


@contextlib.contextmanager
def limited_threads(threads: int) -> Iterator[None]:
    """Give torch, and the OpenMP/BLAS pools of anything loaded meanwhile, ``threads`` threads.

    torch is set explicitly: it caps ``OMP_NUM_THREADS`` at the core count it
    detects, so the environment variable alone is not enough. Everything is
    restored afterwards, which matters for runs in the driver's own process.
    """
    import torch

    saved_env = {name: os.environ.get(name) for name in _THREAD_ENV}
    saved_threads = torch.get_num_threads()
    os.environ.update(dict.fromkeys(_THREAD_ENV, str(threads)))
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(saved_threads)
        for name, value in saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextlib.contextmanager
def capture_output(log: TextIO, file_descriptors: bool) -> Iterator[None]:
    """Send stdout, stderr, warnings and ``logging`` to ``log`` for the duration.

    With ``file_descriptors`` the process's descriptors 1 and 2 are redirected
    too, which also catches what C extensions print; only safe in a worker
    that runs one thing at a time (never in the driver, whose progress bar
    writes to the real stderr).
    """
    handler = logging.StreamHandler(log)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    saved: list[tuple[int, int]] = []
    if file_descriptors:
        sys.stdout.flush()
        sys.stderr.flush()
        for fd in (1, 2):
            saved.append((fd, os.dup(fd)))
            os.dup2(log.fileno(), fd)
    root.addHandler(handler)
    try:
        with (
            contextlib.redirect_stdout(log),
            contextlib.redirect_stderr(log),
            warnings.catch_warnings(),
        ):
            # Show each warning once per place, even if an earlier run in this
            # worker already showed it: every run's log should be complete.
            warnings.resetwarnings()
            warnings.simplefilter("default")
            # Whoever handled warnings before (a test runner, say) is bypassed too.
            warnings.showwarning = _warnings_to(log)
            yield
    finally:
        root.removeHandler(handler)
        log.flush()
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


def _warnings_to(log: TextIO):
    def show(message, category, filename, lineno, file=None, line=None) -> None:
        log.write(warnings.formatwarning(message, category, filename, lineno, line))

    return show


def execute_run(
    task: RunTask, run_fn: RunFunction = pipeline_run, isolated: bool = False
) -> RunOutcome:
    """Run one task: limit threads, capture its output, record a failure.

    ``isolated`` says the call owns its process (a pool or Ray worker), which
    allows redirecting file descriptors. Only ``Exception`` counts as a
    failure; ``KeyboardInterrupt`` and ``SystemExit`` propagate and leave the
    run directory to be resumed.
    """
    run_dir = Path(task.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / FAILED).unlink(missing_ok=True)  # a failed run is being redone
    threads = task.config.get("threads") or task.threads
    t0 = time.perf_counter()
    with open(run_dir / LOG, "a", encoding="utf-8", buffering=1) as log:
        log.write(
            f"{_now()} novelmap {novelmap.__version__}: run {task.name} started "
            f"(pid {os.getpid()}, {threads or 'default'} torch threads)\n"
        )
        try:
            with (
                capture_output(log, file_descriptors=isolated),
                limited_threads(threads) if threads else contextlib.nullcontext(),
            ):
                run_fn(task.config, str(run_dir))
        except Exception as exc:
            seconds = time.perf_counter() - t0
            trace = traceback.format_exc()
            error = _one_line(exc)
            log.write(f"{_now()} run failed after {seconds:.1f} s: {error}\n{trace}")
            record_failure(run_dir, trace)
            return RunOutcome(task.name, "failed", seconds, error)
        seconds = time.perf_counter() - t0
        log.write(f"{_now()} run finished in {seconds:.1f} s\n")
    return RunOutcome(task.name, "complete", seconds)


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """``Type: message`` on one line, without terminal colours, cut at ``limit`` characters."""
    text = _ANSI_RE.sub(
        "", " / ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    )
    line = f"{type(exc).__name__}: {text or '(no message)'}"
    return line if len(line) <= limit else line[: limit - 3] + "..."


def record_failure(run_dir: Path, text: str) -> None:
    """Write ``FAILED`` atomically and mark ``run.json`` (if the run got that far)."""
    write_text(run_dir / FAILED, text if text.endswith("\n") else text + "\n")
    if (run_dir / "run.json").is_file():
        from novelmap.results import RunStore

        with contextlib.suppress(Exception):  # a broken run.json must not hide the failure
            RunStore(run_dir).finish(status="failed")


# -- executors --------------------------------------------------------------------------------


def available_cores() -> int:
    """CPU cores this process may use (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def threads_per_run(cores: int, workers: int) -> int:
    return max(1, cores // max(1, workers))


class Executor(ABC):
    """Runs tasks and yields each one's outcome as soon as it is known."""

    name: str = ""

    @abstractmethod
    def run(
        self, tasks: Sequence[RunTask], run_fn: RunFunction = pipeline_run
    ) -> Iterator[RunOutcome]:
        """Yield one ``RunOutcome`` per task, in the order they finish."""


class LocalExecutor(Executor):
    """``workers`` runs at once on this machine; one worker runs them in this process.

    Workers are ``spawn``ed processes: forking a process that has started
    torch's thread pools can deadlock, and spawn behaves the same on every OS.
    """

    name = "local"

    def __init__(self, workers: int | None = None, cores: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise UserError(f"--workers: expected an integer >= 1, got {workers}")
        self.workers = workers
        self.cores = cores

    def run(
        self, tasks: Sequence[RunTask], run_fn: RunFunction = pipeline_run
    ) -> Iterator[RunOutcome]:
        if not tasks:
            return
        cores = self.cores or available_cores()
        workers = min(self.workers or cores, len(tasks))
        threads = threads_per_run(cores, workers)
        tasks = [replace(t, threads=threads) for t in tasks]
        if workers == 1:
            for task in tasks:
                yield execute_run(task, run_fn, isolated=False)
            return
        yield from self._pool(tasks, run_fn, workers)

    def _pool(
        self, tasks: list[RunTask], run_fn: RunFunction, workers: int
    ) -> Iterator[RunOutcome]:
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_ignore_interrupts,
        )
        futures = {pool.submit(execute_run, task, run_fn, True): task for task in tasks}
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    task = futures[future]
                    try:
                        yield future.result()
                    except (
                        Exception
                    ) as exc:  # the worker died (killed, out of memory) or did not unpickle
                        yield _lost(task, exc)
        except BaseException:
            # Ctrl-C or the consumer stopped: end the workers now. Every file a
            # run writes is atomic, so killing one mid-mission loses nothing
            # that was finished; resuming continues it.
            _terminate(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _ignore_interrupts() -> None:
    """Pool workers leave Ctrl-C to the driver, which then terminates them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _terminate(pool: ProcessPoolExecutor) -> None:
    # ProcessPoolExecutor has no public way to stop running workers before
    # Python 3.14 (terminate_workers); its process table is stable since 3.2.
    for process in list(getattr(pool, "_processes", {}).values()):
        with contextlib.suppress(Exception):
            process.terminate()


def _lost(task: RunTask, exc: BaseException) -> RunOutcome:
    """A run whose worker gave no result: record it as failed so that the matrix says so."""
    error = f"worker lost: {_one_line(exc)}"
    text = (
        f"{error}\nThe worker process running this task (or another task of the same "
        "pool) stopped without a result, e.g. killed or out of memory. Resume the "
        "matrix to redo the run.\n"
    )
    record_failure(Path(task.run_dir), text)
    return RunOutcome(task.name, "failed", 0.0, error)


class RayExecutor(Executor):
    """Each run is a Ray task with ``num_cpus`` = its torch threads.

    Without ``address`` a local Ray instance is started with this machine's
    cores and shut down afterwards; with one, the runs go to that cluster,
    whose nodes must see the matrix directory at the same path (a shared file
    system) and have novelmap installed.
    """

    name = "ray"

    def __init__(
        self, workers: int | None = None, address: str | None = None, cores: int | None = None
    ) -> None:
        if workers is not None and workers < 1:
            raise UserError(f"--workers: expected an integer >= 1, got {workers}")
        self.workers = workers
        self.address = address
        self.cores = cores

    def run(
        self, tasks: Sequence[RunTask], run_fn: RunFunction = pipeline_run
    ) -> Iterator[RunOutcome]:
        if not tasks:
            return
        ray = import_ray()
        started = False
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING)
            else:
                ray.init(
                    num_cpus=self.cores or available_cores(),
                    include_dashboard=False,
                    log_to_driver=False,
                    logging_level=logging.WARNING,
                )
            started = True
        refs: dict[Any, RunTask] = {}
        try:
            cores = int(ray.cluster_resources().get("CPU", 1))
            workers = min(self.workers or cores, len(tasks))
            threads = threads_per_run(cores, workers)
            remote = ray.remote(execute_run)
            for task in tasks:
                task = replace(task, threads=threads)
                cpus = task.config.get("threads") or threads
                ref = remote.options(num_cpus=cpus, max_retries=0).remote(task, run_fn, True)
                refs[ref] = task
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    try:
                        yield ray.get(ref)
                    except Exception as exc:  # the worker crashed or the task could not start
                        yield _lost(refs[ref], exc)
        except BaseException:
            for ref in refs:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()


def import_ray():
    try:
        import ray
    except ImportError:
        raise UserError("the ray executor needs ray: pip install 'novelmap[ray]'") from None
    return ray


def make_executor(
    name: str, workers: int | None = None, ray_address: str | None = None
) -> Executor:
    """An executor by its command-line name."""
    if name == "local":
        if ray_address:
            raise UserError("--ray-address: only used with --executor ray")
        return LocalExecutor(workers)
    if name == "ray":
        import_ray()
        return RayExecutor(workers, ray_address)
    raise UserError(f"--executor: expected one of {', '.join(EXECUTORS)}, got {name!r}")
