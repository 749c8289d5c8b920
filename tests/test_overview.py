"""The pass at altitude (``missions.overview``): footprint, resolution and energy worked by
hand on small worlds, the config's one-line errors, and a run that flies it, resumed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support_experiments import TINY_PIPELINE as TINY
from support_experiments import interrupted_run, without_times

from novelmap.api import hookimpl
from novelmap.config import load_config
from novelmap.errors import UserError
from novelmap.geo.grid import Grid
from novelmap.interfaces import MapData
from novelmap.mission.overview import (
    block_cells,
    block_image,
    block_shape,
    block_tour,
    coarse_units,
    heatmap_cells,
    low_res_view,
)
from novelmap.mission.run import run_pipeline
from novelmap.registry import Registry, make_plugin_manager
from novelmap_planners.tour import TourPlanner


def test_footprint_and_resolution_by_hand():
    # A 6 x 6 px map, one band, pixel value = 6 * row + col, cut into 3 x 3 cells of 2 px.
    image = np.arange(36, dtype=np.float32).reshape(6, 6, 1)
    survey = MapData(image, np.zeros((6, 6), dtype=np.uint8))
    grid = Grid(3, 3, cell_size=2)
    # At altitude 2 the blocks are 2 x 2 cells; the last row and column are cut.
    assert block_shape(grid.shape, 2) == (2, 2)
    assert block_cells((0, 0), 2, grid.shape) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert block_cells((1, 1), 2, grid.shape) == [(2, 2)]
    # Block (0, 0) is px 0..3 x 0..3: each output pixel the mean of 2 x 2 px.
    top_left = block_image(grid, survey, (0, 0), 2)
    assert top_left.shape == (2, 2, 1)  # one cell-size image for four cells
    assert top_left[..., 0].tolist() == [[3.5, 5.5], [15.5, 17.5]]
    # Block (1, 1) holds cell (2, 2) (px 4..5 x 4..5); the rest of it is off the map: black.
    corner = block_image(grid, survey, (1, 1), 2)
    assert corner[..., 0].tolist() == [[31.5, 0.0], [0.0, 0.0]]


def test_a_margin_widens_the_footprint_k_times():
    image = np.ones((8, 8, 1), dtype=np.float32)
    survey = MapData(image, np.zeros((8, 8), dtype=np.uint8))
    grid = Grid(2, 2, cell_size=4, margin=1)  # cell images are 6 x 6 px
    view = block_image(grid, survey, (0, 0), 2)
    assert view.shape == grid.cell_image(survey, (0, 0)).shape == (6, 6, 1)
    # The footprint is the 8 x 8 px block and 2 px around it (k times the margin), 12 px
    # shrunk to 6: the ring around lies off the map (black), the 4 x 4 inside is the map.
    expected = np.zeros((6, 6))
    expected[1:5, 1:5] = 1.0
    assert view[..., 0].tolist() == expected.tolist()


def test_each_cell_gets_the_patches_over_it():
    heat = np.array([[1.0, 2.0], [3.0, 4.0]])
    # 2 x 2 patches over 4 x 4 cells: each cell lies under one patch.
    cells = heatmap_cells(heat, 4)
    assert cells[0, 0] == 1.0 and cells[0, 3] == 2.0 and cells[3, 0] == 3.0 and cells[2, 2] == 4.0
    # 8 x 8 patches over 2 x 2 cells: each cell the mean of its 4 x 4 patches.
    fine = np.arange(64.0).reshape(8, 8)
    assert heatmap_cells(fine, 2)[0, 1] == fine[:4, 4:].mean()
    # 2 x 2 patches over 3 x 3 cells: the middle cell shares all four patches equally.
    assert heatmap_cells(heat, 3)[1, 1] == pytest.approx(2.5)


def test_the_pass_energy_by_hand():
    # 4 x 4 cells at altitude 2: 2 x 2 blocks; home (0, 0) is in block (0, 0).
    # Climb and descent cost 1, a move between neighbouring blocks 2.
    one = block_tour((4, 4), (0, 0), 2, 4)
    assert one.blocks == ((0, 0),) and one.energy == 1
    two = block_tour((4, 4), (0, 0), 2, 5)  # out to (0, 1) and back: 1 + 2 + 2
    assert two.blocks == ((0, 0), (0, 1)) and two.energy == 5
    # Nearest first, ties row-major: (0, 1), then (1, 1) next to it, then (1, 0), home.
    every = block_tour((4, 4), (0, 0), 2, 9)
    assert every.blocks == ((0, 0), (0, 1), (1, 1), (1, 0)) and every.energy == 9
    # With a cap of 8, (1, 1) after (0, 1) would cost 3 + 2 * (1 + 2) = 9: the pass turns
    # home from (0, 1). It never exceeds its cap (or the climb, which validation checks).
    short = block_tour((4, 4), (0, 0), 2, 8)
    assert short.blocks == ((0, 0), (0, 1)) and short.energy == 5
    for cap in range(1, 30):
        assert block_tour((7, 5), (3, 4), 3, cap).energy <= max(cap, 2)


def test_the_coarse_map_is_in_its_own_quartiles():
    raw = np.array([[1.0, 2.0, np.nan], [3.0, 5.0, np.nan]])
    units = coarse_units(raw, (0.25, 0.75))
    # Quartiles of 1, 2, 3, 5: 1.75 and 3.5.
    assert units[0, 0] == pytest.approx((1 - 1.75) / 1.75)
    assert units[1, 1] == pytest.approx((5 - 1.75) / 1.75)
    assert np.isnan(units[0, 2])
    assert np.isnan(coarse_units(np.full((2, 2), np.nan), (0.25, 0.75))).all()


@pytest.mark.parametrize(
    "overview, message",
    [
        ("{altitude: 1}", "missions.overview.altitude: expected an integer >= 2 and <= 64, got 1"),
        ("{altitude: 2, when: never}", "missions.overview.when: expected 'first' or 'every'"),
        ("{when: first}", "missions.overview.altitude: required key is missing"),
        ("{altitude: 4, energy: 60}", "leaves nothing of missions.energy 60 for the low flight"),
        ("{altitude: 40, energy: 30}", "does not pay the climb and descent to altitude 40"),
        ("{altitude: 2, hight: 3}", "missions.overview.hight: unknown key"),
    ],
)
def test_bad_overviews_are_one_line_each(overview, message):
    with pytest.raises(UserError, match=message) as caught:
        load_config({}, [f"missions.overview={overview}"])
    assert len(caught.value.lines) == 1


def test_the_default_cap_is_half_the_energy_and_the_hash_ignores_no_overview():
    assert (
        load_config({}).config_hash() == load_config({}, ["missions.overview=null"]).config_hash()
    )
    cfg = load_config({}, ["missions.overview={altitude: 4}"])
    assert cfg.missions.overview.energy is None and cfg.missions.overview.when == "first"


class Seeing(TourPlanner):
    """The tour planner, keeping the overview every mission's memory handed it."""

    seen: list = []

    def _begin(self, spec):
        Seeing.seen.append(np.array(spec.memory.overview))
        super()._begin(spec)


