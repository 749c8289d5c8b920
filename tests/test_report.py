"""Reports: every figure and report.md, for a matrix directory and for one run."""

import re

import numpy as np
import pytest
from support_experiments import TINY_BASE, fake_run, toy_registry

from novelmap.errors import UserError
from novelmap.experiments.executors import LocalExecutor
from novelmap.experiments.matrix import parse_matrix, resolve_runs, run_matrix
from novelmap.experiments.report import label_image, method_colours, most_novel_visit, write_report
from novelmap.experiments.summary import RunData
from novelmap.geo.world_render import class_colours

REGISTRY = toy_registry()
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def matrix_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "m"
    matrix = parse_matrix(
        {
            "base": TINY_BASE,
            "description": "a tiny matrix",
            "axes": {"planner.name": ["ipp", "small_lawnmower", "oracle"], "seed": [0, 1]},
        },
        output=out,
    )
    runs = resolve_runs(matrix, REGISTRY)
    assert run_matrix(matrix, runs, LocalExecutor(1), progress=False, run_fn=fake_run).ok
    return out


def _pictures(report_md):
    text = report_md.read_text()
    return text, [report_md.parent / p for p in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)]


def test_matrix_report_draws_every_figure(matrix_dir):
    report = write_report(matrix_dir, mission=3, registry=REGISTRY)
    assert report == matrix_dir / "report" / "report.md"
    text, pictures = _pictures(report)
    assert [p.name for p in pictures] == [
        "miou.png",
        "maps_mission3.png",
        "novel_cell_mission3.png",
    ]
    for picture in pictures:
        assert picture.read_bytes()[:8] == PNG and picture.stat().st_size > 10_000
    assert "a tiny matrix" in text and "3 method(s), 6 complete run(s)." in text
    assert "| planner=oracle | 2 |" in text  # the summary's tables are on the page


def test_report_elsewhere_and_for_a_late_mission(matrix_dir, tmp_path):
    # Mission 9 does not exist: each run shows its last (3).
    report = write_report(matrix_dir, mission=9, out=tmp_path / "r", registry=REGISTRY)
    _, pictures = _pictures(report)
    assert all(p.is_file() and p.parent == tmp_path / "r" for p in pictures)


def test_run_report(matrix_dir, tmp_path):
    run_dir = next(p for p in sorted(matrix_dir.iterdir()) if p.name.startswith("planner.name=ipp"))
    report = write_report(run_dir, mission=2, out=tmp_path, registry=REGISTRY)
    text, pictures = _pictures(report)
    assert [p.name for p in pictures] == [
        "miou.png",
        "maps_mission2.png",
        "novel_cell_mission2.png",
    ]
    assert "| mission | planner | labelled images | mIoU | alpha | beta | cells re-flown |" in text
    assert "| 1 | ipp |" in text
    assert re.search(r"\| 3 \| ipp \|[^\n]* \| n/a \|", text)  # fake records predate the field


def test_the_most_novel_visit_uses_the_model_the_mission_flew_with(matrix_dir):
    run = RunData(
        "r",
        next(p for p in sorted(matrix_dir.iterdir()) if p.name.startswith("planner.name=oracle")),
    )
    assert most_novel_visit(run, 1) is None  # mission 1 flies without a model
    cell, field = most_novel_visit(run, 2)
    from novelmap.rundir.results import RunStore

    store = RunStore(run.run_dir)
    novelty = store.read_maps(1)["cell_novelty"]
    visited = {tuple(c) for c in store.read_path(2)["path"]}
    assert novelty[cell] == max(novelty[c] for c in visited)
    assert np.array_equal(field, store.read_maps(1)["patch_novelty"].astype(np.float32))


def test_class_colours_are_the_worlds_and_ignore_is_its_own():
    names = ("water", "grass", "tree")
    picture = label_image(np.array([[0, 1], [2, 255]]), names, 255)
    colours = class_colours(names)
    assert np.allclose(picture[0, 0], np.array(colours["water"]) / 255)
    assert np.allclose(picture[1, 0], np.array(colours["tree"]) / 255)
    assert not any(np.allclose(picture[1, 1], np.array(c) / 255) for c in colours.values())
    assert len(set(method_colours(7))) == 7
    user = ((10, 20, 30), (40, 50, 60), (70, 80, 90))
    own = label_image(np.array([[0, 1], [2, 255]]), names, 255, user)
    assert np.allclose(own[0, 1], np.array(user[1]) / 255)
    assert np.allclose(own[1, 0], np.array(user[2]) / 255)


def test_report_errors(tmp_path, matrix_dir):
    with pytest.raises(UserError, match="neither a matrix directory"):
        write_report(tmp_path, registry=REGISTRY)
    with pytest.raises(UserError, match="--mission: expected a mission number >= 1, got 0"):
        write_report(matrix_dir, mission=0, registry=REGISTRY)


def test_report_cuts_each_map_on_its_own_grid(tmp_path):
    # A test map of another size is evaluated on its own grid (as the pipeline does),
    # and the report's defaults are the config models', not copies of them.
    from support_worlds import ortho_world, ramp_image, write_png

    from novelmap.experiments.report import _evaluated, _grid

    for name, shape in [("survey", (64, 96)), ("test", (48, 40))]:
        write_png(tmp_path / f"{name}.png", ramp_image(shape, 3))
        write_png(tmp_path / f"{name}-labels.png", np.zeros(shape, np.uint8))
    world = ortho_world(
        image=str(tmp_path / "survey.png"),
        labels=str(tmp_path / "survey-labels.png"),
        test_image=str(tmp_path / "test.png"),
        test_labels=str(tmp_path / "test-labels.png"),
        class_names=["a"],
    ).load()
    config = {"missions": {"cell_size": 16}, "evaluation": {"map": "test"}}
    assert _grid(world, config).shape == (4, 6)
    data, grid = _evaluated(world, config)
    assert data is world.test and grid.shape == (3, 2)
    data, grid = _evaluated(world, {"missions": {"cell_size": 16}})
    assert data is world.survey and grid.shape == (4, 6)
    # Without a missions section the default cell (128 px) leaves no cell of 64 x 96 px.
    with pytest.raises(UserError):
        _grid(world, {})


def test_legend_columns_fit_the_longest_label():
    from novelmap.experiments.report import _legend_columns

    short = ["ipp", "random walk", "lawnmower"]
    assert _legend_columns(short, 12.0, 10.0, 3) == 3  # short labels: as many as allowed
    long = ["acquisition=novelty_diversity, candidates=flown, planner=random_walk (n=4)"] * 12
    # 864 pt of width, 0.55 * 8 pt * 76 characters + 40 pt = 374 pt a column: 2 fit.
    assert _legend_columns(long, 12.0, 8.0, 4) == 2
    assert _legend_columns(long * 2, 3.0, 8.0, 4) == 1  # never fewer than one
