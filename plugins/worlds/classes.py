"""Class tables: merging source classes into fewer, and checking label values.

A merge table maps source class names to merged names, e.g.
``{"grass": "grass", "tree": "tree", "sand": "beach", "*": "other"}``:

* ``"*"`` stands for every source class the table does not name;
* a target of ``None`` (YAML ``null``) sends the class to the ignore index;
* merged classes are numbered in the order their names first appear.

Without ``"*"`` the table must name every source class, so that no class is
dropped by a typo.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from novelmap.api import UserError

IGNORE = 255
WILDCARD = "*"


def merge_lookup(
    source: Sequence[str], table: Mapping[str, str | None] | None, where: str
) -> tuple[np.ndarray, tuple[str, ...]]:
    """A 256-entry uint8 look-up table from source to merged ids, and the merged names.

    ``lut[IGNORE]`` is ``IGNORE``; so is every id beyond the source classes,
    which callers reject before looking up (see ``check_label_values``).
    """
    lut = np.full(256, IGNORE, np.uint8)
    if table is None:
        lut[: len(source)] = np.arange(len(source), dtype=np.uint8)
        return lut, tuple(source)
    unknown = [k for k in table if k != WILDCARD and k not in source]
    if unknown:
        raise UserError(
            f"{where}: merge table names {', '.join(map(repr, unknown))}, which "
            f"{'is' if len(unknown) == 1 else 'are'} not among the classes ({', '.join(source)})"
        )
    missing = [name for name in source if name not in table]
    if missing and WILDCARD not in table:
        raise UserError(
            f"{where}: merge table leaves out {', '.join(map(repr, missing))}; "
            f"name every class or add '*': <name> for the rest"
        )
    merged: list[str] = []
    for target in table.values():
        if target is not None and target not in merged:
            merged.append(target)
    if not merged:
        raise UserError(f"{where}: merge table sends every class to ignore; keep at least one")
    if len(merged) >= IGNORE:
        raise UserError(
            f"{where}: {len(merged)} merged classes; at most {IGNORE - 1} fit in uint8 labels"
        )
    for i, name in enumerate(source):
        target = table.get(name, table.get(WILDCARD))
        lut[i] = IGNORE if target is None else merged.index(target)
    return lut, tuple(merged)


def check_label_values(
    labels: np.ndarray, n_classes: int, where: str, ignore_values: Sequence[int] = (IGNORE,)
) -> None:
    """Raise if ``labels`` holds an id that is neither a class nor ignored."""
    if labels.dtype == np.uint8:  # counting beats sorting 50 M labels
        values = np.flatnonzero(np.bincount(labels.ravel(), minlength=256))
    else:
        values = np.unique(labels)
    bad = [int(v) for v in values if not (0 <= v < n_classes) and int(v) not in ignore_values]
    if bad:
        shown = ", ".join(map(str, bad[:8])) + (", ..." if len(bad) > 8 else "")
        raise UserError(
            f"{where}: label values {shown} are outside the class table "
            f"(expected 0..{n_classes - 1}"
            + (f" or ignore {', '.join(map(str, ignore_values))}" if ignore_values else "")
            + ")"
        )
