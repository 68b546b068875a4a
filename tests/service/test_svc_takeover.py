"""`kill -9` of `uavscan serve` while its vehicle (flightsim's JSBSim autopilot over MAVLink) is flying a
mission: the restarted service takes the airborne vehicle over without arming it, the frame the vehicle took
while the server was down is accepted when it is retried, the mission completes, and the vehicle is flown
home to the ground with the link saying so ("returning" → "landed")."""

import asyncio
import contextlib
import os
import signal
import threading
import time

import httpx
import numpy as np
from helpers import free_tcp_port, free_udp_port
from svc_helpers import INTR, TARGET, mission_body, sparse_depth, textured
from test_svc_restart import _serve

from conventions.frames import Frame
from conventions.geo import GeoPoint, enu_to_geodetic
from flightsim.frame_sink import HttpSink

PAD = np.array([-25.0, 0.0, 0.0])


class RecordingSink(HttpSink):
    """The vehicle's HTTP sink with enough retries to outlast a service restart; remembers each capture."""

    def __init__(self, url: str):
        super().__init__(url, retries=40)
        self.captured: list[tuple[float, float]] = []  # (wall time, capture timestamp)

    def deliver(self, frame: Frame, meta: dict) -> None:
        self.captured.append((time.monotonic(), float(meta["timestamp"])))
        super().deliver(frame, meta)


class Vehicle:
    def __init__(self, udp: int, url: str):
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.sink = RecordingSink(url)
        self.ap = None
        self.udp = udp

    @staticmethod
    def _render(pose: np.ndarray) -> Frame:
        seed = int(abs(pose[0, 3] * 10 + pose[1, 3] * 7)) % 1000
        return Frame(rgb=textured(seed), depth=None, pose=pose, intrinsics=INTR,
                     sparse_depth=sparse_depth(d=12.0, seed=seed))

    def up(self) -> None:
        from flightsim.autopilot import Autopilot

        async def start():
            self.ap = Autopilot(f"udpout://127.0.0.1:{self.udp}", render_fn=self._render, sink=self.sink,
                                speedup=20.0, home=GeoPoint(*enu_to_geodetic(PAD, TARGET)),
                                home_enu=tuple(float(x) for x in PAD),
                                # its own link-loss failsafe later than a restart of the service takes on a
                                # loaded machine: this test is about the takeover of an airborne vehicle
                                link_loss_s=120.0)
            await self.ap.start()

        asyncio.run_coroutine_threadsafe(start(), self.loop).result(30)

    def close(self) -> None:
        asyncio.run_coroutine_threadsafe(self.ap.stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)


def _wait(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            v = pred()
        except httpx.HTTPError:
            v = None
        if v:
            return v
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_restart_takes_over_the_airborne_vehicle_and_lands_it(tmp_path):
    udp, port = free_udp_port(), free_tcp_port()
    base = f"http://127.0.0.1:{port}"
    p = _serve(tmp_path, port, tmp_path / "serve.log")
    veh = None
    try:
        body = mission_body(budget={"max_views": 4, "max_path_m": 2000}, vehicle_url=f"udpin://127.0.0.1:{udp}")
        mid = httpx.post(f"{base}/v1/missions", json=body, timeout=30).json()["id"]
        veh = Vehicle(udp, f"{base}/v1/missions/{mid}/frames")
        veh.up()
        assert httpx.post(f"{base}/v1/missions/{mid}/start", timeout=60).status_code == 200
        get = lambda: httpx.get(f"{base}/v1/missions/{mid}", timeout=10).json()  # noqa: E731
        # killed the moment the third view is on the vehicle (watched on the vehicle, not over HTTP: at speedup
        # 20 the vehicle could fly and photograph it between two polls of the API)
        def third_view_started() -> bool:  # its upload accepted and the mission started (mode MISSION after it)
            ev = list(veh.ap.events)
            ups = [i for i, e in enumerate(ev) if "mission accepted" in e]
            return len(ups) >= 3 and any(e == "mode MISSION" for e in ev[ups[2] + 1:])

        t0 = time.monotonic()
        while not third_view_started():
            assert time.monotonic() - t0 < 120, "the third view never started on the vehicle"
            time.sleep(0.005)
        t_kill = time.monotonic()
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        # the vehicle flies on to the pending view and photographs it while nobody listens
        down = lambda: [ts for t, ts in veh.sink.captured if t > t_kill]  # noqa: E731
        taken_while_down = _wait(down, 60, "a capture while the server is down")[0]
        assert veh.ap.vehicle.state.armed and not veh.ap.vehicle.state.on_ground
        p = _serve(tmp_path, port, tmp_path / "serve.log")
        m = _wait(lambda: (lambda m: m if m["state"] in ("completed", "failed", "aborted") else None)(get()),
                  180, "the mission's end")
        assert m["state"] == "completed" and m["frames"] == 4, m
        frames = httpx.get(f"{base}/v1/missions/{mid}/frames", timeout=30).json()["frames"]
        stored = {f["timestamp"]: f for f in frames}
        assert taken_while_down in stored, "the frame taken while the server was down was lost"
        # the view photographed while the server was down is not flown and photographed again after the takeover
        assert len(veh.sink.captured) == len(stored) == 4, (veh.sink.captured, sorted(stored))
        events = httpx.get(f"{base}/v1/missions/{mid}/events?follow=false", timeout=30).text
        assert "took over the airborne vehicle" in events and "COMMAND_DENIED" not in events
        # home: the link follows the vehicle down instead of saying "returning" forever
        m = _wait(lambda: (lambda m: m if m["link"]["state"] == "landed" else None)(get()), 120, "landed")
        st = veh.ap.vehicle.state
        assert st.on_ground and not st.armed
        assert np.hypot(*(st.position[:2] - PAD[:2])) < 3.0, st.position
        assert '"state": "returning"' in events or '"state":"returning"' in events or \
            "returning" in httpx.get(f"{base}/v1/missions/{mid}/events?follow=false", timeout=30).text
    except AssertionError:  # what the service and the vehicle said, for the reader of the failure
        with contextlib.suppress(Exception):
            print(httpx.get(f"{base}/v1/missions/{mid}/events?follow=false", timeout=30).text[-6000:])
        print((tmp_path / "serve.log").read_text(errors="replace")[-6000:])
        if veh is not None and veh.ap is not None:
            print("\n".join(veh.ap.events[-40:]))
        raise
    finally:
        if veh is not None and veh.ap is not None:
            veh.close()
        p.kill()
        p.wait(timeout=10)
