"""Step *evaluate*: mIoU of the segmenter on the evaluation map, and the survey's novelty map."""

from __future__ import annotations

from typing import Any

import numpy as np

from novelmap.geo.grid import Grid
from novelmap.interfaces import Cell, MapData
from novelmap.mission.base import Components
from novelmap.mission.evaluation import evaluate_map
from novelmap.mission.scoring import NoveltyField, score_map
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
        )
    return (scores, prediction), field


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
