"""QGroundControl .plan files: the documented structure, the commands, exact coordinates."""

from __future__ import annotations

import json
import math

import pytest

from novelmap.geo.qgc_plan import (
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    qgc_plan,
)

PATH = [(57.000039454139, 24.413391780025), (57.0001183624, 24.41339178), (57.0001183, 24.4133195)]


def check_plan_structure(plan: dict) -> None:
    """Keys and types of QGroundControl's Plan File Format (version 1, mission version 2)."""
    assert set(plan) == {
        "fileType",
        "geoFence",
        "groundStation",
        "mission",
        "rallyPoints",
        "version",
    }
    assert plan["fileType"] == "Plan" and plan["version"] == 1
    assert plan["groundStation"] == "QGroundControl"
    assert plan["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert plan["rallyPoints"] == {"points": [], "version": 2}
    mission = plan["mission"]
    assert set(mission) == {
        "cruiseSpeed",
        "firmwareType",
        "hoverSpeed",
        "items",
        "plannedHomePosition",
        "vehicleType",
        "version",
    }
    assert mission["version"] == 2
    assert isinstance(mission["firmwareType"], int) and isinstance(mission["vehicleType"], int)
    assert all(
        isinstance(mission[k], float) and mission[k] > 0 for k in ("cruiseSpeed", "hoverSpeed")
    )
    home = mission["plannedHomePosition"]
    assert isinstance(home, list) and len(home) == 3 and all(isinstance(v, float) for v in home)
    items = mission["items"]
    assert len(items) >= 3
    for i, item in enumerate(items, 1):
        assert set(item) == {"autoContinue", "command", "doJumpId", "frame", "params", "type"}
        assert item["type"] == "SimpleItem" and item["autoContinue"] is True
        assert item["doJumpId"] == i
        assert isinstance(item["command"], int) and isinstance(item["frame"], int)
        assert len(item["params"]) == 7
        assert all(p is None or isinstance(p, int | float) for p in item["params"])
    assert items[0]["command"] == MAV_CMD_NAV_TAKEOFF == 22
    assert items[-1]["command"] == MAV_CMD_NAV_RETURN_TO_LAUNCH == 20
    assert items[-1]["frame"] == 2 and items[-1]["params"] == [0] * 7
    for item in items[:-1]:
        assert item["frame"] == 3  # MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert item["params"][3] is None  # yaw NaN, written as null
    assert all(item["command"] == MAV_CMD_NAV_WAYPOINT == 16 for item in items[1:-1])


def test_plan_has_the_documented_structure_and_survives_json():
    plan = qgc_plan(PATH, altitude_m=40.0)
    check_plan_structure(plan)
    again = json.loads(json.dumps(plan, allow_nan=False))  # no NaN anywhere
    assert again == plan
    check_plan_structure(again)


def test_waypoints_are_the_path_in_order_with_exact_coordinates():
    plan = json.loads(json.dumps(qgc_plan(PATH, altitude_m=40.0)))
    items = plan["mission"]["items"]
    assert len(items) == len(PATH) + 2  # take-off, one per cell, return to launch
    for (lon, lat), item in zip(PATH, items[1:-1], strict=True):
        assert item["params"][4:] == [lat, lon, 40.0]  # lat, lon, altitude: exact round trip
    lon0, lat0 = PATH[0]
    assert items[0]["params"][4:] == [lat0, lon0, 40.0]  # take-off above home
    assert plan["mission"]["plannedHomePosition"] == [lat0, lon0, 0.0]


def test_home_and_settings():
    plan = qgc_plan([(8.5, 47.4)], home=(8.6, 47.3, 488.0), cruise_speed=10, hover_speed=3)
    check_plan_structure(plan)
    assert plan["mission"]["plannedHomePosition"] == [47.3, 8.6, 488.0]
    assert plan["mission"]["items"][0]["params"][4:6] == [47.3, 8.6]
    assert plan["mission"]["hoverSpeed"] == 3.0 and plan["mission"]["firmwareType"] == 12
    assert qgc_plan([(8.5, 47.4)], home=(8.6, 47.3))["mission"]["plannedHomePosition"][2] == 0.0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path_lonlat": []}, "the path is empty"),
        ({"path_lonlat": [(24.4, 95.0)]}, r"point 0 of the path: \(24.4, 95.0\) is not a WGS84"),
        ({"path_lonlat": [(math.nan, 0.0)]}, "not a WGS84"),
        ({"path_lonlat": [(1.0,)]}, r"expected \(lon, lat\)"),
        ({"path_lonlat": PATH, "altitude_m": 0}, "altitude must be > 0"),
        ({"path_lonlat": PATH, "home": (200.0, 0.0)}, "home"),
        ({"path_lonlat": PATH, "hover_speed": -1}, "hover_speed must be > 0"),
    ],
)
def test_bad_input_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        qgc_plan(**kwargs)
