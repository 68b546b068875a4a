"""What a mission is made of: MAVLink mission items, the enums this vehicle speaks, and the validator that refuses
what it cannot fly with the MAV_MISSION_RESULT naming the faulty field."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from conventions.geo import GeoPoint, LocalFrame

# MAVLink enums we use (common.xml)
MAV_MISSION_ACCEPTED, MAV_MISSION_ERROR, MAV_MISSION_UNSUPPORTED_FRAME, MAV_MISSION_UNSUPPORTED = 0, 1, 2, 3
MAV_MISSION_NO_SPACE, MAV_MISSION_INVALID_PARAM1, MAV_MISSION_INVALID_PARAM2 = 4, 6, 7
MAV_MISSION_INVALID_PARAM5_X, MAV_MISSION_INVALID_PARAM6_Y, MAV_MISSION_INVALID_PARAM7 = 10, 11, 12
MAV_MISSION_INVALID_SEQUENCE, MAV_MISSION_DENIED = 13, 14
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_PAUSED, MISSION_STATE_COMPLETE = 4, 5
MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED = 0, 2
MAV_SEVERITY_ERROR, MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 3, 4, 6

CMD_WAYPOINT, CMD_LOITER_TIME, CMD_RTL, CMD_LAND, CMD_TAKEOFF, CMD_DELAY = 16, 19, 20, 21, 22, 93
CMD_CHANGE_SPEED, CMD_DIGICAM_CONTROL, CMD_MOUNT_CONFIGURE, CMD_MOUNT_CONTROL = 178, 203, 204, 205
CMD_MISSION_START, CMD_GIMBAL_PITCHYAW, CMD_GIMBAL_CONFIGURE = 300, 1000, 1001
CMD_DO_SET_MODE = 176
CMD_IMAGE_START_CAPTURE, CMD_IMAGE_STOP_CAPTURE = 2000, 2001
SUPPORTED_COMMANDS = {
    CMD_WAYPOINT: "NAV_WAYPOINT", CMD_LOITER_TIME: "NAV_LOITER_TIME", CMD_RTL: "NAV_RETURN_TO_LAUNCH",
    CMD_LAND: "NAV_LAND", CMD_TAKEOFF: "NAV_TAKEOFF", CMD_DELAY: "NAV_DELAY", CMD_CHANGE_SPEED: "DO_CHANGE_SPEED",
    CMD_DIGICAM_CONTROL: "DO_DIGICAM_CONTROL", CMD_MOUNT_CONFIGURE: "DO_MOUNT_CONFIGURE",
    CMD_MOUNT_CONTROL: "DO_MOUNT_CONTROL", CMD_GIMBAL_PITCHYAW: "DO_GIMBAL_MANAGER_PITCHYAW",
    CMD_GIMBAL_CONFIGURE: "DO_GIMBAL_MANAGER_CONFIGURE", CMD_IMAGE_START_CAPTURE: "IMAGE_START_CAPTURE",
    CMD_IMAGE_STOP_CAPTURE: "IMAGE_STOP_CAPTURE",
}
POSITION_COMMANDS = {CMD_WAYPOINT, CMD_TAKEOFF, CMD_LAND, CMD_LOITER_TIME}
FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 0, 3, 5, 6
FRAME_TERRAIN, FRAME_TERRAIN_INT = 10, 11
GLOBAL_FRAMES = {FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT, FRAME_TERRAIN,
                 FRAME_TERRAIN_INT}
MAX_ITEMS = 2000


@dataclass
class RawItem:
    """One MAVLink MISSION_ITEM_INT (x, y are degrees × 1e7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = math.nan
    param2: float = math.nan
    param3: float = math.nan
    param4: float = math.nan
    x: int = 0
    y: int = 0
    z: float = math.nan
    mission_type: int = 0

    @classmethod
    def from_fields(cls, f: dict) -> RawItem:
        def flt(k: str) -> float:
            v = f.get(k)
            return math.nan if v is None else float(v)

        return cls(seq=int(f["seq"]), frame=int(f.get("frame", 0)), command=int(f["command"]),
                   current=int(f.get("current", 0)), autocontinue=int(f.get("autocontinue", 1)),
                   param1=flt("param1"), param2=flt("param2"), param3=flt("param3"), param4=flt("param4"),
                   x=int(f.get("x", 0)), y=int(f.get("y", 0)), z=flt("z"), mission_type=int(f.get("mission_type", 0)))

    def to_fields(self) -> dict:
        d = {k: getattr(self, k) for k in ("seq", "frame", "command", "current", "autocontinue", "param1", "param2",
                                          "param3", "param4", "x", "y", "z", "mission_type")}
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


class MissionRejected(Exception):
    def __init__(self, code: int, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


def finite(v: float) -> bool:
    """A real, finite number (MAVLink sends NaN for "not set")."""
    return isinstance(v, float | int) and math.isfinite(v)


class MissionValidator:
    """Refuses what this vehicle cannot fly, with the MAV_MISSION_RESULT that names the faulty field."""

    def __init__(self, local: LocalFrame, home: GeoPoint, max_range_m: float = 2000.0, max_alt_m: float = 300.0):
        self.local, self.home = local, home
        self.max_range_m, self.max_alt_m = max_range_m, max_alt_m

    def item_enu(self, it: RawItem) -> np.ndarray:
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            alt = it.z
        elif it.frame in (FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT):
            alt = self.home.alt_m + it.z
        else:  # terrain-relative: our ground is flat at the scene origin's altitude
            alt = self.local.origin.alt_m + it.z
        return self.local.to_enu(lat, lon, alt)

    def check(self, it: RawItem) -> None:
        where = f"item {it.seq}"
        if it.mission_type != 0:
            raise MissionRejected(MAV_MISSION_UNSUPPORTED, f"{where}: mission_type {it.mission_type} not supported")
        if it.command not in SUPPORTED_COMMANDS:
            raise MissionRejected(MAV_MISSION_UNSUPPORTED, f"{where}: command {it.command} not supported")
        name = SUPPORTED_COMMANDS[it.command]
        if it.command == CMD_CHANGE_SPEED and not (finite(it.param2) and 0 < it.param2 <= 20):
            raise MissionRejected(MAV_MISSION_INVALID_PARAM2, f"{where} {name}: speed {it.param2} m/s not in (0, 20]")
        if it.command in (CMD_LOITER_TIME, CMD_DELAY) and not (finite(it.param1) and 0 <= it.param1 <= 3600):
            raise MissionRejected(MAV_MISSION_INVALID_PARAM1, f"{where} {name}: time {it.param1} s not in [0, 3600]")
        if it.command not in POSITION_COMMANDS:
            return
        if it.command == CMD_WAYPOINT and finite(it.param2) and it.param2 < 0:
            raise MissionRejected(MAV_MISSION_INVALID_PARAM2, f"{where} {name}: negative acceptance radius")
        if it.frame not in GLOBAL_FRAMES:
            raise MissionRejected(MAV_MISSION_UNSUPPORTED_FRAME, f"{where} {name}: frame {it.frame} not supported")
        here_ok = it.command in (CMD_TAKEOFF, CMD_LAND) and it.x == 0 and it.y == 0  # 0,0 = where the vehicle is
        if not finite(it.z):
            raise MissionRejected(MAV_MISSION_INVALID_PARAM7, f"{where} {name}: altitude is not a number")
        if not here_ok:
            if not -90.0 <= it.x * 1e-7 <= 90.0:
                raise MissionRejected(MAV_MISSION_INVALID_PARAM5_X, f"{where} {name}: latitude {it.x * 1e-7} out of range")
            if not -180.0 <= it.y * 1e-7 <= 180.0:
                raise MissionRejected(MAV_MISSION_INVALID_PARAM6_Y,
                                      f"{where} {name}: longitude {it.y * 1e-7} out of range")
            enu = self.item_enu(it)
            home_enu = self.local.to_enu(self.home.lat_deg, self.home.lon_deg, self.home.alt_m)
            dist = float(np.hypot(*(enu[:2] - home_enu[:2])))
            if not math.isfinite(dist) or dist > self.max_range_m:
                raise MissionRejected(MAV_MISSION_INVALID_PARAM5_X,
                                      f"{where} {name}: {dist:.0f} m from home, beyond the {self.max_range_m:.0f} m range")
            z = float(enu[2])
        else:
            z = it.z if it.frame in (FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT, FRAME_TERRAIN, FRAME_TERRAIN_INT) \
                else it.z - self.local.origin.alt_m
        if it.command != CMD_LAND:
            if z < 0.0:
                raise MissionRejected(MAV_MISSION_INVALID_PARAM7, f"{where} {name}: {-z:.1f} m below ground")
            if z > self.max_alt_m:
                raise MissionRejected(MAV_MISSION_INVALID_PARAM7,
                                      f"{where} {name}: {z:.0f} m above ground, over the {self.max_alt_m:.0f} m ceiling")
