"""The default rule: the most novel cells under a spatial diversity penalty.

Each pick takes the candidate of highest

    gain(c) = z(c) - weight * sum over cells s picked so far of k(d(c, s)),
    k(d) = max(0, (radius + 1 - d) / radius),

``z`` the cell's novelty in threshold units of the mission that observed it
(``(D - alpha) / (beta - alpha)``), ``d`` the Manhattan distance in cells;
with the defaults (``weight`` 1, ``radius`` 2) a 4-neighbour of a picked cell
pays one alpha-beta width, a cell two moves away half of one, and cells three
or more moves away nothing. Ties go to the cell flown first. Without novelty
(the mission flew without a model) the budget is spread evenly along the
path. Cells without a finite novelty come after every cell with one.

Why the penalty. Novelty is spatially smooth: a novel patch of terrain spans
several neighbouring cells, and ``ipp`` flies it cell after cell, so the K
most novel cells of a mission would mostly be images of the same terrain.
The penalty trades novelty against that redundancy in novelty's own units,
so it means the same for every estimator. It is a greedy form of the
diversity-aware batch selection of Brinker (2003, "Incorporating diversity
in active learning with support vector machines", ICML), with distance on
the grid instead of in feature space; the rule reads only what the drone
observed, so the planner service (which has no map to rescore) picks the
same cells as the pipeline.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    AcquisitionRule,
    AcquisitionTags,
    Candidates,
    Cell,
    Configurable,
    spread_along_path,
)


def redundancy(distance: int, radius: int) -> float:
    """``k(d) = max(0, (radius + 1 - d) / radius)``: 1 for a 4-neighbour, 0 from ``radius + 1`` on."""
    if radius <= 0:
        return 0.0
    return max(0.0, (radius + 1 - distance) / radius)


def novel_and_diverse(
    cells: Sequence[Cell], budget: int, novelty: Sequence[float], *, weight: float, radius: int
) -> list[int]:
    """Indices (ascending) of the greedy pick of the module docstring.

    Lazy greedy on a heap: gains only fall as cells are picked, so an entry
    whose gain is still current when it comes to the top is the best cell
    (ties: the first in ``cells``), exactly as a full scan would find. Each
    pick updates only the cells within ``radius`` moves of it.
    """
    cells = [Cell(int(c[0]), int(c[1])) for c in cells]
    if len(novelty) != len(cells):
        raise ValueError(f"{len(novelty)} novelties for {len(cells)} cells")
    if budget >= len(cells):
        return list(range(len(cells)))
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
    return sorted(picked)


class NoveltyDiversityParams(BaseModel):
    """Parameters of the novelty-with-diversity rule."""

    model_config = ConfigDict(extra="forbid")

    weight: float = Field(
        1.0, ge=0, description="penalty in threshold units a picked 4-neighbour puts on a cell"
    )
    radius: int = Field(
        2, ge=0, le=64, description="cells this many moves from a picked one still pay part of it"
    )


class NoveltyDiversity(Configurable, AcquisitionRule):
    """The most novel flown cells under a spatial diversity penalty (module docstring)."""

    Params = NoveltyDiversityParams
    tags = AcquisitionTags()

    def select(self, candidates: Candidates, budget: int, *, rng: np.random.Generator) -> list[int]:
        cells = list(candidates.cells)
        if candidates.novelty is None:
            where = {c: i for i, c in enumerate(cells)}
            return [where[c] for c in spread_along_path(cells, budget)]
        return novel_and_diverse(
            cells, budget, candidates.novelty.tolist(), weight=self.weight, radius=self.radius
        )
