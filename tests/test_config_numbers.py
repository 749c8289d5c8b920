"""A number field's bounds are worded by the field's type, not by the value given
(docs/config.md: "expected a number" for a float field, "an integer" for an int one)."""

from __future__ import annotations

import pytest

from novelmap.config import load_config
from novelmap.errors import UserError


@pytest.mark.parametrize(
    ("override", "line"),
    [
        # A float field given a whole number out of range is still "a number".
        (
            "planner.params.border_penalty=-1",
            "planner.params.border_penalty: expected a number >= 0.0, got -1",
        ),
        (
            "planner.params.border_penalty=-0.5",
            "planner.params.border_penalty: expected a number >= 0.0, got -0.5",
        ),
        # An int field given a whole number out of range is "an integer".
        (
            "planner.params.border_width=-1",
            "planner.params.border_width: expected an integer >= 0, got -1",
        ),
        ("missions.count=0", "missions.count: expected an integer >= 1 and <= 1000, got 0"),
    ],
)
def test_out_of_range_numbers_are_named_by_their_field(override, line):
    with pytest.raises(UserError) as err:
        load_config({"planner": {"name": "ipp"}}, [override])
    assert err.value.lines == (line,)
