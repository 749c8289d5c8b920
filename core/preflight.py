"""Checks before a run: everything the run would reject later, found before anything is written.

``validate`` and the start of ``run`` call :func:`preflight`. It builds the
plugins (cheap: parameters only), asks the world for its metadata
(``WorldSource.describe``: sizes, bands, which maps exist, without painting or
reading whole rasters where the format allows) and checks the config against
it: the grid fits every map, every mission's start cell is inside the grid,
the evaluation map exists, the bootstrap planner flies without a model. Once
training has started, a user mistake can no longer surface.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from novelmap.config import PipelineConfig
from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import MapInfo, Planner, WorldInfo, WorldSource, plugin_tags
from novelmap.mission.starts import mission_start
from novelmap.plugin_checks import guard, plugin_label
from novelmap.registry import Registry

#: Class ids 0..253: predictions are stored as uint8, with 255 for nodata and ignore.
MAX_CLASSES = 254


@dataclass(frozen=True)
class RunPlan:
    """What the checks found: the world source and its metadata, and the grid of each map."""

    source: WorldSource
    info: WorldInfo
    grid: Grid
    calibration_grid: Grid | None
    test_grid: Grid | None


def _grid(cfg: PipelineConfig, m: MapInfo) -> Grid | None:
    ms = cfg.missions
    try:
        return ms.grid_for(*m.shape)
    except UserError:
        return None


def physical_memory() -> int | None:
    """Bytes of memory this machine has, where the OS tells."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


#: Bytes per pixel of the whole-map arrays the evaluation keeps for the map it
#: scores, however that map is held: the int32 prediction and the ground truth
#: (uint8) of the grid's extent (``novelmap.mission.evaluation.evaluate_map``).
EVALUATION_BYTES_PER_PIXEL = 5


def map_bytes(m: MapInfo) -> int:
    """Memory a loaded map keeps: a float32 image and uint8 labels, each only where
    ``load()`` holds it in memory (a map read window by window keeps neither)."""
    per_pixel = (4 * m.bands if m.image_in_memory else 0) + (1 if m.labels_in_memory else 0)
    return m.height * m.width * per_pixel


def evaluation_bytes(m: MapInfo, grid: Grid | None) -> int:
    """Memory the evaluation's whole-map arrays take for map ``m`` (its grid's extent)."""
    h, w = (grid.rows * grid.cell_size, grid.cols * grid.cell_size) if grid else m.shape
    return h * w * EVALUATION_BYTES_PER_PIXEL


def preflight(cfg: PipelineConfig, registry: Registry) -> RunPlan:
    """Check ``cfg`` against its world; raise ``UserError`` listing every problem."""
    spec = registry.get("world", cfg.world.name)
    label = plugin_label(spec)
    with guard(label, "building the world source"):
        source = spec.build(cfg.world.params)
    with guard(label, "describe()"):
        info = source.describe()
    if not isinstance(info, WorldInfo):
        from novelmap.errors import PluginError

        raise PluginError(
            f"describe() returned a {type(info).__name__}; expected a WorldInfo", plugin=label
        )
    errors: list[str] = []
    ms, ev = cfg.missions, cfg.evaluation
    if len(info.class_names) > MAX_CLASSES:
        errors.append(
            f"world: {len(info.class_names)} classes; at most {MAX_CLASSES} are supported "
            "(predictions are stored as uint8 class ids, with 255 for nodata)"
        )
    if ms.margin > ms.cell_size:
        errors.append(
            f"missions.margin: {ms.margin} px is wider than a cell ({ms.cell_size} px); "
            "expected at most the cell size"
        )
    if ev.overlap > ms.cell_size:
        errors.append(
            f"evaluation.overlap: {ev.overlap} px is wider than a cell ({ms.cell_size} px); "
            "expected at most the cell size"
        )
    maps = {"survey": info.survey, "calibration": info.calibration, "test": info.test}
    grids = {role: _grid(cfg, m) for role, m in maps.items() if m is not None}
    too_small = [f"the {role} map ({_size(maps[role])})" for role, g in grids.items() if g is None]
    if too_small:
        errors.append(
            f"missions.cell_size: {ms.cell_size} px is larger than {' and '.join(too_small)}; "
            "expected at least one cell in every map"
        )
    grid, calibration_grid, test_grid = (grids.get(r) for r in ("survey", "calibration", "test"))
    needed = sum(map_bytes(m) for m in maps.values() if m is not None)
    scored = maps["test"] if ev.map == "test" else info.survey
    if scored is not None:
        needed += evaluation_bytes(scored, grids.get("test" if ev.map == "test" else "survey"))
    memory = physical_memory()
    if memory is not None and needed > memory:
        lazy = not all(m.in_memory for m in maps.values() if m is not None)
        skipped = ", not counting rasters read window by window" if lazy else ""
        errors.append(
            f"world: its maps ({_size(info.survey)} survey, {info.survey.bands} bands) need about "
            f"{needed / 2**30:.1f} GiB of memory (the float32 images and labels held in "
            f"memory{skipped}, and the evaluation's whole-map prediction), "
            f"more than this machine's {memory / 2**30:.1f} GiB"
        )
    for kind, m in (("calibration", info.calibration), ("test", info.test)):
        if m is not None and m.bands != info.survey.bands:
            errors.append(
                f"world: the {kind} map has {m.bands} bands, the survey {info.survey.bands}; "
                "expected the same"
            )
    if ev.map == "test" and info.test is None:
        errors.append(f"evaluation.map: 'test', but the {cfg.world.name} world has no test map")
    if grid is not None:
        errors.extend(_start_errors(cfg, grid))
    bootstrap_spec = registry.get("planner", ms.bootstrap_planner)
    with guard(plugin_label(bootstrap_spec), "building the planner"):
        bootstrap = bootstrap_spec.build()
    with guard(plugin_label(bootstrap_spec), "its tags"):
        # What is not a Planner at all is the flight's to refuse, not the preflight's.
        needs_model = isinstance(bootstrap, Planner) and plugin_tags(bootstrap).requires_novelty
    if needs_model:
        errors.append(
            f"missions.bootstrap_planner: {ms.bootstrap_planner!r} needs a novelty model, "
            "which mission 1 does not have; choose a planner that flies without one"
        )
    if errors:
        raise UserError(*errors)
    assert grid is not None
    return RunPlan(source, info, grid, calibration_grid, test_grid)


def _size(m: MapInfo) -> str:
    return f"{m.width} x {m.height} px"


def _start_errors(cfg: PipelineConfig, grid: Grid) -> list[str]:
    """Every start cell a mission would use, checked now (spread starts always fit)."""
    ms = cfg.missions
    if ms.start == "spread":
        return []
    try:
        for mission in range(
            1, min(ms.count, len(ms.start) if isinstance(ms.start, list) else 1) + 1
        ):
            mission_start(ms.start, ms.fixed_start, grid.shape, mission)
    except UserError as exc:
        return list(exc.lines)
    return []
