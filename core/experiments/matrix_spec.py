"""The matrix file: its schema (:class:`MatrixSpec`) and the checked :class:`Matrix`.

``docs/matrix.md`` documents every key; ``tests/test_matrix_docs.py`` checks
that every field of :class:`MatrixSpec` is on that page. A file is read by
:func:`novelmap.config.read_yaml` (so duplicate keys, alias bombs and size
limits are refused as in a pipeline file) and validated by
:func:`novelmap.config.validate_model`, the pipeline config's machinery, so a
problem is one line ``<file>: <key>: what is wrong``. Checks between sections
(a ``set`` key that is also an axis, ``exclude`` keys and values that are not
axes and their values) follow once every section has the right shape, and
so does the size check: a matrix of more than :data:`MAX_RUNS` runs is refused
from the lengths of its axes and the number of its ``include`` entries
(:func:`run_count_bound`), without expanding it.
"""

from __future__ import annotations

import copy
import difflib
import json
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, NoReturn

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from novelmap.config import read_yaml, validate_model
from novelmap.errors import UserError
from novelmap.yaml_loading import show

_PATH_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")

#: The most runs a matrix may have (``docs/matrix.md``, "How the runs expand"), counted
#: as the product of its axes' lengths plus its ``include`` entries, before expanding.
MAX_RUNS = 10_000
#: Past this a run count is not computed further (it is "more than" this).
_COUNT_CAP = 10**15
#: Axis lengths written out in the refusal, at most.
_SHOWN_AXES = 8


