"""Ablation matrices: one base pipeline crossed with axes of values, one run per combination.

``docs/matrix.md`` is the reference of the matrix YAML (every key, how axes,
``exclude`` and ``include`` expand, a worked example). A matrix YAML::

    description: planners compared on the built-in world   # optional, shown in reports
    base: ../pipelines/default.yaml   # a pipeline YAML (relative to this file) or a mapping
    set:                              # overrides common to every run (dotted paths)
      missions.count: 5
    axes:                             # dotted config paths -> lists of values
      planner.name: [big_lawnmower, small_lawnmower, ipp]
      novelty.name: [knn, flow]
      seed: [0, 1, 2]
    exclude:                          # partial assignments to leave out
      - {planner.name: [big_lawnmower, small_lawnmower], novelty.name: flow}
    include:                          # partial assignments to add or extend
      - {planner.name: ipp, planner.params.gradient_gain: 2.0}
    output: runs/planners             # matrix directory (default runs/<file stem>)

The concepts live in one module each, and every public name is importable
from here:

- :mod:`~novelmap.experiments.matrix_spec`: the file's schema
  (:class:`MatrixSpec`, pydantic, validated like a pipeline config) and the
  checked :class:`Matrix` (:func:`load_matrix`, :func:`parse_matrix`);
- :mod:`~novelmap.experiments.matrix_expand`: :func:`expand` (axes' cartesian
  product, then exclude, then include: the semantics of GitHub Actions'
  ``strategy.matrix``), :func:`resolve_runs` (base, then ``set``, then the
  assignment, validated with :func:`novelmap.config.load_config` and the
  pre-flight checks before anything runs) and :func:`run_name` (the assignment,
  keys sorted, and the config hash, e.g.
  ``novelty.name=knn__planner.name=ipp__seed=0__3fa2c1d9e0``);
- :mod:`~novelmap.experiments.matrix_status`: run statuses, ``matrix.json``,
  the ``--resume`` guard and the console lines;
- here, :func:`run_matrix`.

Running a matrix (:func:`run_matrix`) writes ``matrix.json`` (every run's
name, assignment, hash and status) and one run directory per run. A run is
complete only once ``run_pipeline`` wrote its ``COMPLETE`` marker, last and
atomically; with ``resume`` complete runs are skipped and every other run is
redone (an interrupted one continues after its last finished mission). A run
that raises is recorded as failed (``FAILED`` holds its traceback) and the
matrix goes on. Ctrl-C and SIGTERM stop the workers and leave the unfinished
runs to be resumed. A matrix of more than :data:`MAX_RUNS` runs is refused
before it is expanded.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass

from novelmap.experiments.executors import (
    Executor,
    RunFunction,
    RunOutcome,
    Terminated,
    pipeline_run,
    sigterm_interrupts,
)
from novelmap.experiments.matrix_expand import RunSpec, expand, resolve_runs, run_name
from novelmap.experiments.matrix_spec import (
    MAX_RUNS,
    Matrix,
    MatrixSpec,
    canonical,
    load_matrix,
    parse_matrix,
)
from novelmap.experiments.matrix_status import (
    MATRIX_JSON,
    STATUSES,
    check_output,
    check_same_matrix,
    dry_run_lines,
    echo_outcome,
    is_run_dir,
    progress_bar,
    read_matrix_json,
    run_status,
    stale_runs,
    write_matrix_json,
)


@dataclass
class MatrixOutcome:
    """What a matrix run did: every run's final status and the failures' last error line."""

    statuses: dict[str, str]
    skipped: list[str]
    errors: dict[str, str]

    @property
    def failed(self) -> list[str]:
        return [name for name, status in self.statuses.items() if status == "failed"]

    @property
    def ok(self) -> bool:
        return all(s == "complete" for s in self.statuses.values())


def run_matrix(
    matrix: Matrix,
    runs: list[RunSpec],
    executor: Executor,
    *,
    resume: bool = False,
    progress: bool = True,
    run_fn: RunFunction = pipeline_run,
    echo: Callable[[str], None] | None = None,
) -> MatrixOutcome:
    """Run every run that is not complete yet; failures are recorded, never fatal.

    Nothing is written before the matrix directory is known usable and the
    executor has started (:meth:`Executor.session`: a Ray that cannot start
    leaves nothing behind). ``matrix.json`` is rewritten after every finished
    run and, whatever happens, once more at the end with each run's status as
    found on disk. Ctrl-C, and SIGTERM (:func:`sigterm_interrupts`, raising
    :class:`Terminated`, a ``KeyboardInterrupt``), stop the executor's workers
    first, then propagate: finished runs are kept, the others resume.
    """
    with sigterm_interrupts():
        check_output(matrix, resume)
        if resume:
            check_same_matrix(matrix, runs)
        statuses = {r.name: run_status(r.run_dir) for r in runs}
        skipped = [r.name for r in runs if statuses[r.name] == "complete"]
        todo = [r for r in runs if statuses[r.name] != "complete"]
        with executor.session() if todo else contextlib.nullcontext():
            return _run(matrix, runs, executor, statuses, skipped, todo, progress, run_fn, echo)


def _run(
    matrix: Matrix,
    runs: list[RunSpec],
    executor: Executor,
    statuses: dict[str, str],
    skipped: list[str],
    todo: list[RunSpec],
    progress: bool,
    run_fn: RunFunction,
    echo: Callable[[str], None] | None,
) -> MatrixOutcome:
    matrix.output.mkdir(parents=True, exist_ok=True)
    stale = stale_runs(matrix.output, {r.name for r in runs})
    if echo and stale:
        echo(
            f"note: {len(stale)} run directories in {matrix.output} are not part of this matrix; left as they are"
        )
    write_matrix_json(matrix, runs, statuses)
    errors: dict[str, str] = {}
    failed_now: set[str] = set()
    bar = progress_bar(len(runs), len(skipped), progress)
    t0 = time.monotonic()
    outcomes = executor.run([r.task() for r in todo], run_fn)
    try:
        for outcome in outcomes:
            statuses[outcome.name] = outcome.status
            if outcome.status == "failed":
                failed_now.add(outcome.name)
            if outcome.error:
                errors[outcome.name] = outcome.error
            write_matrix_json(matrix, runs, statuses)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{len(errors)} failed" if errors else "", refresh=True)
    finally:
        # The workers are stopped before the statuses are read (an interrupt that came
        # between two outcomes left the executor suspended, its workers running).
        outcomes.close()
        if bar is not None:
            bar.close()
        # As found on disk, except a run that failed without a FAILED file to say so
        # (its directory was refused: not novelmap's, or in use by another process).
        statuses = {
            r.name: "failed"
            if r.name in failed_now and run_status(r.run_dir) != "complete"
            else run_status(r.run_dir)
            for r in runs
        }
        write_matrix_json(matrix, runs, statuses)
    if echo:
        echo_outcome(echo, statuses, skipped, errors, matrix, time.monotonic() - t0)
    return MatrixOutcome(statuses, skipped, errors)


__all__ = [
    "MATRIX_JSON",
    "MAX_RUNS",
    "STATUSES",
    "Matrix",
    "MatrixOutcome",
    "MatrixSpec",
    "RunOutcome",
    "RunSpec",
    "Terminated",
    "canonical",
    "check_output",
    "check_same_matrix",
    "dry_run_lines",
    "expand",
    "is_run_dir",
    "load_matrix",
    "parse_matrix",
    "read_matrix_json",
    "resolve_runs",
    "run_matrix",
    "run_name",
    "run_status",
    "write_matrix_json",
]
