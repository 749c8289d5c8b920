"""A matrix directory on disk and on the console: run statuses, ``matrix.json``,
the ``--resume`` guard, and the lines ``--dry-run`` and a finished matrix print."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from novelmap.errors import UserError
from novelmap.rundir.results import COMPLETE, FAILED, RUN_JSON, RunStore, write_json

if TYPE_CHECKING:
    from novelmap.experiments.matrix_expand import RunSpec
    from novelmap.experiments.matrix_spec import Matrix

MATRIX_JSON = "matrix.json"
#: Run statuses as ``matrix.json`` and ``run_status`` report them.
STATUSES = ("pending", "partial", "failed", "complete")


# -- run directories --------------------------------------------------------------------


def run_status(run_dir: Path) -> str:
    """``complete`` (marker written), ``failed`` (``FAILED`` written), ``partial``
    (started, e.g. interrupted) or ``pending`` (nothing there)."""
    if (run_dir / COMPLETE).is_file():
        return "complete"
    if (run_dir / FAILED).is_file():
        return "failed"
    if run_dir.exists() and any(run_dir.iterdir()):
        return "partial"
    return "pending"


def is_run_dir(directory: Path) -> bool:
    """A run directory: novelmap's marker, or a ``run.json`` (matrices made before the marker)."""
    return RunStore(directory).is_run or (directory / RUN_JSON).is_file()


def _holds_results(directory: Path) -> bool:
    if (directory / MATRIX_JSON).is_file():
        return True
    return directory.is_dir() and any(is_run_dir(d) for d in directory.iterdir())


def check_output(matrix: Matrix, resume: bool) -> None:
    """Refuse a matrix directory that holds results unless resuming: results are never overwritten."""
    out = matrix.output
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not a directory; choose another matrix output")
    if not resume and _holds_results(out):
        raise UserError(
            f"{out}: already holds matrix results; pass --resume to continue them "
            "(complete runs are kept, the others redone) or choose another output"
        )


def check_same_matrix(matrix: Matrix, runs: Iterable[RunSpec]) -> None:
    """Refuse to resume into a directory whose ``matrix.json`` is another matrix's: one
    sharing none of its runs (name and config hash) with this one. A matrix file
    edited to add seeds or arms shares its finished runs and is resumed; a
    ``matrix.json`` that does not read back is rewritten, as ``--resume`` promises."""
    try:
        data = read_matrix_json(matrix.output)
    except UserError:
        return
    old = {(r["name"], r.get("config_hash")) for r in data["runs"]}
    if old and not old & {(r.name, r.config_hash) for r in runs}:
        source = data.get("source") or "another matrix"
        raise UserError(
            f"{matrix.output}: holds the results of {source}, none of whose {len(old)} runs is "
            "a run of this matrix; resume that matrix there, or choose another output"
        )


def stale_runs(directory: Path, names: set[str]) -> list[str]:
    """Run directories in ``directory`` that are not among ``names`` (an earlier matrix's)."""
    return sorted(
        d.name for d in directory.iterdir() if d.is_dir() and d.name not in names and is_run_dir(d)
    )


# -- matrix.json ------------------------------------------------------------------------


def write_matrix_json(matrix: Matrix, runs: Iterable[RunSpec], statuses: dict[str, str]) -> None:
    write_json(
        matrix.output / MATRIX_JSON,
        {
            "description": matrix.description,
            "source": str(matrix.source) if matrix.source else None,
            "axes": matrix.axes,
            "runs": [
                {
                    "name": r.name,
                    "assignment": r.assignment,
                    "config_hash": r.config_hash,
                    "status": statuses[r.name],
                }
                for r in runs
            ],
        },
    )


def read_matrix_json(directory: str | Path) -> dict[str, Any]:
    path = Path(directory) / MATRIX_JSON
    if not path.is_file():
        raise UserError(
            f"{directory}: no {MATRIX_JSON}; expected a matrix directory written by `novelmap matrix`"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise UserError(
            f"{path}: not valid JSON ({str(exc)[:80]}); run the matrix again with --resume "
            "to rewrite it"
        ) from None
    runs = data.get("runs") if isinstance(data, dict) else None
    if not isinstance(runs, list) or not all(
        isinstance(r, dict) and isinstance(r.get("name"), str) for r in runs
    ):
        raise UserError(
            f"{path}: expected a list 'runs' of runs with names; run the matrix again with "
            "--resume to rewrite it"
        )
    return data


# -- the console ------------------------------------------------------------------------


def dry_run_lines(runs: list[RunSpec]) -> list[str]:
    """One line per run: its directory and what running the matrix would do with it."""
    lines = []
    for run in runs:
        status = run_status(run.run_dir)
        action = {"complete": "complete, skipped with --resume", "pending": "would run"}.get(
            status, f"{status}, redone with --resume"
        )
        lines.append(f"{run.run_dir}  [{action}]")
    return lines


def progress_bar(total: int, done: int, enabled: bool):
    """A bar of runs on stderr (plain lines when stderr is no terminal), or ``None``
    when not ``enabled``."""
    if not enabled:
        return None
    from novelmap.progress import progress_bar as bar

    return bar(total, "runs", initial=done, unit="run")


def echo_outcome(
    echo: Callable[[str], None],
    statuses: dict[str, str],
    skipped: list[str],
    errors: dict[str, str],
    matrix: Matrix,
    seconds: float,
) -> None:
    """The closing summary: counts by status, each failure with its error, what to do next."""
    counts = Counter(statuses.values())
    parts = [f"{counts.get(s, 0)} {s}" for s in reversed(STATUSES) if counts.get(s)]
    extra = f" ({len(skipped)} were complete already)" if skipped else ""
    echo(f"{len(statuses)} runs: {', '.join(parts)}{extra}; {seconds:.0f} s")
    for name, status in statuses.items():
        if status == "failed":
            error = errors.get(name) or "see its FAILED file"
            echo(f"  failed: {name}: {error}")
            if (matrix.output / name / FAILED).is_file():
                echo(f"          traceback in {matrix.output / name / FAILED}")
    if counts.get("complete"):
        echo(f"summarize with: novelmap summarize {matrix.output}")


__all__ = [
    "MATRIX_JSON",
    "STATUSES",
    "check_output",
    "check_same_matrix",
    "dry_run_lines",
    "echo_outcome",
    "is_run_dir",
    "progress_bar",
    "read_matrix_json",
    "run_status",
    "stale_runs",
    "write_matrix_json",
]
