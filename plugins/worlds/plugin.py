"""Hook implementations of the worlds plugin: ``synthetic`` (the default), ``rit18``, ``orthomosaic``."""

from __future__ import annotations

from novelmap.api import hookimpl
from novelmap_worlds.orthomosaic import OrthomosaicWorld
from novelmap_worlds.rit18 import Rit18World
from novelmap_worlds.synthetic import SyntheticWorld


@hookimpl
def novelmap_register_worlds(register) -> None:
    register(
        "synthetic",
        SyntheticWorld,
        description="Seeded park by a lake in two seasons: 5 classes, one lake, generated in seconds.",
    )
    register(
        "rit18",
        Rit18World,
        description="RIT-18 multispectral orthomosaics from rit18_data.mat, with the paper's class merges.",
    )
    register(
        "orthomosaic",
        OrthomosaicWorld,
        description="Any image raster (TIFF, PNG, JPEG) with a class-id or colour-coded label raster.",
    )
