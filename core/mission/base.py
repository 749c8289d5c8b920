"""What the mission steps pass each other: the run's components and the frozen mission state.

A mission is a chain of steps (``novelmap.mission``), each a function that
takes the run's :class:`Components` and a :class:`MissionState` and returns
what it made, a new state among it. Nothing of the mission is kept on an
object between steps: ``run_pipeline`` and the planner service hold the
state and hand it to the next step.

The plugin objects in :class:`Components` are the one exception a learner
needs: a segmenter's weights and an estimator's fitted model change in place
when they are fitted (copying a network per step would cost more than the
step). Everything else the loop knows (the pool, the thresholds, the novelty
map, the memory of what the drone observed) is in the state.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from novelmap.config import PipelineConfig
from novelmap.geo.grid import Grid
from novelmap.interfaces import (
    AcquisitionRule,
    Cell,
    MissionMemory,
    MissionSpec,
    NoveltyEstimator,
    Observation,
    Planner,
    Segmenter,
    World,
)
from novelmap.mission.shared_forward import SharedForward
from novelmap.plugin_checks import check_heatmaps, guard

#: What a step reports of its phases (``"training"``, ...) and epochs; None: nothing.
Phase = Callable[[str], None]
Epoch = Callable[[int, float], None]


@dataclass(frozen=True, eq=False)
class Components:
    """The run's world, grids and plugin objects, built once (``mission.build``).

    ``labels`` maps each plugin object to its registered label (for errors);
    ``shared`` is the segmenter the evaluation predicts with (one forward pass
    per batch in the survey pass, ``novelmap.mission.shared_forward``).
    ``embedder`` is the frozen embedder (``embedding.source: frozen``), None
    where estimators embed with the segmenter; ``seen`` is the segmenter as
    estimators and acquisition rules see it: ``shared``, or ``shared`` with
    ``embed`` answered by the embedder (``novelmap.mission.embedder``).
    """

    config: PipelineConfig
    world: World
    grid: Grid
    calibration_grid: Grid | None
    test_grid: Grid | None
    segmenter: Segmenter
    shared: SharedForward
    seen: Segmenter
    estimator: NoveltyEstimator
    planner: Planner
    bootstrap: Planner
    acquisition: AcquisitionRule
    labels: dict[int, str] = field(repr=False)
    embedder: Segmenter | None = None

    def label(self, plugin: object) -> str:
        """The registered label of one of the run's plugin objects."""
        return self.labels[id(plugin)]

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        """The estimator's heatmaps of ``images``, checked (``PluginError`` naming it)."""
        label = self.label(self.estimator)
        with guard(label, "score()"):
            heat = self.estimator.score(images, list(cells))
        return check_heatmaps(heat, len(images), label)


@dataclass(frozen=True, eq=False)
class MissionState:
    """What the loop carries from one step to the next; never changed, only replaced.

    ``pool_cells``: the labelled pool, in the order cells entered it.
    ``thresholds``: alpha and beta of the current model, None before the first.
    ``cell_novelty``: every survey cell's novelty under the current model,
    where something reads it (``mission.learn.needs_novelty_map``), else None.
    ``memory``: what the drone observed (``annotated`` is not kept here: it is
    the pool, see :meth:`mission_memory`). ``pretrain_pending``: the
    segmenter's ``pretrain`` has yet to run (before mission 1's first fit).
    ``embedder_pending``: the frozen embedder has yet to be fitted (on the
    first labelled pool).
    ``overview``: the coarse map of the pass at altitude for the coming low
    flight (``mission.overview``), None without one; planners get it as
    ``MissionMemory.overview``.
    """

    memory: MissionMemory
    pool_cells: tuple[Cell, ...] = ()
    thresholds: tuple[float, float] | None = None
    cell_novelty: np.ndarray | None = None
    pretrain_pending: bool = False
    embedder_pending: bool = False
    overview: np.ndarray | None = None

    def replace(self, **changes: Any) -> MissionState:
        return dataclasses.replace(self, **changes)

    def annotated(self) -> np.ndarray:
        """The pool's cells as a boolean grid."""
        mask = np.zeros(self.memory.shape, dtype=bool)
        for cell in self.pool_cells:
            mask[cell] = True
        return mask

    def mission_memory(self) -> MissionMemory:
        """A read-only copy of the memory, the pool's cells as ``annotated`` and the
        overview's coarse map as ``overview``: what planners get."""
        return self.memory.copy(annotated=self.annotated(), overview=self.overview, readonly=True)

    def with_pool(self, cells: Sequence[Cell]) -> MissionState:
        """The state with ``cells`` added to the end of the pool."""
        return self.replace(pool_cells=(*self.pool_cells, *(Cell(*c) for c in cells)))

    def remember(
        self,
        mission: int,
        thresholds: tuple[float, float] | None,
        observations: Sequence[Observation],
    ) -> MissionState:
        """The state with ``observations`` (made in ``mission``, in order) in the memory.

        Each cell's novelty in threshold units of ``thresholds`` (the mission's
        alpha, beta), its gradient and ``mission``; the latest observation wins.
        An observation without a model or without a finite novelty is not
        remembered, so the cell keeps what it had.
        """
        kept = [
            o
            for o in observations
            if thresholds is not None and o.novelty is not None and np.isfinite(float(o.novelty))
        ]
        if not kept:
            return self
        memory = self.memory.copy()
        for observation in kept:
            cell = (int(observation.cell[0]), int(observation.cell[1]))
            memory.novelty[cell] = MissionMemory.threshold_units(
                float(observation.novelty), thresholds
            )
            g = observation.gradient
            memory.gradient[cell] = (np.nan, np.nan) if g is None else (float(g[0]), float(g[1]))
            memory.mission[cell] = mission
        return self.replace(memory=memory)


@dataclass(frozen=True)
class OverviewPass:
    """A pass at altitude (``mission.overview``): the blocks imaged in order (block
    coordinates: the grid cut into ``altitude x altitude`` cells), the moves it spent,
    climb and descent included, and the altitude."""

    blocks: tuple[Cell, ...]
    energy: int
    altitude: int


@dataclass(frozen=True)
class MissionPlan:
    """Mission N as it will be flown: the planner that flies it and its ``MissionSpec``.

    ``scored`` says whether observations carry novelty (a model exists).
    """

    planner: Planner
    planner_name: str
    label: str
    spec: MissionSpec

    @property
    def scored(self) -> bool:
        return self.spec.thresholds is not None


@dataclass(frozen=True)
class Learned:
    """What the post-flight learning step produced besides the new state.

    ``patch_novelty`` is None when nothing reads the survey's novelty map
    (``mission.learn.needs_novelty_map``); ``evaluation`` is ``evaluate_map``'s
    ``(scores, prediction)`` when ``learn`` was asked to evaluate, with
    ``seconds_evaluate`` its time.
    """

    patch_novelty: np.ndarray | None
    calibration: str
    seconds_train: float
    seconds_refit: float
    evaluation: tuple[dict[str, Any], np.ndarray] | None = None
    seconds_evaluate: float = 0.0
    #: Time of the segmenter's ``pretrain`` (mission 1 only), None where it did not run.
    seconds_pretrain: float | None = None
