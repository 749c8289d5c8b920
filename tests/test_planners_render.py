"""Drawing paths: the PNG is written, the path lands on the right cells, bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.image import imread
from support_planners import blob_field, cell_means, fly

from novelmap.errors import UserError
from novelmap.experiments.path_render import plot_path, save_path_png
from novelmap_planners.ipp import IPPPlanner


def test_save_path_png_writes_an_image_of_an_ipp_path(tmp_path):
    grid = (10, 12)
    field = blob_field(grid, (3, 8), 2.0)
    path = fly(IPPPlanner(), grid, (8, 2), 40, field)
    out = save_path_png(tmp_path / "sub" / "ipp.png", path, grid, field, title="ipp")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = imread(out)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 200
    # Cell novelty instead of the patch field, and no background at all, work too.
    save_path_png(tmp_path / "cells.png", path, grid, cell_means(field, grid))
    save_path_png(tmp_path / "plain.png", path, grid)


def test_plot_path_draws_through_cell_centres_and_outlines_each_visited_cell():
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    path = [(0, 0), (0, 1), (1, 1), (0, 1), (0, 0)]
    image = plot_path(ax, path, (2, 3), background=np.arange(6.0).reshape(2, 3))
    line = ax.lines[0]
    np.testing.assert_array_equal(line.get_xdata(), [0, 1, 1, 1, 0])  # columns
    np.testing.assert_array_equal(line.get_ydata(), [0, 0, 1, 0, 0])  # rows
    assert len(ax.collections[0].get_paths()) == 3  # three distinct cells
    assert image.get_extent() == [-0.5, 2.5, 1.5, -0.5]
    assert ax.get_ylim() == (1.5, -0.5)  # row 0 at the top
    assert plot_path(ax, [(0, 0)], (2, 3)) is None


def test_plot_path_refuses_bad_input():
    ax = Figure().add_subplot()
    outside = r"cell \(2, 0\) \(row, col\) of the path is outside the grid of 3 x 2 cells"
    with pytest.raises(UserError, match=outside + r" \(width x height\)"):
        plot_path(ax, [(1, 0), (2, 0)], (2, 3))
    with pytest.raises(UserError, match="path is empty"):
        plot_path(ax, [], (2, 3))
    with pytest.raises(UserError, match=r"2-D novelty map, got shape \(2, 3, 3\)"):
        plot_path(ax, [(0, 0)], (2, 3), background=np.zeros((2, 3, 3)))
