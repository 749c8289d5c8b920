"""Figures and one Markdown page from stored results: ``novelmap report DIR``.

``DIR`` is a matrix directory (``matrix.json``) or one run directory. The
report reads the run store only, never runs a pipeline; the ground truth comes
from loading each run's world through the registry. Written into
``DIR/report/`` (or ``out``):

* ``miou.png``: mIoU over missions and over labelled images, one line per
  method with its 95 % confidence band over seeds (min-max whiskers for a
  method of two runs, ``MIN_RUNS_FOR_T``) (the paper's Fig. 4); a
  ceiling arm (every survey cell labelled, see ``novelmap.experiments.references``)
  is a dashed horizontal line at its mean final mIoU with its interval as a
  band, labelled "ceiling", and the random pool and random walk are curves
  marked as such in the legend;
* ``maps_mission<N>.png``: per method (its first complete run), after
  mission N: the cells visited in mission N over the map, the predicted map,
  the ground truth and the novelty over the whole site, with mission N's path
  (the paper's Fig. 5);
* ``novel_cell_mission<N>.png``: per method, the most novel cell the drone
  visited in mission N as the planner saw it, with the heatmap's mean gradient
  as an arrow (the paper's Figs. 1 and 3);
* ``report.md``, which ties them together with the summary tables, and with
  ``html`` (``--html``) ``report.html``, the same page as one self-contained
  file (figures embedded, no other file or network needed).

The report writes only into its output directory and never changes a file of
a run. For a matrix, a damaged run (one that does not read back, see
``novelmap.experiments.summary``) is named through ``warn`` and left out, like a run that
is not complete; a matrix none of whose complete runs reads back, or one run
directory that is damaged, is a ``UserError`` (``DamagedRunError``) before
anything is written.

Every map panel is drawn in grid coordinates (cell ``(row, col)`` centred on
``x = col, y = row``), the convention of ``novelmap.experiments.path_render``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from novelmap.config import EvaluationConfig, MissionsConfig
from novelmap.errors import UserError
from novelmap.experiments.matrix import MATRIX_JSON, canonical, is_run_dir
from novelmap.experiments.path_render import plot_path
from novelmap.experiments.references import CEILING, RANDOM_POOL, RANDOM_WALK
from novelmap.experiments.summary import (
    NOT_AVAILABLE,
    Method,
    RunData,
    Summary,
    Warn,
    check_runs,
    check_target,
    group_methods,
    load_runs,
    markdown_tables,
    mean_interval,
    method_reference,
    revisited_cells,
    summarize_runs,
)
from novelmap.geo.grid import Grid
from novelmap.geo.palette import class_palette, colour_lookup, ignore_colour
from novelmap.interfaces import Cell, MapData
from novelmap.mission.heatmap import cell_novelty, heatmap_gradient
from novelmap.mission.scoring import cell_heatmap
from novelmap.registry import Registry, get_registry
from novelmap.rundir.results import MARKER, RUN_JSON, write_text

#: Maps are block-averaged to at most this many pixels a side before plotting.
MAX_MAP_PX = 800
DPI = 110


@dataclass
class Series:
    """What one line of the report stands for: a method and the runs it pools."""

    label: str
    runs: list[RunData]
    colour: Any
    #: The reference arm the method is (``novelmap.experiments.references``), or ``None``.
    reference: str | None = None
    linestyle: Any = "-"
    marker: str = "o"

    @property
    def whiskers(self) -> bool:
        """Few runs (2 to ``MIN_RUNS_FOR_T - 1``): min-max whiskers, not a t band."""
        return 1 < len(self.runs) < MIN_RUNS_FOR_T


def method_colours(n: int) -> list[Any]:
    """One colour per method, the same in every figure of a report: tab10's ten, in
    turn (tab20's pale halves are hard to tell from their dark ones); past ten methods
    :func:`method_styles` tells those that share a colour apart."""
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % cmap.N) for i in range(n)]


#: Line style and marker of each round of ten methods (a method's colour is tab10's i % 10).
_STYLES = [("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"), ((0, (5, 1, 1, 1)), "v")]


def method_styles(n: int) -> list[tuple[Any, str]]:
    """``(linestyle, marker)`` per method: solid with circles for the first ten, then
    another pair for each further ten, so no two of 50 methods look alike."""
    return [_STYLES[(i // 10) % len(_STYLES)] for i in range(n)]


#: Below this many runs, a method's spread is drawn as min-max whiskers: a Student-t
#: interval of two runs is 12.7 standard errors wide and says little.
MIN_RUNS_FOR_T = 3


# -- loading --------------------------------------------------------------------------


class _Worlds:
    """Loads each distinct world once: a report often draws many runs of one world."""

    def __init__(self, registry: Registry) -> None:
        self.registry = registry
        self._cache: dict[str, Any] = {}

    def get(self, config: dict[str, Any]):
        ref = config.get("world") or {}
        key = canonical(ref)
        if key not in self._cache:
            self._cache[key] = self.registry.build(
                "world", ref["name"], ref.get("params") or {}
            ).load()
        return self._cache[key]


def _grid(world, config: dict[str, Any]) -> Grid:
    """The survey's grid, as the run cut it (the config's defaults from its model)."""
    return MissionsConfig.model_validate(config.get("missions") or {}).grid_for(*world.survey.shape)


def _evaluated(world, config: dict[str, Any]) -> tuple[MapData, Grid]:
    """The map the run's mIoU and saved predictions are of, and its own grid."""
    evaluation = EvaluationConfig.model_validate(config.get("evaluation") or {})
    data = world.test if evaluation.map == "test" and world.test is not None else world.survey
    missions = MissionsConfig.model_validate(config.get("missions") or {})
    return data, missions.grid_for(*data.shape)


