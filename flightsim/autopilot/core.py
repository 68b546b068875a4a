"""A MAVLink vehicle: the JSBSim F450 behind MAVSDK server components (docs/vehicle.md).

This module is the assembly: it owns the MAVSDK plugins and loops and wires them to the units that do the work
(each testable without a socket): the mission protocol (protocol.py), the item executor (executor.py), the mode
machine (modes.py) with return to launch (rtl.py), telemetry (telemetry.py), the camera (capture.py), the
failsafes (failsafe.py, battery.py) and what ground stations talk to besides missions (gcs.py: identity, modes by
name, parameters). MAVSDK runs on a raw connection behind our own UDP transport (link.py), which re-encodes its
heartbeat as a PX4 quadrotor's. TelemetryServer publishes position/home/attitude/landed state; ActionServer
handles arm and takeoff with gates the vehicle keeps in step with its own state (MAVSDK does no consistency
checks itself).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Callable

import numpy as np

from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame
from flightsim.autopilot.battery import Battery, motor_current_a
from flightsim.autopilot.capture import Camera, RenderFn
from flightsim.autopilot.executor import ItemExecutor
from flightsim.autopilot.failsafe import BatteryFailsafe, Geofence, LinkLossFailsafe
from flightsim.autopilot.gcs import GroundStation
from flightsim.autopilot.items import (
    CMD_LAND,
    CMD_MISSION_START,
    CMD_RTL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_SEVERITY_ERROR,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    MissionValidator,
    RawItem,
)
from flightsim.autopilot.link import RawLink
from flightsim.autopilot.modes import ModeMachine
from flightsim.autopilot.protocol import MESSAGES, MissionProtocol
from flightsim.autopilot.rtl import ReturnToLaunch
from flightsim.autopilot.telemetry import TelemetryPublisher, snapshot
from flightsim.frame_sink import FrameSink, make_sink
from flightsim.vehicle import F450

log = logging.getLogger("flightsim.autopilot")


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
        link_loss_s: float = 20.0,
        seed: int = 0,
    ):
        if not speedup > 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.connections = (connect, *extra_connections)
        self.speedup = float(speedup)
        self.home = home or GeoPoint(*DEFAULT_HOME)
        self.home_enu = np.asarray(home_enu, dtype=float)
        self.local = LocalFrame.from_home(self.home, tuple(self.home_enu))
        self.validator = MissionValidator(self.local, self.home)
        self.vehicle = F450(dt=dt, start_position=(self.home_enu[0], self.home_enu[1], 0.0), wind_enu=wind_enu,
                            turbulence=turbulence, seed=seed)
        self.cruise_speed = float(cruise_speed)
        self.tick_s, self.telemetry_hz = tick_s, telemetry_hz
        self.events: list[str] = []
        self.battery = Battery()
        self.battery_failsafe, self.geofence = BatteryFailsafe(), Geofence()
        self.failsafe = LinkLossFailsafe(link_loss_s)
        self.camera = Camera(self.local, render_fn, make_sink(sink, api_key=api_key), self._event)
        self.rtl = ReturnToLaunch(self.vehicle, self.home_enu, takeoff_alt_m)
        self.executor = ItemExecutor(self.vehicle, self.local, self.validator, self.rtl, self._send, self._capture,
                                     lambda: self.modes.mission_complete(), cruise_speed=self.cruise_speed)
        self.modes = ModeMachine(self.vehicle, self.executor, self.rtl, takeoff_alt_m, self._event,
                                 self._publish_mode_soon, self._on_touchdown_disarm)
        self.protocol = MissionProtocol(self.validator, self._send, lambda: self.executor.mission, self._adopt,
                                        self.executor.set_current, self._mission_current, self._update_gates,
                                        self._event)
        self.gcs = GroundStation(self, takeoff_alt_m, cruise_speed, link_loss_s)
        self.link = RawLink(self.connections, rewrite={"HEARTBEAT": self.gcs.heartbeat,
                                                       "AUTOPILOT_VERSION": self.gcs.autopilot_version},
                            intercept=self.gcs.intercepts())
        self._gates: tuple | None = None
        self._tasks: list[asyncio.Task] = []
        self._bg: set[asyncio.Future] = set()
        self._closed = asyncio.Event()
        self._m = None
        self.action = self.telemetry = self.direct = None

    # --- what tests, benchmarks and the CLI read ------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.modes.mode

    @property
    def mission(self) -> list[RawItem]:
        return self.executor.mission

    @property
    def current_seq(self) -> int:
        return self.executor.current_seq

    @property
    def mission_state(self) -> int:
        return self.executor.mission_state

    @property
    def frames_sent(self) -> int:
        return self.camera.frames_sent

    @property
    def rejections(self) -> list[str]:
        return self.protocol.rejections

    @property
    def takeoff_alt_m(self) -> float:
        return self.modes.takeoff_alt_m

    @property
    def params(self):
        """The served parameters (gcs.py / params.py): ``ap.params["MIS_TAKEOFF_ALT"]``, ``ap.params.set(...)``."""
        return self.gcs.params

    # --- lifecycle --------------------------------------------------------------------------------------------
    async def start(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action_server import ActionServerAsync
        from mavsdk.asyncio.plugins.mavlink_direct_server import MavlinkDirectServerAsync
        from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
        from mavsdk.asyncio.plugins.telemetry_server import TelemetryServerAsync

        self._m = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
        self.gcs.loop = asyncio.get_running_loop()
        # subscribed before the connection exists, so MAVSDK's first message is not lost (it warns, harmlessly);
        # the asyncio wrapper does not expose the raw-bytes API itself
        self.link.start(self._m._mavsdk)
        await self._m.add_any_connection("raw://")
        sc = await self._m.server_component(0)
        self.action = ActionServerAsync(sc)
        self.telemetry = TelemetryServerAsync(sc)
        self.direct = MavlinkDirectServerAsync(sc)
        # MissionRawServer is the only thing that advertises MAV_PROTOCOL_CAPABILITY_MISSION_INT (ground stations
        # refuse to upload without it); its handlers go with it when destroyed, the capability bits stay.
        MissionRawServerAsync(sc).destroy()
        await self._update_gates(force=True)
        loops = [self._sim_loop(), self._telemetry_loop(), self._arm_loop(), self._takeoff_loop(),
                 self._heartbeat_loop()]
        loops += [self._message_loop(name) for name in MESSAGES]
        loops += [self._command_loop(cmd) for cmd in (CMD_LAND, CMD_RTL, CMD_MISSION_START)]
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
        await asyncio.to_thread(self.camera.close)
        await asyncio.to_thread(self.link.stop)
        for p in ("direct", "action", "telemetry"):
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

        if self.direct is None:
            return
        msg = MavlinkMessage(message_name=name, target_system_id=target[0] if target else 0,
                             target_component_id=target[1] if target else 0, fields_json=json.dumps(fields))
        try:
            await self.direct.send_message(msg)
        except Exception as e:  # a send failure must not take the vehicle down
            log.warning("could not send %s: %s", name, e)

    async def statustext(self, text: str, severity: int = MAV_SEVERITY_INFO) -> None:
        await self.protocol.statustext(text, severity)

    def _mission_current(self) -> dict:
        return self.executor.mission_current(self.mode == "MISSION")

    async def _message_loop(self, name: str) -> None:
        async for msg in self.direct.subscribe_message(name):
            try:
                await self.protocol.handle(name, json.loads(msg.fields_json), (msg.system_id, msg.component_id))
            except Exception:
                log.exception("error handling %s", name)

    def _adopt(self, items: list[RawItem]) -> None:
        self.executor.adopt(items)
        self._event(f"mission accepted: {len(items)} items" if items else "mission cleared")
        self.modes.mission_replaced(bool(items))
        self._gates = None  # can_auto_mode depends on having a mission

    def _capture(self) -> None:
        ex = self.executor
        self.camera.trigger(self.vehicle.state, ex.gimbal_pitch_deg, ex.gimbal_yaw_deg, ex.current_seq)

    # --- actions & modes ---------------------------------------------------------------------------------------
    def _publish_mode_soon(self, mode: str) -> None:
        if self.action is not None:
            t = asyncio.ensure_future(self._publish_mode(mode))  # held: the loop keeps tasks only weakly
            self._bg.add(t)
            t.add_done_callback(self._bg.discard)

    async def _publish_mode(self, mode: str) -> None:
        from mavsdk.plugins.action_server import FlightMode

        fm = {"MISSION": FlightMode.MISSION, "HOLD": FlightMode.HOLD, "RTL": FlightMode.RETURN_TO_LAUNCH,
              "LAND": FlightMode.LAND, "TAKEOFF": FlightMode.TAKEOFF, "READY": FlightMode.READY}[mode]
        with contextlib.suppress(Exception):
            await self.action.set_flight_mode_internal(fm)
        # heard at once, not at the next 1 Hz heartbeat: at speedup 20 a whole takeoff can fit between two
        await self._send("HEARTBEAT", self.gcs.heartbeat_fields())

    async def _on_touchdown_disarm(self) -> None:
        await self.action.set_armed_state(False)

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
                self.modes.enter("HOLD")
                self._event("armed")
            elif not arm.arm and self.vehicle.armed:
                self.vehicle.disarm()
                self.modes.disarmed()
                self._event("disarmed" + (" in flight (forced)" if not self.vehicle.state.on_ground else ""))

    async def _takeoff_loop(self) -> None:
        from mavsdk.plugins.action_server import ActionServerResult

        async for result, _ in self.action.subscribe_takeoff():
            if result != ActionServerResult.SUCCESS:
                continue
            if not await self._armed_soon() or not self.vehicle.state.on_ground:
                self._event("takeoff refused: disarmed or not landed", logging.WARNING)
                await self.statustext("Takeoff refused: disarmed", MAV_SEVERITY_ERROR)
                continue
            self.modes.enter("TAKEOFF")

    async def _armed_soon(self, grace_s: float = 0.5) -> bool:
        """An arm command is acknowledged before its callback reaches us: allow it that moment to land."""
        t_end = time.monotonic() + grace_s
        while not self.vehicle.armed and time.monotonic() < t_end:
            await asyncio.sleep(0.02)
        return self.vehicle.armed

    async def _heartbeat_loop(self) -> None:
        async for msg in self.direct.subscribe_message("HEARTBEAT"):
            with contextlib.suppress(Exception):
                self.failsafe.heartbeat(int(json.loads(msg.fields_json).get("type", -1)))

    async def _command_loop(self, cmd: int) -> None:
        async for msg in self.direct.subscribe_command(cmd):
            st = self.vehicle.state
            ok = st.armed and (cmd != CMD_LAND or not st.on_ground) and (cmd != CMD_MISSION_START or self.mission)
            await self._send("COMMAND_ACK", {"command": cmd, "result": MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED,
                                             "progress": 0, "result_param2": 0, "target_system": msg.system_id,
                                             "target_component": msg.component_id})
            if ok:
                self.modes.enter({CMD_LAND: "LAND", CMD_RTL: "RTL", CMD_MISSION_START: "MISSION"}[cmd])
            else:
                self._event(f"command {cmd} denied in state armed={st.armed} landed={st.on_ground}", logging.WARNING)

    # --- simulation & telemetry loops ----------------------------------------------------------------------------
    async def _sim_loop(self) -> None:
        last = time.perf_counter()
        while True:
            await asyncio.sleep(self.tick_s)
            now = time.perf_counter()
            wall = min(now - last, 0.25)  # a stalled loop (debugger, slow render) must not make the sim jump
            last = now
            self.vehicle.step(wall * self.speedup)
            self.battery.drain(motor_current_a(self.vehicle), wall * self.speedup)
            await self.modes.control()
            await self._failsafes()
            await self._update_gates()

    async def _failsafes(self) -> None:
        st = self.vehicle.state
        air, rel = not st.on_ground, st.position - self.home_enu
        if self.failsafe.check(st.armed, air, self.mode):
            self._event(f"no ground station heartbeat for {self.failsafe.silent_s():.0f} s: "
                        "failsafe return to launch", logging.WARNING)
            self.modes.enter("RTL")
            await self.statustext("Data link lost: returning to launch", MAV_SEVERITY_WARNING)
        b = self.battery
        for act in (self.battery_failsafe.check(b.charge_state, b.percent, st.armed, air, self.mode),
                    self.geofence.check(float(np.hypot(rel[0], rel[1])), float(rel[2]), st.armed, air, self.mode)):
            if act is None:
                continue
            mode, text = act
            self._event(f"failsafe: {text}", logging.WARNING)
            if mode is not None:
                self.modes.enter(mode)
            await self.statustext(text, MAV_SEVERITY_WARNING)

    async def _telemetry_loop(self) -> None:
        pub = TelemetryPublisher(self.telemetry, self.home)
        n = 0
        while True:
            await asyncio.sleep(1.0 / self.telemetry_hz)
            try:
                s = snapshot(self.vehicle.state, self.local, self.home, self.mode, self.rtl.phase)
                await pub.publish(s)
                await self.gcs.publish(n, self.telemetry_hz)
                if n % max(1, int(self.telemetry_hz)) == 0:
                    # MAVSDK servers send MISSION_CURRENT only on change; late ground stations need it repeated
                    await self._send("MISSION_CURRENT", self._mission_current())
                self.protocol.check_timeout()
            except Exception:
                log.exception("telemetry publish failed")
            n += 1
