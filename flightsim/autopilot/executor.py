"""The item executor: holds the mission being flown and advances it one item at a time on the vehicle."""

from __future__ import annotations

import math
from collections.abc import Awaitable, Callable

import numpy as np

from conventions.angles import wrap_angle
from conventions.geo import LocalFrame, heading_deg_to_yaw
from flightsim.autopilot.items import (
    CMD_CHANGE_SPEED,
    CMD_DELAY,
    CMD_DIGICAM_CONTROL,
    CMD_GIMBAL_CONFIGURE,
    CMD_GIMBAL_PITCHYAW,
    CMD_IMAGE_START_CAPTURE,
    CMD_IMAGE_STOP_CAPTURE,
    CMD_LAND,
    CMD_LOITER_TIME,
    CMD_MOUNT_CONFIGURE,
    CMD_MOUNT_CONTROL,
    CMD_RTL,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    FRAME_GLOBAL,
    FRAME_GLOBAL_INT,
    MISSION_STATE_ACTIVE,
    MISSION_STATE_COMPLETE,
    MISSION_STATE_NO_MISSION,
    MISSION_STATE_NOT_STARTED,
    MISSION_STATE_PAUSED,
    MissionValidator,
    RawItem,
    finite,
)
from flightsim.autopilot.rtl import ReturnToLaunch
from flightsim.vehicle import F450, VehicleState

Send = Callable[[str, dict], Awaitable[None]]


