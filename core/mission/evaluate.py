"""Step *evaluate*: mIoU of the segmenter on the evaluation map, and the survey's novelty map."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData
from novelmap.mission.base import Components
from novelmap.mission.evaluation import evaluate_map
from novelmap.mission.scoring import NoveltyField, score_map
from novelmap.mission.seeding import derive_rng
from novelmap.plugin_checks import guard


def evaluate_segmenter(
    parts: Components, with_novelty: bool
) -> tuple[tuple[dict[str, Any], np.ndarray], NoveltyField | None]:
    """``evaluate_map``'s ``(scores, prediction)`` on the evaluation map; with
    ``with_novelty`` (survey, overlap 0 only) the survey's novelty field too, from the
    same forward passes (``novelmap.mission.shared_forward``)."""
    cfg = parts.config.evaluation
    on_test = cfg.map == "test"
    data = parts.world.test if on_test else parts.world.survey
    grid = parts.test_grid if on_test else parts.grid
    field = NoveltyField(grid) if with_novelty else None
    sample = sampled_cells(grid, cfg.sample, parts.config.seed)

    def score(images: np.ndarray, cells: list[Cell]) -> None:
        field.add(cells, parts.score(images, cells))

    with parts.shared.sharing(), guard(parts.label(parts.segmenter), "predict_proba()"):
        scores, prediction = evaluate_map(
            parts.shared,
            data,
            grid,
            parts.world.n_classes,
            parts.world.ignore_index,
            overlap=cfg.overlap,
            batch_size=cfg.batch_size,
            on_batch=score if with_novelty else None,
            cells=sample,
        )
    if field is not None and sample is not None:
        # The cells left out of the sample are scored outside the shared pass, so that
        # the estimator's embed stops at its layer: the novelty map stays whole.
        chosen = set(sample)
        rest = [c for c in grid.cells() if c not in chosen]
        for start in range(0, len(rest), cfg.batch_size):
            batch = rest[start : start + cfg.batch_size]
            score(grid.stack_images(data, batch), batch)
    return (scores, prediction), field


def sampled_cells(grid: Grid, share: float, seed: int) -> list[Cell] | None:
    """The fixed subsample ``evaluation.sample`` measures mIoU on: ``ceil(share * cells)``
    cells drawn without replacement from the run's seed (the same for every mission,
    so the missions' mIoU stay comparable), in row-major order; None for every cell."""
    if share >= 1:
        return None
    cells = list(grid.cells())
    n = max(1, math.ceil(share * len(cells)))
    picked = np.sort(derive_rng(seed, 0, "evaluation").permutation(len(cells))[:n])
    return [cells[i] for i in picked]


def shares_forward_pass(parts: Components) -> bool:
    """Whether the evaluation predicts the survey cell by cell (``evaluation.map`` survey,
    overlap 0), so that the novelty map can be scored in its forward passes."""
    cfg = parts.config.evaluation
    return cfg.map == "survey" and cfg.overlap == 0


def score_novelty_map(
    parts: Components, grid: Grid, data: MapData
) -> tuple[np.ndarray, np.ndarray]:
    """The patch field and cell novelty of every cell of ``data`` (``scoring.score_map``),
    every batch's heatmaps checked (``Components.score``)."""
    with guard(parts.label(parts.estimator), "score()"):
        return score_map(parts, grid, data, parts.config.evaluation.batch_size)