class SeeingPlugin:
    @hookimpl
    def novelmap_register_planners(self, register):
        register("seeing_tour", Seeing, description="test: the tour, keeping its overviews")


def seeing_registry():
    pm, provided = make_plugin_manager(autoload=False)
    pm.register(SeeingPlugin(), name="seeing")
    return Registry(pm, provided)


OVERVIEW = {
    **TINY,
    "planner": {"name": "seeing_tour"},
    "missions": {
        **TINY["missions"],
        "energy": 8,
        "overview": {"altitude": 2, "when": "every", "energy": 5},
    },
}


@pytest.mark.slow  # three runs of two missions: make test-slow and CI
def test_a_run_with_an_overview_pays_for_it_and_resumes_identically(tmp_path):
    registry = seeing_registry()
    Seeing.seen.clear()
    whole = run_pipeline(OVERVIEW, out=tmp_path / "whole", registry=registry)
    records = whole.records
    # Mission 2's planner saw the coarse map of both passes: mission 1's from home (1, 1)
    # took blocks (0, 0) and (0, 1), mission 2's from (1, 3) block (0, 1) and its nearest,
    # (0, 0) again; so the north half of the 4 x 4 grid, and nothing of the south.
    [overview] = Seeing.seen
    assert [r["start"] for r in records] == [[1, 1], [1, 3]]
    assert np.isfinite(overview[:2]).all() and np.isnan(overview[2:]).all()
    for r in records:
        # Home's block and its nearest neighbour: 1 (climb, descent) + 2 + 2 moves, 2 images.
        assert r["overview_energy"] == 5 and r["overview_images"] == 2
        assert r["path_length"] <= 8 - 5
    # The pass's images are never labels: the pool is what the low flights annotated.
    assert records[-1]["labelled_images"] == sum(r["new_images"] for r in records)
    assert records[1]["planner"] == "seeing_tour"
    interrupted_run(OVERVIEW, tmp_path / "run", after=1, registry=registry)
    resumed = run_pipeline(OVERVIEW, out=tmp_path / "run", registry=registry)
    assert without_times(resumed.records) == without_times(records)


def test_the_planner_service_refuses_an_overview_before_writing(tmp_path):
    from novelmap.serve.server import prepare

    with pytest.raises(UserError, match="missions.overview: the planner service flies at one"):
        prepare({**OVERVIEW, "planner": {"name": "tour"}}, state=tmp_path / "state")
    assert not (tmp_path / "state").exists()


def test_a_cells_low_resolution_view_by_hand():
    image = np.arange(16, dtype=np.float32).reshape(4, 4, 1)
    view = low_res_view(image, 2)[..., 0]
    # Each 2 x 2 block of pixels becomes its mean, repeated back to 4 x 4.
    assert view.tolist() == [[2.5, 2.5, 4.5, 4.5], [2.5, 2.5, 4.5, 4.5]] + [
        [10.5, 10.5, 12.5, 12.5],
        [10.5, 10.5, 12.5, 12.5],
    ]
    # A side of 3 at k = 2 is padded black to 4: the last pixel is averaged with black.
    assert low_res_view(np.ones((3, 3, 1), np.float32), 2)[..., 0][2].tolist() == [0.5, 0.5, 0.25]


def test_with_plan_on_acquisition_the_overview_carries_the_rules_value(tmp_path):
    config = {
        **OVERVIEW,
        "acquisition": {"name": "entropy"},
        "missions": {**OVERVIEW["missions"], "plan_on": "acquisition", "count": 2},
    }
    Seeing.seen.clear()
    result = run_pipeline(config, out=tmp_path / "run", registry=seeing_registry())
    [overview] = Seeing.seen
    pool = {
        tuple(c)
        for c in json.loads((result.run_dir / "missions/001/path.json").read_text())["collected"]
    }
    north = {(r, c) for r in range(2) for c in range(4)}
    # Seen and not annotated: the rule's value; annotated: none; the south: unseen.
    assert all(np.isfinite(overview[c]) for c in north - pool)
    assert all(np.isnan(overview[c]) for c in pool)
    assert np.isnan(overview[2:]).all()
