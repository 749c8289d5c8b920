"""A picture of a world: image, label map with legend and grid, other epoch.

``render_world_png`` is what ``novelmap world CONFIG --png FILE`` draws; it is
meant for a person checking that a world looks right, so the maps are
block-averaged to about ``MAX_PANEL_PX`` px before plotting. Class colours come
from ``class_colours``: fixed colours for the usual names (water is blue in
every world), a stable palette for the rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from novelmap.errors import UserError
from novelmap.interfaces import MapData, World

RGB = tuple[int, int, int]

MAX_PANEL_PX = 1200
IGNORE_COLOUR: RGB = (0, 0, 0)

#: Colours for common class names (compared lower-case, with ``_``/``-`` as spaces).
FIXED_COLOURS: dict[str, RGB] = {
    "water": (30, 100, 200),
    "water (lake)": (30, 100, 200),
    "lake": (30, 100, 200),
    "water (pond)": (90, 165, 230),
    "pond": (90, 165, 230),
    "tree": (20, 95, 35),
    "trees": (20, 95, 35),
    "forest": (20, 95, 35),
    "grass": (145, 210, 95),
    "vegetation": (70, 160, 60),
    "other vegetation": (105, 140, 60),
    "sand": (232, 212, 155),
    "beach": (232, 212, 155),
    "rocks sand": (200, 180, 130),
    "rocks": (125, 115, 105),
    "other": (150, 150, 150),
    "road": (75, 75, 80),
    "asphalt": (75, 75, 80),
    "road markings": (250, 240, 110),
    "building": (200, 65, 50),
    "buildings": (200, 65, 50),
    "vehicle": (240, 135, 30),
    "person": (230, 60, 180),
    "bare ground": (145, 105, 65),
    "soil": (145, 105, 65),
}

# matplotlib's tab20, as 0-255 RGB: the palette for names not in FIXED_COLOURS.
_PALETTE: tuple[RGB, ...] = (
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44),
    (152, 223, 138), (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213),
    (140, 86, 75), (196, 156, 148), (227, 119, 194), (247, 182, 210), (127, 127, 127),
    (199, 199, 199), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229),
)  # fmt: skip


def _key(name: str) -> str:
    return " ".join(name.lower().replace("_", " ").replace("-", " ").split())


def class_colours(class_names: Sequence[str]) -> dict[str, RGB]:
    """A colour (0-255 RGB) for every class name.

    Known names (``FIXED_COLOURS``) always get the same colour; the others
    take the palette in order, skipping colours already used, so the result
    depends only on ``class_names`` and never repeats a colour for the first
    twenty unknown names.
    """
    out: dict[str, RGB] = {}
    for name in class_names:
        if _key(name) in FIXED_COLOURS:
            out[name] = FIXED_COLOURS[_key(name)]
    used = set(out.values())
    free = [c for c in _PALETTE if c not in used]
    i = 0
    for name in class_names:
        if name in out:
            continue
        if i < len(free):
            out[name] = free[i]
        else:  # more classes than palette colours: spread hues evenly
            h = (i * 0.618034) % 1.0
            out[name] = tuple(int(255 * v) for v in _hsv_to_rgb(h, 0.65, 0.85))
        used.add(out[name])
        i += 1
    return out


def _hsv_to_rgb(h: float, s: float, v: float) -> tuple[float, float, float]:
    import colorsys

    return colorsys.hsv_to_rgb(h, s, v)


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
    lut = np.zeros((256, 3), np.uint8)
    lut[:] = IGNORE_COLOUR
    for i, c in enumerate(colours[:255]):
        lut[i] = c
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
    colours = class_colours(world.class_names)
    palette = [colours[n] for n in world.class_names]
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

    labels = np.asarray(data.labels)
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
                color=np.array(IGNORE_COLOUR) / 255, label=f"ignore ({100 * ignored / total:.1f} %)"
            )
        )
    fig.legend(
        handles=handles, loc="lower center", ncol=min(len(handles), 7), fontsize=9, frameon=False
    )
    rows, cols = h // cell_size, w // cell_size
    fig.suptitle(
        f"{world.name}: {h} x {w} px, {rows} x {cols} cells of {cell_size} px", fontsize=11
    )
    total_h = panel_h + 1.6
    fig.subplots_adjust(
        left=0.01, right=0.99, top=1 - 0.7 / total_h, bottom=0.8 / total_h, wspace=0.03
    )
    fig.savefig(path, format="png")
