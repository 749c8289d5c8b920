"""Which of a mission's new cells to annotate when only K may be (``missions.annotation_budget``).

A mission flies more new cells than the budget lets the annotator label.
:func:`select_for_annotation` picks the K, a pure function of the cells (in
the order they were first flown), K, and each cell's novelty under the model
that flew the mission (in threshold units, ``(D - alpha) / (beta - alpha)``),
which is what the drone observed there:

* **With a model** (missions 2, 3, ...): greedy novelty with a spatial
  diversity penalty. Each pick takes the cell of highest

      gain(c) = z(c) - weight * sum over cells s picked so far of k(d(c, s)),
      k(d) = max(0, (radius + 1 - d) / radius),

  ``d`` the Manhattan distance in cells; with the defaults (``weight`` 1,
  ``radius`` 2) a 4-neighbour of a picked cell pays one alpha-beta width,
  a cell two moves away half of one, and cells three or more moves away
  nothing. Ties go to the cell flown first.
* **Without a model** (mission 1, no novelty known): K cells spread evenly
  along the path, the middle cell of each of K equal stretches: indices
  ``((2 i + 1) * n) // (2 K)`` for ``i = 0 .. K - 1`` of the ``n`` cells.

Why the penalty. Novelty is spatially smooth: terrain continues across cells,
and a novel patch of it spans several neighbouring cells (``ipp`` relies on
this: it follows the heatmap's gradient and smooths its field in novel
regions, so it flies novel regions cell after cell). The K most novel cells
of a mission would then mostly be neighbours in one novel region, images of
the same terrain; labelling the second of two adjacent, equally novel cells
adds less to the pool than labelling an equally novel cell elsewhere. The
penalty trades novelty against that redundancy in novelty's own units
(threshold units), so it means the same for every estimator, and it is a
plain function of the observations the drone made, so the pipeline and the
planner service (which has no map to rescore) pick the same cells. A cell
next to a picked one is still taken when it is more novel than the best
cell elsewhere by more than the penalty. (A k-center rule on embeddings
would need the segmenter's features of every flown cell; the estimator
interface does not expose them.)

Cells without a finite novelty (never observed with a finite reading) come
after every cell with one, in flown order. Every planner, lawnmowers
included, goes through the same rule, so comparisons under one budget are
fair. The cells picked are returned in flown order.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

from novelmap.interfaces import Cell

#: Penalty in threshold units (alpha-beta widths) a picked 4-neighbour puts on a cell.
DIVERSITY_WEIGHT = 1.0
#: Cells this many moves from a picked one still pay part of the penalty.
DIVERSITY_RADIUS = 2


def redundancy(distance: int, radius: int = DIVERSITY_RADIUS) -> float:
    """``k(d) = max(0, (radius + 1 - d) / radius)``: 1 for a 4-neighbour, 0 from ``radius + 1`` on."""
    if radius <= 0:
        return 0.0
    return max(0.0, (radius + 1 - distance) / radius)


def spread_along_path(cells: Sequence[Cell], budget: int) -> list[Cell]:
    """``budget`` cells evenly along ``cells``: the middle of each of ``budget`` equal stretches."""
    cells = list(cells)
    n = len(cells)
    if budget >= n:
        return cells
    return [cells[((2 * i + 1) * n) // (2 * budget)] for i in range(budget)]


def novel_and_diverse(
    cells: Sequence[Cell],
    budget: int,
    novelty: Sequence[float],
    *,
    weight: float = DIVERSITY_WEIGHT,
    radius: int = DIVERSITY_RADIUS,
) -> list[Cell]:
    """The greedy pick of the module docstring, returned in the order of ``cells``.

    Lazy greedy on a heap: gains only fall as cells are picked, so an entry
    whose gain is still current when it comes to the top is the best cell
    (ties: the first in ``cells``), exactly as a full scan would find. Each
    pick updates only the cells within ``radius`` moves of it.
    """
    cells = [Cell(int(c[0]), int(c[1])) for c in cells]
    if len(novelty) != len(cells):
        raise ValueError(f"{len(novelty)} novelties for {len(cells)} cells")
    if budget >= len(cells):
        return cells
    index = {c: i for i, c in enumerate(cells)}
    if len(index) != len(cells):
        raise ValueError("cells must be distinct")
    z = [float(v) if math.isfinite(float(v)) else -math.inf for v in novelty]
    penalty = [0.0] * len(cells)

    def gain(i: int) -> float:
        return z[i] - weight * penalty[i] if z[i] != -math.inf else -math.inf

    heap = [(-gain(i), i) for i in range(len(cells))]
    heapq.heapify(heap)
    picked: list[int] = []
    taken = [False] * len(cells)
    while len(picked) < budget:
        stored, i = heapq.heappop(heap)
        current = gain(i)
        if -stored != current:
            heapq.heappush(heap, (-current, i))
            continue
        picked.append(i)
        taken[i] = True
        r0, c0 = cells[i]
        for dr in range(-radius, radius + 1):
            span = radius - abs(dr)
            for dc in range(-span, span + 1):
                j = index.get(Cell(r0 + dr, c0 + dc))
                if j is not None and not taken[j]:
                    penalty[j] += redundancy(abs(dr) + abs(dc), radius)
    return [cells[i] for i in sorted(picked)]


def select_for_annotation(
    cells: Sequence[Cell],
    budget: int | None,
    novelty: Sequence[float] | None = None,
    *,
    weight: float = DIVERSITY_WEIGHT,
    radius: int = DIVERSITY_RADIUS,
) -> list[Cell]:
    """The cells of ``cells`` (distinct, in flown order) to annotate under ``budget``.

    ``budget`` ``None`` or at least ``len(cells)``: all of them. ``novelty``
    (threshold units, one per cell) ``None``: spread along the path, else
    novel and diverse (module docstring). Returned in the order of ``cells``.
    """
    cells = [Cell(int(c[0]), int(c[1])) for c in cells]
    if budget is None or budget >= len(cells):
        return cells
    if budget < 0:
        raise ValueError(f"budget must be >= 0, got {budget}")
    if novelty is None:
        return spread_along_path(cells, budget)
    return novel_and_diverse(cells, budget, novelty, weight=weight, radius=radius)
