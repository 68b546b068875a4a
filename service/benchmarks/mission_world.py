"""The simulated world of `uavscan bench mission`: `uavscan serve` as a process that can be SIGKILLed and
restarted on its port, the MAVLink vehicle (flightsim's JSBSim autopilot) in its own event-loop thread, a
UDP relay between them whose link can be cut, and the vehicle's camera sink, which records every capture
(true pose, dense depth, the service's answer) and can have one upload refused by the service. The vehicle
thread also records the flown track: the vehicle's true position at every simulation tick (denser than the
10 Hz telemetry the service hears), for the track's distance to the structure."""

from __future__ import annotations

import asyncio
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import httpx
import numpy as np

from conventions.frames import Frame
from flightsim.frame_sink import FrameSink


class UdpRelay:
    """Forwards MAVLink datagrams between the vehicle (sending to ``port``) and the service (listening on
    ``to_port``); ``cut(s)`` drops everything both ways for s seconds, as a radio link lost out of range."""

    def __init__(self, to_port: int):
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", 0))
        self.port = self.a.getsockname()[1]
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.to = ("127.0.0.1", to_port)
        self.vehicle: tuple | None = None
        self.cut_until = 0.0
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True, name="udp-relay")
        self.thread.start()

    def cut(self, seconds: float) -> None:
        self.cut_until = time.monotonic() + seconds

    def _run(self) -> None:
        while not self._stop:
            ready, _, _ = select.select([self.a, self.b], [], [], 0.2)
            for s in ready:
                try:
                    data, addr = s.recvfrom(65536)
                except OSError:
                    continue
                if time.monotonic() < self.cut_until:
                    continue
                try:
                    if s is self.a:
                        self.vehicle = addr
                        self.b.sendto(data, self.to)
                    elif self.vehicle is not None:
                        self.a.sendto(data, self.vehicle)
                except OSError:  # nobody listening (the service is down): a radio would not know either
                    pass

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        self.a.close()
        self.b.close()


@dataclass
class Capture:
    timestamp: float
    pose: np.ndarray  # world_from_camera in the scene frame (the vehicle's true pose)
    depth: np.ndarray  # dense ground-truth depth of the frame
    rgb: np.ndarray
    status: int | None = None  # the service's final answer (None: never reached it)
    result: dict | None = None
    refused: bool = False


@dataclass
class RecordingSink(FrameSink):
    """POSTs each frame (conventions.wire) with retries long enough to outlast a service restart, and keeps
    what was captured and answered. ``refuse_capture`` = k: the k-th capture is first sent with a broken
    meta (intrinsics not matching the image), which the service refuses with a 422; it is not resent."""

    url: str = ""
    retries: int = 60
    refuse_capture: int | None = None
    captures: list[Capture] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__init__()
        self._client = httpx.Client(timeout=30.0)
        self.lock = threading.Lock()

    def deliver(self, frame: Frame, meta: dict) -> None:
        from conventions.wire import encode_frame

        cap = Capture(float(meta["timestamp"]), np.asarray(frame.pose, np.float64), frame.depth, frame.rgb)
        with self.lock:
            k = len(self.captures)
            self.captures.append(cap)
        files, data = encode_frame(frame, meta)
        if k == self.refuse_capture:
            import json

            bad = json.loads(data["meta"])
            bad["intrinsics"] = {**bad["intrinsics"], "width": bad["intrinsics"]["width"] + 2}
            data = {**data, "meta": json.dumps(bad)}
            cap.refused = True
        for attempt in range(self.retries):
            try:
                r = self._client.post(self.url, files=files, data=data)
                cap.status = r.status_code
                if r.status_code == 200:
                    cap.result = r.json()
                    self.delivered += 1
                    return
                if r.status_code < 500:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(min(0.2 * (attempt + 1), 2.0))
        self.failed += 1

    def close(self) -> None:
        self._client.close()


class VehicleThread:
    """flightsim's Autopilot (JSBSim F450 + MAVSDK server) with the scene's camera, in its own loop thread;
    ``track()`` is the vehicle's true position (scene ENU) at every simulation tick since it started."""

    TRACK_S = 0.02  # wall seconds between track samples: the autopilot's simulation tick (Autopilot.tick_s)

    def __init__(self, connect: str, scene: str, seed: int, sink: RecordingSink, pad, pad_enu: np.ndarray,
                 speedup: float, wind_enu: tuple[float, float, float], turbulence: float):
        from flightsim.autopilot import Autopilot, scene_render_fn

        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True, name="vehicle")
        self.thread.start()
        render_fn = scene_render_fn(scene, seed=seed)

        async def make():
            ap = Autopilot(connect, render_fn=render_fn, sink=sink, speedup=speedup, home=pad,
                           home_enu=tuple(float(x) for x in pad_enu), wind_enu=wind_enu, turbulence=turbulence,
                           seed=seed)
            await ap.start()
            return ap

        self.ap = self.call(make())
        self._track: list[np.ndarray] = []
        self._recorder = asyncio.run_coroutine_threadsafe(self._record(), self.loop)

    async def _record(self) -> None:
        last = None
        while True:
            p = np.array(self.ap.vehicle.state.position, dtype=np.float64)
            if last is None or not np.array_equal(p, last):  # one sample per simulation step
                self._track.append(p)
                last = p
            await asyncio.sleep(self.TRACK_S)

    def track(self) -> np.ndarray:
        """(N, 3) the vehicle's true positions so far, in the order flown."""
        pts = list(self._track)
        return np.array(pts) if pts else np.zeros((0, 3))

    def call(self, coro, timeout: float = 60.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    @property
    def state(self):
        return self.ap.vehicle.state

    def close(self) -> None:
        self._recorder.cancel()
        try:
            self.call(self.ap.stop())
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.thread.join(timeout=10)
