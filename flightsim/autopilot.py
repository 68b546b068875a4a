"""A MAVLink vehicle: the JSBSim F450 behind MAVSDK server components (docs/vehicle.md).

TelemetryServer publishes position/home/attitude/battery/landed state; ActionServer handles arm, takeoff and
flight modes (mission, RTL, land; HOLD via our own DO_SET_MODE handler) with gates the vehicle keeps in step with its own state (MAVSDK does
no consistency checks itself); ParamServer serves MIS_TAKEOFF_ALT. The mission protocol runs on
MavlinkDirectServer rather than MissionRawServer: MissionRawServer acknowledges and stores every upload, so
a vehicle behind it could neither NACK a mission it cannot fly nor keep serving the one it is flying.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from conventions.angles import wrap_angle
from conventions.camera import gimbal_camera_pose
from conventions.frames import Frame
from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame, heading_deg_to_yaw, yaw_to_heading_deg
from flightsim.frame_sink import FrameSink, make_sink
from flightsim.vehicle import F450, GEAR_HEIGHT_M

log = logging.getLogger(__name__)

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
# PX4 custom modes (main AUTO = 4, its sub modes): what MAVSDK and QGC send in DO_SET_MODE
_PX4_AUTO_SUBMODES = {2: "TAKEOFF", 3: "HOLD", 4: "MISSION", 5: "RTL", 6: "LAND"}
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


def _fin(v: float) -> bool:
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
        if it.command == CMD_CHANGE_SPEED and not (_fin(it.param2) and 0 < it.param2 <= 20):
            raise MissionRejected(MAV_MISSION_INVALID_PARAM2, f"{where} {name}: speed {it.param2} m/s not in (0, 20]")
        if it.command in (CMD_LOITER_TIME, CMD_DELAY) and not (_fin(it.param1) and 0 <= it.param1 <= 3600):
            raise MissionRejected(MAV_MISSION_INVALID_PARAM1, f"{where} {name}: time {it.param1} s not in [0, 3600]")
        if it.command not in POSITION_COMMANDS:
            return
        if it.command == CMD_WAYPOINT and _fin(it.param2) and it.param2 < 0:
            raise MissionRejected(MAV_MISSION_INVALID_PARAM2, f"{where} {name}: negative acceptance radius")
        if it.frame not in GLOBAL_FRAMES:
            raise MissionRejected(MAV_MISSION_UNSUPPORTED_FRAME, f"{where} {name}: frame {it.frame} not supported")
        here_ok = it.command in (CMD_TAKEOFF, CMD_LAND) and it.x == 0 and it.y == 0  # 0,0 = where the vehicle is
        if not _fin(it.z):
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


@dataclass
class _Upload:
    count: int
    sysid: int
    compid: int
    items: list[RawItem] = field(default_factory=list)
    last_activity: float = 0.0
    retries: int = 0


RenderFn = Callable[[np.ndarray], Frame]


class Autopilot:
    """Run with ``async with Autopilot(...) as ap: await ap.wait_closed()`` or ``await ap.start()/stop()``."""

    def __init__(
        self,
        connect: str = "udpout://127.0.0.1:14540",
        *,
        extra_connections: tuple[str, ...] = (),
        render_fn: RenderFn | None = None,
        sink: FrameSink | Callable | str | None = None,
        api_key: str | None = None,
        speedup: float = 5.0,
        home: GeoPoint | None = None,
        home_enu: tuple[float, float, float] = (0.0, 0.0, 0.0),
        wind_enu: tuple[float, float, float] = (0.0, 0.0, 0.0),
        turbulence: float = 0.0,
        takeoff_alt_m: float = 10.0,
        cruise_speed: float = 5.0,
        dt: float = 0.01,
        tick_s: float = 0.02,
        telemetry_hz: float = 10.0,
        seed: int = 0,
    ):
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.connections = (connect, *extra_connections)
        self.render_fn = render_fn
        self.sink = make_sink(sink, api_key=api_key)
        self.speedup = float(speedup)
        self.home = home or GeoPoint(*DEFAULT_HOME)
        self.home_enu = np.asarray(home_enu, dtype=float)
        self.local = LocalFrame.from_home(self.home, tuple(self.home_enu))
        self.validator = MissionValidator(self.local, self.home)
        self.vehicle = F450(dt=dt, start_position=(self.home_enu[0], self.home_enu[1], 0.0), wind_enu=wind_enu,
                            turbulence=turbulence, seed=seed)
        self.takeoff_alt_m = float(takeoff_alt_m)
        self.cruise_speed = float(cruise_speed)
        self.tick_s, self.telemetry_hz = tick_s, telemetry_hz
        self.mode = "READY"
        self.mission: list[RawItem] = []
        self.current_seq = 0
        self.mission_state = MISSION_STATE_NO_MISSION
        self.gimbal_pitch_deg = 0.0
        self.gimbal_yaw_deg = 0.0  # relative to the vehicle's heading
        self.speed = self.cruise_speed
        self.frames_sent = 0
        self.rejections: list[str] = []
        self.events: list[str] = []
        self.battery = 100.0
        self._upload: _Upload | None = None
        self._item_started = False
        self._item_timer = 0.0
        self._interval: tuple[float, float] | None = None  # (period s, next capture sim time)
        self._phase = ""
        self._landed_since: float | None = None
        self._gates: tuple | None = None
        self._tasks: list[asyncio.Task] = []
        self._subs: list = []
        self._closed = asyncio.Event()
        self._m = None

    # --- lifecycle --------------------------------------------------------------------------------------------
    async def start(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action_server import ActionServerAsync
        from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync
        from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
        from mavsdk.asyncio.plugins.param_server import ParamServerAsync
        from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync

        self._m = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        for url in self.connections:
            await self._m.add_any_connection(url)
        sc = await self._m.server_component(0)
        self.action = ActionServerAsync(sc)
        self.telemetry = TelemetryServerAsync(sc)
        self.params = ParamServerAsync(sc)
        self.direct = MavlinkDirectServerAsync(sc)
        # MissionRawServer is the only thing that advertises MAV_PROTOCOL_CAPABILITY_MISSION_INT (ground stations
        # refuse to upload without it); its handlers go with it when destroyed, the capability bits stay.
        MissionRawServerAsync(sc).destroy()
        await self.params.provide_param_float("MIS_TAKEOFF_ALT", self.takeoff_alt_m)
        await self._update_gates(force=True)
        self._t_wall = time.perf_counter()
        loops = [self._sim_loop(), self._telemetry_loop(), self._arm_loop(), self._mode_loop(), self._takeoff_loop(),
                 self._param_loop()]
        for name in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                     "MISSION_REQUEST", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL"):
            loops.append(self._message_loop(name))
        for cmd in (CMD_LAND, CMD_RTL, CMD_MISSION_START, CMD_DO_SET_MODE):
            loops.append(self._command_loop(cmd))
        self._tasks = [asyncio.create_task(c) for c in loops]
        self._event(f"vehicle up on {', '.join(self.connections)}; home {self.home.lat_deg:.6f}, "
                    f"{self.home.lon_deg:.6f}, {self.home.alt_m:.1f} m AMSL; speedup {self.speedup:g}")

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks = []
        if self.sink is not None:
            self.sink.close()
        for p in ("direct", "action", "telemetry", "params"):
            plugin = getattr(self, p, None)
            if plugin is not None:
                with contextlib.suppress(Exception):
                    plugin.destroy()
                setattr(self, p, None)
        if self._m is not None:
            self._m.destroy()
            self._m = None
        self._closed.set()

    async def __aenter__(self) -> Autopilot:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    async def wait_closed(self) -> None:
        await self._closed.wait()

    def _event(self, text: str, level: int = logging.INFO) -> None:
        self.events.append(text)
        log.log(level, text)

    # --- MAVLink helpers -----------------------------------------------------------------------------------------
    async def _send(self, name: str, fields: dict, target: tuple[int, int] | None = None) -> None:
        from mavsdk.plugins.mavlink_direct_server import MavlinkMessage

        msg = MavlinkMessage(message_name=name, target_system_id=target[0] if target else 0,
                             target_component_id=target[1] if target else 0, fields_json=json.dumps(fields))
        try:
            await self.direct.send_message(msg)
        except Exception as e:  # a send failure must not take the vehicle down
            log.warning("could not send %s: %s", name, e)

    async def statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        await self._send("STATUSTEXT", {"severity": severity, "text": text[:50], "id": 0, "chunk_seq": 0})

    async def _send_mission_current(self) -> None:
        total = len(self.mission)
        seq = min(self.current_seq, max(total - 1, 0))
        await self._send("MISSION_CURRENT", {"seq": seq, "total": total, "mission_state": self.mission_state,
                                             "mission_mode": 1 if self.mode == "MISSION" else 0})

    # --- mission protocol ---------------------------------------------------------------------------------------
    async def _message_loop(self, name: str) -> None:
        async for msg in self.direct.subscribe_message(name):
            try:
                f = json.loads(msg.fields_json)
                await self._on_mission_message(name, f, (msg.system_id, msg.component_id))
            except Exception:
                log.exception("error handling %s", name)

    async def _on_mission_message(self, name: str, f: dict, peer: tuple[int, int]) -> None:
        mtype = int(f.get("mission_type", 0) or 0)
        if name == "MISSION_COUNT":
            count = int(f["count"])
            if mtype != 0:
                if count == 0:
                    await self._ack(peer, MAV_MISSION_ACCEPTED, mtype)
                else:
                    await self._reject(peer, MissionRejected(MAV_MISSION_UNSUPPORTED,
                                                             f"mission_type {mtype} (fence/rally) not supported"), mtype)
                return
            if count == 0:
                self._adopt([])
                await self._update_gates()
                await self._ack(peer, MAV_MISSION_ACCEPTED)
                return
            if count > MAX_ITEMS:
                await self._reject(peer, MissionRejected(MAV_MISSION_NO_SPACE, f"{count} items, at most {MAX_ITEMS}"))
                return
            self._upload = _Upload(count=count, sysid=peer[0], compid=peer[1], last_activity=time.monotonic())
            await self._request_item(0)
        elif name == "MISSION_ITEM_INT":
            up = self._upload
            if up is None or peer != (up.sysid, up.compid):
                return
            item = RawItem.from_fields(f)
            expected = len(up.items)
            up.last_activity, up.retries = time.monotonic(), 0
            if item.seq != expected:
                await self._request_item(expected)
                return
            try:
                self.validator.check(item)
            except MissionRejected as e:
                self._upload = None
                await self._reject(peer, e)
                return
            up.items.append(item)
            if len(up.items) < up.count:
                await self._request_item(len(up.items))
            else:
                self._upload = None
                self._adopt(up.items)
                await self._update_gates()  # before the ACK: a ground station may start the mission at once
                await self._ack(peer, MAV_MISSION_ACCEPTED)
        elif name == "MISSION_REQUEST_LIST":
            items = self.mission if mtype == 0 else []
            await self._send("MISSION_COUNT", {"target_system": peer[0], "target_component": peer[1],
                                               "count": len(items), "mission_type": mtype})
        elif name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(f["seq"])
            items = self.mission if mtype == 0 else []
            if seq >= len(items):
                await self._ack(peer, MAV_MISSION_INVALID_SEQUENCE, mtype)
                return
            fields = items[seq].to_fields()
            fields.update(target_system=peer[0], target_component=peer[1])
            await self._send("MISSION_ITEM_INT", fields)
        elif name == "MISSION_SET_CURRENT":
            seq = int(f["seq"])
            if seq < len(self.mission):
                self.current_seq, self._item_started = seq, False
                if self.mission_state == MISSION_STATE_COMPLETE:
                    self.mission_state = MISSION_STATE_NOT_STARTED
                self._event(f"current mission item set to {seq}")
                await self._send_mission_current()
            else:
                await self.statustext(f"no mission item {seq}", MAV_SEVERITY_ERROR)
        elif name == "MISSION_CLEAR_ALL":
            if mtype in (0, 255):
                self._adopt([])
                await self._update_gates()
            await self._ack(peer, MAV_MISSION_ACCEPTED, mtype)

    async def _request_item(self, seq: int) -> None:
        up = self._upload
        if up is not None:
            await self._send("MISSION_REQUEST_INT", {"target_system": up.sysid, "target_component": up.compid,
                                                     "seq": seq, "mission_type": 0})

    async def _ack(self, peer: tuple[int, int], code: int, mtype: int = 0) -> None:
        await self._send("MISSION_ACK", {"target_system": peer[0], "target_component": peer[1], "type": code,
                                         "mission_type": mtype})

    async def _reject(self, peer: tuple[int, int], e: MissionRejected, mtype: int = 0) -> None:
        self.rejections.append(e.reason)
        self._event(f"mission rejected: {e.reason}" + (f"; still flying the previous {len(self.mission)}-item "
                                                       "mission" if self.mission else ""), logging.WARNING)
        await self._ack(peer, e.code, mtype)
        await self.statustext(f"Mission rejected: {e.reason}", MAV_SEVERITY_ERROR)

    def _adopt(self, items: list[RawItem]) -> None:
        self.mission = list(items)
        self.current_seq = 0
        self._item_started = False
        self._interval = None
        self.mission_state = MISSION_STATE_NOT_STARTED if items else MISSION_STATE_NO_MISSION
        self._event(f"mission accepted: {len(items)} items" if items else "mission cleared")
        if self.mode == "MISSION":
            self._enter_mode("HOLD") if not items else None
        self._gates = None  # can_auto_mode depends on having a mission

    # --- actions & modes ---------------------------------------------------------------------------------------
    async def _update_gates(self, force: bool = False) -> None:
        from mavsdk.plugins.action_server import AllowableFlightModes

        st = self.vehicle.state
        armed, landed = st.armed, st.on_ground
        gates = (armed, landed, bool(self.mission))
        if gates == self._gates and not force:
            return
        self._gates = gates
        await self.action.set_armable(landed and not armed, landed and not armed)
        await self.action.set_disarmable(landed, True)
        # Takeoff and mode gates stay open on the ground even while disarmed: a ground station arms and
        # commands at once, before this vehicle has seen its own arm callback; the callbacks enforce the rest.
        await self.action.set_allow_takeoff(landed)
        await self.action.set_allowable_flight_modes(AllowableFlightModes(
            can_auto_mode=bool(self.mission), can_guided_mode=False, can_stabilize_mode=False,
            can_auto_rtl_mode=True, can_auto_takeoff_mode=landed, can_auto_land_mode=True,
            can_auto_loiter_mode=True))

    async def _arm_loop(self) -> None:
        async for result, arm in self.action.subscribe_arm_disarm():
            from mavsdk.plugins.action_server import ActionServerResult

            if result != ActionServerResult.SUCCESS:
                self._event(f"{'arm' if arm.arm else 'disarm'} refused ({result.name})", logging.WARNING)
                continue
            self._gates = None
            if arm.arm and not self.vehicle.armed:
                self.vehicle.arm()
                self._enter_mode("HOLD")
                self._event("armed")
            elif not arm.arm and self.vehicle.armed:
                self.vehicle.disarm()
                self.mode = "READY"
                self._event("disarmed" + (" in flight (forced)" if not self.vehicle.state.on_ground else ""))

    async def _mode_loop(self) -> None:
        from mavsdk.plugins.action_server import ActionServerResult, FlightMode

        async for result, mode in self.action.subscribe_flight_mode_change():
            if mode == FlightMode.HOLD and result != ActionServerResult.SUCCESS:
                continue  # denied by MAVSDK itself; _set_mode_command holds the vehicle
            if result != ActionServerResult.SUCCESS:
                self._event(f"flight mode {mode.name} refused ({result.name})", logging.WARNING)
                await self.statustext(f"{mode.name} refused", MAV_SEVERITY_WARNING)
                continue
            name = {FlightMode.MISSION: "MISSION", FlightMode.HOLD: "HOLD", FlightMode.RETURN_TO_LAUNCH: "RTL",
                    FlightMode.LAND: "LAND", FlightMode.TAKEOFF: "TAKEOFF"}.get(mode)
            if name is None:
                continue
            if name != "HOLD" and not await self._armed_soon():
                self._event(f"flight mode {name} refused: disarmed", logging.WARNING)
                await self.statustext(f"{name} refused: disarmed", MAV_SEVERITY_ERROR)
                await self._publish_mode(self.mode)
                continue
            self._enter_mode(name)

    async def _takeoff_loop(self) -> None:
        from mavsdk.plugins.action_server import ActionServerResult

        async for result, _ in self.action.subscribe_takeoff():
            if result != ActionServerResult.SUCCESS:
                continue
            if not await self._armed_soon() or not self.vehicle.state.on_ground:
                self._event("takeoff refused: disarmed or not landed", logging.WARNING)
                await self.statustext("Takeoff refused: disarmed", MAV_SEVERITY_ERROR)
                continue
            self._enter_mode("TAKEOFF")

    async def _armed_soon(self, grace_s: float = 0.5) -> bool:
        """An arm command is acknowledged before its callback reaches us: allow it that moment to land."""
        t_end = time.monotonic() + grace_s
        while not self.vehicle.armed and time.monotonic() < t_end:
            await asyncio.sleep(0.02)
        return self.vehicle.armed

    async def _param_loop(self) -> None:
        async for p in self.params.subscribe_changed_param_float():
            if p.name == "MIS_TAKEOFF_ALT" and math.isfinite(p.value) and 1.0 <= p.value <= 300.0:
                self.takeoff_alt_m = float(p.value)
                self._event(f"takeoff altitude set to {p.value:.1f} m")

    async def _command_loop(self, cmd: int) -> None:
        async for msg in self.direct.subscribe_command(cmd):
            if cmd == CMD_DO_SET_MODE:
                await self._set_mode_command(msg)
                continue
            st = self.vehicle.state
            ok = st.armed and (cmd != CMD_LAND or not st.on_ground) and (cmd != CMD_MISSION_START or self.mission)
            await self._send("COMMAND_ACK", {"command": cmd, "result": MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED,
                                             "progress": 0, "result_param2": 0, "target_system": msg.system_id,
                                             "target_component": msg.component_id})
            if ok:
                self._enter_mode({CMD_LAND: "LAND", CMD_RTL: "RTL", CMD_MISSION_START: "MISSION"}[cmd])
            else:
                self._event(f"command {cmd} denied in state armed={st.armed} landed={st.on_ground}", logging.WARNING)

    async def _set_mode_command(self, msg) -> None:
        """DO_SET_MODE to HOLD (pause, hold): MAVSDK's ActionServer, which handles every other mode, denies HOLD
        unconditionally and acks first; this vehicle still holds, and acks ACCEPTED after it (GCSs that wait for
        the last ack, or watch the heartbeat's mode, see the truth)."""
        f = json.loads(msg.fields_json)
        if int(f.get("param2") or 0) != 4 or int(f.get("param3") or 0) != 3:
            return  # not AUTO.LOITER: the ActionServer's callback handles it
        await self._send("COMMAND_ACK", {"command": CMD_DO_SET_MODE, "result": MAV_RESULT_ACCEPTED, "progress": 0,
                                         "result_param2": 0, "target_system": msg.system_id,
                                         "target_component": msg.component_id})
        self._enter_mode("HOLD")

    def _enter_mode(self, mode: str) -> None:
        st = self.vehicle.state
        if mode == "MISSION" and not self.mission:
            mode = "HOLD"
        if mode == "MISSION" and self.mission_state == MISSION_STATE_COMPLETE:
            self.current_seq, self.mission_state = 0, MISSION_STATE_NOT_STARTED
        self.mode = mode
        self._phase = ""
        self._item_started = False
        if mode == "HOLD" and st.armed:
            p = st.position.copy()
            if st.on_ground:
                p[2] = 0.0
            self.vehicle.set_target(p, st.yaw, self.speed)
        elif mode == "TAKEOFF":
            self.vehicle.set_target((st.position[0], st.position[1], self.takeoff_alt_m), st.yaw, self.speed)
        elif mode == "LAND":
            self.vehicle.set_target((st.position[0], st.position[1], 0.0), st.yaw, self.speed)
        if mode == "MISSION":
            self.mission_state = MISSION_STATE_ACTIVE
        elif self.mission_state == MISSION_STATE_ACTIVE:
            self.mission_state = MISSION_STATE_PAUSED
        self._event(f"mode {mode}")
        if self.action is not None:
            asyncio.ensure_future(self._publish_mode(mode))

    async def _publish_mode(self, mode: str) -> None:
        from mavsdk.plugins.action_server import FlightMode

        fm = {"MISSION": FlightMode.MISSION, "HOLD": FlightMode.HOLD, "RTL": FlightMode.RETURN_TO_LAUNCH,
              "LAND": FlightMode.LAND, "TAKEOFF": FlightMode.TAKEOFF, "READY": FlightMode.READY}[mode]
        with contextlib.suppress(Exception):
            await self.action.set_flight_mode_internal(fm)

    # --- simulation & mission execution ----------------------------------------------------------------------------
    async def _sim_loop(self) -> None:
        last = time.perf_counter()
        while True:
            await asyncio.sleep(self.tick_s)
            now = time.perf_counter()
            wall = min(now - last, 0.25)  # a stalled loop (debugger, slow render) must not make the sim jump
            last = now
            self.vehicle.step(wall * self.speedup)
            await self._control()
            await self._update_gates()

    async def _control(self) -> None:
        v = self.vehicle
        st = v.state
        if st.armed and not st.on_ground:
            self.battery = max(0.0, self.battery - 0.05 * self.tick_s * self.speedup)  # ~33 min of hover
        # touch-down: disarm after a second on the ground while descending to it
        if st.armed and st.on_ground and v.target[2] <= GEAR_HEIGHT_M and self.mode in ("LAND", "RTL", "MISSION"):
            self._landed_since = self._landed_since if self._landed_since is not None else st.time_s
            if st.time_s - self._landed_since > 1.0:
                self._landed_since = None
                v.disarm()
                await self.action.set_armed_state(False)
                self._event("landed and disarmed")
                if self.mode == "MISSION":
                    await self._complete_item()
                self.mode = "READY"
                asyncio.ensure_future(self._publish_mode("READY"))
                return
        else:
            self._landed_since = None
        if self.mode == "TAKEOFF" and st.position[2] > self.takeoff_alt_m - 0.5:
            self._enter_mode("HOLD")
        elif self.mode == "RTL":
            self._rtl_step(st)
        elif self.mode == "MISSION" and st.armed:
            await self._mission_step(st)

    def _rtl_step(self, st) -> None:
        home = np.array([self.home_enu[0], self.home_enu[1], 0.0])
        rtl_alt = max(self.takeoff_alt_m, st.position[2])
        if self._phase == "":
            self._phase = "climb"
            self._rtl_alt = rtl_alt
            self.vehicle.set_target((st.position[0], st.position[1], self._rtl_alt), st.yaw, self.speed)
        if self._phase == "climb" and st.position[2] > self._rtl_alt - 0.5:
            self._phase = "return"
            self.vehicle.set_target((home[0], home[1], self._rtl_alt), st.yaw, self.speed)
        if self._phase == "return" and np.hypot(*(st.position[:2] - home[:2])) < 1.0:
            self._phase = "land"
            self.vehicle.set_target(home, st.yaw, self.speed)

    async def _mission_step(self, st) -> None:
        if self._interval is not None and st.time_s >= self._interval[1]:
            self._interval = (self._interval[0], st.time_s + self._interval[0])
            await self._capture()
        for _ in range(32):  # several non-navigation items can complete within one tick
            if self.current_seq >= len(self.mission):
                return
            it = self.mission[self.current_seq]
            if not await self._run_item(it, self.vehicle.state):
                return
            await self._complete_item()

    async def _run_item(self, it: RawItem, st) -> bool:
        """Advances item ``it``; True when it is done."""
        v = self.vehicle
        first = not self._item_started
        self._item_started = True
        c = it.command
        if c in (CMD_WAYPOINT, CMD_TAKEOFF, CMD_LOITER_TIME):
            if first:
                if c == CMD_TAKEOFF and it.x == 0 and it.y == 0:
                    target = np.array([st.position[0], st.position[1], float(it.z)])
                    if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
                        target[2] = it.z - self.local.origin.alt_m
                else:
                    target = self.validator.item_enu(it)
                yaw_deg = it.param4
                if _fin(yaw_deg) and c == CMD_WAYPOINT:
                    yaw = heading_deg_to_yaw(yaw_deg)
                elif np.hypot(*(target[:2] - st.position[:2])) > 1.0:
                    yaw = math.atan2(target[1] - st.position[1], target[0] - st.position[0])
                else:
                    yaw = st.yaw
                self._item_target, self._item_yaw = target, yaw
                self._item_reached_at = None
                v.set_target(target, yaw, self.speed)
            acc = it.param2 if c == CMD_WAYPOINT and _fin(it.param2) and it.param2 > 0 else 1.0
            hold = it.param1 if c in (CMD_WAYPOINT, CMD_LOITER_TIME) and _fin(it.param1) else 0.0
            dist = float(np.linalg.norm(st.position - self._item_target))
            yaw_err = abs(wrap_angle(st.yaw - self._item_yaw))
            if self._item_reached_at is None and dist <= acc and yaw_err < math.radians(10):
                self._item_reached_at = st.time_s
            return self._item_reached_at is not None and st.time_s - self._item_reached_at >= hold
        if c == CMD_DELAY:
            if first:
                self._item_timer = st.time_s + float(it.param1)
            return st.time_s >= self._item_timer
        if c == CMD_CHANGE_SPEED:
            self.speed = float(it.param2)
            v.set_target(v.target, self._target_yaw_or(st), self.speed)
            return True
        if c in (CMD_GIMBAL_PITCHYAW, CMD_MOUNT_CONTROL):
            pitch, yaw = (it.param1, it.param2) if c == CMD_GIMBAL_PITCHYAW else (it.param1, it.param3)
            if _fin(pitch):
                self.gimbal_pitch_deg = float(max(-90.0, min(30.0, pitch)))
            if _fin(yaw):
                self.gimbal_yaw_deg = float(yaw)
            return True
        if c in (CMD_GIMBAL_CONFIGURE, CMD_MOUNT_CONFIGURE):
            return True
        if c == CMD_IMAGE_START_CAPTURE:
            interval = it.param2 if _fin(it.param2) else 0.0
            count = it.param3 if _fin(it.param3) else 1.0
            if interval > 0 and count != 1:
                self._interval = (interval, st.time_s)
            else:
                await self._capture()
            return True
        if c == CMD_IMAGE_STOP_CAPTURE:
            self._interval = None
            return True
        if c == CMD_DIGICAM_CONTROL:
            await self._capture()
            return True
        if c == CMD_LAND:
            if first:
                p = st.position if it.x == 0 and it.y == 0 else self.validator.item_enu(it)
                v.set_target((p[0], p[1], 0.0), st.yaw, self.speed)
            return False  # completed by the touch-down logic in _control
        if c == CMD_RTL:
            if first:
                self._phase = ""
            self._rtl_step(st)
            return False
        return True

    def _target_yaw_or(self, st) -> float:
        return getattr(self, "_item_yaw", st.yaw)

    async def _complete_item(self) -> None:
        seq = self.current_seq
        await self._send("MISSION_ITEM_REACHED", {"seq": seq})
        self.current_seq += 1
        self._item_started = False
        if self.current_seq >= len(self.mission):
            self.mission_state = MISSION_STATE_COMPLETE
            self._event(f"mission complete ({len(self.mission)} items)")
            await self._send_mission_current()
            if self.vehicle.armed:
                self._enter_mode("HOLD")
        else:
            await self._send_mission_current()

    async def _capture(self) -> None:
        """Renders a frame at the vehicle's true pose and hands it to the sink (both off the event loop)."""
        st = self.vehicle.state
        yaw = st.yaw + math.radians(-self.gimbal_yaw_deg)  # gimbal yaw is clockwise from the nose
        pose = gimbal_camera_pose(st.position, yaw, math.radians(self.gimbal_pitch_deg))
        geo = self.local.to_geodetic(st.position)
        meta = {"timestamp": st.time_s, "lat_deg": geo.lat_deg, "lon_deg": geo.lon_deg, "alt_m": geo.alt_m,
                "yaw_deg": yaw_to_heading_deg(yaw), "gimbal_pitch_deg": self.gimbal_pitch_deg,
                "mission_seq": self.current_seq, "origin": self.local.origin.to_dict(), "pose": pose.tolist()}
        if self.render_fn is None:
            self._event(f"camera trigger at item {self.current_seq}: no renderer, no frame", logging.WARNING)
            return
        loop = asyncio.get_running_loop()
        try:
            frame = await loop.run_in_executor(None, self.render_fn, pose)
            frame.timestamp = st.time_s
            frame.pose = pose
            if self.sink is not None:
                await loop.run_in_executor(None, self.sink.deliver, frame, meta)
            self.frames_sent += 1
            self._event(f"frame {self.frames_sent} at item {self.current_seq} "
                        f"({st.position[0]:.1f}, {st.position[1]:.1f}, {st.position[2]:.1f})")
        except Exception:
            log.exception("camera trigger at item %d failed", self.current_seq)

    # --- telemetry ---------------------------------------------------------------------------------------------
    async def _telemetry_loop(self) -> None:
        from mavsdk.plugins.telemetry_server import (
            AngularVelocityBody,
            Battery,
            EulerAngle,
            FixType,
            GpsInfo,
            Heading,
            LandedState,
            Position,
            RawGps,
            VelocityNed,
            VtolState,
        )

        tel = self.telemetry
        home = Position(self.home.lat_deg, self.home.lon_deg, self.home.alt_m, 0.0)
        n = 0
        while True:
            await asyncio.sleep(1.0 / self.telemetry_hz)
            try:
                st = self.vehicle.state
                geo = self.local.to_geodetic(st.position)
                rel = float(geo.alt_m - self.home.alt_m)
                heading = yaw_to_heading_deg(st.yaw)
                vel = VelocityNed(float(st.velocity[1]), float(st.velocity[0]), float(-st.velocity[2]))
                await tel.publish_position(Position(geo.lat_deg, geo.lon_deg, geo.alt_m, rel), vel, Heading(heading))
                await tel.publish_attitude(
                    EulerAngle(math.degrees(st.roll), math.degrees(st.pitch), heading, int(st.time_s * 1e6)),
                    AngularVelocityBody(0.0, 0.0, 0.0))
                if self.mode == "TAKEOFF":
                    landed = LandedState.TAKING_OFF
                elif st.on_ground:
                    landed = LandedState.ON_GROUND
                elif self.mode == "LAND" or (self.mode == "RTL" and self._phase == "land"):
                    landed = LandedState.LANDING
                else:
                    landed = LandedState.IN_AIR
                await tel.publish_extended_sys_state(VtolState.MC, landed)
                if n % 5 == 0:
                    await tel.publish_home(home)
                    bat = Battery(14.0 + 2.8 * self.battery / 100.0, self.battery)
                    await tel.publish_battery(bat)
                    await tel.publish_sys_status(bat, True, True, True, True, True)
                    await tel.publish_raw_gps(
                        RawGps(int(st.time_s * 1e6), geo.lat_deg, geo.lon_deg, geo.alt_m, 0.5, 0.8,
                               float(np.linalg.norm(st.velocity[:2])), heading, geo.alt_m, 0.5, 0.8, 0.3, 1.0, 0.0),
                        GpsInfo(12, FixType.FIX_3D))
                if n % max(1, int(self.telemetry_hz)) == 0:
                    # MAVSDK servers send MISSION_CURRENT only on change; late ground stations need it repeated
                    await self._send_mission_current()
                self._check_upload_timeout()
            except Exception:
                log.exception("telemetry publish failed")
            n += 1

    def _check_upload_timeout(self) -> None:
        up = self._upload
        if up is None or time.monotonic() - up.last_activity < 1.0:
            return
        if up.retries >= 5:
            self._event(f"mission upload from {up.sysid}/{up.compid} timed out at item {len(up.items)}",
                        logging.WARNING)
            self._upload = None
            return
        up.retries += 1
        up.last_activity = time.monotonic()
        asyncio.ensure_future(self._request_item(len(up.items)))


def scene_render_fn(scene: str, seed: int = 0, sparse_fraction: float = 0.007) -> RenderFn:
    """render_fn for a built-in scene name or mesh path: flightsim.render's camera + the sparse depth sensor."""
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    renderer = Renderer(load_scene(scene, seed=seed))
    sensor = SparseDepthSensor(fraction=sparse_fraction, seed=seed)
    return lambda pose: renderer.frame(pose, sensor)
