"""Ablation matrices: one base pipeline crossed with axes of values, one run per combination.

A matrix YAML::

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
    output: runs/planners             # matrix directory, relative to the working directory
                                      # like a pipeline's output.dir (default runs/<file stem>)

Expansion, in this order (the semantics of GitHub Actions' ``strategy.matrix``):

1. **Axes** give the cartesian product of their values; the first axis varies
   slowest.
2. **Exclude** removes every combination that matches an entry. An entry
   matches when, for every key it names, the combination's value equals the
   entry's value or, where the entry gives a list that is not itself a value
   of the axis, is one of the list's elements. Exclude keys must be axes and
   their values values of those axes, so a typo is an error, not a no-op.
3. **Include** entries are applied one after another to the combinations
   left from step 2. An entry is merged into every such combination whose axis
   values it does not contradict (each of its keys that is an axis has the
   same value there); its other keys are added, and a later include may
   overwrite what an earlier one added, never an axis value. An entry merged
   into no combination becomes a combination of its own, which later includes
   do not extend.

Every combination is a run: base, then ``set``, then the combination's
assignment (so an include key that ``set`` also gives wins where the entry is
merged), validated with :func:`novelmap.config.load_config` before anything
runs. A run's directory is named by its assignment (keys sorted, so
it does not depend on the order axes are written in) and the short hash of its
resolved config (:meth:`PipelineConfig.config_hash`), e.g.
``novelty.name=knn__planner.name=ipp__seed=0__3fa2c1d9e0``.

Running a matrix (:func:`run_matrix`) writes ``matrix.json`` (every run's
name, assignment, hash and status) and one run directory per run. A run is
complete only once ``run_pipeline`` wrote its ``COMPLETE`` marker, last and
atomically; with ``resume`` complete runs are skipped and every other run is
redone (an interrupted one continues after its last finished mission). A run
that raises is recorded as failed (``FAILED`` holds its traceback) and the
matrix goes on.
"""

from __future__ import annotations

import copy
import difflib
import itertools
import json
import re
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from novelmap.config import load_config, read_yaml
from novelmap.errors import UserError
from novelmap.experiments.executors import Executor, RunFunction, RunOutcome, RunTask, pipeline_run
from novelmap.preflight import preflight
from novelmap.registry import Registry, get_registry
from novelmap.results import COMPLETE, FAILED, RUN_JSON, RunStore, write_json

MATRIX_KEYS = ("description", "base", "set", "axes", "exclude", "include", "output")
MATRIX_JSON = "matrix.json"
#: Run statuses as ``matrix.json`` and ``run_status`` report them.
STATUSES = ("pending", "partial", "failed", "complete")

_PATH_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
# Characters kept in directory names: portable on every common file system.
_UNSAFE_RE = re.compile(r"[^A-Za-z0-9._+=-]+")
_VALUE_CHARS = 40
_NAME_CHARS = 200


# -- the matrix file ----------------------------------------------------------------


@dataclass(frozen=True)
class Matrix:
    """A parsed, structurally valid matrix file (see the module docstring)."""

    base: dict[str, Any]
    axes: dict[str, list[Any]]
    common: dict[str, Any] = field(default_factory=dict)
    exclude: list[dict[str, Any]] = field(default_factory=list)
    include: list[dict[str, Any]] = field(default_factory=list)
    output: Path = Path("runs/matrix")
    description: str = ""
    source: Path | None = None


@dataclass(frozen=True)
class RunSpec:
    """One run of a matrix: its assignment, resolved config and directory."""

    name: str
    assignment: dict[str, Any]
    config: dict[str, Any]
    config_hash: str
    run_dir: Path

    def task(self) -> RunTask:
        # Absolute: a worker (a Ray one especially) need not share our working directory.
        return RunTask(name=self.name, config=self.config, run_dir=str(self.run_dir.absolute()))


def load_matrix(path: str | Path, output: str | Path | None = None) -> Matrix:
    """Read and check a matrix YAML; ``output`` overrides its ``output`` key."""
    path = Path(path)
    data = read_yaml(path)
    return parse_matrix(data, source=path, output=output)


