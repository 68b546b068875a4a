"""The MAVSDK link against the simulated vehicle (flightsim's JSBSim F450 autopilot) on UDP loopback: the
service arms, takes off, uploads each view as a mission item; each camera trigger posts a frame over HTTP.
Losing the vehicle pauses the mission; a vehicle coming back resumes it to completion."""

import asyncio
import threading
import time

import httpx
import numpy as np
from helpers import free_udp_port
from svc_helpers import INTR, TARGET, LiveServer, mission_body, sparse_depth, textured

from conventions.frames import Frame
from conventions.geo import enu_to_geodetic
from service.app import create_app


class SimVehicle:
    """flightsim's Autopilot in its own event loop thread; its camera makes synthetic frames (fast)."""

    def __init__(self, udp: int, frames_url: str, pad_enu: np.ndarray):
        from conventions.geo import GeoPoint

        self.udp, self.url = udp, frames_url
        self.pad = GeoPoint(*enu_to_geodetic(pad_enu, TARGET))
        self.pad_enu = tuple(float(x) for x in pad_enu)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.ap = None

    def _render(self, pose: np.ndarray) -> Frame:
        seed = int(abs(pose[0, 3] * 10 + pose[1, 3] * 7)) % 1000
        return Frame(rgb=textured(seed), depth=None, pose=pose, intrinsics=INTR,
                     sparse_depth=sparse_depth(d=12.0, seed=seed))

    def up(self) -> None:
        from flightsim.autopilot import Autopilot

        async def start():
            self.ap = Autopilot(f"udpout://127.0.0.1:{self.udp}", render_fn=self._render, sink=self.url,
                                speedup=20.0, home=self.pad, home_enu=self.pad_enu)
            await self.ap.start()

        asyncio.run_coroutine_threadsafe(start(), self.loop).result(30)

    def down(self) -> None:
        asyncio.run_coroutine_threadsafe(self.ap.stop(), self.loop).result(30)

    def close(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)


def _wait(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_vehicle_link_flies_pauses_and_resumes(settings):
    udp = free_udp_port()
    with LiveServer(create_app(settings)) as srv:
        c = httpx.Client(base_url=srv.base, timeout=60)
        body = mission_body(budget={"max_views": 4, "max_path_m": 2000}, vehicle_url=f"udpin://127.0.0.1:{udp}")
        mid = c.post("/v1/missions", json=body).json()["id"]
        veh = SimVehicle(udp, f"{srv.base}/v1/missions/{mid}/frames", np.array([-25.0, 0.0, 0.0]))
        try:
            veh.up()
            assert c.post(f"/v1/missions/{mid}/start").status_code == 200
            get = lambda: c.get(f"/v1/missions/{mid}").json()  # noqa: E731
            m = _wait(lambda: (lambda m: m if m["frames"] >= 1 else None)(get()), 90, "the first frame")
            assert m["home"] is not None and abs(m["home"]["alt_m"] - 488.0) < 1.0  # home from the vehicle
            veh.down()
            _wait(lambda: get()["state"] == "paused", 30, "pause on link loss")
            veh.up()
            m = _wait(lambda: (lambda m: m if m["state"] == "completed" else None)(get()), 120, "completion")
            assert m["frames"] == 4 and m["end_reason"].startswith("budget")
            kinds = [e.split("\n")[0] for e in c.get(f"/v1/missions/{mid}/events?follow=false").text.split("event: ")]
            assert "link" in kinds
            states = [ln for ln in c.get(f"/v1/missions/{mid}/events?follow=false").text.splitlines()
                      if '"state": "paused"' in ln or '"state":"paused"' in ln]
            assert states, "no paused state event"
        finally:
            veh.down()
            veh.close()
