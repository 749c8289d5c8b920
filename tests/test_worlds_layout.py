"""Building blocks of the synthetic generator: noise, polylines, lake, routing, crowns."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from novelmap_worlds import polylines
from novelmap_worlds.classes import IGNORE
from novelmap_worlds.masks import bounding_box, largest_component
from novelmap_worlds.noise import fractal_noise, grain, smooth_noise, upsample
from novelmap_worlds.roads import ROUTE_STEP, cheapest_path, lattice_graph
from novelmap_worlds.scene import MATERIAL_CLASS, Crowns, Material
from novelmap_worlds.terrain import make_terrain, shore_distance
from novelmap_worlds.trees import stamp_canopy


def autocorrelation(field: np.ndarray, lag: int) -> float:
    a, b = field[:, :-lag].ravel(), field[:, lag:].ravel()
    return float(np.corrcoef(a, b)[0, 1])


@pytest.mark.parametrize("scale", [1.0, 4.0, 10.0, 40.0, 120.0])
def test_smooth_noise_is_standardised_and_has_its_scale(scale):
    field = smooth_noise(np.random.default_rng(0), (400, 500), scale)
    assert field.shape == (400, 500) and field.dtype == np.float32
    assert abs(float(field.mean())) < 0.25 and 0.9 < float(field.std()) < 1.1
    if scale >= 4:
        # Neighbours a quarter of a blob apart are alike, two blobs apart are not.
        assert autocorrelation(field, max(1, int(scale / 4))) > 0.6
        assert abs(autocorrelation(field, int(2 * scale))) < 0.4


def test_noise_depends_only_on_the_generator():
    a = fractal_noise(np.random.default_rng(5), (64, 80), 16.0)
    b = fractal_noise(np.random.default_rng(5), (64, 80), 16.0)
    c = fractal_noise(np.random.default_rng(6), (64, 80), 16.0)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    g = grain(np.random.default_rng(1), (50, 50), 0.7)
    assert 0.9 < g.std() < 1.1


def test_upsample_maps_coarse_cells_onto_their_pixels():
    coarse = np.array([[0.0, 8.0], [0.0, 8.0]], np.float32)
    up = upsample(coarse, (4, 8), 4)
    assert up.shape == (4, 8)
    assert np.all(up[:, :2] == 0.0) and np.all(up[:, -2:] == 8.0)  # cell centres keep their value
    assert np.all(np.diff(up[0]) >= 0)  # and it is monotone in between


def test_polyline_resample_offset_and_dashes_on_a_straight_line():
    line = np.array([[10.0, 0.0], [10.0, 100.0]])
    pts = polylines.resample(line, 4.0)
    assert len(pts) == 26 and np.allclose(np.diff(pts[:, 1]), 4.0)
    assert polylines.arc_length(pts)[-1] == pytest.approx(100.0)
    # Left of a line heading east (col increasing) is north (row decreasing).
    assert np.allclose(polylines.offset(pts, 3.0)[:, 0], 7.0)
    dashes = polylines.dashes(pts, dash=10.0, gap=10.0)
    assert len(dashes) == 5
    assert all(polylines.arc_length(d)[-1] == pytest.approx(8.0) for d in dashes)


@pytest.mark.parametrize("width", [1, 3, 7, 21])
def test_polyline_draw_has_the_width_asked_for(width):
    mask = np.zeros((40, 60), np.uint8)
    polylines.draw(mask, np.array([[20.0, 5.0], [20.0, 55.0]]), width, value=3)
    column = mask[:, 30]
    assert set(np.unique(column)) == {0, 3}
    assert (column == 3).sum() == width
    assert column[20] == 3  # centred on the line


def test_cheapest_route_goes_through_the_gap_in_a_wall():
    cost = np.ones((9, 9), np.float32)
    cost[:, 4] = 1000.0
    cost[7, 4] = 1.0  # the only gap
    shape = cost.shape
    path = cheapest_path(lattice_graph(cost), shape, 4 * 9 + 0, np.array([4 * 9 + 8]))
    cells = [divmod(n, 9) for n in path]
    assert cells[0] == (4, 0) and cells[-1] == (4, 8)
    assert (7, 4) in cells
    assert all(
        max(abs(a - c), abs(b - d)) == 1 for (a, b), (c, d) in zip(cells, cells[1:], strict=False)
    )
    assert ROUTE_STEP > 1


@pytest.mark.parametrize("fraction", [0.02, 0.05, 0.15])
def test_lake_covers_about_the_share_asked_for(fraction):
    terrain = make_terrain(np.random.default_rng(3), (768, 768), fraction)
    water = terrain.water()
    assert 0.6 * fraction < water.mean() < 1.5 * fraction
    assert np.array_equal(largest_component(water), water)  # one lake


def test_lake_level_shift_changes_the_area_as_asked():
    terrain = make_terrain(np.random.default_rng(4), (768, 768), 0.06)
    base = terrain.water().sum()
    for change in (-0.4, 0.4):
        shifted = terrain.water(terrain.level_shift_for(change)).sum()
        assert shifted / base == pytest.approx(1 + change, abs=0.15)


def test_shore_distance_is_exact_near_the_water_and_capped_far_away():
    water = np.zeros((50, 700), bool)
    water[:, :10] = True
    d = shore_distance(water)
    assert (
        d[0, 9] == 0 and d[0, 10] == pytest.approx(1.0) and d[0, 40] == pytest.approx(31.0, abs=0.5)
    )
    assert d[0, -1] == 320  # SHORE_REACH


def test_bounding_box_of_a_mask():
    m = np.zeros((10, 12), bool)
    m[2:4, 5:9] = True
    assert bounding_box(m) == (slice(2, 4), slice(5, 9))
    assert bounding_box(m, pad=3) == (slice(0, 7), slice(2, 12))
    assert bounding_box(np.zeros((3, 3), bool)) is None


def test_higher_crown_owns_the_pixels_it_covers():
    crowns = Crowns(
        y=np.array([20.0, 20.0], np.float32),
        x=np.array([20.0, 30.0], np.float32),
        radius=np.array([8.0, 8.0], np.float32),
        height=np.array([10.0, 30.0], np.float32),
        species=np.zeros(2, np.int16),
        phase=np.zeros(2, np.float32),
    )
    surface = np.zeros((40, 60), np.float32)
    ids = np.full((40, 60), -1, np.int32)
    stamp_canopy(crowns, surface, ids)
    assert ids[20, 30] == 1 and ids[20, 13] == 0 and ids[0, 0] == -1
    assert surface[20, 30] == pytest.approx(30.0, rel=0.05)
    assert surface.max() <= 30.0 and surface[ids == -1].max() == 0


def test_every_material_maps_to_a_class():
    assert len(MATERIAL_CLASS) == len(Material)
    assert MATERIAL_CLASS.max() < 5 and IGNORE not in MATERIAL_CLASS


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.floats(1.0, 30.0))
def test_upsample_shape_and_range(ch, cw, step_f):
    step = int(step_f)
    coarse = np.random.default_rng(ch * 100 + cw).random((ch, cw)).astype(np.float32)
    shape = (ch * step - step // 2, cw * step)
    up = upsample(coarse, shape, step)
    assert up.shape == shape
    assert coarse.min() - 1e-5 <= up.min() and up.max() <= coarse.max() + 1e-5


def test_shadow_march_copes_with_shifts_beyond_the_map():
    from novelmap_worlds.shading import _shifted

    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert _shifted(a, 1, -1).tolist() == [[0, 4, 5, 6], [0, 8, 9, 10], [0, 0, 0, 0]]
    assert not _shifted(a, 5, 0).any() and not _shifted(a, 0, -4).any()
