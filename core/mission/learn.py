"""Step *learn*: retrain the segmenter on the pool, refit the novelty estimator, rescore
the survey, recalibrate, and (where asked) evaluate; the next state comes back."""

from __future__ import annotations

import time

import numpy as np

from novelmap.geo.grid import Grid
from novelmap.interfaces import LabelledPool, Segmenter, World, plugin_tags
from novelmap.mission.base import Components, Epoch, Learned, MissionState, Phase
from novelmap.mission.calibrate import calibrate
from novelmap.mission.evaluate import evaluate_segmenter, score_novelty_map, shares_forward_pass
from novelmap.mission.seeding import derive_seed
from novelmap.plugin_checks import guard


def _quiet(*_args: object) -> None:
    """What a step reports to when nobody listens."""


def needs_novelty_map(parts: Components) -> bool:
    """Whether anything reads the survey's novelty map: the saved maps, a planner that
    plans on map novelty, or calibration without a calibration map."""
    return (
        parts.config.output.save_maps
        or plugin_tags(parts.planner).uses_map_novelty
        or plugin_tags(parts.bootstrap).uses_map_novelty
        or parts.world.calibration is None
        or parts.calibration_grid is None
    )


def learn(
    parts: Components,
    state: MissionState,
    mission: int,
    pool: LabelledPool,
    phase: Phase | None = None,
    on_epoch: Epoch | None = None,
    evaluate: bool = False,
) -> tuple[MissionState, Learned]:
    """The post-flight steps on ``pool`` (seeds derived from ``mission``): pretrain once
    where pending, retrain, refit the novelty estimator, rescore the survey and
    recalibrate alpha and beta; with ``evaluate``, evaluate the segmenter too.

    Where the evaluation predicts the survey cell by cell (``evaluation.map``
    survey, overlap 0), the novelty map is scored in the same pass: one
    forward pass per cell gives both (``novelmap.mission.shared_forward``).
    """
    phase = phase or _quiet
    t_pretrain = None
    if state.pretrain_pending:
        t_pretrain = pretrain(parts, phase)
        state = state.replace(pretrain_pending=False)
    t_train = train(parts, mission, pool, phase, on_epoch or _quiet)
    t0 = time.perf_counter()
    if state.embedder_pending:
        phase("fitting the frozen embedder")
        state = fit_embedder(parts, state, pool)
    phase("refitting novelty")
    refit_novelty(parts, mission, pool)
    t_refit = time.perf_counter() - t0

    shared = evaluate and shares_forward_pass(parts)
    evaluation, t_eval, patch_novelty, cell_novelty = None, 0.0, None, None
    t0 = time.perf_counter()
    if shared:
        phase("evaluating")
        evaluation, field = evaluate_segmenter(parts, needs_novelty_map(parts))
        if field is not None:
            patch_novelty, cell_novelty = field.result()
        t_eval = time.perf_counter() - t0
    elif needs_novelty_map(parts):
        patch_novelty, cell_novelty = score_novelty_map(parts, parts.grid, parts.world.survey)
        t_refit += time.perf_counter() - t0
    t0 = time.perf_counter()
    calibration = calibrate(parts, pool, cell_novelty)
    t_refit += time.perf_counter() - t0
    if evaluate and not shared:
        t0 = time.perf_counter()
        phase("evaluating")
        evaluation, _ = evaluate_segmenter(parts, False)
        t_eval = time.perf_counter() - t0
    state = state.replace(thresholds=calibration.thresholds, cell_novelty=cell_novelty)
    learned = Learned(
        patch_novelty, calibration.source, t_train, t_refit, evaluation, t_eval, t_pretrain
    )
    return state, learned


def train(
    parts: Components, mission: int, pool: LabelledPool, phase: Phase, on_epoch: Epoch
) -> float:
    """Fit the segmenter on ``pool`` (its seed derived from ``mission``); seconds."""
    t0 = time.perf_counter()
    phase("training")
    world = parts.world
    with guard(parts.label(parts.segmenter), "fit()"):
        parts.segmenter.fit(
            pool.images,
            pool.labels,
            n_classes=world.n_classes,
            ignore_index=world.ignore_index,
            seed=derive_seed(parts.config.seed, mission, "segmenter"),
            on_epoch=on_epoch,
        )
    return time.perf_counter() - t0


def refit_novelty(parts: Components, mission: int, pool: LabelledPool) -> None:
    """Fit the novelty estimator on ``pool`` through the current segmenter (as
    estimators see it: ``Components.seen``)."""
    with guard(parts.label(parts.estimator), "fit()"):
        parts.estimator.fit(
            pool, parts.seen, seed=derive_seed(parts.config.seed, mission, "novelty")
        )


def pretrain(parts: Components, phase: Phase) -> float:
    """The segmenter's ``pretrain`` on the imagery it asked for, once per run; seconds."""
    t0 = time.perf_counter()
    phase("pretraining")
    images = pretraining_images(
        plugin_tags(parts.segmenter).pretrain_on, parts.world, parts.grid, parts.calibration_grid
    )
    with guard(parts.label(parts.segmenter), "pretrain()"):
        parts.segmenter.pretrain(images, seed=derive_seed(parts.config.seed, 0, "segmenter"))
    return time.perf_counter() - t0


def pretraining_images(
    source: str | None, world: World, grid: Grid, calibration_grid: Grid | None
) -> np.ndarray | None:
    """The cells a segmenter's ``pretrain`` gets for its ``pretrain_on``: every cell of
    the calibration map, or of the survey (the flagged upper bound), else None."""
    if source == "calibration" and world.calibration is not None and calibration_grid is not None:
        return calibration_grid.stack_images(world.calibration, list(calibration_grid.cells()))
    if source == "survey":  # an upper bound only: this map is what the missions fly
        return grid.stack_images(world.survey, list(grid.cells()))
    return None


def fit_embedder(parts: Components, state: MissionState, pool: LabelledPool) -> MissionState:
    """Where the frozen embedder is still to be fitted: pretrain it where its params ask
    and fit it on ``pool`` (the first labelled pool); the state with nothing pending."""
    embedder = parts.embedder
    if not state.embedder_pending or embedder is None:
        return state
    pretrain_and_fit(
        embedder,
        parts.label(embedder),
        parts.world,
        (parts.grid, parts.calibration_grid),
        pool,
        derive_seed(parts.config.seed, 0, "embedder"),
    )
    return state.replace(embedder_pending=False)


def pretrain_and_fit(
    model: Segmenter,
    label: str | None,
    world: World,
    grids: tuple[Grid, Grid | None],
    pool: LabelledPool,
    seed: int,
) -> None:
    """``model``'s ``pretrain`` on the imagery its tags ask for (where they ask), then its
    ``fit`` on ``pool``, both with ``seed``: the one fit of a model that is not
    retrained (the frozen embedder; ``novelmap novelty-eval``'s models)."""
    source = plugin_tags(model).pretrain_on
    if source is not None:
        images = pretraining_images(source, world, *grids)
        with guard(label, "pretrain()"):
            model.pretrain(images, seed=seed)
    with guard(label, "fit()"):
        model.fit(
            pool.images,
            pool.labels,
            n_classes=world.n_classes,
            ignore_index=world.ignore_index,
            seed=seed,
        )
