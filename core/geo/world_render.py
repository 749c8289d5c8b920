"""A picture of a world: image, label map with legend and grid, other epoch.

``render_world_png`` is what ``novelmap world CONFIG --png FILE`` draws; it is
meant for a person checking that a world looks right, so the maps are
block-averaged to about ``MAX_PANEL_PX`` px before plotting. Class colours come
from ``novelmap.geo.palette.class_palette``: the world's own ``class_colours`` where
it has them, fixed colours for the usual names (water is blue in every world)
and, for the rest, a qualitative palette whose colours are told apart easily.
Sizes are written width x height, as image tools do.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from novelmap.errors import UserError
from novelmap.geo.palette import (  # noqa: F401  (FIXED_COLOURS, IGNORE_COLOUR: re-exported)
    FIXED_COLOURS,
    IGNORE_COLOUR,
    RGB,
    class_palette,
    colour_lookup,
    ignore_colour,
)
from novelmap.geo.windowed import is_lazy, thumbnail
from novelmap.interfaces import MapData, World

MAX_PANEL_PX = 1200


def class_colours(
    class_names: Sequence[str], user_colours: Sequence[Sequence[int] | None] | None = None
) -> dict[str, RGB]:
    """A colour (0-255 RGB) for every class name: ``novelmap.geo.palette.class_palette``
    as a dict. ``user_colours`` is ``World.class_colours``, used where given."""
    return dict(zip(class_names, class_palette(class_names, user_colours), strict=True))


def _display_bands(band_names: Sequence[str], n_bands: int) -> tuple[list[int], bool]:
    """Band indices to show as RGB, and whether they are true colour."""
    names = [n.lower() for n in band_names]
    wanted = [("red", "r"), ("green", "g"), ("blue", "b")]
    found = []
    for options in wanted:
        idx = next((i for i, n in enumerate(names) if n in options), None)
        found.append(idx)
    if all(i is not None and i < n_bands for i in found):
        return [int(i) for i in found], True
    if n_bands >= 3:
        return [0, 1, 2], False
    return [0, 0, 0], False


def _block_mean(image: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return image
    h, w = (image.shape[0] // k) * k, (image.shape[1] // k) * k
    c = image.shape[2]
    return image[:h, :w].reshape(h // k, k, w // k, k, c).mean(axis=(1, 3))


def _display_image(data: MapData, band_names: Sequence[str], k: int) -> tuple[np.ndarray, str]:
    bands, true_colour = _display_bands(band_names, data.bands)
    if is_lazy(data.image):  # a map larger than memory: every k-th pixel, read in strips
        rgb = np.asarray(thumbnail(data.image, k), dtype=np.float32)[..., bands]
    else:
        rgb = _block_mean(np.asarray(data.image, dtype=np.float32)[..., bands], k)
    if not true_colour:
        # False colour: stretch each band to its 2-98 % range so it is visible.
        lo = np.percentile(rgb, 2, axis=(0, 1))
        hi = np.percentile(rgb, 98, axis=(0, 1))
        rgb = (rgb - lo) / np.maximum(hi - lo, 1e-6)
    names = [band_names[i] if i < len(band_names) else f"band {i + 1}" for i in bands]
    return np.clip(rgb, 0, 1), ("RGB" if true_colour else "false colour: " + ", ".join(names))


def _label_image(labels: np.ndarray, colours: list[RGB], ignore_index: int, k: int) -> np.ndarray:
    """Colour-coded labels, sampled at the centre of each ``k`` x ``k`` block
    (a class id is not something to average). Slot 255 of the look-up table
    is the ignore colour, and so is every id without a class."""
    lut = colour_lookup(colours)
    sampled = labels[k // 2 :: k, k // 2 :: k] if k > 1 else labels
    ids = np.asarray(sampled).astype(np.int64)
    ids = np.where((ids < 0) | (ids > 255) | (ids == ignore_index), 255, ids)
    return lut[ids]


def _grid_lines(ax, shape: tuple[int, int], cell_size: int, k: int) -> None:
    h, w = shape
    for y in range(cell_size, h, cell_size):
        ax.axhline(y / k - 0.5, color="white", lw=0.4, alpha=0.6)
    for x in range(cell_size, w, cell_size):
        ax.axvline(x / k - 0.5, color="white", lw=0.4, alpha=0.6)


def render_world_png(
    world: World,
    path: str,
    cell_size: int = 128,
    epoch: str = "survey",
    *,
    max_panel_px: int = MAX_PANEL_PX,
) -> None:
    """Write a PNG: the ``epoch`` image, its label map with a legend and the
    grid of ``cell_size`` px cells, and the other epoch's image if there is one.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    maps = {"survey": world.survey, "calibration": world.calibration, "test": world.test}
    if epoch not in maps:
        raise UserError(f"world picture: epoch must be survey, calibration or test, got {epoch!r}")
    data = maps[epoch]
    if data is None:
        raise UserError(f"world picture: world {world.name!r} has no {epoch} map")
    if cell_size < 1:
        raise UserError(f"world picture: cell size must be >= 1, got {cell_size}")
    other_name = {"survey": "calibration", "calibration": "survey"}.get(epoch)
    other = maps.get(other_name) if other_name else None

    h, w = data.shape
    k = max(1, math.ceil(max(h, w) / max_panel_px))
    palette = class_palette(world.class_names, world.class_colours)
    colours = dict(zip(world.class_names, palette, strict=True))
    ignored_colour = ignore_colour(palette)
    image, kind = _display_image(data, world.band_names, k)
    label_rgb = _label_image(data.labels, palette, world.ignore_index, k)

    panels = [(f"{epoch} image ({kind})", image, True), (f"{epoch} labels", label_rgb, True)]
    if other is not None:
        ko = max(1, math.ceil(max(other.shape) / max_panel_px))
        other_image, other_kind = _display_image(other, world.band_names, ko)
        panels.append((f"{other_name} image ({other_kind})", other_image, False))

    # Panels 6.5 in wide, as tall as the map's aspect asks, plus room for titles and legend.
    panel_h = 6.5 * min(max(h / w, 0.25), 3.0)
    fig = Figure(figsize=(6.5 * len(panels), panel_h + 1.6), dpi=150)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (title, picture, grid) in zip(axes, panels, strict=True):
        ax.imshow(picture, interpolation="nearest")
        ax.set_title(title, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        if grid:
            _grid_lines(ax, (h, w), cell_size, k)

    # Shares of a lazy map's classes are estimated on every k-th pixel.
    labels = thumbnail(data.labels, k) if is_lazy(data.labels) else np.asarray(data.labels)
    counts = np.bincount(labels.ravel().astype(np.int64), minlength=256)
    total = max(int(labels.size), 1)
    handles = [
        Patch(color=np.array(colours[n]) / 255, label=f"{n} ({100 * counts[i] / total:.1f} %)")
        for i, n in enumerate(world.class_names)
    ]
    ignored = int(total - counts[: len(world.class_names)].sum())
    if ignored:
        handles.append(
            Patch(
                color=np.array(ignored_colour) / 255,
                label=f"ignore ({100 * ignored / total:.1f} %)",
            )
        )
    fig.legend(
        handles=handles, loc="lower center", ncol=min(len(handles), 7), fontsize=9, frameon=False
    )
    rows, cols = h // cell_size, w // cell_size
    fig.suptitle(
        f"{world.name}: {w} x {h} px, {cols} x {rows} cells of {cell_size} px (width x height)",
        fontsize=11,
    )
    total_h = panel_h + 1.6
    fig.subplots_adjust(
        left=0.01, right=0.99, top=1 - 0.7 / total_h, bottom=0.8 / total_h, wspace=0.03
    )
    fig.savefig(path, format="png")
