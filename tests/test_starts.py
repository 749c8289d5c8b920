import pytest

from novelmap.errors import UserError
from novelmap.interfaces import Cell
from novelmap.starts import mission_start, spread_starts


def test_spread_is_the_quadrant_centres_cycling():
    assert spread_starts((24, 24)) == [Cell(6, 6), Cell(6, 18), Cell(18, 18), Cell(18, 6)]
    starts = [mission_start("spread", None, (24, 24), m) for m in range(1, 7)]
    assert starts[4] == starts[0] and starts[5] == starts[1]


def test_fixed_defaults_to_the_first_spread_start():
    assert mission_start("fixed", None, (8, 8), 3) == Cell(2, 2)
    assert mission_start("fixed", (1, 5), (8, 8), 3) == Cell(1, 5)


def test_explicit_list_cycles_and_is_checked():
    assert mission_start([[0, 0], [3, 3]], None, (4, 4), 3) == Cell(0, 0)
    with pytest.raises(UserError, match=r"missions.start: cell \[5, 0\] is outside the 4 x 4 grid"):
        mission_start([[5, 0]], None, (4, 4), 1)
