"""Helpers of the dashboard end-to-end test: a live `uavscan serve` on a free loopback port, API keys, a
ground station that flies a mission over HTTP with rendered frames, and headless Chromium."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from helpers import free_tcp_port

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
ROOT = Path(__file__).resolve().parents[2]
# the tavern scene's target: ground centre at the ENU origin, 13.0 × 16.0 × 11.5 m (flightsim procedural)
TARGET = {"lat_deg": 48.1374, "lon_deg": 11.5755, "alt_m": 519.0, "radius_m": 8.0, "height_m": 11.5}


def dashboard_mounted() -> bool:
    from fastapi.testclient import TestClient

    from service.app import create_app

    # asked over HTTP (no lifespan, so no model loads): newer FastAPI lists included routers, not their paths
    return TestClient(create_app()).get("/dashboard").status_code == 200


def create_keys(data_dir: Path, names: list[str]) -> list[str]:
    """Keys made the way `uavscan keys create` makes them, in the server's database."""
    from service.apikeys import create_key
    from service.config import Settings
    from service.db import Database

    data_dir.mkdir(parents=True, exist_ok=True)
    db = Database(Settings(data_dir=data_dir).resolved_database_url())
    try:
        return [create_key(db, n)[1] for n in names]
    finally:
        db.dispose()


class Server:
    """`uavscan serve` as a subprocess on a free loopback port (classical perception: no weights needed)."""

    def __init__(self, data_dir: Path, log_path: Path):
        # the product serves the dashboard or the test fails: a launcher of the test's own would hide a
        # service/app.py that stopped including it
        if not dashboard_mounted():
            raise AssertionError("GET /dashboard is not 200: service/app.py does not include service.dashboard")
        self.port = free_tcp_port()
        self.base = f"http://127.0.0.1:{self.port}"
        cmd = [str(Path(sys.executable).with_name("uavscan")), "serve", "--host", "127.0.0.1", "--port",
               str(self.port), "--data-dir", str(data_dir), "--perception", "classical", "--log-level", "warning"]
        env = {**os.environ, "OMP_NUM_THREADS": "1", "UAVSCAN_PERCEPTION_THREADS": "1"}
        self.log = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT)

    def wait(self, timeout: float = 40.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}; see {self.log.name}")
            try:
                if httpx.get(f"{self.base}/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"server not healthy after {timeout} s; see {self.log.name}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


class GroundStation:
    """Flies a mission the way a ground station does: read next-view, fly there (render the tavern scene from
    that pose), post the frame; the scene is built in a background thread so it overlaps server start-up."""

    def __init__(self, width: int = 320, height: int = 240):
        self.size = (width, height)
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self.renderer = None
        threading.Thread(target=self._load, daemon=True).start()

    def _load(self) -> None:
        try:
            from conventions.camera import Intrinsics
            from flightsim.render import Renderer
            from flightsim.scenes import load_scene

            scene = load_scene("tavern", seed=0)
            self.renderer = Renderer(scene, Intrinsics.from_hfov(*self.size, 70), nthreads=1)
        except BaseException as e:  # re-raised in the test thread by frame()
            self._error = e
        finally:
            self._ready.set()

    def frame(self, view: dict, center: list[float], seed: int):
        from conventions.camera import look_at_pose
        from flightsim.sensors import SparseDepthSensor

        self._ready.wait(120)
        if self._error is not None:
            raise self._error
        pose = look_at_pose(np.asarray(view["enu"], float), np.asarray(center, float))
        return self.renderer.frame(pose, sensor=SparseDepthSensor(seed=seed), timestamp=float(seed))

    def fly(self, base: str, mission: dict, key: str, n: int, pause_s: float = 0.0,
            posted: list | None = None) -> list[dict]:
        from conventions.wire import encode_frame

        h = {"X-API-Key": key}
        out = posted if posted is not None else []
        with httpx.Client(base_url=base, headers=h, timeout=60.0) as c:
            for i in range(n):
                nv = c.get(f"/v1/missions/{mission['id']}/next-view").raise_for_status().json()
                if nv["view"] is None:
                    break
                fr = self.frame(nv["view"], mission["target"]["center_enu"], seed=i)
                files, data = encode_frame(fr, {"mission_seq": i})
                r = c.post(f"/v1/missions/{mission['id']}/frames", files=files, data=data)
                r.raise_for_status()
                out.append(r.json())
                if out[-1]["done"]:
                    break
                time.sleep(pause_s)
        return out


def chrome(width: int = 1560, height: int = 1150):
    """Headless Debian Chromium through its own chromedriver (an explicit path: selenium-manager never runs)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="uavscan-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--disable-dev-shm-usage", f"--user-data-dir={profile}", f"--window-size={width},{height}"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})  # the test reads the page's console
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    driver.profile_dir = profile
    return driver


def quit_chrome(driver) -> None:
    try:
        driver.quit()
    finally:
        shutil.rmtree(driver.profile_dir, ignore_errors=True)


def page_errors(driver) -> list[str]:
    """Console errors other than failed requests (a 404 the page expects, e.g. no reconstruction yet)."""
    return [e["message"] for e in driver.get_log("browser")
            if e["level"] == "SEVERE" and "Failed to load resource" not in e["message"]]


def wait_for(fn, timeout: float = 20.0, interval: float = 0.1, what: str = "condition"):
    """Polls fn() until it returns a truthy value; returns it."""
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        try:
            last = fn()
            if last:
                return last
        except Exception as e:  # the page may be mid-update (stale element): poll again
            last = e
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what} (last: {last!r})")
