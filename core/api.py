"""The plugin API: the one module a novelmap plugin imports novelmap from.

A plugin (a world, segmenter, novelty estimator, planner or acquisition rule, built in or from
its own distribution) imports from novelmap only ``novelmap.api``, and in its
tests also ``novelmap.testing`` (the conformance kit). The built-in plugins
under ``plugins/`` and the example plugins under ``examples/`` are held to
this by ``tests/test_layering.py``. ``docs/plugins.md`` ("The plugin API")
documents every name.

Stability promise: the names in ``__all__`` are the plugin API. They change
only compatibly (new optional arguments, new names); removing one, or
changing one so that a plugin using it as documented breaks, first goes
through a release in which the old form still works and warns with a
``DeprecationWarning``. Everything else in ``novelmap`` (every other module,
and any name of this one that ``__all__`` does not list) is internal: it may
change or go in any release, without notice.

The names that need torch (the embedding helpers and the device choice) are
imported on first use, so that a planner or world plugin does not pay for
importing torch; so are the matrix executor's (``Executor`` and the values it
exchanges, for a ``novelmap_register_executors`` plugin), which belong to the
experiment application that the kernel never imports unasked.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from novelmap.errors import UserError
from novelmap.geo.grid import Grid, manhattan, nearest_unvisited, straight_path
from novelmap.geo.windowed import (
    RasterSource,
    Validity,
    Window,
    WindowedRaster,
    any_labelled,
    sample_shape,
    windowed_min_bytes,
)
from novelmap.hookspecs import hookimpl
from novelmap.interfaces import (
    DIRECTIONS,
    AcquisitionRule,
    AcquisitionTags,
    Candidates,
    Cell,
    EpochCallback,
    LabelledPool,
    MapData,
    MapInfo,
    MissionMemory,
    MissionSpec,
    NoveltyEstimator,
    NoveltyTags,
    Observation,
    Planner,
    PlannerTags,
    Segmenter,
    SegmenterTags,
    World,
    WorldInfo,
    WorldSource,
    plugin_tags,
)
from novelmap.mission.annotation import spread_along_path
from novelmap.params import Configurable
from novelmap.rundir.records import MissionRecord
from novelmap.threads import torch_threads

if TYPE_CHECKING:
    from novelmap.device import DEVICE_NAMES, resolve_device
    from novelmap.embedding import (
        EmbeddingParams,
        PatchEmbeddingEstimator,
        PooledEmbeddingParams,
        check_images,
        embed_patches,
        pool_patch_grid,
    )
    from novelmap.experiments.executors import (
        Executor,
        RunFunction,
        RunOutcome,
        RunTask,
        execute_run,
    )

#: Names imported on first use (their modules import torch, or are the experiment
#: application's, which the kernel never imports unasked), by the module holding them.
_LAZY = {
    "PatchEmbeddingEstimator": "novelmap.embedding",
    "EmbeddingParams": "novelmap.embedding",
    "PooledEmbeddingParams": "novelmap.embedding",
    "check_images": "novelmap.embedding",
    "embed_patches": "novelmap.embedding",
    "pool_patch_grid": "novelmap.embedding",
    "DEVICE_NAMES": "novelmap.device",
    "resolve_device": "novelmap.device",
    "Executor": "novelmap.experiments.executors",
    "RunTask": "novelmap.experiments.executors",
    "RunOutcome": "novelmap.experiments.executors",
    "RunFunction": "novelmap.experiments.executors",
    "execute_run": "novelmap.experiments.executors",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__all__ = [
    # registering: the hooks' marker and the parameters base class
    "hookimpl",
    "Configurable",
    # errors
    "UserError",
    # the interfaces and the values they exchange
    "WorldSource",
    "World",
    "WorldInfo",
    "MapData",
    "MapInfo",
    "Segmenter",
    "EpochCallback",
    "NoveltyEstimator",
    "LabelledPool",
    "Planner",
    "MissionSpec",
    "MissionMemory",
    "Observation",
    "Cell",
    "DIRECTIONS",
    "MissionRecord",
    "AcquisitionRule",
    "AcquisitionTags",
    "NoveltyTags",
    "PlannerTags",
    "SegmenterTags",
    "plugin_tags",
    "Candidates",
    "spread_along_path",
    # grid geometry, for planners
    "Grid",
    "manhattan",
    "straight_path",
    "nearest_unvisited",
    # embedding-based novelty estimators
    "PatchEmbeddingEstimator",
    "EmbeddingParams",
    "PooledEmbeddingParams",
    "check_images",
    "embed_patches",
    "pool_patch_grid",
    # torch devices
    "DEVICE_NAMES",
    "resolve_device",
    "torch_threads",
    # lazy map arrays, for worlds larger than memory
    "WindowedRaster",
    "RasterSource",
    "Validity",
    "Window",
    "windowed_min_bytes",
    "sample_shape",
    "any_labelled",
    # matrix executors (novelmap_register_executors), imported on first use
    "Executor",
    "RunTask",
    "RunOutcome",
    "RunFunction",
    "execute_run",
]
