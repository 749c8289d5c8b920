"""How the site looks at one point in time: light and season.

Colours are reflectances in four bands, red, green, blue and near-infrared
(NIR); vegetation is dark in red, brighter in green and bright in NIR, water
is dark in NIR, which is what makes a fourth band worth having. The values are
hand-picked to look like an RGB orthomosaic and to overlap on purpose (dry
meadow and sand, gravel and sand, light crowns and lush grass, deep water and
shade) so that a segmenter has to use texture and context, not colour alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

Colour = tuple[float, float, float, float]  # R, G, B, NIR


@dataclass(frozen=True)
class Appearance:
    """Light and season of one epoch (all reflectances R, G, B, NIR)."""

    sun_azimuth: float  # degrees clockwise from north (up)
    sun_elevation: float  # degrees above the horizon
    ambient: float  # share of skylight in the light on a flat sunlit surface
    sky_tint: Colour  # colour of the skylight: shadows are bluish
    gain: Colour  # exposure and white balance of the camera
    haze: float  # additive veil
    grass_lush: Colour
    grass_dry: Colour
    dryness: float  # shifts meadows from lush (negative) to dry (positive)
    flowers: Colour
    species: tuple[Colour, ...]  # summer crowns, one per species
    autumn: tuple[Colour, ...]  # the same species in autumn
    autumn_progress: float  # 0 summer .. 1 every crown turned
    understory: Colour
    sand_dry: Colour
    sand_wet: Colour
    water_shallow: Colour
    water_deep: Colour
    glint: float  # strength of sun glint on wave crests
    asphalt: Colour
    marking: Colour
    gravel: Colour
    soil: Colour


SURVEY = Appearance(
    sun_azimuth=150.0,
    sun_elevation=58.0,
    ambient=0.38,
    sky_tint=(0.85, 0.95, 1.2, 0.8),
    gain=(1.0, 1.0, 1.0, 1.0),
    haze=0.015,
    grass_lush=(0.30, 0.45, 0.17, 0.64),
    grass_dry=(0.52, 0.51, 0.29, 0.46),
    dryness=-0.6,
    flowers=(0.88, 0.84, 0.55, 0.6),
    species=(
        (0.16, 0.28, 0.11, 0.60),  # broadleaf
        (0.26, 0.40, 0.16, 0.66),  # light broadleaf, close to lush grass
        (0.10, 0.20, 0.13, 0.42),  # conifer
        (0.29, 0.35, 0.19, 0.56),  # birch / willow, olive
    ),
    autumn=(
        (0.45, 0.30, 0.11, 0.38),
        (0.60, 0.50, 0.14, 0.42),
        (0.11, 0.20, 0.13, 0.32),  # conifers stay green
        (0.55, 0.45, 0.18, 0.40),
    ),
    autumn_progress=0.0,
    understory=(0.10, 0.16, 0.07, 0.30),
    sand_dry=(0.80, 0.72, 0.54, 0.56),
    sand_wet=(0.52, 0.47, 0.37, 0.34),
    water_shallow=(0.30, 0.42, 0.36, 0.08),
    water_deep=(0.05, 0.13, 0.19, 0.02),
    glint=0.7,
    asphalt=(0.27, 0.27, 0.29, 0.22),
    marking=(0.88, 0.88, 0.84, 0.80),
    gravel=(0.68, 0.62, 0.50, 0.55),
    soil=(0.50, 0.40, 0.29, 0.40),
)

#: The calibration epoch at full strength: an autumn afternoon, sun lower and
#: from the south-west, warmer and dimmer light, dry meadows, turning crowns.
AUTUMN = dataclasses.replace(
    SURVEY,
    sun_azimuth=215.0,
    sun_elevation=34.0,
    ambient=0.45,
    gain=(0.92, 0.84, 0.74, 0.85),
    haze=0.035,
    dryness=0.9,
    grass_lush=(0.33, 0.42, 0.18, 0.55),
    autumn_progress=0.8,
    water_shallow=(0.28, 0.36, 0.28, 0.07),
    water_deep=(0.06, 0.11, 0.12, 0.02),
    glint=1.0,
    soil=(0.44, 0.35, 0.26, 0.36),
)


def blend(a: Appearance, b: Appearance, t: float) -> Appearance:
    """Every number of ``a`` moved a share ``t`` of the way to ``b``."""

    def mix(x, y):
        if isinstance(x, tuple):
            return tuple(mix(u, v) for u, v in zip(x, y, strict=True))
        return float(x + (y - x) * t)

    return Appearance(
        **{f.name: mix(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a)}
    )


def as_array(colour: Colour | tuple[Colour, ...]) -> np.ndarray:
    return np.asarray(colour, dtype=np.float32)
