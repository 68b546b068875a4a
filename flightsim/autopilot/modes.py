"""The mode machine: READY (disarmed), TAKEOFF, HOLD, MISSION, RTL, LAND, and what each does every control tick."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from flightsim.autopilot.executor import ItemExecutor
from flightsim.autopilot.rtl import ReturnToLaunch
from flightsim.vehicle import F450, GEAR_HEIGHT_M

MODES = ("READY", "TAKEOFF", "HOLD", "MISSION", "RTL", "LAND")


class ModeMachine:
    """``enter`` switches modes (``publish`` tells the link); ``control`` runs the current mode for one tick.
    ``on_disarmed`` is awaited after a touch-down disarm (the link's armed state follows)."""

    def __init__(self, vehicle: F450, executor: ItemExecutor, rtl: ReturnToLaunch, takeoff_alt_m: float,
                 event: Callable[[str], None], publish: Callable[[str], None],
                 on_disarmed: Callable[[], Awaitable[None]]):
        self.vehicle, self.executor, self.rtl = vehicle, executor, rtl
        self.takeoff_alt_m = float(takeoff_alt_m)
        self._event, self._publish, self._on_disarmed = event, publish, on_disarmed
        self.mode = "READY"
        self._landed_since: float | None = None

    def enter(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}")
        st = self.vehicle.state
        ex = self.executor
        if mode == "MISSION" and not ex.mission:
            mode = "HOLD"
        self.mode = mode
        self.rtl.reset()
        if mode == "MISSION":
            ex.activate()
        else:
            ex.pause()
        if mode == "HOLD" and st.armed:
            p = st.position.copy()
            if st.on_ground:
                p[2] = 0.0
            self.vehicle.set_target(p, st.yaw, ex.speed)
        elif mode == "TAKEOFF":
            self.vehicle.set_target((st.position[0], st.position[1], self.takeoff_alt_m), st.yaw, ex.speed)
        elif mode == "LAND":
            self.vehicle.set_target((st.position[0], st.position[1], 0.0), st.yaw, ex.speed)
        self._event(f"mode {mode}")
        self._publish(mode)

    def set_takeoff_alt(self, alt_m: float) -> None:
        """MIS_TAKEOFF_ALT: the takeoff altitude, and the lowest altitude a return to launch flies home at."""
        self.takeoff_alt_m = self.rtl.min_alt_m = float(alt_m)

    def disarmed(self) -> None:
        """The vehicle was disarmed (touch-down or a forced disarm): READY, without a mode change message."""
        self.mode = "READY"

    def mission_replaced(self, has_items: bool) -> None:
        if self.mode == "MISSION" and not has_items:
            self.enter("HOLD")

    def mission_complete(self) -> None:
        self._event(f"mission complete ({len(self.executor.mission)} items)")
        if self.vehicle.armed and self.mode == "MISSION":  # never override a mode entered meanwhile (RTL)
            self.enter("HOLD")

    async def control(self) -> None:
        v = self.vehicle
        st = v.state
        # touch-down: disarm after a second on the ground while descending to it
        if st.armed and st.on_ground and v.target[2] <= GEAR_HEIGHT_M and self.mode in ("LAND", "RTL", "MISSION"):
            self._landed_since = self._landed_since if self._landed_since is not None else st.time_s
            if st.time_s - self._landed_since > 1.0:
                self._landed_since = None
                gen = self.executor.generation
                v.disarm()
                await self._on_disarmed()
                self._event("landed and disarmed")
                if self.mode == "MISSION":
                    await self.executor.complete_item(gen)
                self.mode = "READY"
                self._publish("READY")
                return
        else:
            self._landed_since = None
        if self.mode == "TAKEOFF" and st.position[2] > self.takeoff_alt_m - 0.5:
            self.enter("HOLD")
        elif self.mode == "RTL":
            self.rtl.step(st, self.executor.speed)
        elif self.mode == "MISSION" and st.armed:
            await self.executor.step(st)
