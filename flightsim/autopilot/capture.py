"""The camera: a trigger renders a frame at the vehicle's true pose and hands it to the frame sink."""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable

import numpy as np

from conventions.camera import gimbal_camera_pose
from conventions.frames import Frame
from conventions.geo import LocalFrame, yaw_to_heading_deg
from flightsim.frame_sink import FrameSink
from flightsim.vehicle import VehicleState

log = logging.getLogger(__name__)

RenderFn = Callable[[np.ndarray], Frame]


def trigger_pose(st: VehicleState, gimbal_pitch_deg: float, gimbal_yaw_deg: float) -> np.ndarray:
    """world_from_camera at the vehicle's pose; gimbal yaw is clockwise from the nose."""
    yaw = st.yaw + math.radians(-gimbal_yaw_deg)
    return gimbal_camera_pose(st.position, yaw, math.radians(gimbal_pitch_deg))


def frame_meta(st: VehicleState, pose: np.ndarray, local: LocalFrame, gimbal_pitch_deg: float,
               gimbal_yaw_deg: float, mission_seq: int) -> dict:
    """The wire meta (conventions/wire.py) of a frame taken now."""
    geo = local.to_geodetic(st.position)
    yaw = st.yaw + math.radians(-gimbal_yaw_deg)
    return {"timestamp": st.time_s, "lat_deg": geo.lat_deg, "lon_deg": geo.lon_deg, "alt_m": geo.alt_m,
            "yaw_deg": yaw_to_heading_deg(yaw), "gimbal_pitch_deg": gimbal_pitch_deg,
            "mission_seq": mission_seq, "origin": local.origin.to_dict(), "pose": pose.tolist()}


class Camera:
    """``shoot(state, pitch, yaw, seq)``: render at that pose and deliver; ``frames_sent`` counts frames taken."""

    def __init__(self, local: LocalFrame, render_fn: RenderFn | None, sink: FrameSink | None,
                 event: Callable[[str, int], None]):
        self.local, self.render_fn, self.sink, self._event = local, render_fn, sink, event
        self.frames_sent = 0

    async def shoot(self, st: VehicleState, gimbal_pitch_deg: float, gimbal_yaw_deg: float, seq: int) -> None:
        """Renders and delivers off the event loop."""
        pose = trigger_pose(st, gimbal_pitch_deg, gimbal_yaw_deg)
        meta = frame_meta(st, pose, self.local, gimbal_pitch_deg, gimbal_yaw_deg, seq)
        if self.render_fn is None:
            self._event(f"camera trigger at item {seq}: no renderer, no frame", logging.WARNING)
            return
        loop = asyncio.get_running_loop()
        try:
            frame = await loop.run_in_executor(None, self.render_fn, pose)
            frame.timestamp = st.time_s
            frame.pose = pose
            if self.sink is not None:
                await loop.run_in_executor(None, self.sink.deliver, frame, meta)
            self.frames_sent += 1
            self._event(f"frame {self.frames_sent} at item {seq} "
                        f"({st.position[0]:.1f}, {st.position[1]:.1f}, {st.position[2]:.1f})", logging.INFO)
        except Exception:
            log.exception("camera trigger at item %d failed", seq)

    def close(self) -> None:
        if self.sink is not None:
            self.sink.close()
