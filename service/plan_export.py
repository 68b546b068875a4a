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


MAV_CMD_NAV_TAKEOFF = 22
WPL_TAKEOFF_ALT_M = 10.0  # line 0's climb when the plan has no waypoint to take its altitude from


def _wpl_number(x, digits: int, unset: str = "nan") -> str:
    """A NaN parameter of the .plan (null there) means "unchanged" to the autopilot: param1–4 stay NaN (float
    fields); x, y, z go out as MISSION_ITEM_INT's integers, which have no NaN, so there it is 0 (``unset``)."""
    if x is None or not math.isfinite(float(x)):
        return unset
    return f"{float(x):.{digits}f}"


def dumps_wpl(plan: dict) -> str:
    """The ``build_plan`` mission as a QGC WPL 110 waypoint file: what pymavlink's ``mavwp`` (and so MAVProxy's
    ``wp load``), Mission Planner and QGroundControl read as plain text. Tab-separated: seq, current, frame,
    command, param1–4, x (lat), y (lon), z (alt), autocontinue.

    Line 0 is the home position. ArduPilot overwrites item 0 with its own home; MAVProxy sends it to a PX4 as an
    ordinary item, so it must be safe to fly: a NAV_TAKEOFF at home, relative altitude, climbing to the first
    waypoint's altitude (never a waypoint at the home's AMSL altitude, i.e. on the ground). Then one line per
    .plan item, its numbers those of the .plan (waypoint altitudes relative to home, frame 3; x, y, z that the
    .plan leaves unset are 0)."""
    mission = plan["mission"]
    home = mission["plannedHomePosition"]
    items = mission["items"]
    climb = next((it["params"][6] for it in items if it["command"] == MAV_CMD_NAV_WAYPOINT), WPL_TAKEOFF_ALT_M)
    lines = ["QGC WPL 110",
             "\t".join(["0", "1", str(MAV_FRAME_GLOBAL_RELATIVE_ALT), str(MAV_CMD_NAV_TAKEOFF), "0", "0", "0", "nan",
                        _wpl_number(home[0], 8), _wpl_number(home[1], 8), _wpl_number(climb, 3), "1"])]
    for seq, item in enumerate(items, start=1):
        p = item["params"]
        lines.append("\t".join([
            str(seq), "0", str(int(item["frame"])), str(int(item["command"])),
            *(_wpl_number(v, 6) for v in p[:4]), _wpl_number(p[4], 8, "0"), _wpl_number(p[5], 8, "0"),
            _wpl_number(p[6], 3, "0"),
            "1" if item.get("autoContinue", True) else "0"]))
    return "\n".join(lines) + "\n"
