"""QGroundControl `.plan` export of a mission's flown and planned views."""

from __future__ import annotations

import json
import math

MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_MOUNT_CONTROL = 205
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20


def _item(seq: int, command: int, params: list, frame: int = 2) -> dict:
    assert len(params) == 7
    return {"type": "SimpleItem", "autoContinue": True, "command": command, "doJumpId": seq, "frame": frame,
            "params": [None if isinstance(p, float) and not math.isfinite(p) else p for p in params]}


def build_plan(home: dict, views: list[dict], rtl: bool = True) -> dict:
    """Each view: waypoint (lat, lon, rel alt, yaw), gimbal pitch, one photo; detour points as plain waypoints."""
    items: list[dict] = []

    def add(cmd: int, params: list, frame: int = 2) -> None:
        items.append(_item(len(items) + 1, cmd, params, frame))

    for v in views:
        for via in v.get("via_geo", []):
            add(MAV_CMD_NAV_WAYPOINT, [0, 0, 0, math.nan, via["lat_deg"], via["lon_deg"], via["rel_alt_m"]],
                MAV_FRAME_GLOBAL_RELATIVE_ALT)
        add(MAV_CMD_NAV_WAYPOINT, [0, 0, 0, v["yaw_deg"], v["lat_deg"], v["lon_deg"], v["rel_alt_m"]],
            MAV_FRAME_GLOBAL_RELATIVE_ALT)
        add(MAV_CMD_DO_MOUNT_CONTROL, [v["gimbal_pitch_deg"], 0, 0, 0, 0, 0, 2])  # MAV_MOUNT_MODE_MAVLINK_TARGETING
        add(MAV_CMD_IMAGE_START_CAPTURE, [0, 0, 1, 0, math.nan, math.nan, math.nan])
    if rtl:
        add(MAV_CMD_NAV_RETURN_TO_LAUNCH, [0, 0, 0, 0, 0, 0, 0])
    return {
        "fileType": "Plan", "version": 1, "groundStation": "uavscan",
        "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 5, "hoverSpeed": 3,
                    "plannedHomePosition": [home["lat_deg"], home["lon_deg"], home["alt_m"]], "items": items},
        "geoFence": {"version": 2, "circles": [], "polygons": []},
        "rallyPoints": {"version": 2, "points": []},
    }


def dumps_plan(plan: dict) -> str:
    return json.dumps(plan, indent=2, allow_nan=False)
