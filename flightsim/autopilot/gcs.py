"""What a ground station talks to besides missions: the vehicle's identity on the wire (HEARTBEAT and
AUTOPILOT_VERSION re-encoded in link.py), flight modes set by name (MAV_CMD_DO_SET_MODE and SET_MODE), the
parameter protocol (params.py), MAVFTP's absence, and the status messages MAVSDK's TelemetryServer does not send
right (SYS_STATUS, BATTERY_STATUS) or at all (VFR_HUD)."""

from __future__ import annotations

import asyncio
import logging
import math
import struct
from typing import TYPE_CHECKING, Protocol

import numpy as np

from flightsim.autopilot import px4_modes
from flightsim.autopilot.items import (
    CMD_DO_SET_MODE,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_SEVERITY_WARNING,
)
from flightsim.autopilot.link import mavlink2
from flightsim.autopilot.params import ParamTable, defs

if TYPE_CHECKING:
    from conventions.geo import LocalFrame
    from flightsim.autopilot.battery import Battery
    from flightsim.autopilot.executor import ItemExecutor
    from flightsim.autopilot.failsafe import BatteryFailsafe, Geofence, LinkLossFailsafe
    from flightsim.autopilot.items import MissionValidator, RawItem
    from flightsim.autopilot.modes import ModeMachine
    from flightsim.autopilot.rtl import ReturnToLaunch
    from flightsim.vehicle import F450

log = logging.getLogger("flightsim.autopilot")

SYSID, COMPID = 1, 1
MAV_RESULT_UNSUPPORTED = 3
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 7
# AUTOPILOT_VERSION.capabilities: PARAM_FLOAT, MISSION_INT, COMMAND_INT, PARAM_ENCODE_BYTEWISE, MAVLINK2 — not FTP
# (32): clients that read it do not try MAVFTP; the ones that try anyway get an immediate NAK.
CAPABILITIES = 2 | 4 | 8 | 16 | 8192
PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # the PX4 release whose conventions this vehicle follows
# SYS_STATUS sensors this simulated vehicle has: gyro, accel, mag, baro, GPS, rate/attitude/yaw/altitude/position
# control, motor outputs, AHRS, battery, pre-arm check. No RC receiver, no optical flow, no terrain.
SENSORS = 1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | 2097152 | 33554432 | 268435456
GEOFENCE = 1048576


def _ours(m) -> bool:
    return int(getattr(m, "target_system", 0)) in (0, SYSID) and int(getattr(m, "target_component", 0)) in (0, COMPID)


class Vehicle(Protocol):
    """What the ground-station side reads and drives of the autopilot (flightsim.autopilot.core.Autopilot,
    which owns a GroundStation: the autopilot depends on this module, never the other way)."""

    vehicle: F450
    battery: Battery
    battery_failsafe: BatteryFailsafe
    failsafe: LinkLossFailsafe
    geofence: Geofence
    validator: MissionValidator
    modes: ModeMachine
    rtl: ReturnToLaunch
    executor: ItemExecutor
    local: LocalFrame
    home_enu: np.ndarray

    @property
    def mode(self) -> str: ...

    @property
    def mission(self) -> list[RawItem]: ...

    def _event(self, text: str, level: int = logging.INFO) -> None: ...

    async def _send(self, name: str, fields: dict, target: tuple[int, int] | None = None) -> None: ...

    async def statustext(self, text: str, severity: int = ...) -> None: ...

    async def _armed_soon(self, grace_s: float = 0.5) -> bool: ...