def parse_matrix(
    data: dict[str, Any], *, source: Path | None = None, output: str | Path | None = None
) -> Matrix:
    """Check a matrix mapping; every problem is one line of the raised ``UserError``."""
    errors: list[str] = []
    for key in data:
        if key not in MATRIX_KEYS:
            hint = difflib.get_close_matches(str(key), MATRIX_KEYS, n=1)
            tail = f"; did you mean {hint[0]!r}?" if hint else f" (known: {', '.join(MATRIX_KEYS)})"
            errors.append(f"{key}: unknown matrix key{tail}")

    base = _parse_base(data.get("base"), source, errors)
    axes = _parse_axes(data.get("axes"), errors)
    common = _parse_assignment(data.get("set"), "set", errors)
    for key in common:
        if key in axes:
            errors.append(f"set.{key}: also an axis; give it in one place")
    exclude = _parse_entries(data.get("exclude"), "exclude", errors)
    include = _parse_entries(data.get("include"), "include", errors)
    _check_exclude(exclude, axes, errors)

    description = data.get("description") or ""
    if not isinstance(description, str):
        errors.append(f"description: expected a string, got {description!r}")
    if output is None:
        output = data.get("output")
        if output is not None and not isinstance(output, str):
            errors.append(f"output: expected a directory path, got {output!r}")
            output = None
    if output is None:
        output = Path("runs") / (source.stem if source is not None else "matrix")
    if errors:
        raise UserError(*(f"{source}: {e}" if source else e for e in errors))
    return Matrix(
        base=base,
        axes=axes,
        common=common,
        exclude=exclude,
        include=include,
        output=Path(output),
        description=description,
        source=source,
    )


def _parse_base(value: Any, source: Path | None, errors: list[str]) -> dict[str, Any]:
    if value is None:
        return {}
    if isinstance(value, dict):
        return copy.deepcopy(value)
    if isinstance(value, str):
        path = Path(value)
        if not path.is_absolute() and source is not None:
            path = source.parent / path
        try:
            return read_yaml(path)
        except UserError as exc:
            errors.extend(f"base: {line}" for line in exc.lines)
            return {}
    errors.append(f"base: expected a pipeline YAML path or a mapping, got {value!r}")
    return {}


def _check_path(key: Any, where: str, errors: list[str]) -> bool:
    if not isinstance(key, str) or not _PATH_RE.match(key):
        errors.append(f"{where}.{key}: expected a dotted config path such as planner.name")
        return False
    if key == "output" or key.startswith("output.dir"):
        errors.append(f"{where}.{key}: the matrix sets each run's output directory itself")
        return False
    return True


def _parse_axes(value: Any, errors: list[str]) -> dict[str, list[Any]]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        errors.append(f"axes: expected a mapping of config paths to lists of values, got {value!r}")
        return {}
    axes: dict[str, list[Any]] = {}
    for key, values in value.items():
        if not _check_path(key, "axes", errors):
            continue
        if not isinstance(values, list):
            errors.append(f"axes.{key}: expected a list of values, got {values!r}")
            continue
        if not values:
            errors.append(f"axes.{key}: expected at least one value, got []")
            continue
        seen = Counter(canonical(v) for v in values)
        twice = [v for v in values if seen[canonical(v)] > 1]
        if twice:
            errors.append(f"axes.{key}: value {twice[0]!r} appears more than once")
            continue
        axes[key] = list(values)
    return axes


def _parse_assignment(value: Any, where: str, errors: list[str]) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        errors.append(f"{where}: expected a mapping of config paths to values, got {value!r}")
        return {}
    return {k: v for k, v in value.items() if _check_path(k, where, errors)}