class ItemExecutor:
    """Flies ``mission`` item by item. ``send`` carries MISSION_ITEM_REACHED / MISSION_CURRENT out, ``capture`` is
    the camera trigger (it must not block), ``on_complete`` is told when the last item is done.

    Every upload starts a new ``generation``; an item completion is applied only to the mission (generation) it
    was reached in, and its state change happens before anything is awaited, so a mission replaced (or a mode
    changed) while a message is being sent never has another mission's completion applied to it.
    """

    def __init__(self, vehicle: F450, local: LocalFrame, validator: MissionValidator, rtl: ReturnToLaunch,
                 send: Send, capture: Callable[[], None], on_complete: Callable[[], None],
                 cruise_speed: float = 5.0):
        self.vehicle, self.local, self.validator, self.rtl = vehicle, local, validator, rtl
        self._send, self._capture, self._on_complete = send, capture, on_complete
        self.mission: list[RawItem] = []
        self.current_seq = 0
        self.mission_state = MISSION_STATE_NO_MISSION
        self.gimbal_pitch_deg = 0.0
        self.gimbal_yaw_deg = 0.0  # relative to the vehicle's heading
        self.speed = float(cruise_speed)
        self.item_started = False
        self.generation = 0
        self.active = False  # in mission mode
        self.stale_completions = 0
        self._item_timer = 0.0
        self._interval: tuple[float, float] | None = None  # (period s, next capture sim time)
        self._item_target = np.zeros(3)
        self._item_yaw: float | None = None
        self._item_reached_at: float | None = None

    # --- what the mission protocol and the mode machine change --------------------------------------------------
    def adopt(self, items: list[RawItem]) -> None:
        self.generation += 1
        self.mission = list(items)
        self.current_seq = 0
        self.item_started = False
        self._interval = None
        self.mission_state = MISSION_STATE_NOT_STARTED if items else MISSION_STATE_NO_MISSION

    def set_current(self, seq: int) -> bool:
        if seq >= len(self.mission):
            return False
        self.current_seq, self.item_started = seq, False
        if self.mission_state == MISSION_STATE_COMPLETE:
            self.mission_state = MISSION_STATE_NOT_STARTED
        return True

    def activate(self) -> None:
        """Mission mode entered: a completed mission starts over, any other goes on from its current item."""
        if self.mission_state == MISSION_STATE_COMPLETE:
            self.current_seq, self.mission_state = 0, MISSION_STATE_NOT_STARTED
        self.mission_state = MISSION_STATE_ACTIVE
        self.item_started = False
        self.active = True

    def pause(self) -> None:
        self.item_started = False
        self.active = False
        if self.mission_state == MISSION_STATE_ACTIVE:
            self.mission_state = MISSION_STATE_PAUSED

    def mission_current(self, in_mission_mode: bool) -> dict:
        total = len(self.mission)
        seq = min(self.current_seq, max(total - 1, 0))
        return {"seq": seq, "total": total, "mission_state": self.mission_state,
                "mission_mode": 1 if in_mission_mode else 0}

    # --- flying ---------------------------------------------------------------------------------------------------
    async def step(self, st: VehicleState) -> None:
        gen = self.generation
        if self._interval is not None and st.time_s >= self._interval[1]:
            self._interval = (self._interval[0], st.time_s + self._interval[0])
            self._capture()
        for _ in range(32):  # several non-navigation items can complete within one tick
            # a send below yields to the loop: an upload or a mode change may have come in meanwhile
            if gen != self.generation or not self.active or self.current_seq >= len(self.mission):
                return
            it = self.mission[self.current_seq]
            if not self.run_item(it, self.vehicle.state):
                return
            await self.complete_item(gen)

    def run_item(self, it: RawItem, st: VehicleState) -> bool:
        """Advances item ``it``; True when it is done."""
        v = self.vehicle
        first = not self.item_started
        self.item_started = True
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
                if finite(yaw_deg) and c == CMD_WAYPOINT:
                    yaw = heading_deg_to_yaw(yaw_deg)
                elif np.hypot(*(target[:2] - st.position[:2])) > 1.0:
                    yaw = math.atan2(target[1] - st.position[1], target[0] - st.position[0])
                else:
                    yaw = st.yaw
                self._item_target, self._item_yaw = target, yaw
                self._item_reached_at = None
                v.set_target(target, yaw, self.speed)
            acc = it.param2 if c == CMD_WAYPOINT and finite(it.param2) and it.param2 > 0 else 1.0
            hold = it.param1 if c in (CMD_WAYPOINT, CMD_LOITER_TIME) and finite(it.param1) else 0.0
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
            v.set_target(v.target, self._item_yaw if self._item_yaw is not None else st.yaw, self.speed)
            return True
        if c in (CMD_GIMBAL_PITCHYAW, CMD_MOUNT_CONTROL):
            pitch, yaw = (it.param1, it.param2) if c == CMD_GIMBAL_PITCHYAW else (it.param1, it.param3)
            if finite(pitch):
                self.gimbal_pitch_deg = float(max(-90.0, min(30.0, pitch)))
            if finite(yaw):
                self.gimbal_yaw_deg = float(yaw)
            return True
        if c in (CMD_GIMBAL_CONFIGURE, CMD_MOUNT_CONFIGURE):
            return True
        if c == CMD_IMAGE_START_CAPTURE:
            interval = it.param2 if finite(it.param2) else 0.0
            count = it.param3 if finite(it.param3) else 1.0
            if interval > 0 and count != 1:
                self._interval = (interval, st.time_s)
            else:
                self._capture()
            return True
        if c == CMD_IMAGE_STOP_CAPTURE:
            self._interval = None
            return True
        if c == CMD_DIGICAM_CONTROL:
            self._capture()
            return True
        if c == CMD_LAND:
            if first:
                p = st.position if it.x == 0 and it.y == 0 else self.validator.item_enu(it)
                v.set_target((p[0], p[1], 0.0), st.yaw, self.speed)
            return False  # completed by the mode machine's touch-down logic
        if c == CMD_RTL:
            if first:
                self.rtl.reset()
            self.rtl.step(st, self.speed)
            return False
        return True

    async def complete_item(self, generation: int | None = None) -> None:
        """The current item is done: advance (now), then tell the link. ``generation``: the mission the item was
        reached in; a completion from a mission replaced since is dropped."""
        if generation is not None and generation != self.generation:
            self.stale_completions += 1
            return
        seq = self.current_seq
        self.current_seq += 1
        self.item_started = False
        done = self.current_seq >= len(self.mission)
        if done:
            self.mission_state = MISSION_STATE_COMPLETE
        current = self.mission_current(True)
        if done:
            self._on_complete()
        await self._send("MISSION_ITEM_REACHED", {"seq": seq})
        await self._send("MISSION_CURRENT", current)
