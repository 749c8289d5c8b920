"""The lawnmowers: sweep geometry, the small one's rectangle, the big one's progress."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_planners import blind, check_path, fly, make_spec

from novelmap.errors import UserError
from novelmap.geo.grid import manhattan
from novelmap.interfaces import Cell, MissionMemory
from novelmap.mission.flight import fly_mission
from novelmap_planners.big_lawnmower import BigLawnmowerPlanner, nearest_corner
from novelmap_planners.small_lawnmower import (
    VARIANTS,
    SmallLawnmowerPlanner,
    SweepPlan,
    plan_sweep,
    tour_costs,
)
from novelmap_planners.sweeps import Rectangle, boustrophedon, sweep_ends

# -- sweeps ----------------------------------------------------------------------


def test_boustrophedon_by_hand():
    rect = Rectangle(0, 0, 2, 3)
    assert boustrophedon(rect, "rows", "nw") == [
        (0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0)
    ]  # fmt: skip
    assert boustrophedon(rect, "cols", "se") == [
        (1, 2), (0, 2), (0, 1), (1, 1), (1, 0), (0, 0)
    ]  # fmt: skip
    assert boustrophedon(Rectangle(3, 4, 1, 1), "rows", "ne") == [(3, 4)]
    with pytest.raises(ValueError, match="corner must be one of"):
        boustrophedon(rect, "rows", "north")


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 3), st.integers(0, 3), st.integers(1, 6), st.integers(1, 6),
    st.sampled_from(VARIANTS),
)  # fmt: skip
def test_boustrophedon_visits_each_cell_once_by_single_moves(top, left, h, w, variant):
    rect = Rectangle(top, left, h, w)
    axis, corner = variant
    cells = boustrophedon(rect, axis, corner)
    assert cells[0] == rect.corner(corner)
    assert sweep_ends(rect, axis, corner) == (cells[0], cells[-1])
    assert sorted(cells) == sorted(itertools.product(range(top, top + h), range(left, left + w)))
    assert all(manhattan(a, b) == 1 for a, b in zip(cells, cells[1:], strict=False))


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.data())
def test_closed_form_tour_cost_matches_the_flown_tour(h, w, data):
    rows, cols = h + data.draw(st.integers(0, 3)), w + data.draw(st.integers(0, 3))
    top, left = data.draw(st.integers(0, rows - h)), data.draw(st.integers(0, cols - w))
    home = (data.draw(st.integers(top, top + h - 1)), data.draw(st.integers(left, left + w - 1)))
    costs = tour_costs(home, np.array([top]), np.array([left]), h, w)
    for v, (axis, corner) in enumerate(VARIANTS):
        tour = SweepPlan(Rectangle(top, left, h, w), axis, corner, 0).tour(home)
        assert tour[0] == tour[-1] == home
        assert costs[v, 0, 0] == len(tour) - 1


# -- small lawnmower -------------------------------------------------------------------


def draw_home(data, rows: int, cols: int) -> tuple[int, int]:
    """A home cell of a ``rows`` x ``cols`` grid, drawn with hypothesis's ``data``."""
    return data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1))


def draw_mission(data, rows: int, cols: int, max_energy: int) -> tuple[tuple[int, int], int]:
    """A home cell of a ``rows`` x ``cols`` grid and an energy of at most ``max_energy``."""
    return draw_home(data, rows, cols), data.draw(st.integers(0, max_energy))


def sweep_of(plan: SweepPlan) -> tuple:
    """What a plan sweeps: its rectangle, axis, corner and cost."""
    return plan.rect, plan.axis, plan.corner, plan.cost


def test_small_lawnmower_plan_by_hand():
    # 3 x 3 around the centre costs 12 moves; with 8, the best is 2 x 3 (or 3 x 2)
    # at 8 moves: home -> (0, 0), 5 sweep moves, (1, 0) -> home.
    plan = plan_sweep((3, 3), (1, 1), 8)
    assert sweep_of(plan) == (Rectangle(0, 0, 2, 3), "rows", "nw", 8)
    assert plan.tour((1, 1)) == [
        (1, 1), (0, 1), (0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0), (1, 1)
    ]  # fmt: skip
    assert plan_sweep((3, 3), (1, 1), 12).rect == Rectangle(0, 0, 3, 3)
    assert plan_sweep((3, 3), (1, 1), 1).rect == Rectangle(1, 1, 1, 1)


def test_small_lawnmower_prefers_a_rectangle_centred_on_home():
    # Every 1 x 5 strip through home costs 4 + 4 moves; the centred one wins.
    assert plan_sweep((1, 9), (0, 4), 8).rect == Rectangle(0, 2, 1, 5)
    # A 2 x 5 strip with home at one end (9 + 1 + 0 moves) beats the centred
    # 3 x 3 (8 + 2 + 2): area comes first.
    assert plan_sweep((9, 9), (4, 4), 12).rect.area == 10


