"""The ``synthetic`` world: a seeded aerial view of a park by a lake, in two seasons.

Five classes (``other``, ``grass``, ``tree``, ``sand``, ``water``). The layout
(``site``) is drawn once: a fractal relief with one lake in its lowest basin,
a beach along part of the shore, roads routed around the lake, a lakeside
path, buildings along the roads, bare patches, forest stands, park trees and
an avenue. The survey epoch is a summer noon; the calibration epoch is the
same site in autumn light, with the lake level moved, new bare ground and a
few trees felled. Both are rendered (``render``) from reflectance, texture,
hill-shading and cast shadows.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from novelmap.api import Configurable, MapData, MapInfo, World, WorldInfo, WorldSource
from novelmap_worlds.appearance import AUTUMN, SURVEY, blend
from novelmap_worlds.render import SCENE_PLANES, Painter, make_textures, paint
from novelmap_worlds.scene import CLASS_NAMES, Scene
from novelmap_worlds.site import build_site, make_changes, rasterise
from novelmap_worlds.strips import hold_in_blocks

#: One generator per part of the generator, spawned from the seed in this
#: order, so that e.g. changing the buildings' draws leaves the trees alone.
STREAMS = (
    "terrain",
    "trees",
    "roads",
    "buildings",
    "soil",
    "texture",
    "changes",
    "survey",
    "calibration",
)
BAND_NAMES = ("red", "green", "blue", "nir")


class SyntheticParams(BaseModel):
    """Parameters of the ``synthetic`` world."""

    model_config = ConfigDict(extra="forbid")

    seed: int = Field(
        0, ge=0, description="Seed of the whole map; the same seed gives the same bytes."
    )
    height: int = Field(
        3072, ge=64, le=16384, description="Map height in px (3072 = 24 cells of 128 px)."
    )
    width: int = Field(
        3072, ge=64, le=16384, description="Map width in px (3072 = 24 cells of 128 px)."
    )
    bands: Literal[3, 4] = Field(3, description="3: red, green, blue; 4: adds near-infrared.")
    water_fraction: float = Field(
        0.05,
        gt=0.0,
        le=0.3,
        description="Share of the map covered by the one lake in the survey epoch.",
    )
    tree_cover: float = Field(
        0.22, ge=0.02, le=0.6, description="Approximate share of the map under forest canopy."
    )
    calibration: bool = Field(
        True, description="Also generate the calibration epoch (another season)."
    )
    season_shift: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description="How far the calibration light and season move from summer noon to autumn (0: same look).",
    )
    lake_change: float = Field(
        -0.3,
        ge=-0.8,
        le=1.0,
        description="Relative change of the lake area in the calibration epoch (-0.3: a third smaller).",
    )
    bare_change: float = Field(
        0.02,
        ge=0.0,
        le=0.2,
        description="Share of the map that turns from meadow to bare ground in the calibration epoch.",
    )


def _for_painting(scene: Scene) -> tuple[Scene, np.ndarray]:
    """``scene`` with its planes moved into row blocks for painting, and its labels."""
    labels = scene.labels()
    hold_in_blocks(scene, SCENE_PLANES)
    return scene, labels


class SyntheticWorld(Configurable, WorldSource):
    """Generates the map on ``load()``; see the module docstring. Parameters as in
    ``SyntheticParams``, validated at construction."""

    Params = SyntheticParams

    def describe(self) -> WorldInfo:
        """From the parameters alone, nothing painted: the map is ``height`` x
        ``width`` with ``bands`` bands, and so is the calibration epoch when
        ``calibration`` is on. There is never a test map."""
        survey = MapInfo(self.height, self.width, self.bands)
        return WorldInfo(survey, CLASS_NAMES, survey if self.calibration else None, None)

    def load(self) -> World:
        seeds = np.random.SeedSequence(self.seed).spawn(len(STREAMS))
        rngs = {name: np.random.default_rng(s) for name, s in zip(STREAMS, seeds, strict=True)}
        shape = (self.height, self.width)
        site = build_site(rngs, shape, self.water_fraction, self.tree_cover)
        # Peak memory: the calibration scene is laid out first (it needs the
        # most temporaries), the layout goes before the textures come, and
        # the painter frees the rows of scenes and textures as it paints.
        epochs = []
        if self.calibration:
            changes = make_changes(rngs["changes"], site, self.lake_change, self.bare_change)
            look = blend(SURVEY, AUTUMN, self.season_shift)
            epochs.append((*_for_painting(rasterise(site, changes)), look, rngs["calibration"]))
            del changes
        scene = rasterise(site)
        del site
        epochs.insert(0, (*_for_painting(scene), SURVEY, rngs["survey"]))
        painters = [Painter(scene, look, rng, self.bands) for scene, _, look, rng in epochs]
        images = paint(painters, make_textures(rngs["texture"], shape, in_blocks=True))
        survey, *later = (
            MapData(image, labels) for image, (_, labels, _, _) in zip(images, epochs, strict=True)
        )
        return World(
            survey=survey,
            class_names=CLASS_NAMES,
            ignore_index=255,
            calibration=later[0] if later else None,
            band_names=BAND_NAMES[: self.bands],
            name=f"synthetic-{self.seed}",
        )
