"""Drawing a flown path over the novelty map, for reports and for eyeballing planners.

Cells are drawn in grid coordinates: cell ``(row, col)`` is the unit square
centred on ``x = col, y = row`` with row 0 at the top, as in the rest of
novelmap. A background (the ``(rows, cols)`` cell novelty, or any finer field
over the same site such as a patch-wise heatmap mosaic) is stretched over the
whole grid. Only matplotlib's Agg backend is used, through ``Figure`` objects,
so nothing touches pyplot's global state or needs a display. Sizes in
messages are width x height (columns x rows); cells are ``(row, col)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from novelmap.errors import UserError


def _check(path: Sequence[tuple[int, int]], grid_shape: tuple[int, int], background) -> np.ndarray:
    rows, cols = grid_shape
    cells = np.asarray(path, dtype=int).reshape(-1, 2)
    if len(cells) == 0:
        raise UserError("path plot: the path is empty; expected at least the start cell")
    outside = (cells[:, 0] < 0) | (cells[:, 0] >= rows) | (cells[:, 1] < 0) | (cells[:, 1] >= cols)
    if outside.any():
        bad = tuple(int(v) for v in cells[np.argmax(outside)])
        raise UserError(
            f"path plot: cell {bad} (row, col) of the path is outside the grid of "
            f"{cols} x {rows} cells (width x height)"
        )
    if background is not None and np.ndim(background) != 2:
        raise UserError(
            f"path plot: background must be a 2-D novelty map, got shape {np.shape(background)}"
        )
    return cells


def plot_path(
    ax,
    path: Sequence[tuple[int, int]],
    grid_shape: tuple[int, int],
    background: np.ndarray | None = None,
    cmap: str = "magma",
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    line_color: str = "#39d0ff",
    outline_color: str = "white",
):
    """Draw ``path`` on ``ax``: background map, visited cells outlined, the path, start and end.

    Returns the background image (for a colour bar), or ``None`` without one.
    """
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Rectangle

    cells = _check(path, grid_shape, background)
    rows, cols = grid_shape
    extent = (-0.5, cols - 0.5, rows - 0.5, -0.5)
    image = None
    if background is not None:
        field = np.ma.masked_invalid(np.asarray(background, dtype=np.float64))
        image = ax.imshow(
            field, cmap=cmap, extent=extent, vmin=vmin, vmax=vmax, interpolation="nearest"
        )
    visited = sorted({(int(r), int(c)) for r, c in cells})
    squares = [Rectangle((c - 0.5, r - 0.5), 1.0, 1.0) for r, c in visited]
    ax.add_collection(
        PatchCollection(squares, facecolor="none", edgecolor=outline_color, linewidth=0.8)
    )
    ax.plot(cells[:, 1], cells[:, 0], color=line_color, linewidth=1.6, zorder=3)
    if len(cells) > 1:
        # Arrow heads on about 20 of the moves show which way the drone flew.
        every = max(1, (len(cells) - 1) // 20)
        tail, head = cells[:-1:every], cells[1::every]
        mid = (tail + head) / 2.0
        ax.quiver(
            mid[:, 1],
            mid[:, 0],
            head[:, 1] - tail[:, 1],
            head[:, 0] - tail[:, 0],
            color=line_color,
            angles="xy",
            scale_units="xy",
            scale=2.5,
            width=0.006,
            headwidth=5,
            headlength=5,
            pivot="middle",
            zorder=3,
        )
    # Start as a ring and end as a cross inside it: missions end at home, so both coincide.
    ring = {"markerfacecolor": "none", "markeredgecolor": "#2ecc40", "markeredgewidth": 2.5}
    for cell, marker, size, style, z, label in (
        (cells[0], "o", 14, ring, 4, "start"),
        (cells[-1], "X", 8, {"color": "#ff4136"}, 5, "end"),
    ):
        ax.plot(
            *cell[::-1],
            marker=marker,
            markersize=size,
            linestyle="none",
            zorder=z,
            label=label,
            **style,
        )
    ax.set_xlim(-0.5, cols - 0.5)
    ax.set_ylim(rows - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("column")
    ax.set_ylabel("row")
    return image


def save_path_png(
    path_png: str | Path,
    path: Sequence[tuple[int, int]],
    grid_shape: tuple[int, int],
    background: np.ndarray | None = None,
    title: str | None = None,
) -> Path:
    """Write ``plot_path``'s drawing to a PNG (with a colour bar when there is a background)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows, cols = grid_shape
    scale = 6.0 / max(rows, cols)
    fig = Figure(figsize=(max(cols * scale, 2.0) + 1.5, max(rows * scale, 2.0) + 0.8), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    image = plot_path(ax, path, grid_shape, background)
    if image is not None:
        fig.colorbar(image, ax=ax, label="novelty", shrink=0.85)
    ax.legend(loc="upper right", fontsize="small", framealpha=0.7)
    if title:
        ax.set_title(title)
    out = Path(path_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    return out
