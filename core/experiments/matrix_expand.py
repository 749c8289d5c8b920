"""From a checked :class:`~novelmap.experiments.matrix_spec.Matrix` to its runs.

:func:`expand` gives the assignments (axes, then exclude, then include; the
semantics of GitHub Actions' ``strategy.matrix``, ``docs/matrix.md``);
:func:`resolve_runs` turns each into a validated pipeline config
(base, then ``set``, then the assignment, through
:func:`novelmap.config.apply_overrides`) and a :class:`RunSpec` named by
:func:`run_name`.
"""

from __future__ import annotations

import copy
import itertools
import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from novelmap.config import apply_overrides, load_config
from novelmap.errors import UserError
from novelmap.experiments.executors import RunTask
from novelmap.experiments.matrix_spec import Matrix, canonical, check_run_count
from novelmap.preflight import preflight
from novelmap.registry import Registry, get_registry

# Characters kept in directory names: portable on every common file system.
_UNSAFE_RE = re.compile(r"[^A-Za-z0-9._+=-]+")
_VALUE_CHARS = 40
_NAME_CHARS = 200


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
    """The matrix's assignments (dotted path -> value), in expansion order.

    1. The axes' cartesian product, the first axis varying slowest.
    2. Every combination matching an ``exclude`` entry is removed: for each key
       of the entry, the value is equal or, where the entry gives a list that
       is not itself a value of the axis, one of its items.
    3. Each ``include`` entry, in order, is merged into every combination whose
       axis values it does not contradict (a later include may overwrite keys an
       earlier one added, never an axis value); an entry merged nowhere is a
       combination of its own, which later includes do not extend.

    A matrix past :data:`~novelmap.experiments.matrix_spec.MAX_RUNS` runs (the
    axes' product plus the ``include`` entries) is refused before anything is
    expanded, as :func:`~novelmap.experiments.matrix_spec.parse_matrix` refuses it.
    """
    check_run_count(matrix)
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


def _section(data: dict[str, Any], path: str) -> Any:
    node: Any = data
    for part in path.split("."):
        if not isinstance(node, dict):
            return None
        node = node.get(part)
    return node


def renamed_plugins(
    matrix: Matrix, assignments: list[dict[str, Any]], registry: Registry | None = None
) -> list[str]:
    """One line per plugin section whose ``name`` the runs change while its ``params``
    stay the base's (and ``set``'s), given for the base's plugin; each with the fix.

    The params then go to plugins they were not written for: refused as unknown
    parameters, or, worse, taken by a plugin that has a parameter of that name.
    """
    base = apply_overrides(matrix.base, matrix.common)
    try:
        resolved = load_config(base, registry=registry).to_dict()
    except UserError:
        resolved = base  # the runs' validation says what is wrong with it
    lines = []
    for key in sorted({k for a in assignments for k in a if k.endswith(".name")}):
        section = key.removesuffix(".name")
        params = _section(base, f"{section}.params")
        base_name = _section(resolved, key)
        if not params or not isinstance(params, dict):
            continue
        names: list[Any] = []
        for a in assignments:
            own = any(k == section or k.startswith(f"{section}.params") for k in a)
            if key in a and not own and a[key] != base_name and a[key] not in names:
                names.append(a[key])
        if not names:
            continue
        shown = yaml.safe_dump(params, default_flow_style=True, width=10_000).strip()
        sections = [{"name": base_name, "params": params}] + [{"name": n} for n in names]
        fix = yaml.safe_dump(sections, default_flow_style=True, width=10_000).strip()
        lines.append(
            f"{key} gives {', '.join(map(str, names))}, but {section}.params {shown} stays "
            f"the base's, written for {base_name}: every run gets those params; give whole "
            f"sections instead, each plugin with its own params: {section}: {fix}"
        )
    return lines


def resolve_runs(
    matrix: Matrix, registry: Registry | None = None, warn: Callable[[str], None] | None = None
) -> list[RunSpec]:
    """Every run of the matrix with its config validated; all problems in one ``UserError``.

    A problem shared by many runs (a typo in ``base``) is reported once, with
    the number of runs it affects. Before that, ``warn`` (default
    ``warnings.warn``) is told once per plugin section whose ``name`` the runs
    change while its ``params`` stay the base's (:func:`renamed_plugins`).
    """
    runs: list[RunSpec] = []
    problems: dict[str, list[str]] = {}
    assignments = expand(matrix)
    for line in renamed_plugins(matrix, assignments, registry):
        if warn is None:
            warnings.warn(line, UserWarning, stacklevel=2)
        else:
            warn(line)
    for assignment in assignments:
        try:
            # An include key that ``set`` also gives wins where the entry is merged.
            data = apply_overrides(matrix.base, {**matrix.common, **assignment})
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


__all__ = ["RunSpec", "expand", "resolve_runs", "run_name"]