def _parse_entries(value: Any, where: str, errors: list[str]) -> list[dict[str, Any]]:
    if value is None:
        return []
    if not isinstance(value, list):
        errors.append(f"{where}: expected a list of partial assignments, got {value!r}")
        return []
    entries = []
    for i, entry in enumerate(value):
        if not isinstance(entry, dict) or not entry:
            errors.append(
                f"{where}[{i}]: expected a non-empty mapping of config paths to values, got {entry!r}"
            )
            continue
        local: list[str] = []
        parsed = _parse_assignment(entry, f"{where}[{i}]", local)
        errors.extend(local)
        if not local:
            entries.append(parsed)
    return entries


def _check_exclude(
    exclude: list[dict[str, Any]], axes: dict[str, list[Any]], errors: list[str]
) -> None:
    for i, entry in enumerate(exclude):
        for key, value in entry.items():
            if key not in axes:
                hint = difflib.get_close_matches(key, list(axes), n=1)
                tail = (
                    f"; did you mean {hint[0]!r}?"
                    if hint
                    else f" (axes: {', '.join(axes) or 'none'})"
                )
                errors.append(f"exclude[{i}].{key}: not an axis{tail}")
                continue
            known = {canonical(v) for v in axes[key]}
            wanted = [value] if canonical(value) in known or not isinstance(value, list) else value
            for v in wanted:
                if canonical(v) not in known:
                    names = [str(a) for a in axes[key]]
                    hint = difflib.get_close_matches(str(v), names, n=1)
                    tail = (
                        f"; did you mean {hint[0]!r}?" if hint else f" (values: {', '.join(names)})"
                    )
                    errors.append(f"exclude[{i}].{key}: {v!r} is not a value of this axis{tail}")


# -- expansion ------------------------------------------------------------------------


def canonical(value: Any) -> str:
    """A value as canonical JSON: equality that tells ``1``, ``1.0`` and ``true`` apart."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _excluded(
    assignment: dict[str, Any], entry: dict[str, Any], axes: dict[str, list[Any]]
) -> bool:
    for key, wanted in entry.items():
        have = canonical(assignment[key])
        if canonical(wanted) == have:
            continue
        is_axis_value = canonical(wanted) in {canonical(v) for v in axes[key]}
        if (
            isinstance(wanted, list)
            and not is_axis_value
            and have in {canonical(w) for w in wanted}
        ):
            continue
        return False
    return True


def expand(matrix: Matrix) -> list[dict[str, Any]]:
    """The matrix's assignments (dotted path -> value), in expansion order."""
    keys = list(matrix.axes)
    combos = [
        dict(zip(keys, values, strict=True)) for values in itertools.product(*matrix.axes.values())
    ]
    combos = [c for c in combos if not any(_excluded(c, e, matrix.axes) for e in matrix.exclude)]
    added: list[dict[str, Any]] = []
    for entry in matrix.include:
        merged = False
        for combo in combos:
            # Only the axis values of a combination are fixed; keys an earlier
            # include added may be overwritten.
            if all(
                k not in matrix.axes or canonical(combo[k]) == canonical(v)
                for k, v in entry.items()
            ):
                combo.update(copy.deepcopy(entry))
                merged = True
        if not merged:
            added.append(copy.deepcopy(entry))
    combos.extend(added)
    return combos


def run_name(assignment: dict[str, Any], config_hash: str) -> str:
    """Directory name of a run: ``key=value`` pairs (keys sorted) and the config hash.

    Values are written as text (strings as they are, everything else as
    compact JSON) and reduced to characters that are safe on every common file
    system; ``__`` only ever separates pairs. Long values and long names are
    cut, which is harmless because the hash alone already identifies the run.
    """
    parts = []
    for key in sorted(assignment):
        value = assignment[key]
        text = value if isinstance(value, str) else canonical(value)
        slug = _UNSAFE_RE.sub("-", text).strip("-")
        slug = re.sub("_{2,}", "_", slug)[:_VALUE_CHARS] or "-"
        parts.append(f"{key}={slug}")
    head = "__".join(parts)[: _NAME_CHARS - len(config_hash) - 2].rstrip("_")
    return f"{head}__{config_hash}" if head else config_hash


def _label(assignment: dict[str, Any]) -> str:
    """The name part of a run before its config (and so its hash) is known."""
    return run_name(assignment, "").removesuffix("__") or "the base config"


