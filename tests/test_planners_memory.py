"""ipp with the mission memory: the prior by hand, annotated ground left at once, remembered
frontiers headed for, decay, and the energy rules under any memory (property tests)."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support_planners import blob_field, check_path, make_observe, make_spec, random_field

from novelmap.errors import UserError
from novelmap.geo.grid import manhattan
from novelmap.interfaces import Cell, MissionMemory, MissionSpec, Observation
from novelmap.mission.flight import fly_mission
from novelmap_planners.ipp import IPPParams, IPPPlanner, memory_prior

OFF = {"memory_annotated": False, "memory_prior": False}


def memory(shape, annotated=(), observed=()):
    """A memory: ``annotated`` cells, ``observed`` as ``(cell, z, gradient, mission)``."""
    m = MissionMemory.empty(shape)
    for cell in annotated:
        m.annotated[cell] = True
    for cell, z, gradient, mission in observed:
        m.novelty[cell] = z
        m.gradient[cell] = gradient
        m.mission[cell] = mission
    return m


def spec(shape, home, energy, mem=None, mission=3, seed=0, thresholds=(0.0, 1.0)):
    return MissionSpec(
        grid_shape=shape,
        start=Cell(*home),
        energy=energy,
        mission=mission,
        thresholds=thresholds,
        rng=np.random.default_rng(seed),
        memory=mem,
    )


def fly_table(planner, mission_spec, table, default=0.5):
    """Fly with observations from ``table``: cell -> novelty (threshold units), else ``default``."""

    def observe(cell, energy_left):
        return Observation(
            cell=cell, energy_left=energy_left, novelty=table.get(tuple(cell), default),
            gradient=(0.0, 0.0),
        )  # fmt: skip

    return fly_mission(planner, mission_spec, observe)


# -- the prior, by hand ------------------------------------------------------------------


def test_the_prior_by_hand():
    # Mission 3, decay 0.5, c = 0.5. (1, 1): annotated, seen novel in mission 2 (z = 3,
    # gradient east): no prior of its own, w = 0.5, so its east neighbour gets
    # 0.5 + 0.5 * (3 - 0.5) = 1.75. (0, 3): not annotated, seen novel in mission 1
    # (z = 2.5): w = 0.25, 0.5 + 0.25 * 2 = 1.0. (2, 0): seen, not novel (z = 0.9): c.
    mem = memory(
        (3, 4),
        annotated=[(1, 1)],
        observed=[((1, 1), 3.0, (0.0, 2.0), 2), ((0, 3), 2.5, (0.0, 0.0), 1),
                  ((2, 0), 0.9, (0.0, 1.0), 2)],
    )  # fmt: skip
    expected = np.full((3, 4), 0.5)
    expected[1, 2] = 1.75
    expected[0, 3] = 1.0
    np.testing.assert_allclose(memory_prior(mem, 3, 0.5, 0.5), expected)


def test_a_diagonal_gradient_raises_both_neighbours_it_points_between():
    mem = memory((3, 3), annotated=[(1, 1)], observed=[((1, 1), 2.5, (1.0, 1.0), 1)])
    prior = memory_prior(mem, 2, 0.5, 0.5)
    raised = 0.5 + math.sqrt(0.5) * 0.5 * 2.0  # cos 45 degrees, w = 0.5, z - c = 2
    np.testing.assert_allclose(prior[1, 2], raised)
    np.testing.assert_allclose(prior[2, 1], raised)
    assert prior[0, 1] == prior[1, 0] == prior[1, 1] == 0.5  # behind it, and itself (annotated)


def test_the_gradient_raises_only_cells_never_seen_and_never_annotated():
    # The east neighbour was seen (not novel) or annotated: it keeps c.
    for extra in ({"observed": [((1, 2), 0.2, (0.0, 0.0), 1)]}, {"annotated": [(1, 2)]}):
        mem = memory(
            (3, 3),
            annotated=[(1, 1), *extra.get("annotated", [])],
            observed=[((1, 1), 3.0, (0.0, 1.0), 1), *extra.get("observed", [])],
        )
        np.testing.assert_array_equal(memory_prior(mem, 2, 0.5, 0.5), np.full((3, 3), 0.5))


def test_only_cells_above_beta_count_and_only_earlier_missions():
    at_beta = memory((2, 2), observed=[((0, 0), 1.0, (0.0, 1.0), 1)])
    np.testing.assert_array_equal(memory_prior(at_beta, 2, 0.5, 0.5), np.full((2, 2), 0.5))
    now = memory((2, 2), observed=[((0, 0), 3.0, (0.0, 1.0), 2)])
    np.testing.assert_array_equal(memory_prior(now, 2, 0.5, 0.5), np.full((2, 2), 0.5))


def test_the_prior_decays_with_the_missions_since():
    mem = memory((1, 3), annotated=[(0, 0)], observed=[((0, 0), 3.0, (0.0, 1.0), 1)])
    # 0.5 + decay**k * 2.5 for k = 1, 2, 3 missions since mission 1.
    east = [memory_prior(mem, m, 0.5, 0.5)[0, 1] for m in (2, 3, 4)]
    np.testing.assert_allclose(east, [1.75, 1.125, 0.8125])
    assert memory_prior(mem, 4, 0.5, 1.0)[0, 1] == pytest.approx(3.0)  # no decay
    np.testing.assert_array_equal(memory_prior(mem, 2, 0.5, 0.0), np.full((1, 3), 0.5))


def test_the_prior_never_falls_below_the_initial_novelty():
    mem = memory((1, 3), observed=[((0, 1), 2.0, (0.0, 1.0), 1)])
    np.testing.assert_array_equal(memory_prior(mem, 2, 5.0, 0.5), np.full((1, 3), 5.0))


# -- the planner -------------------------------------------------------------------------


def test_the_params_model_and_init_agree():
    defaults = {
        name: p.default
        for name, p in inspect.signature(IPPPlanner).parameters.items()
        if p.kind is p.KEYWORD_ONLY
    }
    model = {name: f.default for name, f in IPPParams.model_fields.items()}
    assert defaults == model
    assert model["memory_annotated"] is True and model["memory_prior"] is True
    assert model["memory_decay"] == 0.5 and model["memory_travel_cost"] == 0.1


def test_annotated_surroundings_are_left_at_once():
    # Home (3, 3) of 7 x 7 in an annotated 3 x 3 block: out in the fewest moves (2),
    # on the breadth-first route N first; without the memory the drone stays inside.
    mem = memory((7, 7), annotated=[(r, c) for r in range(2, 5) for c in range(2, 5)])
    planner = IPPPlanner()
    path = fly_table(planner, spec((7, 7), (3, 3), 20, mem), {})
    assert path[1:3] == [Cell(2, 3), Cell(1, 3)]
    inside = [c for c in path[1:] if mem.annotated[c]]
    assert len(set(inside)) <= 2 + 2  # one way out, one way back in
    blind = fly_table(IPPPlanner(**OFF), spec((7, 7), (3, 3), 20, mem), {})
    assert mem.annotated[blind[2]]  # wanders the annotated block first


def test_a_remembered_frontier_is_where_the_next_mission_heads_first():
    # Mission 2 flew east from home (4, 4) and turned home at (4, 6), novel (z = 2.5) with
    # its gradient pointing east: (4, 7) starts at 0.5 + 0.5 * 2 = 1.5. Home and the way out
    # are annotated, so the drone is boxed in: the nearest unvisited cell (2, 4) is worth
    # 0.5 - 0.1 * 2, the frontier 1.5 - 0.1 * 3: it flies east.
    block = [(r, c) for r in range(3, 6) for c in range(3, 6)] + [(4, 6)]
    mem = memory((9, 9), annotated=block, observed=[((4, 6), 2.5, (0.0, 1.0), 2)])
    path = fly_table(IPPPlanner(), spec((9, 9), (4, 4), 24, mem), {(4, 7): 2.0})
    assert path[:4] == [Cell(4, 4), Cell(4, 5), Cell(4, 6), Cell(4, 7)]
    # Only annotated ground known: the nearest way out, north.
    plain = fly_table(IPPPlanner(memory_prior=False), spec((9, 9), (4, 4), 24, mem), {})
    assert plain[:3] == [Cell(4, 4), Cell(3, 4), Cell(2, 4)]
    # A travel cost above what the frontier is worth: the nearest way out again.
    far = fly_table(IPPPlanner(memory_travel_cost=2.0), spec((9, 9), (4, 4), 24, mem), {})
    assert far[:3] == plain[:3]


def test_a_remembered_novel_cell_next_to_home_is_the_first_step():
    # (4, 5) was flown but not annotated (an annotation budget) and seen novel: the field
    # at home (low, no gradient) is flat but for it.
    mem = memory((9, 9), observed=[((4, 5), 3.0, (0.0, 0.0), 1)])
    for seed in range(5):
        path = fly_table(IPPPlanner(), spec((9, 9), (4, 4), 10, mem, seed=seed), {(4, 4): -1.0})
        assert path[1] == Cell(4, 5)
    firsts = {
        fly_table(IPPPlanner(**OFF), spec((9, 9), (4, 4), 10, mem, seed=s), {(4, 4): -1.0})[1]
        for s in range(12)
    }
    assert len(firsts) > 1  # without the memory: a tie broken at random


def test_the_frontier_pull_fades_with_the_missions_since():
    block = [(r, c) for r in range(3, 6) for c in range(3, 6)] + [(4, 6)]
    mem = memory((9, 9), annotated=block, observed=[((4, 6), 2.5, (0.0, 1.0), 2)])
    # The frontier (4, 7) against the nearest way out (2, 4), worth 0.5 - 0.1 * 2:
    # mission 3, 0.5 + 2 / 2 - 0.1 * 3 beats it; mission 7, 0.5 + 2 / 32 - 0.3 does not.
    soon = fly_table(IPPPlanner(), spec((9, 9), (4, 4), 24, mem, mission=3), {})
    late = fly_table(IPPPlanner(), spec((9, 9), (4, 4), 24, mem, mission=7), {})
    assert soon[1] == Cell(4, 5) and late[1] == Cell(3, 4)


def test_a_nan_reading_keeps_the_cells_prior():
    mem = memory((3, 3), observed=[((1, 1), 3.0, (0.0, 0.0), 1)])
    planner = IPPPlanner()
    planner.reset(spec((3, 3), (1, 1), 6, mem, mission=2))
    planner.step(Observation(cell=Cell(1, 1), energy_left=6, novelty=float("nan")))
    assert planner.novelty_[1, 1] == pytest.approx(0.5 + 0.5 * 2.5)


def test_a_memory_of_another_grid_is_refused():
    with pytest.raises(UserError, match=r"memory does not fit the grid: annotated: expected"):
        IPPPlanner().reset(spec((3, 3), (0, 0), 4, MissionMemory.empty((3, 4))))


def test_an_empty_memory_changes_nothing():
    grid, field = (10, 10), blob_field((10, 10), (3, 6), 1.5, noise=0.05)
    for seed in range(4):
        s = make_spec(grid, (7, 2), 30, field, seed)
        with_memory = MissionSpec(**{**s.__dict__, "memory": MissionMemory.empty(grid)})
        s = make_spec(grid, (7, 2), 30, field, seed)
        assert fly_mission(IPPPlanner(), with_memory, make_observe(field)) == fly_mission(
            IPPPlanner(), s, make_observe(field)
        )


# -- any memory: the rules hold, and memory off is the planner without memory ------------------


@st.composite
def remembered_missions(draw):
    rows, cols = draw(st.integers(1, 10)), draw(st.integers(1, 10))
    start = (draw(st.integers(0, rows - 1)), draw(st.integers(0, cols - 1)))
    energy = draw(st.integers(0, 50))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    if draw(st.booleans()):
        field = random_field((rows, cols), seed)
    else:
        centre = (draw(st.floats(0, rows - 1)), draw(st.floats(0, cols - 1)))
        field = blob_field((rows, cols), centre, sigma=draw(st.floats(0.5, 4.0)), noise=0.05)
    mission = draw(st.integers(2, 5))
    mem = MissionMemory.empty((rows, cols))
    mem.annotated[...] = rng.random((rows, cols)) < draw(st.floats(0.0, 0.9))
    seen = rng.random((rows, cols)) < draw(st.floats(0.0, 0.9))
    mem.mission[seen] = rng.integers(1, mission, size=int(seen.sum()))
    mem.novelty[seen] = rng.uniform(-1.0, 4.0, size=int(seen.sum()))
    mem.gradient[seen] = rng.normal(size=(int(seen.sum()), 2))
    params = {
        "memory_decay": draw(st.floats(0.0, 1.0)),
        "memory_travel_cost": draw(st.sampled_from([0.0, 0.05, 0.1, 1.0])),
    }
    return (rows, cols), start, energy, field, seed, mission, mem, params


def fly_remembering(planner, mission_tuple, memory_given=True):
    grid, start, energy, field, seed, mission, mem, _ = mission_tuple
    s = make_spec(grid, start, energy, field, seed, mission=mission)
    s = MissionSpec(**{**s.__dict__, "memory": mem if memory_given else None})
    return fly_mission(planner, s, make_observe(field))


@settings(max_examples=40, deadline=None)
@given(m=remembered_missions())
def test_any_memory_keeps_the_energy_rules_and_is_deterministic(m):
    grid, start, energy = m[0], m[1], m[2]
    path = fly_remembering(IPPPlanner(**m[7]), m)
    check_path(path, grid, start, energy)
    assert path == fly_remembering(IPPPlanner(**m[7]), m)


@settings(max_examples=40, deadline=None)
@given(m=remembered_missions())
def test_no_revisit_while_a_fresh_neighbour_is_affordable_annotated_cells_counting_as_seen(m):
    grid, start, energy, mem = m[0], m[1], m[2], m[6]
    path = fly_remembering(IPPPlanner(**m[7]), m)
    seen = {tuple(c) for c in zip(*np.nonzero(mem.annotated), strict=True)} | {start}
    for i, (here, nxt) in enumerate(zip(path, path[1:], strict=False)):
        left = energy - i
        if nxt in seen:
            for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
                n = (here[0] + dr, here[1] + dc)
                inside = 0 <= n[0] < grid[0] and 0 <= n[1] < grid[1]
                assert not (inside and n not in seen and manhattan(n, start) <= left - 1), (i, n)
        seen.add(tuple(nxt))


@settings(max_examples=40, deadline=None)
@given(m=remembered_missions())
def test_energy_is_left_only_when_nothing_unannotated_is_in_reach(m):
    grid, start, energy, mem = m[0], m[1], m[2], m[6]
    path = fly_remembering(IPPPlanner(**m[7]), m)
    left = energy - (len(path) - 1)
    rows, cols = grid
    unflown = {(r, c) for r in range(rows) for c in range(cols) if not mem.annotated[r, c]}
    unflown -= {tuple(c) for c in path}
    assert all(2 * manhattan((r, c), start) > left for r, c in unflown)


@settings(max_examples=40, deadline=None)
@given(m=remembered_missions())
def test_memory_off_flies_bit_for_bit_as_without_memory(m):
    params = {**m[7], **OFF}
    assert fly_remembering(IPPPlanner(**params), m) == fly_remembering(
        IPPPlanner(), m, memory_given=False
    )
