"""Where a matrix's runs execute: in this process, in a local process pool, or on Ray.

A run travels as plain data (:class:`RunTask`: its name, resolved config dict
and run directory), so it pickles to any worker. :func:`execute_run` is what
the worker does with it: it limits torch's threads, sends everything the run
prints (stdout, stderr, warnings, logging, one line per finished mission) to
``RUN_DIR/log.txt``, calls the run function and records a run that raises as
failed, with its traceback in ``RUN_DIR/FAILED``. An interrupt (Ctrl-C, a
kill) is not a failure: the run directory is left as it is and resuming the
matrix continues it.

Ownership: before it writes anything (even the log), :func:`execute_run`
claims the run directory (:meth:`RunStore.claim`: new, empty or already
novelmap's) and checks that no other process holds its lock. A directory that
is refused is a failed run with that one-line reason, and nothing is written
into it.

Concurrency: at most ``workers`` runs execute at once under every executor
(the local pool has that many processes; Ray gets that many tasks in flight,
the next submitted when one finishes, whatever each task's ``num_cpus``).

Threads: each run gets ``max(1, cores // workers)`` torch threads, where
``workers`` is the number of runs executing at once, so parallel runs do not
oversubscribe the cores; a config that sets ``threads`` keeps its own. Worker
processes (pool and Ray) get ``OMP_WAIT_POLICY=PASSIVE`` unless the driver's
environment sets it: OpenMP threads that spin while waiting starve each other
on a busy machine.

Executors are plugins: ``novelmap_register_executors``
(``novelmap.experiments.hookspecs``) registers them by name, the built-in
``local`` and ``ray`` through ``novelmap.experiments.builtin_executors`` like a
third-party package's; :func:`executor_specs` lists them and
:func:`make_executor` builds the one ``--executor`` names. What an executor
plugin needs (:class:`Executor`, :class:`RunTask`, :class:`RunOutcome`,
:data:`RunFunction`, :func:`execute_run`) it imports from ``novelmap.api``,
the plugin API; the rest of this module is internal.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
import traceback
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import novelmap
from novelmap.errors import DamagedRunError, UserError
from novelmap.reporting import registered
from novelmap.rundir.results import FAILED, RunStore, write_text
from novelmap.threads import THREAD_ENV, torch_threads

if TYPE_CHECKING:
    pass

#: Set in every worker process's environment unless the driver's sets it.
WORKER_ENV = {"OMP_WAIT_POLICY": "PASSIVE"}

RunFunction = Callable[[dict[str, Any], str], Any]
"""Runs one pipeline: takes the resolved config dict and the run directory."""

_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")


# Thread pools of the numeric libraries, read when they are first imported.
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
    """A hook implementation that prints one line per finished mission (into the run's log).

    :func:`pipeline_run` registers it on the plugin manager for the run it executes."""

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
    from novelmap.mission.run import run_pipeline
    from novelmap.registry import get_registry

    registry = get_registry()
    with registered(registry.pm, _MissionLog()):
        run_pipeline(config, out=run_dir, registry=registry)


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
    saved_env = {name: os.environ.get(name) for name in THREAD_ENV}
    os.environ.update(dict.fromkeys(THREAD_ENV, str(threads)))
    try:
        with torch_threads(threads):
            yield
    finally:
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


def worker_env() -> dict[str, str]:
    """The variables of :data:`WORKER_ENV` as a worker should see them: the driver's value
    where it has one, the default otherwise."""
    return {name: os.environ.get(name, value) for name, value in WORKER_ENV.items()}


def _prepare_worker() -> None:
    # Before the run imports torch: OpenMP reads its settings when it loads.
    for name, value in WORKER_ENV.items():
        os.environ.setdefault(name, value)


def claim_run_dir(run_dir: Path) -> None:
    """Make ``run_dir`` this run's before anything is written into it.

    A ``UserError`` when it is not novelmap's (files of someone else's in it)
    or another process holds its lock (the same matrix running twice).
    """
    store = RunStore(run_dir)
    store.claim()
    # A probe, not a hold: the run function (run_pipeline) takes the lock itself,
    # and a second flock of this process on another descriptor would be refused.
    with store.locked():
        pass


def execute_run(
    task: RunTask, run_fn: RunFunction = pipeline_run, isolated: bool = False
) -> RunOutcome:
    """Run one task: claim its directory, limit threads, capture its output, record a failure.

    ``isolated`` says the call owns its process (a pool or Ray worker), which
    allows redirecting file descriptors and setting :data:`WORKER_ENV`. Only
    ``Exception`` counts as a failure; ``KeyboardInterrupt`` and
    ``SystemExit`` propagate and leave the run directory to be resumed. A run
    directory that cannot be claimed is a failed run whose directory is left
    exactly as it was (no log, no ``FAILED``).
    """
    if isolated:
        _prepare_worker()
    run_dir = Path(task.run_dir)
    t0 = time.perf_counter()
    try:
        claim_run_dir(run_dir)
    except (UserError, OSError) as exc:  # not ours, in use, or not writable
        return RunOutcome(task.name, "failed", time.perf_counter() - t0, _one_line(exc))
    (run_dir / FAILED).unlink(missing_ok=True)  # a failed run is being redone
    threads = task.config.get("threads") or task.threads
    with RunStore(run_dir).open_log() as log:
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


def record_failure(run_dir: Path, text: str) -> bool:
    """Write ``FAILED`` atomically and mark ``run.json`` failed; whether it was recorded.

    Only into a directory that is novelmap's (or can be claimed) and that no
    other process holds: a run that failed because the directory was in use
    must not mark the run of the process using it. ``run.json`` is only ever
    changed from a status to ``failed``: it is not created, and a damaged one
    is left as it is (``FAILED`` says what happened; resuming names the damage).
    """
    store = RunStore(run_dir)
    try:
        store.claim()
        store.lock()
    except (UserError, OSError):
        return False
    try:
        write_text(run_dir / FAILED, text if text.endswith("\n") else text + "\n")
        try:
            info = store.run_info()
        except DamagedRunError:
            info = None
        if info is not None and info.get("status") != "failed":
            with contextlib.suppress(OSError):  # FAILED is written: that is the record
                store.finish(status="failed")
        return True
    finally:
        store.unlock()


# -- executors --------------------------------------------------------------------------------


def available_cores() -> int:
    """CPU cores this process may use (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def threads_per_run(cores: int, workers: int) -> int:
    return max(1, cores // max(1, workers))


class Executor(ABC):
    """Runs tasks and yields each one's outcome as soon as it is known.

    ``workers`` bounds the runs executing at once (``None``: the executor's
    default, one per core); ``cores`` replaces the detected core count.
    Subclasses implement :meth:`execute`.
    """

    name: str = ""

    def __init__(self, workers: int | None = None, cores: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise UserError(f"--workers: expected an integer >= 1, got {workers}")
        self.workers = workers
        self.cores = cores

    def run(
        self, tasks: Sequence[RunTask], run_fn: RunFunction = pipeline_run
    ) -> Iterator[RunOutcome]:
        """Yield one ``RunOutcome`` per task, in the order they finish (none without tasks)."""
        if tasks:
            yield from self.execute(list(tasks), run_fn)

    @abstractmethod
    def execute(self, tasks: list[RunTask], run_fn: RunFunction) -> Iterator[RunOutcome]:
        """Yield one ``RunOutcome`` per task of ``tasks`` (at least one), in the order
        they finish; :func:`execute_run` is what a worker does with a task."""

    @contextlib.contextmanager
    def session(self) -> Iterator[None]:
        """What the executor needs for a whole matrix (a Ray instance), held for the block.

        :func:`~novelmap.experiments.matrix.run_matrix` enters it before it
        writes anything, so an executor that cannot start (a ``UserError``
        saying why) leaves no ``matrix.json`` behind that a rerun would have to
        ``--resume``. The default has nothing to start; :meth:`run` works
        without it too.
        """
        yield


class LocalExecutor(Executor):
    """``workers`` runs at once on this machine; one worker runs them in this process.

    Workers are ``spawn``ed processes: forking a process that has started
    torch's thread pools can deadlock, and spawn behaves the same on every OS.
    """

    name = "local"

    def execute(self, tasks: list[RunTask], run_fn: RunFunction) -> Iterator[RunOutcome]:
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
            initializer=_init_pool_worker,
            initargs=(os.getpid(),),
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
            # Ctrl-C, SIGTERM or the consumer stopped: end the workers now. Every file a
            # run writes is atomic, so killing one mid-mission loses nothing
            # that was finished; resuming continues it.
            _terminate(pool)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _init_pool_worker(driver: int | None = None) -> None:
    """Pool workers leave Ctrl-C to the driver, which then terminates them (SIGTERM to the
    driver does the same, see :func:`sigterm_interrupts`); they die with the driver
    (:func:`_die_with`) and get :data:`WORKER_ENV` before any run loads torch."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if driver is not None:
        _die_with(driver)
    _prepare_worker()


#: ``prctl`` option: the signal a process gets when its parent dies (``<linux/prctl.h>``).
_PR_SET_PDEATHSIG = 1


def _die_with(driver: int) -> None:
    """On Linux, have the kernel kill this worker when the driver ``driver`` dies.

    However the driver ends (SIGKILL, out of memory) its workers then stop
    rather than finishing every run handed to them as orphans; every file a run
    writes is atomic, so what was finished is kept and resuming continues the
    rest. Elsewhere nothing is done (the driver still terminates them when it
    is interrupted or terminated).
    """
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # no libc to call: the driver's clean-up still applies
        return
    if os.getppid() != driver:  # the driver died before prctl took effect
        os._exit(1)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread inside :func:`sigterm_interrupts`.

    A ``KeyboardInterrupt``, so that a matrix stops on SIGTERM as it does on
    Ctrl-C: the pool's workers are terminated, the run directories are left to
    be resumed (no run is recorded as failed) and ``matrix.json`` is rewritten
    with each run's status as found on disk.
    """


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """Inside the block, SIGTERM raises :class:`Terminated` instead of ending the process.

    The default SIGTERM ends the driver at once and leaves its pool workers
    running as orphans. Only the main thread can handle signals, and a SIGTERM
    handler of the caller's own (or an ignored SIGTERM) is left as it is; in
    those cases nothing changes. The handler acts once: a second SIGTERM during
    the clean-up ends the process at once, as the default does.
    """
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    ):
        yield
        return

    def terminate(signum: int, frame: Any) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        raise Terminated(f"signal {signum} (SIGTERM)")

    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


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
    """Each run is a Ray task with ``num_cpus`` = its torch threads; at most ``workers``
    tasks are in flight (submitted, not finished) at once, so ``--workers`` bounds the
    runs executing at once even where a config's ``threads`` makes tasks smaller.

    Without ``address`` a local Ray instance is started with this machine's
    cores and shut down afterwards; with one, the runs go to that cluster,
    whose nodes must see the matrix directory at the same path (a shared file
    system) and have novelmap installed.
    """

    name = "ray"

    def __init__(
        self, workers: int | None = None, address: str | None = None, cores: int | None = None
    ) -> None:
        super().__init__(workers, cores)
        self.address = address

    @contextlib.contextmanager
    def session(self) -> Iterator[None]:
        """Ray for the whole matrix: started (or joined) here unless it already runs, and
        shut down at the end of the block if it was started here."""
        ray = import_ray()
        if ray.is_initialized():
            yield
            return
        start_ray(ray, self.address, self.cores)
        try:
            yield
        finally:
            ray.shutdown()

    def execute(self, tasks: list[RunTask], run_fn: RunFunction) -> Iterator[RunOutcome]:
        ray = import_ray()
        started = False
        if not ray.is_initialized():
            start_ray(ray, self.address, self.cores)
            started = True
        refs: dict[Any, RunTask] = {}
        pending: list[Any] = []
        try:
            cores = max(1, int(ray.cluster_resources().get("CPU", 1)))
            workers = min(self.workers or cores, len(tasks))
            threads = threads_per_run(cores, workers)
            remote = ray.remote(execute_run)
            runtime_env = {"env_vars": worker_env()}
            queue = [replace(task, threads=threads) for task in tasks]
            queue.reverse()  # submitted from the end: pop() keeps the matrix's order

            def submit() -> None:
                task = queue.pop()
                # num_cpus places the task on a node with room for its threads; the
                # window of `workers` tasks in flight is what bounds concurrency.
                cpus = min(task.config.get("threads") or threads, cores)
                ref = remote.options(num_cpus=cpus, max_retries=0, runtime_env=runtime_env).remote(
                    task, run_fn, True
                )
                refs[ref] = task
                pending.append(ref)

            while queue and len(pending) < workers:
                submit()
            while pending:
                done, rest = ray.wait(pending, num_returns=1)
                pending[:] = rest
                for ref in done:
                    try:
                        outcome = ray.get(ref)
                    except Exception as exc:  # the worker crashed or the task could not start
                        outcome = _lost(refs[ref], exc)
                    if queue:
                        submit()
                    yield outcome
        except BaseException:
            for ref in pending:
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


def start_ray(ray, address: str | None = None, cores: int | None = None) -> None:
    """``ray.init``: join the cluster at ``address``, or start a local instance of ``cores``.

    A start-up that fails is a ``UserError`` of one line, the reason and what
    to do instead: on a busy machine a local instance can time out starting
    (ray raises a bare ``Exception``, a ``TimeoutError`` or a ``RuntimeError``
    then), and an address with no cluster behind it is a ``ConnectionError``
    (a malformed one a ``ValueError``). Whatever the failed start left
    running is shut down first.
    """
    try:
        if address:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(
                num_cpus=cores or available_cores(),
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
    except Exception as exc:  # ray.init raises bare Exceptions too (a node timed out)
        with contextlib.suppress(Exception):
            ray.shutdown()
        if address:
            raise UserError(
                f"--ray-address: could not connect to the Ray cluster at {address}: "
                f"{_one_line(exc)}; check the address, or run with --executor local"
            ) from exc
        raise UserError(
            f"--executor ray: could not start Ray: {_one_line(exc)}; run with "
            "--executor local --workers N for the process pool, or retry once the "
            "machine is less busy"
        ) from exc