def _assign(data: dict[str, Any], key: str, value: Any) -> None:
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            where = ".".join(parts[: i + 1])
            raise UserError(f"{key}: {where} is {child!r}, not a section")
        node = child
    node[parts[-1]] = copy.deepcopy(value)


def resolve_runs(matrix: Matrix, registry: Registry | None = None) -> list[RunSpec]:
    """Every run of the matrix with its config validated; all problems in one ``UserError``.

    A problem shared by many runs (a typo in ``base``) is reported once, with
    the number of runs it affects.
    """
    runs: list[RunSpec] = []
    problems: dict[str, list[str]] = {}
    for assignment in expand(matrix):
        data = copy.deepcopy(matrix.base)
        try:
            for key, value in {**matrix.common, **assignment}.items():
                _assign(data, key, value)
            config = load_config(data, registry=registry)
            # What a run would reject after minutes of training is found now, for every run.
            preflight(config, registry or get_registry())
        except UserError as exc:
            label = _label(assignment)
            for line in exc.lines:
                problems.setdefault(line, []).append(label)
            continue
        digest = config.config_hash()
        name = run_name(assignment, digest)
        config.output.dir = str(matrix.output / name)
        runs.append(RunSpec(name, assignment, config.to_dict(), digest, matrix.output / name))
    if problems:
        lines = []
        for line, labels in problems.items():
            where = labels[0] if len(labels) == 1 else f"{len(labels)} runs, e.g. {labels[0]}"
            lines.append(f"{line} (run {where})" if len(labels) == 1 else f"{line} ({where})")
        raise UserError(*lines)
    seen: dict[str, str] = {}
    for run in runs:
        if run.config_hash in seen:
            raise UserError(
                f"runs {seen[run.config_hash]} and {run.name} resolve to the same config; "
                "remove the duplicate from axes or include"
            )
        seen[run.config_hash] = run.name
    return runs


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


# -- running -------------------------------------------------------------------------------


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

    ``matrix.json`` is rewritten after every finished run and, whatever
    happens (even Ctrl-C), once more at the end with each run's status as
    found on disk.
    """
    check_output(matrix, resume)
    matrix.output.mkdir(parents=True, exist_ok=True)
    statuses = {r.name: run_status(r.run_dir) for r in runs}
    skipped = [r.name for r in runs if statuses[r.name] == "complete"]
    todo = [r for r in runs if statuses[r.name] != "complete"]
    stale = _stale_runs(matrix.output, {r.name for r in runs})
    if echo and stale:
        echo(
            f"note: {len(stale)} run directories in {matrix.output} are not part of this matrix; left as they are"
        )
    write_matrix_json(matrix, runs, statuses)
    errors: dict[str, str] = {}
    failed_now: set[str] = set()
    bar = _bar(len(runs), len(skipped), progress)
    t0 = time.monotonic()
    try:
        for outcome in executor.run([r.task() for r in todo], run_fn):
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
        _echo_outcome(echo, statuses, skipped, errors, matrix, time.monotonic() - t0)
    return MatrixOutcome(statuses, skipped, errors)


def _stale_runs(directory: Path, names: set[str]) -> list[str]:
    return sorted(
        d.name for d in directory.iterdir() if d.is_dir() and d.name not in names and is_run_dir(d)
    )


def _bar(total: int, done: int, enabled: bool):
    if not enabled:
        return None
    import sys

    from tqdm import tqdm

    return tqdm(
        total=total, initial=done, desc="runs", unit="run", file=sys.stderr, dynamic_ncols=True
    )


def _echo_outcome(
    echo: Callable[[str], None],
    statuses: dict[str, str],
    skipped: list[str],
    errors: dict[str, str],
    matrix: Matrix,
    seconds: float,
) -> None:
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


__all__ = [
    "MATRIX_JSON",
    "Matrix",
    "MatrixOutcome",
    "RunOutcome",
    "RunSpec",
    "check_output",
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
]
