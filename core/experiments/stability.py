"""Class forgetting within a run, from its records' per-class ``iou`` only (no maps).

``novelmap summarize`` reports both measures per method (see
:mod:`novelmap.experiments.summary`). A class whose IoU in a mission is null
(NaN when written: the class is in neither the truth nor the prediction), or
not a number, is skipped for that mission.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

#: A class is learnt once its IoU reaches this: the issue's "learnt" level, also the mIoU target.
LEARNT_IOU = 0.5
#: A learnt class is forgotten when its IoU falls below this: clearly lost, not noise.
FORGOTTEN_IOU = 0.25


def class_ious(records: Sequence[Mapping[str, Any]]) -> list[dict[str, float]]:
    """Each record's finite IoUs by class (empty where the record has no ``iou``)."""
    out = []
    for r in records:
        iou = r.get("iou")
        iou = iou if isinstance(iou, Mapping) else {}
        out.append(
            {
                str(c): float(v)
                for c, v in iou.items()
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            }
        )
    return out


def has_class_ious(records: Sequence[Mapping[str, Any]]) -> bool:
    """Whether any record has a finite per-class IoU (records of older runs may have none)."""
    return any(class_ious(records))


def forgotten_classes(records: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Class -> the first mission at which it is forgotten: its IoU is below
    ``FORGOTTEN_IOU`` after an earlier mission's reached ``LEARNT_IOU``."""
    best: dict[str, float] = {}
    forgotten: dict[str, int] = {}
    for record, ious in zip(records, class_ious(records), strict=True):
        for c, v in ious.items():
            if c not in forgotten and best.get(c, -math.inf) >= LEARNT_IOU and v < FORGOTTEN_IOU:
                forgotten[c] = int(record["mission"])
            best[c] = max(best.get(c, -math.inf), v)
    return forgotten


def worst_drop(records: Sequence[Mapping[str, Any]]) -> float | None:
    """The largest fall of any class's IoU below its best in the earlier missions
    (0 if none ever fell); ``None`` when no record has a per-class IoU."""
    per_mission = class_ious(records)
    if not any(per_mission):
        return None
    best: dict[str, float] = {}
    drop = 0.0
    for ious in per_mission:
        for c, v in ious.items():
            if c in best:
                drop = max(drop, best[c] - v)
            best[c] = max(best.get(c, v), v)
    return drop
