"""A flown path as a QGroundControl mission: the ``.plan`` JSON file.

The format is QGroundControl's own (its developer guide, "Plan File Format"):
a top-level object with ``fileType: "Plan"``, ``version: 1``,
``groundStation``, the ``mission`` object (``version: 2``, ``firmwareType``,
``vehicleType``, ``cruiseSpeed``, ``hoverSpeed``, ``plannedHomePosition`` as
``[lat, lon, AMSL alt]`` and the ``items``) and empty ``geoFence`` and
``rallyPoints`` objects. Every item is a ``SimpleItem``, one MAVLink
``MISSION_ITEM``: ``command`` (``MAV_CMD``), ``frame`` (``MAV_FRAME``),
``params`` (param1-4, then latitude, longitude, altitude; JSON has no NaN,
so a NaN parameter is ``null``, as QGroundControl writes it), ``doJumpId``
(numbered from 1) and ``autoContinue``.

``qgc_plan`` writes a take-off at home (``MAV_CMD_NAV_TAKEOFF``), one
waypoint per cell of the path (``MAV_CMD_NAV_WAYPOINT``), all at
``altitude_m`` above home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``), and a return
to launch (``MAV_CMD_NAV_RETURN_TO_LAUNCH``, no coordinates, so
``MAV_FRAME_MISSION`` as QGroundControl writes it). The optional per-item keys
``Altitude``, ``AltitudeMode`` and ``AMSLAltAboveTerrain`` and the mission's
``globalPlanAltitudeMode`` are left out: QGroundControl then takes the
altitude mode from each item's frame, whereas the numbers of its altitude-mode
enumeration differ between its versions. The plan holds no camera commands:
set the camera to trigger by time or distance, or add them in QGroundControl.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
#: ``MAV_AUTOPILOT_PX4``; ArduPilot is 3 (``MAV_AUTOPILOT_ARDUPILOTMEGA``).
FIRMWARE_PX4 = 12
#: ``MAV_TYPE_QUADROTOR``.
VEHICLE_QUADROTOR = 2


def _lonlat(point: Sequence[float], what: str) -> tuple[float, float]:
    try:
        lon, lat = float(point[0]), float(point[1])
    except (TypeError, ValueError, IndexError):
        raise ValueError(f"{what}: expected (lon, lat), got {point!r}") from None
    if not (math.isfinite(lon) and math.isfinite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90):
        raise ValueError(
            f"{what}: ({lon}, {lat}) is not a WGS84 (lon, lat) in degrees: "
            "expected -180 <= lon <= 180 and -90 <= lat <= 90"
        )
    return lon, lat


def _item(jump_id: int, command: int, frame: int, params: list[Any]) -> dict[str, Any]:
    return {
        "autoContinue": True,
        "command": command,
        "doJumpId": jump_id,
        "frame": frame,
        "params": [None if isinstance(p, float) and math.isnan(p) else p for p in params],
        "type": "SimpleItem",
    }


def qgc_plan(
    path_lonlat: Sequence[tuple[float, float]],
    altitude_m: float = 50.0,
    home: tuple[float, ...] | None = None,
    *,
    cruise_speed: float = 15.0,
    hover_speed: float = 5.0,
    firmware_type: int = FIRMWARE_PX4,
    vehicle_type: int = VEHICLE_QUADROTOR,
) -> dict[str, Any]:
    """The ``.plan`` JSON (a dict) flying ``path_lonlat`` (WGS84 ``(lon, lat)``
    degrees, one per cell visited, in order) at ``altitude_m`` above home.

    ``home`` is ``(lon, lat)`` or ``(lon, lat, AMSL altitude in m)``; by
    default the first point of the path at AMSL altitude 0 (QGroundControl
    replaces the planned home with the vehicle's once one is connected). The
    items are: take-off at home, one waypoint per point, return to launch:
    ``len(path_lonlat) + 2`` in all. Speeds are in m/s.
    """
    if len(path_lonlat) == 0:
        raise ValueError("QGC plan: the path is empty; expected at least the start")
    points = [_lonlat(p, f"QGC plan: point {i} of the path") for i, p in enumerate(path_lonlat)]
    altitude = float(altitude_m)
    if not (math.isfinite(altitude) and altitude > 0):
        raise ValueError(f"QGC plan: altitude must be > 0 m above home, got {altitude_m!r}")
    for name, speed in (("cruise_speed", cruise_speed), ("hover_speed", hover_speed)):
        if not (math.isfinite(float(speed)) and speed > 0):
            raise ValueError(f"QGC plan: {name} must be > 0 m/s, got {speed!r}")
    if home is None:
        home_lon, home_lat, home_alt = *points[0], 0.0
    else:
        home_lon, home_lat = _lonlat(home, "QGC plan: home")
        home_alt = float(home[2]) if len(home) > 2 else 0.0
        if not math.isfinite(home_alt):
            raise ValueError(f"QGC plan: home altitude must be finite, got {home[2]!r}")

    nan = float("nan")
    items = [
        _item(
            1,
            MAV_CMD_NAV_TAKEOFF,
            MAV_FRAME_GLOBAL_RELATIVE_ALT,
            [0, 0, 0, nan, home_lat, home_lon, altitude],
        )
    ]
    for lon, lat in points:
        # param1 hold time 0 s, param2 acceptance radius 0 (the autopilot's default),
        # param3 pass radius 0, param4 yaw NaN (unchanged).
        items.append(
            _item(
                len(items) + 1,
                MAV_CMD_NAV_WAYPOINT,
                MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0, 0, 0, nan, lat, lon, altitude],
            )
        )
    items.append(_item(len(items) + 1, MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_FRAME_MISSION, [0] * 7))
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": float(cruise_speed),
            "firmwareType": int(firmware_type),
            "hoverSpeed": float(hover_speed),
            "items": items,
            "plannedHomePosition": [home_lat, home_lon, home_alt],
            "vehicleType": int(vehicle_type),
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