def _mission_of(run: RunData, mission: int) -> int:
    return max(1, min(mission, len(run.records)))


# -- pictures of maps ------------------------------------------------------------------------


def _grid_area(array: np.ndarray, grid: Grid, fill: float) -> np.ndarray:
    """``array`` cut or padded to the pixels the grid covers (what the pipeline predicts)."""
    h, w = grid.rows * grid.cell_size, grid.cols * grid.cell_size
    out = np.full((h, w) + array.shape[2:], fill, dtype=array.dtype)
    sh, sw = min(h, array.shape[0]), min(w, array.shape[1])
    out[:sh, :sw] = array[:sh, :sw]
    return out


def _step(shape: tuple[int, ...]) -> int:
    return max(1, math.ceil(max(shape[:2]) / MAX_MAP_PX))


def rgb_image(image: np.ndarray) -> np.ndarray:
    """The first three bands as RGB (one band as grey), block-averaged for display."""
    bands = image[..., :3] if image.shape[-1] >= 3 else np.repeat(image[..., :1], 3, axis=-1)
    k = _step(bands.shape)
    h, w = (bands.shape[0] // k) * k, (bands.shape[1] // k) * k
    small = bands[:h, :w].reshape(h // k, k, w // k, k, 3).mean(axis=(1, 3)) if k > 1 else bands
    return np.clip(small, 0.0, 1.0)


def label_image(
    labels: np.ndarray,
    class_names: Sequence[str],
    ignore_index: int,
    class_colours: Sequence[Sequence[int] | None] | None = None,
) -> np.ndarray:
    """Class ids in the world's class colours (``novelmap.geo.palette.class_palette``:
    ``class_colours`` is ``World.class_colours``); ignored pixels in the ignore colour."""
    lut = colour_lookup(class_palette(class_names, class_colours)).astype(np.float64) / 255.0
    k = _step(labels.shape)
    ids = np.asarray(labels[k // 2 :: k, k // 2 :: k] if k > 1 else labels).astype(np.int64)
    ids = np.where((ids < 0) | (ids > 255) | (ids == ignore_index), 255, ids)
    return lut[ids]


def _show(ax, picture: np.ndarray, grid: Grid, **kwargs):
    extent = (-0.5, grid.cols - 0.5, grid.rows - 0.5, -0.5)
    return ax.imshow(picture, extent=extent, interpolation="nearest", **kwargs)


def _shade_cells(
    ax, cells: Sequence[tuple[int, int]], colour: str = "white", alpha: float = 0.45
) -> None:
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    squares = [Rectangle((c - 0.5, r - 0.5), 1.0, 1.0) for r, c in cells]
    ax.add_collection(PatchCollection(squares, facecolor=colour, edgecolor="none", alpha=alpha))


def _tidy(ax) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_xlabel("")
    ax.set_ylabel("")


def _class_legend(fig, class_names: Sequence[str], class_colours=None) -> None:
    from matplotlib.patches import Patch

    palette = class_palette(class_names, class_colours)
    handles = [
        Patch(color=np.asarray(c) / 255.0, label=n)
        for n, c in zip(class_names, palette, strict=True)
    ]
    handles.append(Patch(color=np.asarray(ignore_colour(palette)) / 255.0, label="ignore"))
    fig.legend(
        handles=handles, loc="outside lower center", ncol=min(len(handles), 8), frameon=False
    )


# -- figures ------------------------------------------------------------------------------------


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _curve(
    runs: Sequence[RunData], x_key: str | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean curve and its band over ``runs``: x (mission or mean labelled images), mean, low, high."""
    missions = max(len(r.records) for r in runs)
    xs, mean, low, high = [], [], [], []
    for k in range(missions):
        recs = [r.records[k] for r in runs if len(r.records) > k]
        low_k, high_k, miou = _spread([rec.get("miou") for rec in recs], len(runs))
        if miou is None:
            continue
        xs.append(k + 1 if x_key is None else float(np.mean([rec[x_key] for rec in recs])))
        mean.append(miou.mean)
        low.append(low_k)
        high.append(high_k)
    return np.array(xs), np.array(mean), np.array(low), np.array(high)


def _spread(values: Sequence[float | None], n_runs: int):
    """``(low, high, interval)`` of ``values``: the t interval, or min and max when the
    method has fewer than ``MIN_RUNS_FOR_T`` runs; the mean twice for one value."""
    miou = mean_interval(values)
    if miou is None:
        return None, None, None
    if n_runs < MIN_RUNS_FOR_T:
        finite = [v for v in values if v is not None and math.isfinite(v)]
        return min(finite), max(finite), miou
    if miou.low is None:
        return miou.mean, miou.mean, miou
    return miou.low, miou.high, miou


#: How the legend names a reference arm drawn as a curve.
_REFERENCE_NAMES = {RANDOM_POOL: "random pool", RANDOM_WALK: "random walk"}


def _legend_label(s: Series, ceilings: int) -> str:
    n = f"n={len(s.runs)}" + (", min–max" if s.whiskers else "")
    if s.reference == CEILING:
        return f"ceiling ({n})" if ceilings == 1 else f"ceiling: {s.label} ({n})"
    if s.reference in _REFERENCE_NAMES:
        return f"{s.label} [{_REFERENCE_NAMES[s.reference]}] ({n})"
    return f"{s.label} ({n})"


def _plot_ceiling(axes, s: Series, label: str) -> None:
    """The ceiling as a dashed line at its mean final mIoU, its interval as a band."""
    low, high, final = _spread([r.records[-1].get("miou") for r in s.runs], len(s.runs))
    if final is None:
        return
    for ax in axes:
        ax.axhline(final.mean, color=s.colour, linestyle="--", linewidth=1.5, label=label)
        if high > low:
            low, high = max(low, 0.0), min(high, 1.0)
            ax.axhspan(low, high, color=s.colour, alpha=0.12, linewidth=0)


def plot_miou(series: Sequence[Series], path: Path) -> Path:
    """mIoU over missions and over labelled images, with 95 % bands (Fig. 4)."""
    miou_figure(series).savefig(path)
    return path


def miou_figure(series: Sequence[Series]):
    """The figure :func:`plot_miou` saves."""
    fig = _figure(11.0, 4.4)
    axes = fig.subplots(1, 2)
    ceilings = sum(1 for s in series if s.reference == CEILING)
    for s in series:
        if s.reference == CEILING:
            # One mission of every cell: a level to reach, not a curve (and its x, the
            # whole survey, would squeeze every other curve to the left).
            _plot_ceiling(axes, s, _legend_label(s, ceilings))
            continue
        for ax, x_key in zip(axes, (None, "labelled_images"), strict=True):
            x, mean, low, high = _curve(s.runs, x_key)
            ax.plot(
                x,
                mean,
                marker=s.marker,
                markersize=4,
                color=s.colour,
                linestyle=s.linestyle,
                label=_legend_label(s, ceilings),
            )
            # mIoU lives in [0, 1]; a t interval of few seeds reaches past it.
            low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
            if s.whiskers:
                # Two runs: their range as whiskers, not a band of t's 12.7 standard errors.
                ax.errorbar(
                    x,
                    mean,
                    yerr=np.vstack([mean - low, high - mean]).clip(min=0.0),
                    fmt="none",
                    ecolor=s.colour,
                    elinewidth=1.0,
                    capsize=3,
                )
            elif len(s.runs) > 1:
                ax.fill_between(x, low, high, color=s.colour, alpha=0.18, linewidth=0)
    axes[0].set_xlabel("mission")
    axes[0].xaxis.get_major_locator().set_params(integer=True)
    axes[1].set_xlabel("labelled images (mean over runs)")
    for ax in axes:
        ax.set_ylabel("mIoU on the whole map")
        ax.grid(alpha=0.3)
    axes[0].set_title("mIoU after each mission")
    axes[1].set_title("mIoU against annotation effort")
    handles, labels = axes[0].get_legend_handles_labels()
    many = len(labels) > 9  # e.g. every acquisition rule on two planners, and the references
    font_pt = 8.0 if many else 10.0
    ncol = _legend_columns(labels, fig.get_figwidth(), font_pt, 4 if many else 3)
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=ncol,
        frameon=False,
        fontsize="small" if many else None,
    )
    # The legend takes its rows from the axes' height: grow the figure by them instead,
    # so that long axis labels are not cut (about 1.4 lines of the font per row).
    rows = -(-len(labels) // ncol)
    fig.set_figheight(fig.get_figheight() + rows * 1.4 * font_pt / 72)
    return fig


def _wrapped(label: str, width: int = 48) -> str:
    """A method's label in lines that fit a map panel's title (at its commas)."""
    import textwrap

    return "\n".join(textwrap.wrap(label, width, break_long_words=False, break_on_hyphens=False))


def _legend_columns(labels: Sequence[str], width_in: float, font_pt: float, most: int) -> int:
    """As many legend columns as fit the figure's width with the longest label (a
    character about 0.55 em wide, 40 pt for the marker and the gap), at most ``most``."""
    longest = max((len(label) for label in labels), default=1)
    fit = int(width_in * 72 // (0.55 * font_pt * longest + 40))
    return max(1, min(len(labels), most, fit))


def plot_mission_maps(series: Sequence[Series], mission: int, worlds: _Worlds, path: Path) -> Path:
    """Per method after ``mission``: path over the map, prediction, truth, novelty (Fig. 5)."""
    fig = _figure(15.0, 3.9 * len(series) + 1.0)
    axes = fig.subplots(len(series), 4, squeeze=False)
    legend: tuple = ((), None)
    for row, s in zip(axes, series, strict=True):
        run = s.runs[0]
        n = _mission_of(run, mission)
        world = worlds.get(run.config)
        grid = _grid(world, run.config)
        truth_map, truth_grid = _evaluated(world, run.config)
        flown = run.path(n)["path"]
        earlier = [tuple(c) for m in range(1, n) for c in run.collected(m)]
        maps = run.maps(n) if run.has_maps(n) else {}
        legend = (world.class_names, world.class_colours)

        _show(row[0], rgb_image(_grid_area(world.survey.image, grid, 0.0)), grid)
        _shade_cells(row[0], earlier)
        plot_path(row[0], flown, grid.shape)
        row[0].set_title(
            f"{_wrapped(s.label)}\nmission {n}: path (earlier labels shaded)", fontsize=9
        )
        if "prediction" in maps:
            pred = label_image(
                maps["prediction"], world.class_names, world.ignore_index, world.class_colours
            )
            _show(row[1], pred, truth_grid)
        row[1].set_title(f"prediction after mission {n}", fontsize=9)
        truth = _grid_area(truth_map.labels, truth_grid, world.ignore_index)
        _show(
            row[2],
            label_image(truth, world.class_names, world.ignore_index, world.class_colours),
            truth_grid,
        )
        row[2].set_title("ground truth", fontsize=9)
        novelty = maps.get("patch_novelty", maps.get("cell_novelty"))
        if novelty is not None:
            image = plot_path(
                row[3], flown, grid.shape, background=np.asarray(novelty, dtype=np.float32)
            )
            fig.colorbar(image, ax=row[3], shrink=0.8, label="novelty")
        row[3].set_title(f"novelty after mission {n}\n(what mission {n + 1} plans on)", fontsize=9)
        for ax in row:
            _tidy(ax)
            if not ax.has_data():
                ax.text(
                    0.5,
                    0.5,
                    "not stored\n(output.save_maps: false)",
                    ha="center",
                    va="center",
                    transform=ax.transAxes,
                )
    _class_legend(fig, *legend)
    fig.savefig(path)
    return path


def most_novel_visit(run: RunData, mission: int) -> tuple[tuple[int, int], np.ndarray] | None:
    """The visited cell of ``mission`` with the highest novelty under the model it flew
    with (mission - 1's maps), and that model's whole patch field; ``None`` without one."""
    if mission < 2 or not run.has_maps(mission - 1):
        return None
    maps = run.maps(mission - 1)
    if "patch_novelty" not in maps or "cell_novelty" not in maps:
        return None
    novelty = maps["cell_novelty"]
    visited = dict.fromkeys(tuple(c) for c in run.path(mission)["path"])
    cell = max(visited, key=lambda c: float(novelty[c]))
    return cell, np.asarray(maps["patch_novelty"], dtype=np.float32)


def plot_novel_cells(
    series: Sequence[Series], mission: int, worlds: _Worlds, path: Path
) -> Path | None:
    """Per method: the most novel visited cell, its labels, its heatmap and gradient (Figs. 1, 3)."""
    picks = []
    for s in series:
        run = s.runs[0]
        n = max(2, _mission_of(run, mission))
        found = most_novel_visit(run, n) if n <= len(run.records) else None
        if found is not None:
            picks.append((s, run, n, *found))
    if not picks:
        return None
    fig = _figure(11.0, 3.7 * len(picks) + 1.0)
    axes = fig.subplots(len(picks), 3, squeeze=False)
    legend: tuple = ((), None)
    for row, (s, run, n, cell, field) in zip(axes, picks, strict=True):
        world = worlds.get(run.config)
        grid = _grid(world, run.config)
        legend = (world.class_names, world.class_colours)
        heat = cell_heatmap(field, grid.shape, Cell(*cell)).astype(np.float64)
        d_row, d_col = heatmap_gradient(heat)
        row[0].imshow(rgb_image(grid.cell_image(world.survey, cell)), interpolation="nearest")
        row[0].set_title(f"{_wrapped(s.label)}\nmission {n}, cell {cell}: image", fontsize=9)
        labels = grid.cell_labels(world.survey, cell, world.ignore_index)
        row[1].imshow(
            label_image(labels, world.class_names, world.ignore_index, world.class_colours),
            interpolation="nearest",
        )
        row[1].set_title("ground truth", fontsize=9)
        vmin, vmax = float(np.nanmin(field)), float(np.nanmax(field))
        image = row[2].imshow(heat, cmap="magma", vmin=vmin, vmax=vmax, interpolation="nearest")
        _gradient_arrow(row[2], heat, vmax - vmin, d_row, d_col)
        row[2].set_title(
            f"heatmap: D = {cell_novelty(heat):.3f}, gradient ({d_row:+.3f}, {d_col:+.3f})",
            fontsize=9,
        )
        fig.colorbar(image, ax=row[2], shrink=0.8, label=f"novelty (model after mission {n - 1})")
        for ax in row:
            _tidy(ax)
    _class_legend(fig, *legend)
    fig.savefig(path)
    return path


def _gradient_arrow(ax, heat: np.ndarray, field_range: float, d_row: float, d_col: float) -> None:
    """The mean gradient as an arrow from the heatmap's centre.

    Its length grows with the gradient, reaching 45 % of the heatmap's side
    for a ramp that climbs the whole map's novelty range across the cell; it
    never drops below 15 % so that the direction stays visible.
    """
    norm = math.hypot(d_row, d_col)
    if norm == 0 or not math.isfinite(norm):
        return
    h, w = heat.shape
    side = min(h, w)
    full_ramp = field_range / max(side - 1, 1)
    length = side * (0.15 + 0.30 * min(1.0, norm / full_ramp if full_ramp > 0 else 1.0))
    centre = ((w - 1) / 2, (h - 1) / 2)
    tip = (centre[0] + length * d_col / norm, centre[1] + length * d_row / norm)
    ax.annotate(
        "",
        xy=tip,
        xytext=centre,
        arrowprops={
            "arrowstyle": "-|>,head_width=0.5,head_length=0.8",
            "color": "#39d0ff",
            "lw": 3,
        },
    )


# -- the page ----------------------------------------------------------------------------------------


def _series_of_matrix(
    directory: Path, target: float, warn: Warn | None
) -> tuple[list[Series], dict[str, Any], Summary]:
    meta, runs = load_runs(directory)
    found = check_runs(runs, warn)
    methods: list[Method] = [m for m in group_methods(runs) if m.runs]
    if not methods:
        if found:
            raise UserError(
                f"{directory}: nothing to report on: all {len(found)} complete runs are "
                "damaged and were left out"
            )
        raise UserError(f"{directory}: no complete run to report on yet")
    summary = summarize_runs(directory, meta, runs, target)
    colours, styles = method_colours(len(methods)), method_styles(len(methods))
    series = [
        Series(m.label, m.runs, c, method_reference(m.runs), linestyle, marker)
        for m, c, (linestyle, marker) in zip(methods, colours, styles, strict=True)
    ]
    return series, meta, summary


def _series_of_run(directory: Path) -> list[Series]:
    run = RunData(directory.name, directory)
    if not run.records:  # a damaged metrics.jsonl raises here: one line, nothing written
        raise UserError(f"{directory}: the run has no finished mission yet")
    run.check()
    label = f"{run.planner} + {(run.config.get('novelty') or {}).get('name', '?')}"
    return [Series(label, [run], method_colours(1)[0], run.reference)]


#: The mission the map figures show unless told.
DEFAULT_MISSION = 3


def write_report(
    directory: str | Path,
    mission: int | None = None,
    out: str | Path | None = None,
    target: float = 0.5,
    registry: Registry | None = None,
    warn: Warn | None = None,
    html: bool = False,
) -> Path:
    """Draw every figure and write ``report.md``; returns its path. With ``html``,
    ``report.html`` too: the same page in one self-contained file
    (``novelmap.experiments.report_html``).

    Everything is read and checked before the output directory is made, so a
    report that fails on its input writes nothing. ``warn`` is told each
    damaged run of a matrix, which is left out. ``mission`` is the mission the
    map figures show: by default 3, or a single run's last when it has fewer; a
    single run is refused a mission it has not committed, while a matrix shows
    a run with fewer missions at its last.
    """
    directory = Path(directory)
    if mission is not None and mission < 1:
        raise UserError(f"--mission: expected a mission number >= 1, got {mission}")
    check_target(target)
    is_matrix = (directory / MATRIX_JSON).is_file()
    if not is_matrix and not is_run_dir(directory):
        raise UserError(
            f"{directory}: neither a matrix directory ({MATRIX_JSON}) nor a run directory "
            f"({MARKER} or {RUN_JSON})"
        )
    if is_matrix:
        series, meta, summary = _series_of_matrix(directory, target, warn)
    else:
        series, meta, summary = _series_of_run(directory), {}, None
        committed = len(series[0].runs[0].records)
        if mission is None:
            mission = min(DEFAULT_MISSION, committed)
        elif mission > committed:
            raise UserError(
                f"--mission {mission}: {directory} has {committed} committed mission(s); "
                f"choose one of 1 to {committed}"
            )
    if mission is None:
        mission = DEFAULT_MISSION
    out = Path(out) if out is not None else directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    worlds = _Worlds(registry or get_registry())

    figures = [plot_miou(series, out / "miou.png")]
    figures.append(plot_mission_maps(series, mission, worlds, out / f"maps_mission{mission}.png"))
    figures.append(
        plot_novel_cells(series, mission, worlds, out / f"novel_cell_mission{mission}.png")
    )
    page = _page(directory, out, series, mission, figures, summary, meta.get("description") or "")
    report = out / "report.md"
    write_text(report, page)
    if html:
        from novelmap.experiments.report_html import markdown_to_html

        title = f"Report on {directory}"
        write_text(out / "report.html", markdown_to_html(page, out, title))
    return report


def _page(
    directory: Path,
    out: Path,
    series: list[Series],
    mission: int,
    figures: list[Path | None],
    summary: Summary | None,
    description: str,
) -> str:
    miou_png, maps_png, cell_png = figures
    lines = [f"# Report on {directory}", ""]
    if description:
        lines += [description, ""]
    n_runs = sum(len(s.runs) for s in series)
    lines += [f"{len(series)} method(s), {n_runs} complete run(s).", ""]
    if summary is not None and summary.damaged:
        names = ", ".join(summary.damaged)
        lines += [f"Left out, damaged ({len(summary.damaged)}): {names}", ""]
    lines += [
        "## mIoU",
        "",
        f"![mIoU over missions and labelled images]({miou_png.relative_to(out)})",
        "",
        "Mean over each method's runs; the band is the 95 % Student-t confidence interval, cut to "
        f"[0, 1] (none for a single run; a method of fewer than {MIN_RUNS_FOR_T} runs has "
        "whiskers from its lowest to its highest run instead, marked min–max). Right: against the mean number of labelled images after each mission. "
        "A ceiling arm (trained on every survey cell) is the dashed line at its mean final mIoU, its "
        "band the interval; the random pool and random walk are marked in the legend.",
        "",
        f"## The map after mission {mission}",
        "",
        f"![paths, predictions, ground truth and novelty]({maps_png.relative_to(out)})",
        "",
        "One row per method (its first run). Left to right: the mission's path over the map, with the "
        "cells labelled in earlier missions shaded and the cells visited outlined; the segmenter's "
        "prediction after retraining; the ground truth; the novelty of every patch under the model "
        "refitted after the mission, with the same path. A run with fewer missions shows its last.",
        "",
    ]
    if cell_png is not None:
        lines += [
            f"## What the drone saw: the most novel cell of mission {max(2, mission)}",
            "",
            f"![most novel visited cell]({cell_png.relative_to(out)})",
            "",
            "The visited cell whose novelty was highest under the model the mission flew with (refitted "
            "after the previous mission): its image, its ground truth and its patch heatmap, on the colour "
            "scale of the whole map. The arrow is the heatmap's mean gradient, which the planner follows "
            "towards more novelty: its direction, and a length that grows with its size (values in the title).",
            "",
        ]
    else:
        lines += [
            "No novelty heatmaps to show: they need a mission after the first and stored maps.",
            "",
        ]
    if summary is not None:
        lines += ["## Tables", "", *markdown_tables(summary)]
        lines += [
            "Definitions and the CSV: `novelmap summarize` writes `summary.md` and `summary.csv`.",
            "",
        ]
    else:
        lines += ["## Missions", "", *_run_table(series[0].runs[0])]
    return "\n".join(lines)


def _run_table(run: RunData) -> list[str]:
    lines = [
        "| mission | planner | labelled images | mIoU | alpha | beta | cells re-flown |",
        "|---|---|---|---|---|---|---|",
    ]
    for r, revisited in zip(run.records, revisited_cells(run.records), strict=True):
        cells = [r.get("miou"), r.get("alpha"), r.get("beta")]
        text = [f"{v:.3f}" if isinstance(v, int | float) else "–" for v in cells]
        # Records written before the field existed lack it.
        text.append(NOT_AVAILABLE if revisited is None else f"{revisited:.0f}")
        lines.append(
            f"| {r['mission']} | {r.get('planner', '')} | {r.get('labelled_images', '')} | "
            + " | ".join(text)
            + " |"
        )
    return lines + [""]
