"""Step *calibrate*: alpha and beta, the planner's novelty thresholds, for the current model."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from novelmap.errors import PluginError
from novelmap.interfaces import LabelledPool
from novelmap.mission.base import Components
from novelmap.mission.calibration import novelty_thresholds
from novelmap.mission.evaluate import score_novelty_map
from novelmap.plugin_checks import guard

#: Fewer held-out cells than this do not calibrate alpha and beta.
MIN_CALIBRATION_CELLS = 4


class Calibration(NamedTuple):
    """``thresholds`` (alpha, beta) and ``source``, the line the record keeps of where
    they came from."""

    thresholds: tuple[float, float]
    source: str


def calibrate(
    parts: Components, pool: LabelledPool, cell_novelty: np.ndarray | None
) -> Calibration:
    """alpha, beta from the calibration map (unless ``evaluation.thresholds_from`` is
    ``held_out``), else from cells the model was not trained on: the segmenter's
    held-out pool cells, else the survey's cells outside the pool (their novelty
    ``cell_novelty``, scored now where it is None).

    Never from the cells it trained on: by construction they are the most
    familiar, so their quartiles would set the thresholds too low. A
    calibration map of another epoch can err the other way: every cell of it
    may be more novel than the survey's (docs/results/mission-memory.md).
    """
    calib, cgrid = parts.world.calibration, parts.calibration_grid
    from_map = parts.config.evaluation.thresholds_from == "calibration"
    if from_map and calib is not None and cgrid is not None:
        _, values = score_novelty_map(parts, cgrid, calib)
        h, w = calib.shape
        source = f"calibration map ({w} x {h} px, {cgrid.cols} x {cgrid.rows} cells)"
        return Calibration(_thresholds(parts, values), source)
    with guard(parts.label(parts.segmenter), "held_out()"):
        held = parts.segmenter.held_out()
    if held is not None and len(held) >= MIN_CALIBRATION_CELLS:
        idx = np.asarray(held, dtype=np.int64)
        if idx.ndim != 1 or idx.min() < 0 or idx.max() >= len(pool):
            raise PluginError(
                f"held_out() returned indices outside the pool of {len(pool)} images",
                plugin=parts.label(parts.segmenter),
            )
        heat = parts.score(pool.images[idx], [pool.cells[i] for i in idx])
        source = f"held-out pool cells ({len(idx)} the model was not trained on)"
        return Calibration(_thresholds(parts, np.nanmean(heat, axis=(1, 2))), source)
    if cell_novelty is None:
        _, cell_novelty = score_novelty_map(parts, parts.grid, parts.world.survey)
    outside = np.ones(parts.grid.shape, dtype=bool)
    for cell in pool.cells:
        outside[cell] = False
    values = cell_novelty[outside] if outside.any() else cell_novelty.ravel()
    source = (
        f"survey cells outside the pool ({int(outside.sum())} cells; the world has no "
        "calibration map and the segmenter held too few cells out)"
    )
    return Calibration(_thresholds(parts, values), source)


def _thresholds(parts: Components, values: np.ndarray) -> tuple[float, float]:
    try:
        return novelty_thresholds(values, parts.config.evaluation.quantiles)
    except ValueError as exc:
        raise PluginError(str(exc), plugin=parts.label(parts.estimator)) from exc
