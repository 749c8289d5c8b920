import pytest
from support_planners import Scripted, blind, small_spec

from novelmap.errors import PlannerError
from novelmap.interfaces import Cell
from novelmap.mission.flight import fly_mission, return_leg_start


def test_a_legal_loop_is_flown():
    path = fly_mission(Scripted([(1, 2), (2, 2), (2, 1), (1, 1)]), small_spec(), blind)
    assert path == [(1, 1), (1, 2), (2, 2), (2, 1), (1, 1)]


def test_out_of_energy_ends_at_home_without_asking_again():
    path = fly_mission(Scripted([(0, 1), (1, 1), (0, 1)]), small_spec(energy=2), blind)
    assert path == [(1, 1), (0, 1), (1, 1)]


@pytest.mark.parametrize(
    ("start", "moves", "message"),
    [
        ((1, 2), [(1, 3)], r"Scripted left the grid: \(1, 2\) -> \(1, 3\)"),
        ((1, 1), [(2, 2)], r"Scripted jumped: \(1, 1\) -> \(2, 2\)"),
        ((1, 1), [(1, 2)], r"ended the mission at \(1, 2\), not at home \(1, 1\)"),
        ((1, 1), [(1, 2), (1, 1), (1, 2), (0, 2)], r"moved to \(0, 2\) with 1 moves left"),
    ],
)
def test_broken_rules_raise(start, moves, message):
    with pytest.raises(PlannerError, match=message):
        fly_mission(Scripted(moves), small_spec(start=start), blind)


def test_return_leg_is_the_final_approach_home():
    home = Cell(0, 0)
    path = [home, (0, 1), (0, 2), (1, 2), (1, 1), (1, 0), (0, 0)]
    path = [Cell(*c) for c in path]
    # (1, 2) is 3 away; from there every move gets closer: the leg starts at index 3
    assert return_leg_start(path) == 3
    assert return_leg_start([home]) == 0


def test_a_label_names_the_registered_plugin_instead_of_the_class():
    label = "planner plugin 'scripted' (distribution 'novelmap-tests')"
    with pytest.raises(PlannerError) as info:
        fly_mission(Scripted([(1, 3)]), small_spec(start=(1, 2)), blind, name=label)
    assert str(info.value) == f"{label}: left the grid: (1, 2) -> (1, 3)"
    assert info.value.plugin == label


def test_a_wrong_return_type_names_the_rule():
    class Says(Scripted):
        def step(self, observation):
            return "north"

    with pytest.raises(PlannerError, match=r"step\(\) returned 'north' \(str\); expected a"):
        fly_mission(Says([]), small_spec(), blind)
