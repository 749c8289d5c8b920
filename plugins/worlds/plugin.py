"""Hook implementations of the worlds plugin: ``synthetic`` (the default), ``rit18``, ``orthomosaic``."""

from __future__ import annotations

from novelmap import hookimpl
from novelmap_worlds.orthomosaic import OrthomosaicParams, OrthomosaicWorld
from novelmap_worlds.rit18 import Rit18Params, Rit18World
from novelmap_worlds.synthetic import SyntheticParams, SyntheticWorld


@hookimpl
def novelmap_register_worlds(register) -> None:
    register(
        "synthetic",
        SyntheticWorld,
        params=SyntheticParams,
        description="Seeded park by a lake in two seasons: 5 classes, one lake, generated in seconds.",
    )
    register(
        "rit18",
        Rit18World,
        params=Rit18Params,
        description="RIT-18 multispectral orthomosaics from rit18_data.mat, with the paper's class merges.",
    )
    register(
        "orthomosaic",
        OrthomosaicWorld,
        params=OrthomosaicParams,
        description="Any image raster (TIFF, PNG, JPEG) with a class-id or colour-coded label raster.",
    )