def canonical(value: Any) -> str:
    """A value as canonical JSON: equality that tells ``1``, ``1.0`` and ``true`` apart."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


# -- field types ----------------------------------------------------------------------


def _shape(kind: Any, what: str):
    """Refuse anything but a ``kind`` as ``expected <what>``; null is the key's default
    (an empty list or mapping where ``kind`` is one)."""

    def check(value: Any) -> Any:
        if value is None:
            return kind() if kind in (list, dict) else None
        if not isinstance(value, kind):
            raise ValueError(f"expected {what}, got {show(value)}")
        return value

    return BeforeValidator(check)


def _config_path(key: Any) -> str:
    if not isinstance(key, str) or not _PATH_RE.match(key):
        raise ValueError("expected a dotted config path such as planner.name")
    if key == "output" or key.startswith("output.dir"):
        raise ValueError("the matrix sets each run's output directory itself")
    return key


def _axis_values(values: list[Any]) -> list[Any]:
    if not values:
        raise ValueError("expected at least one value, got []")
    seen = Counter(canonical(v) for v in values)
    twice = [v for v in values if seen[canonical(v)] > 1]
    if twice:
        raise ValueError(f"value {show(twice[0])} appears more than once")
    return values


def _entry(entry: Any) -> Any:
    if not isinstance(entry, dict) or not entry:
        raise ValueError(
            f"expected a non-empty mapping of config paths to values, got {show(entry)}"
        )
    return entry


def _not_blank(value: str | None) -> str | None:
    if value is not None and not value.strip():  # "" would be the working directory
        raise ValueError(f"expected a directory path, got {show(value)}")
    return value


#: A dotted path into the pipeline config (``planner.params.seed``); never ``output.dir``.
ConfigPath = Annotated[str, BeforeValidator(_config_path)]
#: The values of one axis: a non-empty list, no value twice (``1`` and ``1.0`` differ).
AxisValues = Annotated[list[Any], _shape(list, "a list of values"), AfterValidator(_axis_values)]
#: A partial assignment (an ``exclude`` or ``include`` entry): config paths to values.
Entry = Annotated[dict[ConfigPath, Any], BeforeValidator(_entry)]
_ENTRIES = "a list of partial assignments"


class MatrixSpec(BaseModel):
    """A matrix YAML file, key by key (``docs/matrix.md``)."""

    model_config = ConfigDict(extra="forbid")

    description: Annotated[str | None, _shape(str, "a string")] = Field(
        None, description="one line on what the matrix compares; shown in reports"
    )
    base: Annotated[
        str | dict[str, Any] | None,
        _shape(str | dict, "a pipeline YAML path or a mapping"),
    ] = Field(
        None,
        description="the pipeline every run starts from: a pipeline YAML path (relative to "
        "the matrix file) or a pipeline mapping; default: the default pipeline",
    )
    set: Annotated[dict[ConfigPath, Any], _shape(dict, "a mapping of config paths to values")] = (
        Field(
            default_factory=dict,
            description="dotted config paths and the value every run gets, applied after base",
        )
    )
    axes: Annotated[
        dict[ConfigPath, AxisValues],
        _shape(dict, "a mapping of config paths to lists of values"),
    ] = Field(
        default_factory=dict,
        description="dotted config paths and their lists of values; the runs are the "
        "cartesian product, the first axis varying slowest",
    )
    exclude: Annotated[list[Entry], _shape(list, _ENTRIES)] = Field(
        default_factory=list,
        description="partial assignments of axis values; every combination that matches one "
        "is left out (a list value matches any of its items)",
    )
    include: Annotated[list[Entry], _shape(list, _ENTRIES)] = Field(
        default_factory=list,
        description="partial assignments merged into every combination whose axis values "
        "they do not contradict, or added as runs of their own",
    )
    output: Annotated[str | None, _shape(str, "a directory path"), AfterValidator(_not_blank)] = (
        Field(
            None,
            description="the matrix directory, relative to the working directory "
            "(default: runs/<file stem>; --out overrides it)",
        )
    )


def _file_style(line: str) -> str:
    """A config-style error path in the matrix file's spelling: ``exclude[0].seed``, and
    a bad key of a mapping named as itself (pydantic appends ``[key]``)."""
    line = re.sub(r"^(exclude|include)\.(\d+)", r"\1[\2]", line)
    return line.replace(".[key]: ", ": ", 1)


def _in_file_order(lines: list[str], data: Any) -> list[str]:
    """``lines`` sorted by the position of the top-level key each names (pydantic
    reports fields in the model's order and unknown keys last)."""
    keys = [str(k) for k in data] if isinstance(data, dict) else []

    def position(line: str) -> int:
        found = [i for i, k in enumerate(keys) if re.match(re.escape(k) + r"[.\[:]", line)]
        # The longest key that fits: an unknown top-level key may hold dots itself.
        return max(found, key=lambda i: len(keys[i])) if found else len(keys)

    return sorted(lines, key=position)


# -- the checked matrix ------------------------------------------------------------------


@dataclass(frozen=True)
class Matrix:
    """A parsed, structurally valid matrix file: ``base`` read, ``output`` decided."""

    base: dict[str, Any]
    axes: dict[str, list[Any]]
    common: dict[str, Any] = field(default_factory=dict)
    exclude: list[dict[str, Any]] = field(default_factory=list)
    include: list[dict[str, Any]] = field(default_factory=list)
    output: Path = Path("runs/matrix")
    description: str = ""
    source: Path | None = None


def load_matrix(path: str | Path, output: str | Path | None = None) -> Matrix:
    """Read and check a matrix YAML; ``output`` (``--out``) overrides its ``output`` key."""
    path = Path(path)
    return parse_matrix(read_yaml(path), source=path, output=output)


def parse_matrix(
    data: dict[str, Any], *, source: Path | None = None, output: str | Path | None = None
) -> Matrix:
    """Check a matrix mapping; every problem is one line of the raised ``UserError``,
    ``<source>: <key>: what is wrong`` (without ``source``, just ``<key>: ...``)."""
    try:
        spec: MatrixSpec = validate_model(MatrixSpec, data, unknown="matrix key")
    except UserError as exc:
        _refuse(_in_file_order([_file_style(line) for line in exc.lines], data), source)
    errors = _check_against_axes(spec)
    too_many = _size_problem(spec.axes, spec.include)
    if too_many:
        errors.append(too_many)
    base = _read_base(spec.base, source, errors)
    if errors:
        _refuse(errors, source)
    if output is None:
        output = spec.output or Path("runs") / (source.stem if source is not None else "matrix")
    return Matrix(
        base=base,
        axes=spec.axes,
        common=spec.set,
        exclude=spec.exclude,
        include=spec.include,
        output=Path(output),
        description=spec.description or "",
        source=source,
    )


def run_count_bound(
    axes: dict[str, list[Any]], include: list[Any]
) -> tuple[int | None, int | None]:
    """``(combinations, runs)``: the axes' product, and at most how many runs the matrix has.

    The runs are at most the combinations plus one per ``include`` entry (an entry
    merged into no combination is a run of its own; ``exclude`` only removes).
    Computed from the lengths alone, never by expanding; ``None`` is a count past
    ``10**15``, which is not computed further.
    """
    combinations = 1
    for values in axes.values():
        combinations *= len(values)
        if combinations > _COUNT_CAP:
            return None, None
    runs = combinations + len(include)
    return combinations, runs if runs <= _COUNT_CAP else None


def _amount(count: int | None) -> str:
    return f"{count:,}" if count is not None else f"more than {_COUNT_CAP:,}"


def _size_problem(axes: dict[str, list[Any]], include: list[Any]) -> str | None:
    """The refusal of a matrix past :data:`MAX_RUNS` runs, one line (``None`` when it fits)."""
    combinations, runs = run_count_bound(axes, include)
    if runs is not None and runs <= MAX_RUNS:
        return None
    lengths = [str(len(v)) for v in axes.values()]
    noun = "combinations" if include else "runs"
    if not lengths:
        shape = f"no axes, 1 {noun[:-1]}"
    elif len(lengths) <= _SHOWN_AXES:
        shape = f"{' x '.join(lengths)} values = {_amount(combinations)} {noun}"
    else:
        shape = f"{len(lengths)} axes = {_amount(combinations)} {noun}"
    key, count = "axes", shape
    if include:
        if combinations is not None and combinations <= MAX_RUNS:
            key = "include"
        entries = "entry" if len(include) == 1 else "entries"
        count = f"{shape} + {len(include):,} include {entries} = up to {_amount(runs)} runs"
    return (
        f"{key}: {count}, past the limit of {MAX_RUNS:,} runs of a matrix; "
        "split it into smaller matrices"
    )


def check_run_count(matrix: Matrix) -> None:
    """Refuse a matrix past :data:`MAX_RUNS` runs, from its lengths alone (before expanding)."""
    problem = _size_problem(matrix.axes, matrix.include)
    if problem:
        _refuse([problem], matrix.source)


def _refuse(errors: list[str], source: Path | None) -> NoReturn:
    raise UserError(*(f"{source}: {e}" if source else e for e in errors)) from None


def _read_base(value: str | dict | None, source: Path | None, errors: list[str]) -> dict:
    if value is None:
        return {}
    if isinstance(value, dict):
        return copy.deepcopy(value)
    path = Path(value)
    if not path.is_absolute() and source is not None:
        path = source.parent / path
    try:
        return read_yaml(path)
    except UserError as exc:
        errors.extend(f"base: {line}" for line in exc.lines)
        return {}


def _check_against_axes(spec: MatrixSpec) -> list[str]:
    """What no single key shows: ``set`` keys that are axes, ``exclude`` keys that are
    not axes and values that are not values of their axis (a typo would match nothing)."""
    axes = spec.axes
    errors = [f"set.{key}: also an axis; give it in one place" for key in spec.set if key in axes]
    for i, entry in enumerate(spec.exclude):
        for key, value in entry.items():
            if key not in axes:
                errors.append(f"exclude[{i}].{key}: not an axis{_hint(key, list(axes), 'axes')}")
                continue
            known = {canonical(v) for v in axes[key]}
            # A list that is not itself a value of the axis means any of its items.
            wanted = [value] if canonical(value) in known or not isinstance(value, list) else value
            names = [str(a) for a in axes[key]]
            errors.extend(
                f"exclude[{i}].{key}: {show(v)} is not a value of this axis"
                + _hint(str(v), names, "values")
                for v in wanted
                if canonical(v) not in known
            )
    return errors


def _hint(given: str, known: list[str], what: str) -> str:
    close = difflib.get_close_matches(given, known, n=1)
    return f"; did you mean {close[0]!r}?" if close else f" ({what}: {', '.join(known) or 'none'})"


__all__ = [
    "MAX_RUNS",
    "ConfigPath",
    "Matrix",
    "MatrixSpec",
    "canonical",
    "check_run_count",
    "load_matrix",
    "parse_matrix",
    "run_count_bound",
]
