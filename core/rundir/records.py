"""``MissionRecord``: what one mission measured, as the pipeline writes it to ``metrics.jsonl``.

The pipeline builds it, the ``novelmap_mission_finished`` hook receives it,
``RunStore.mission_records`` reads it back and ``summarize`` and ``report``
compute from it. It is also a read-only mapping of its JSON form, so
``record["miou"]`` keeps working for hook implementations written against
the plain dict; ``to_json()`` gives that dict.

Fields a record of an older novelmap lacks are ``None``; keys this version
does not know are kept in ``extra`` and written back unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields
from typing import Any


@dataclass(frozen=True, eq=False)
class MissionRecord(Mapping[str, Any]):
    """One mission: who flew, what was collected, the scores after retraining, phase times."""

    mission: int
    planner: str
    labelled_images: int
    miou: float | None
    start: tuple[int, int] | None = None
    new_images: int | None = None
    cells_visited: int | None = None
    #: Distinct cells flown that an earlier mission had annotated.
    revisited_cells: int | None = None
    path_length: int | None = None
    pixel_accuracy: float | None = None
    #: IoU per class name (None: the class is in neither truth nor prediction).
    iou: dict[str, float | None] | None = None
    #: Confusion matrix, rows = truth.
    confusion: list[list[int]] | None = None
    #: Labelled pixels per class name in the pool after this mission.
    pool_class_pixels: dict[str, int] | None = None
    alpha: float | None = None
    beta: float | None = None
    #: Where alpha and beta came from, in words.
    calibration: str | None = None
    #: What labelling the pool after this mission cost, in ``missions.annotation_cost``'s
    #: unit; left out with the default cost (1 per cell: then it is ``labelled_images``).
    annotation_cost: float | None = None
    #: With ``evaluation.sample`` < 1: the cells mIoU was measured on (``cells`` of
    #: ``of``) and ``miou_bound``, the bound on its error against the full map.
    evaluation_sample: dict[str, Any] | None = None
    #: Moves the pass at altitude spent before the low flight (``missions.overview``),
    #: climb and descent included; left out in a mission that flew none.
    overview_energy: int | None = None
    #: Images the pass at altitude took (never annotated, never labels).
    overview_images: int | None = None
    #: Seconds per phase: fly, train, refit, evaluate.
    seconds: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    # -- JSON ------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        """The record as written to ``metrics.jsonl``: NaN as null, absent fields left out."""
        out: dict[str, Any] = dict(self.extra)
        for f in fields(self):
            if f.name == "extra":
                continue
            value = getattr(self, f.name)
            if value is None:
                continue
            out[f.name] = _finite(list(value) if f.name == "start" else value)
        return out

    @classmethod
    def from_json(cls, data: Any) -> MissionRecord:
        """Parse a record; ``ValueError`` naming the first field that is missing or mistyped."""
        if not isinstance(data, Mapping):
            raise ValueError(f"expected a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)} - {"extra"}
        missing = [k for k in ("mission", "planner", "labelled_images") if k not in data]
        if missing:
            raise ValueError(f"has no {missing[0]!r}")
        values = {k: data[k] for k in known if k in data}
        values.setdefault("miou", None)
        for name, kind in _TYPES.items():
            if name in values and values[name] is not None and not _is(values[name], kind):
                raise ValueError(f"{name!r} is not {kind}: {values[name]!r}")
        if values.get("start") is not None:
            values["start"] = tuple(int(v) for v in values["start"])
        extra = {k: v for k, v in data.items() if k not in known}
        return cls(**values, extra=extra)

    # -- read-only mapping of the JSON form -----------------------------------
    def _json(self) -> dict[str, Any]:
        cached = self.__dict__.get("_json_cache")
        if cached is None:
            cached = self.to_json()
            object.__setattr__(self, "_json_cache", cached)
        return cached

    def __getitem__(self, key: str) -> Any:
        return self._json()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._json())

    def __len__(self) -> int:
        return len(self._json())


#: Field types checked by ``from_json`` (a record is read back from a file).
_TYPES = {
    "mission": "an integer",
    "labelled_images": "an integer",
    "new_images": "an integer",
    "cells_visited": "an integer",
    "revisited_cells": "an integer",
    "path_length": "an integer",
    "planner": "a string",
    "calibration": "a string",
    "miou": "a number",
    "pixel_accuracy": "a number",
    "alpha": "a number",
    "beta": "a number",
    "annotation_cost": "a number",
    "evaluation_sample": "an object",
    "overview_energy": "an integer",
    "overview_images": "an integer",
    "start": "a cell",
    "iou": "an object",
    "pool_class_pixels": "an object",
    "seconds": "an object",
    "confusion": "a list",
}


def _is(value: Any, kind: str) -> bool:
    if kind == "an integer":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "a number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    if kind == "a string":
        return isinstance(value, str)
    if kind == "a cell":
        return isinstance(value, list | tuple) and len(value) == 2
    if kind == "an object":
        return isinstance(value, Mapping)
    return isinstance(value, list)


def _finite(value: Any) -> Any:
    """``value`` with NaN and infinities as None, through dicts and lists (JSON has neither)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