class GroundStation:
    def __init__(self, ap: Vehicle, takeoff_alt_m: float, cruise_speed: float, link_loss_s: float):
        self.ap = ap
        self.params = ParamTable(defs(takeoff_alt_m, cruise_speed, link_loss_s), ap._send, self._apply, ap._event)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.modes_set: list[str] = []
        self._tasks: set[asyncio.Future] = set()

    # --- the wire (link.py calls these on its threads) --------------------------------------------------------
    def heartbeat_fields(self) -> dict:
        ap = self.ap
        critical = ap.battery.charge_state >= 3 and ap.vehicle.armed
        return px4_modes.heartbeat(ap.mode, ap.vehicle.armed, critical)

    def heartbeat(self, _m) -> object:
        return mavlink2.MAVLink_heartbeat_message(**self.heartbeat_fields())

    def autopilot_version(self, m) -> object:
        d = m.to_dict()
        d.pop("mavpackettype", None)
        d.update(capabilities=CAPABILITIES, flight_sw_version=PX4_VERSION)
        return mavlink2.MAVLink_autopilot_version_message(**d)

    def intercepts(self) -> dict:
        """Incoming messages the vehicle answers itself; each predicate runs on the receive thread."""
        def cmd(m) -> bool:
            return m.command == CMD_DO_SET_MODE and _ours(m) and self._later(self._do_set_mode, m)

        def mine(m) -> bool:
            return _ours(m) and self._later(self._dispatch, m)

        return {"COMMAND_LONG": cmd, "COMMAND_INT": cmd, "SET_MODE": mine, "PARAM_REQUEST_LIST": mine,
                "PARAM_REQUEST_READ": mine, "PARAM_SET": mine, "FILE_TRANSFER_PROTOCOL": mine}

    def _later(self, fn, m) -> bool:
        if self.loop is None:
            return False
        self.loop.call_soon_threadsafe(self._spawn, fn, m)
        return True

    def _spawn(self, fn, m) -> None:
        # the loop holds tasks weakly: one not referenced here can be collected while it awaits a send
        t = asyncio.ensure_future(fn(m))
        self._tasks.add(t)
        t.add_done_callback(self._tasks.discard)

    async def _dispatch(self, m) -> None:
        t, peer = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
        if t.startswith("PARAM_"):
            await self.params.handle(m, peer)
        elif t == "SET_MODE":
            mode, asked = px4_modes.mode_from_set_mode(m.base_mode, m.custom_mode)
            await self.set_mode(mode, asked, peer, None)
        elif t == "FILE_TRANSFER_PROTOCOL":
            await self._ftp_nak(m)

    # --- modes ------------------------------------------------------------------------------------------------
    async def _do_set_mode(self, m) -> None:
        peer = (m.get_srcSystem(), m.get_srcComponent())
        base, main, sub = (int(v) if math.isfinite(v) else 0 for v in (m.param1, m.param2, m.param3))
        if base & px4_modes.FLAG_CUSTOM:
            mode, asked = px4_modes.mode_from_px4(main, sub), px4_modes.describe(main, sub)
        else:
            mode, asked = None, f"base mode {base} without a custom mode"
        await self.set_mode(mode, asked, peer, CMD_DO_SET_MODE)

    async def set_mode(self, mode: str | None, asked: str, peer: tuple[int, int], command: int | None) -> None:
        """Enters ``mode`` if the vehicle's state allows it; ``command`` (DO_SET_MODE) gets a COMMAND_ACK after the
        change, so a ground station that waits for it sees the new mode in the next heartbeat."""
        ap, st = self.ap, self.ap.vehicle.state
        result, why = MAV_RESULT_ACCEPTED, ""
        if mode is None:
            result, why = MAV_RESULT_UNSUPPORTED, f"mode {asked} not supported"
        elif mode != "HOLD" and not await ap._armed_soon():
            result, why = MAV_RESULT_DENIED, f"{mode} refused: disarmed"
        elif mode == "MISSION" and not ap.mission:
            result, why = MAV_RESULT_DENIED, "MISSION refused: no mission"
        elif mode == "TAKEOFF" and not ap.vehicle.state.on_ground:
            result, why = MAV_RESULT_DENIED, "TAKEOFF refused: in the air"
        elif mode == "LAND" and st.on_ground:
            result, why = MAV_RESULT_DENIED, "LAND refused: on the ground"
        if result == MAV_RESULT_ACCEPTED and mode is not None:
            if ap.vehicle.armed and (mode != ap.mode or mode == "MISSION"):
                ap.modes.enter(mode)
            self.modes_set.append(mode)
        else:
            ap._event(f"flight mode change refused: {why}", logging.WARNING)
            await ap.statustext(why, MAV_SEVERITY_WARNING)
        if command is not None:
            await ap._send("COMMAND_ACK", {"command": command, "result": result, "progress": 0, "result_param2": 0,
                                           "target_system": peer[0], "target_component": peer[1]})

    # --- parameters ---------------------------------------------------------------------------------------------
    def _apply(self, name: str, v: float) -> None:
        ap = self.ap
        if name == "MIS_TAKEOFF_ALT":
            ap.modes.takeoff_alt_m = v
        elif name == "RTL_RETURN_ALT":
            ap.rtl.min_alt_m = v
        elif name == "MPC_XY_CRUISE":
            ap.executor.speed = v
        elif name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_ACTION"):
            f = ap.geofence
            f.max_hor_m, f.max_ver_m, f.action = (self.params["GF_MAX_HOR_DIST"], self.params["GF_MAX_VER_DIST"],
                                                  int(self.params["GF_ACTION"]))
            # a mission that leaves the fence is refused at upload, as PX4's feasibility check does
            ap.validator.max_range_m = f.max_hor_m if f.max_hor_m > 0 else 2000.0
            ap.validator.max_alt_m = f.max_ver_m if f.max_ver_m > 0 else 300.0
        elif name == "COM_DL_LOSS_T":
            ap.failsafe.timeout_s = v
        elif name == "NAV_DLL_ACT":
            ap.failsafe.enabled = int(v) != 0
        elif name == "COM_LOW_BAT_ACT":
            ap.battery_failsafe.action = int(v)
        elif name in ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR"):
            ap.battery.thresholds = tuple(self.params[n] for n in ("BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR"))
        elif name == "BAT1_CAPACITY":
            ap.battery.capacity_mah = v
        elif name == "BAT1_N_CELLS":
            ap.battery.cells = int(v)

    # --- MAVFTP: not served ------------------------------------------------------------------------------------
    async def _ftp_nak(self, m) -> None:
        req = bytes(m.payload)
        seq, session, opcode = struct.unpack_from("<HBB", req)
        reply = struct.pack("<HBBBBBBI", (seq + 1) % 65536, session, FTP_NAK, 1, opcode, 0, 0, 0)
        reply += bytes([FTP_ERR_UNKNOWN_COMMAND])
        await self.ap._send("FILE_TRANSFER_PROTOCOL", {
            "target_network": 0, "target_system": m.get_srcSystem(), "target_component": m.get_srcComponent(),
            "payload": list(reply.ljust(251, b"\0"))})

    # --- status messages ------------------------------------------------------------------------------------------
    def sys_status(self) -> dict:
        ap, b = self.ap, self.ap.battery
        st = ap.vehicle.state
        present = enabled = health = SENSORS
        rel = st.position - ap.home_enu
        if ap.geofence.enabled:
            present |= GEOFENCE
            enabled |= GEOFENCE
        if ap.geofence.outside(float(np.hypot(rel[0], rel[1])), float(rel[2])) is None:
            health |= GEOFENCE  # the health bit means "not breached", also with no fence (MAVProxy reads it so)
        if b.charge_state >= 3:
            health &= ~33554432
        return {"onboard_control_sensors_present": present, "onboard_control_sensors_enabled": enabled,
                "onboard_control_sensors_health": health, "load": 150, "voltage_battery": int(b.voltage_v * 1000),
                "current_battery": int(round(b.current_a * 100)), "battery_remaining": int(round(b.percent)),
                "drop_rate_comm": 0, "errors_comm": 0, "errors_count1": 0, "errors_count2": 0, "errors_count3": 0,
                "errors_count4": 0, "onboard_control_sensors_present_extended": 0,
                "onboard_control_sensors_enabled_extended": 0, "onboard_control_sensors_health_extended": 0}

    def vfr_hud(self) -> dict:
        st = self.ap.vehicle.state
        speed = float(np.linalg.norm(st.velocity[:2]))
        heading = int(round((90.0 - math.degrees(st.yaw)) % 360.0))
        return {"airspeed": speed, "groundspeed": speed, "heading": heading,
                "throttle": int(round(100 * min(1.0, max(0.0, st.throttle)))),
                "alt": float(self.ap.local.to_geodetic(st.position).alt_m), "climb": float(st.velocity[2])}

    async def publish(self, n: int, rate_hz: float) -> None:
        """Called every telemetry tick: VFR_HUD at ~5 Hz, SYS_STATUS and BATTERY_STATUS at ~2 Hz."""
        every = max(1, int(round(rate_hz)))
        if n % max(1, every // 5) == 0:
            await self.ap._send("VFR_HUD", self.vfr_hud())
        if n % max(1, every // 2) == 0:
            await self.ap._send("SYS_STATUS", self.sys_status())
            await self.ap._send("BATTERY_STATUS", self.ap.battery.battery_status())
