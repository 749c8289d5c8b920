"""The mIoU figure for matrices of few seeds and many methods; summary.md in plain Markdown.

Few seeds: a t interval of two runs is 12.7 standard errors wide, so a method
of fewer than three runs gets min-max whiskers (and says so in the legend)
instead of a band. Many methods: no two look alike and the legend, outside
the axes, stays inside the figure.
"""

from __future__ import annotations

import types

import numpy as np
from matplotlib import colormaps
from matplotlib.collections import PolyCollection
from test_summary import matrix_dir  # noqa: F401 (the fixture)

from novelmap.experiments.report import (
    Series,
    method_colours,
    method_styles,
    miou_figure,
)
from novelmap.experiments.summary import _text, summarize, summary_markdown


def _run(mious):
    records = [{"miou": m, "labelled_images": 10 * (k + 1)} for k, m in enumerate(mious)]
    return types.SimpleNamespace(records=records)


def _series(n_methods: int, runs_each: list[list[float]]) -> list[Series]:
    colours, styles = method_colours(n_methods), method_styles(n_methods)
    return [
        Series(f"acquisition=rule_{i}, planner=ipp", [_run(m) for m in runs_each], c, None, ls, mk)
        for i, (c, (ls, mk)) in enumerate(zip(colours, styles, strict=True))
    ]


def test_two_runs_get_min_max_whiskers_three_get_a_band():
    two = _series(1, [[0.2, 0.5], [0.4, 0.6]])
    fig = miou_figure(two)
    ax = fig.axes[0]
    [bars] = ax.containers  # the error bars of the one method
    segments = bars.lines[2][0].get_segments()
    assert [tuple(np.round(seg[:, 1], 6)) for seg in segments] == [(0.2, 0.4), (0.5, 0.6)]
    assert not any(isinstance(c, PolyCollection) for c in ax.collections[1:])  # no band
    assert fig.legends[0].get_texts()[0].get_text().endswith("(n=2, min–max)")
    three = _series(1, [[0.2, 0.5], [0.4, 0.6], [0.3, 0.55]])
    fig = miou_figure(three)
    assert fig.axes[0].containers == []
    assert any(isinstance(c, PolyCollection) for c in fig.axes[0].collections)
    assert fig.legends[0].get_texts()[0].get_text().endswith("(n=3)")


def test_twelve_methods_look_different_and_the_legend_fits_the_figure():
    series = _series(12, [[0.2, 0.5, 0.6], [0.3, 0.5, 0.7]])
    fig = miou_figure(series)
    lines = [line for line in fig.axes[0].get_lines() if line.get_label()[:1] != "_"]
    looks = {
        (tuple(np.round(line.get_color()[:3], 3)), str(line.get_linestyle()), line.get_marker())
        for line in lines
    }
    assert len(lines) == 12 and len(looks) == 12
    # Colours from tab10 only (tab20 pairs each with a pale twin of the same hue), and
    # the methods that share one differ in line style and marker.
    tab10 = {tuple(np.round(c, 3)) for c in colormaps["tab10"].colors}
    assert {colour for colour, _, _ in looks} <= tab10
    for colour in tab10:
        styles = [(ls, mk) for c, ls, mk in looks if c == colour]
        assert len(styles) == len(set(styles))
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box, page = fig.legends[0].get_window_extent(renderer), fig.bbox
    assert page.x0 <= box.x0 and box.x1 <= page.x1 and page.y0 <= box.y0 and box.y1 <= page.y1
    for ax in fig.axes:  # outside the axes: it covers no curve
        assert not box.overlaps(ax.get_window_extent(renderer))
        # ... and the axes keep the height their labels need: nothing is cut.
        label = ax.yaxis.label.get_window_extent(renderer)
        assert page.y0 <= label.y0 and label.y1 <= page.y1, ax.get_ylabel()


def test_a_long_legend_of_long_labels_grows_the_figure_and_cuts_no_axis_label():
    # Labels as a matrix of every rule on two planners writes them: one column of 16 rows.
    series = [
        Series(
            f"acquisition=rule_{i}, candidates=flown, planner=random_walk [random walk]",
            [_run([0.2, 0.5]), _run([0.3, 0.6])],
            c,
            None,
            ls,
            mk,
        )
        for i, (c, (ls, mk)) in enumerate(zip(method_colours(16), method_styles(16), strict=True))
    ]
    fig = miou_figure(series)
    fig.canvas.draw()
    renderer, page = fig.canvas.get_renderer(), fig.bbox
    for ax in fig.axes:
        label = ax.yaxis.label.get_window_extent(renderer)
        assert page.y0 <= label.y0 and label.y1 <= page.y1, ax.get_ylabel()
        assert ax.get_window_extent(renderer).height > label.height


def test_plugin_sections_read_as_written_in_labels():
    assert _text({"name": "lof", "params": {"k": 10}}) == "lof(k=10)"
    assert _text({"name": "knn"}) == "knn"
    assert _text({"avoid_annotated": False}) == "{avoid_annotated=false}"


def test_summary_md_is_plain_markdown_without_internal_names(matrix_dir):  # noqa: F811
    text = summary_markdown(summarize(matrix_dir))
    assert "``" not in text and ":meth:" not in text and ":func:" not in text
    for internal in ("RunData", "FORGOTTEN_IOU", "revisited_cells`;", "through ``warn``"):
        assert internal not in text, internal
    assert "`labelled_images`" in text  # a record's field, as the user reads metrics.jsonl
    assert "in 4 methods;" in text