def test_small_lawnmower_axis_param_restricts_the_sweep():
    assert plan_sweep((6, 6), (2, 2), 20, axis="cols").axis == "cols"
    assert plan_sweep((6, 6), (2, 2), 20, axis="rows").axis == "rows"


def off_centre(rect, home):
    """Twice the Manhattan offset of the rectangle's centre from home."""
    return abs(2 * rect.top + rect.height - 1 - 2 * home[0]) + abs(
        2 * rect.left + rect.width - 1 - 2 * home[1]
    )


def fitting_tours(rect, home, energy):
    """The flown tours of ``rect`` from ``home``, one per sweep variant, that fit ``energy``."""
    for axis, corner in VARIANTS:
        tour = SweepPlan(rect, axis, corner, 0).tour(home)
        if len(tour) - 1 <= energy:
            yield tour


def check_plan(plan, grid_shape, home, energy):
    """The plan's rectangle lies on the grid; its flown tour costs what it says, within energy."""
    rows, cols = grid_shape
    assert plan.rect.top >= 0 and plan.rect.bottom < rows
    assert plan.rect.left >= 0 and plan.rect.right < cols
    assert plan.cost == len(plan.tour(home)) - 1 <= energy


def moves_to(rect, home) -> int:
    """Moves from ``home`` to the nearest cell of ``rect`` (0 inside it)."""
    gap = max(0, rect.top - home[0], home[0] - rect.bottom)
    return gap + max(0, rect.left - home[1], home[1] - rect.right)


def brute_force_best(grid_shape, home, energy):
    """(largest area, best centring at that area) of the rectangles whose flown tour fits."""
    rows, cols = grid_shape
    best = (0, 0)
    for top, bottom in itertools.product(range(home[0] + 1), range(home[0], rows)):
        for left, right in itertools.product(range(home[1] + 1), range(home[1], cols)):
            rect = Rectangle(top, left, bottom - top + 1, right - left + 1)
            if any(fitting_tours(rect, home, energy)):
                best = max(best, (rect.area, -off_centre(rect, home)))
    return best


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6), st.integers(1, 6), st.data())
def test_small_lawnmower_rectangle_is_the_largest_that_fits(rows, cols, data):
    home, energy = draw_mission(data, rows, cols, max_energy=40)
    plan = plan_sweep((rows, cols), home, energy)
    assert plan.rect.contains(home)
    check_plan(plan, (rows, cols), home, energy)
    assert (plan.rect.area, -off_centre(plan.rect, home)) == brute_force_best(
        (rows, cols), home, energy
    )


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 10), st.integers(1, 10), st.data())
def test_small_lawnmower_covers_its_rectangle_without_gaps(rows, cols, data):
    home, energy = draw_mission(data, rows, cols, max_energy=60)
    planner = SmallLawnmowerPlanner()
    path = fly(planner, (rows, cols), home, energy, field=None)
    check_path(path, (rows, cols), home, energy)
    assert path == planner.plan_.tour(home)
    rect = planner.plan_.rect
    covered = {c for c in path if rect.contains(c)}
    assert len(covered) == rect.area


def test_small_lawnmower_without_energy_stays_home():
    assert fly(SmallLawnmowerPlanner(), (4, 4), (2, 1), 0, field=None) == [Cell(2, 1)]


def mask(shape, cells):
    m = np.zeros(shape, dtype=bool)
    for c in cells:
        m[c] = True
    return m


def flown_annotated(plan, home, annotated):
    return sum(1 for c in set(plan.tour(home)) if annotated[c])


def test_small_lawnmower_slides_its_strip_off_annotated_cells():
    # 1 x 9, home (0, 4), 8 moves: every 1 x 5 strip through home fits (4 + 4 moves);
    # the plain rule centres it on cols 2..6. Cols 2 and 3 were annotated before:
    # only the strip with home at its west end, cols 4..8, avoids them.
    annotated = mask((1, 9), [(0, 2), (0, 3)])
    assert plan_sweep((1, 9), (0, 4), 8).rect == Rectangle(0, 2, 1, 5)
    plan = plan_sweep((1, 9), (0, 4), 8, annotated=annotated)
    assert (plan.rect, plan.cost) == (Rectangle(0, 4, 1, 5), 8)
    assert flown_annotated(plan, (0, 4), annotated) == 0


