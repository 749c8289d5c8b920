"""Which candidate cells are annotated under ``missions.annotation_budget``: the loop's side.

The choice itself belongs to the run's acquisition rule (the plugin kind
``acquisition``, ``interfaces.AcquisitionRule``). This module is what the
mission loop does around it, the same for every rule:

* all candidates are annotated when there is no budget or it covers them;
* a rule whose tags say ``needs_model`` is not asked before the first model
  (mission 1): the budget is spread evenly along the candidates instead, the
  middle cell of each of K equal stretches (:func:`spread_along_path`), so
  every such rule starts from the same mission-1 pool;
* the rule's answer is checked (exactly K distinct indices of candidates)
  and returned as cells in the candidates' order, whatever order it came in.

What labelling costs (``missions.annotation_cost``) is counted here too:
:func:`labelling_costs` of the labels annotation revealed, and
:func:`prior_costs`, the part a rule can know before (``Candidates.costs``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from novelmap.errors import PluginError
from novelmap.interfaces import AcquisitionRule, Candidates, Cell

if TYPE_CHECKING:  # the plugin API imports this module; the config is not its business
    from novelmap.config import AnnotationCostConfig


def spread_along_path(cells: Sequence[Cell], budget: int) -> list[Cell]:
    """``budget`` cells evenly along ``cells``: the middle of each of ``budget`` equal
    stretches, indices ``((2 i + 1) * n) // (2 budget)`` for ``i = 0 .. budget - 1``."""
    cells = list(cells)
    n = len(cells)
    if budget >= n:
        return cells
    return [cells[((2 * i + 1) * n) // (2 * budget)] for i in range(budget)]


def check_selection(picked: object, n: int, budget: int, label: str) -> list[int]:
    """``picked`` as sorted indices, or a ``PluginError`` naming ``label`` if it is not
    exactly ``budget`` distinct integer indices into ``n`` candidates."""
    try:
        values = np.asarray(picked)
    except Exception:
        values = np.asarray([], dtype=object)
    if values.ndim != 1 or not (
        np.issubdtype(values.dtype, np.integer) or (values.size == 0 and values.dtype != object)
    ):
        raise PluginError(
            f"select() returned {type(picked).__name__} {str(picked)[:80]}; expected "
            f"{budget} integer indices into the {n} candidates",
            plugin=label,
        )
    indices = [int(i) for i in values]
    if len(indices) != budget or len(set(indices)) != budget:
        raise PluginError(
            f"select() returned {len(indices)} indices ({len(set(indices))} distinct); "
            f"expected exactly {budget} distinct ones",
            plugin=label,
        )
    outside = [i for i in indices if not 0 <= i < n]
    if outside:
        raise PluginError(
            f"select() returned index {outside[0]}, outside the {n} candidates", plugin=label
        )
    return sorted(indices)


def select_for_annotation(
    rule: AcquisitionRule,
    candidates: Candidates,
    budget: int | None,
    rng: np.random.Generator,
    label: str,
) -> list[Cell]:
    """The candidates to annotate under ``budget`` (module docstring), in candidates' order."""
    cells = list(candidates.cells)
    if budget is None or budget >= len(cells):
        return cells
    if budget < 0:
        raise ValueError(f"budget must be >= 0, got {budget}")
    if rule.tags.needs_model and candidates.segmenter is None:
        return spread_along_path(cells, budget)
    picked = rule.select(candidates, budget, rng=rng)
    return [cells[i] for i in check_selection(picked, len(cells), budget, label)]


def boundary_edges(labels: np.ndarray, ignore_index: int) -> np.ndarray:
    """Per image of ``labels`` ``(N, H, W)``: the pixel edges (4-neighbours) between two
    different classes, edges touching an ignored pixel left out."""
    labels = np.asarray(labels)
    known = labels != ignore_index
    across = (labels[:, :, 1:] != labels[:, :, :-1]) & known[:, :, 1:] & known[:, :, :-1]
    down = (labels[:, 1:, :] != labels[:, :-1, :]) & known[:, 1:, :] & known[:, :-1, :]
    return across.sum(axis=(1, 2)) + down.sum(axis=(1, 2))


def labelling_costs(
    labels: np.ndarray, ignore_index: int, cost: AnnotationCostConfig
) -> np.ndarray:
    """What labelling each image of ``labels`` ``(N, H, W)`` cost: ``per_cell`` plus
    ``per_boundary_px`` per edge between two classes (:func:`boundary_edges`)."""
    n = len(labels)
    if cost.per_boundary_px == 0 or n == 0:
        return np.full(n, cost.per_cell)
    return cost.per_cell + cost.per_boundary_px * boundary_edges(labels, ignore_index)


def prior_costs(n: int, cost: AnnotationCostConfig) -> np.ndarray:
    """The cost of each of ``n`` cells known before they are labelled, read-only:
    ``per_cell`` (the boundary part is what annotation reveals, like the labels)."""
    out = np.full(n, cost.per_cell)
    out.flags.writeable = False
    return out
