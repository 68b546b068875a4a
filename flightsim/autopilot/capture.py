"""The camera: a trigger fixes the vehicle's true pose; the frame is rendered there and handed to the frame sink
in the background."""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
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
    """A trigger (``trigger``) fixes the pose and meta at once and queues the shot; a background thread renders
    and delivers it (the sink may retry for a while), so the flight never waits on a frame upload.

    ``frames_taken`` counts triggers, ``frames_sent`` frames handed to the sink successfully, ``frames_dropped``
    shots lost to a full queue (``max_queue``) or a failed render or delivery.
    """

    def __init__(self, local: LocalFrame, render_fn: RenderFn | None, sink: FrameSink | None,
                 event: Callable[[str, int], None], max_queue: int = 64):
        self.local, self.render_fn, self.sink, self._event = local, render_fn, sink, event
        self.frames_taken = self.frames_sent = self.frames_dropped = 0
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._worker: threading.Thread | None = None

    def trigger(self, st: VehicleState, gimbal_pitch_deg: float, gimbal_yaw_deg: float, seq: int) -> None:
        """Takes the shot at ``st`` now; never blocks."""
        pose = trigger_pose(st, gimbal_pitch_deg, gimbal_yaw_deg)
        meta = frame_meta(st, pose, self.local, gimbal_pitch_deg, gimbal_yaw_deg, seq)
        if self.render_fn is None:
            self._event(f"camera trigger at item {seq}: no renderer, no frame", logging.WARNING)
            return
        self.frames_taken += 1
        try:
            self._queue.put_nowait((pose, meta, st.time_s, st.position.copy()))
        except queue.Full:
            self.frames_dropped += 1
            self._event(f"camera trigger at item {seq}: {self._queue.maxsize} frames waiting for delivery, "
                        "this one dropped", logging.ERROR)
            return
        if self._worker is None:
            self._worker = threading.Thread(target=self._run, name="frame-sender", daemon=True)
            self._worker.start()

    def pending(self) -> int:
        return self._queue.unfinished_tasks

    def _run(self) -> None:
        while True:
            job = self._queue.get()
            try:
                if job is None:
                    return
                self._shoot(*job)
            finally:
                self._queue.task_done()

    def _shoot(self, pose: np.ndarray, meta: dict, t: float, p: np.ndarray) -> None:
        seq = meta["mission_seq"]
        try:
            frame = self.render_fn(pose)
            frame.timestamp = t
            frame.pose = pose
            if self.sink is not None:
                before = self.sink.failed
                self.sink.deliver(frame, meta)
                if self.sink.failed > before:
                    self.frames_dropped += 1
                    return
            self.frames_sent += 1
            self._event(f"frame {self.frames_sent} at item {seq} ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f})",
                        logging.INFO)
        except Exception:
            self.frames_dropped += 1
            log.exception("camera trigger at item %d failed", seq)

    def close(self, timeout_s: float = 30.0) -> None:
        """Lets queued frames go out (up to ``timeout_s``), then closes the sink."""
        if self._worker is not None:
            t_end = time.monotonic() + timeout_s
            while self._queue.unfinished_tasks and time.monotonic() < t_end:
                time.sleep(0.02)
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait(None)
            self._worker.join(timeout=max(0.0, t_end - time.monotonic()) + 1.0)
            self._worker = None
        if self.sink is not None:
            self.sink.close()