def test_small_lawnmower_takes_the_clean_rectangle_next_to_home():
    # 3 x 4, home (0, 1), 8 moves: the plain rule sweeps rows 0-1, cols 0-2 (2 x 3).
    # With (0, 0), (0, 2) and (1, 0) annotated every rectangle of 6 cells through
    # home holds one; the only clean tour is the 2 x 3 just south of home (rows 1-2,
    # cols 1-3), entered at its NW corner: 1 + 5 + 2 = 8 moves.
    annotated = mask((3, 4), [(0, 0), (0, 2), (1, 0)])
    assert plan_sweep((3, 4), (0, 1), 8).rect == Rectangle(0, 0, 2, 3)
    plan = plan_sweep((3, 4), (0, 1), 8, annotated=annotated)
    assert sweep_of(plan) == (Rectangle(1, 1, 2, 3), "rows", "nw", 8)
    assert plan.tour((0, 1)) == [
        (0, 1), (1, 1), (1, 2), (1, 3), (2, 3), (2, 2), (2, 1), (1, 1), (0, 1)
    ]  # fmt: skip
    # The planner reads the mission's memory, and flies the plain rule without it.
    spec = make_spec((3, 4), (0, 1), 8, None, annotated=annotated)
    assert fly_mission(SmallLawnmowerPlanner(), spec, blind) == plan.tour((0, 1))
    plain = plan_sweep((3, 4), (0, 1), 8).tour((0, 1))
    off = SmallLawnmowerPlanner(avoid_annotated=False)
    assert fly_mission(off, spec, blind) == plain
    assert fly(SmallLawnmowerPlanner(), (3, 4), (0, 1), 8, None) == plain  # no memory


def test_small_lawnmower_prefers_the_least_overlap_when_none_is_clean():
    # Home (1, 1) in mission 1's strip (rows 1-2, cols 0-2): every rectangle of 6
    # cells through home re-flies some of it. The plain rule's rows 0-1, cols 0-2
    # re-flies 3; shifted one column east (rows 0-1, cols 1-3) only home and (1, 2).
    annotated = mask((4, 4), [(r, c) for r in (1, 2) for c in (0, 1, 2)])
    plain = plan_sweep((4, 4), (1, 1), 8)
    assert plain.rect == Rectangle(0, 0, 2, 3)
    plan = plan_sweep((4, 4), (1, 1), 8, annotated=annotated)
    assert (plan.rect, plan.cost) == (Rectangle(0, 1, 2, 3), 6)
    assert flown_annotated(plan, (1, 1), annotated) == 2 < flown_annotated(plain, (1, 1), annotated)


def test_small_lawnmower_without_annotated_cells_keeps_the_plain_rule():
    assert plan_sweep((6, 6), (2, 3), 20, annotated=np.zeros((6, 6), bool)) == plan_sweep(
        (6, 6), (2, 3), 20
    )
    assert MissionMemory.empty((6, 6)).annotated.sum() == 0
    with pytest.raises(ValueError, match=r"expected a \(6, 6\) mask"):
        plan_sweep((6, 6), (2, 3), 20, annotated=np.zeros((5, 6), bool))


def brute_force_least_annotated(grid_shape, home, energy, area, annotated):
    """Fewest annotated cells flown over every flown tour of ``area`` cells through or
    next to home that fits."""
    rows, cols = grid_shape
    best = None
    for h in range(1, rows + 1):
        if area % h or area // h > cols:
            continue
        w = area // h
        for top, left in itertools.product(range(rows - h + 1), range(cols - w + 1)):
            rect = Rectangle(top, left, h, w)
            if moves_to(rect, home) > 1:
                continue
            for tour in fitting_tours(rect, home, energy):
                n = sum(1 for c in set(tour) if annotated[c])
                best = n if best is None else min(best, n)
    return best


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 6), st.integers(1, 7), st.data())
def test_small_lawnmower_re_flies_the_fewest_annotated_cells(rows, cols, data):
    home, energy = draw_mission(data, rows, cols, max_energy=30)
    seed = data.draw(st.integers(0, 2**16))
    annotated = np.random.default_rng(seed).random((rows, cols)) < data.draw(st.floats(0, 1))
    plain = plan_sweep((rows, cols), home, energy)
    plan = plan_sweep((rows, cols), home, energy, annotated=annotated)
    # Same area, same energy rule; home inside or one move outside an edge.
    assert plan.rect.area == plain.rect.area
    check_plan(plan, (rows, cols), home, energy)
    assert moves_to(plan.rect, home) <= 1
    least = brute_force_least_annotated((rows, cols), home, energy, plan.rect.area, annotated)
    assert flown_annotated(plan, home, annotated) == least
    assert least <= flown_annotated(plain, home, annotated)
    if flown_annotated(plain, home, annotated) == least:
        assert plan == plain  # ties: the plain rule's choice first


# -- big lawnmower -----------------------------------------------------------------------


