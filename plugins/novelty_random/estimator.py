"""The random control: a novelty map that knows nothing about the images.

The heatmap of a cell is its ``patch_grid x patch_grid`` window of one smooth
random field over the map (see ``field``), scaled to ``[0, 1]`` like the
cosine distances of the kNN estimator. It goes through the same calibration
and planner as the real estimators, so any gain over it is the value of the
novelty signal rather than of the planner's exploration.

Which field: the field is a pure function of (``seed`` param, grid shape,
``patch_grid``, ``length_scale``). The grid shape is the survey grid's, which
the host hands to ``prepare`` once before the first ``fit``. The seed that
``fit`` receives changes every mission and is ignored on purpose: the control
must show the *same* map to every mission of a run, as a real model of a
fixed site would. The ``seed`` param defaults to 0; experiment matrices vary
it through ``novelty.params.seed`` to average over fields.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import (
    Cell,
    Configurable,
    LabelledPool,
    NoveltyEstimator,
    NoveltyTags,
    Segmenter,
    UserError,
)
from novelmap_novelty_random.field import random_field


class RandomParams(BaseModel):
    """Parameters of the random control."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(0, ge=0, description="seed of the field; the same field for every mission")
    length_scale: float = Field(
        2.0, ge=0, description="Gaussian smoothing width in cells; 0 = white noise"
    )
    patch_grid: int = Field(8, ge=1, description="heatmap of patch_grid x patch_grid per cell")


class RandomNovelty(Configurable, NoveltyEstimator):
    """A fixed smooth random field over the map, independent of the images."""

    tags = NoveltyTags(role="control")

    Params = RandomParams

    def prepare(self, grid_shape: tuple[int, int]) -> None:
        """Keep the survey grid's shape ``(rows, cols)``: the field covers that grid."""
        rows, cols = grid_shape
        self.survey_shape_ = (int(rows), int(cols))

    def fit(self, pool: LabelledPool, segmenter: Segmenter, *, seed: int) -> RandomNovelty:
        # The fit seed is ignored: see the module docstring. The field is drawn
        # once per grid and kept, since every mission of a run sees the same one.
        if not hasattr(self, "survey_shape_"):
            raise RuntimeError(
                "RandomNovelty.fit called before prepare(grid_shape): the field covers the "
                "survey grid, whose shape prepare gives"
            )
        shape = self.survey_shape_
        key = (shape, self.patch_grid, self.length_scale, self.seed)
        if getattr(self, "field_key_", None) != key:
            self.field_ = random_field(shape, self.patch_grid, self.length_scale, self.seed)
            self.field_key_ = key
            self.grid_shape_ = shape
        return self

    def score(self, images: np.ndarray, cells: Sequence[Cell]) -> np.ndarray:
        if not hasattr(self, "field_"):
            raise RuntimeError("RandomNovelty.score called before fit")
        if len(cells) != len(images):
            raise UserError(
                f"random novelty score: {len(images)} images but {len(cells)} cells; "
                "expected one each"
            )
        rows, cols = self.grid_shape_
        g = self.patch_grid
        out = np.empty((len(cells), g, g), dtype=np.float32)
        for i, (r, c) in enumerate(cells):
            if r < 0 or c < 0:
                raise UserError(f"random novelty score: cell {(int(r), int(c))} is not a grid cell")
            # Cells beyond the fitted grid (a calibration map larger than the survey)
            # read the field periodically, so their values share its distribution.
            r, c = r % rows, c % cols
            out[i] = self.field_[r * g : (r + 1) * g, c * g : (c + 1) * g]
        return out