def test_big_lawnmower_by_hand_continues_where_it_stopped():
    planner = BigLawnmowerPlanner()
    first = fly(planner, (3, 3), (0, 0), 8, field=None)
    # Sweep (0,0) (0,1) (0,2) (1,2) (1,1) (1,0) (2,0); (2,1) is 3 away with 1 move left.
    assert first == [
        (0, 0), (0, 1), (0, 2), (1, 2), (1, 1), (1, 0), (2, 0), (1, 0), (0, 0)
    ]  # fmt: skip
    assert planner.next_index_ == 7
    second = fly(planner, (3, 3), (0, 0), 8, field=None)
    # Straight to (2, 1), finish the sweep at (2, 2), home.
    assert second == [
        (0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (1, 2), (0, 2), (0, 1), (0, 0)
    ]  # fmt: skip
    assert (planner.next_index_, planner.passes_) == (0, 1)
    third = fly(planner, (3, 3), (0, 0), 8, field=None)
    assert third == first  # a new pass from the first cell


def test_big_lawnmower_starts_in_the_nearest_or_the_given_corner():
    site = Rectangle(0, 0, 4, 7)
    assert nearest_corner(site, (3, 4)) == "se"
    assert nearest_corner(site, (1, 3)) == "nw"  # tie between nw and ne: N-W first
    planner = BigLawnmowerPlanner(corner="se", axis="cols")
    fly(planner, (4, 6), (0, 0), 4, field=None)
    assert planner.sweep_[:5] == [(3, 5), (2, 5), (1, 5), (0, 5), (0, 4)]
    planner = BigLawnmowerPlanner()
    fly(planner, (4, 6), (3, 4), 4, field=None)
    assert planner.sweep_[:3] == [(3, 5), (3, 4), (3, 3)]


def test_big_lawnmower_out_of_reach_makes_no_progress():
    planner = BigLawnmowerPlanner(corner="se")
    path = fly(planner, (1, 8), (0, 0), 6, field=None)
    assert path == [(0, 0), (0, 1), (0, 2), (0, 3), (0, 2), (0, 1), (0, 0)]
    assert planner.next_index_ == 0


def test_big_lawnmower_starts_a_new_sweep_on_a_new_grid():
    planner = BigLawnmowerPlanner()
    fly(planner, (3, 3), (0, 0), 6, field=None)
    fly(planner, (2, 2), (1, 1), 2, field=None)
    assert planner.sweep_shape_ == (2, 2) and planner.sweep_[0] == (1, 1)


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 7), st.integers(1, 7), st.data())
def test_big_lawnmower_covers_the_whole_site_over_missions(rows, cols, data):
    home = draw_home(data, rows, cols)
    # Enough to reach any cell and come back, so each mission moves the sweep on.
    energy = 2 * (rows + cols) + data.draw(st.integers(0, 20))
    planner = BigLawnmowerPlanner()
    flown: set[Cell] = set()
    for _ in range(rows * cols):
        start_index = getattr(planner, "next_index_", 0)
        path = fly(planner, (rows, cols), home, energy, field=None)
        check_path(path, (rows, cols), home, energy)
        flown |= set(path)
        done = planner.passes_ == 1
        # Everything before the sweep position has been flown: no gaps.
        assert set(planner.sweep_[: len(planner.sweep_) if done else planner.next_index_]) <= flown
        if done:
            break
        assert planner.next_index_ > start_index
    assert planner.passes_ == 1 and len(flown) == rows * cols


def test_big_lawnmower_state_round_trips_through_json():
    planner = BigLawnmowerPlanner()
    assert planner.state_dict() == {}
    fly(planner, (4, 5), (3, 4), 10, field=None)
    state = json.loads(json.dumps(planner.state_dict()))
    # Rows 3 and 2 from the south-east corner: the second row leads back home.
    assert state == {
        "grid_shape": [4, 5], "axis": "rows", "corner": "se", "next_index": 10, "passes": 0
    }  # fmt: skip
    resumed = BigLawnmowerPlanner()
    resumed.load_state_dict(state)
    # A different start must not re-pick the corner: the sweep carries on.
    assert fly(resumed, (4, 5), (0, 0), 12, None) == fly(planner, (4, 5), (0, 0), 12, None)
    assert resumed.state_dict() == planner.state_dict()
    resumed.load_state_dict({})  # nothing saved yet: nothing to restore
    assert resumed.next_index_ == planner.next_index_


@pytest.mark.parametrize(
    ("state", "message"),
    [
        ({"grid_shape": [4, 5]}, "expected grid_shape, axis, corner"),
        ({"grid_shape": [4, 5], "axis": "cols", "corner": "nw", "next_index": 0, "passes": 0},
         "saved with axis 'cols'"),
        ({"grid_shape": [4, 5], "axis": "rows", "corner": "nw", "next_index": 20, "passes": 0},
         "next index 20 do not describe a sweep"),
    ],
)  # fmt: skip
def test_big_lawnmower_refuses_a_broken_state(state, message):
    with pytest.raises(UserError, match=message):
        BigLawnmowerPlanner().load_state_dict(state)
