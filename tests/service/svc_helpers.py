"""Helpers of the service tests: frames made with conventions.wire, and a ground-station loop."""

from __future__ import annotations

import json
import time

import numpy as np

from conventions.camera import Intrinsics, viewpoint_pose
from conventions.camera import Viewpoint as VP
from conventions.frames import Frame
from conventions.wire import encode_frame

INTR = Intrinsics.from_hfov(160, 120, 70)
TARGET = {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0, "radius_m": 4.0, "height_m": 6.0}


def textured(seed: int, w: int = 160, h: int = 120) -> np.ndarray:
    """Blocky random texture: plenty of SIFT corners, different per seed."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 8, w // 8, 3), dtype=np.uint8)
    return np.kron(small, np.ones((8, 8, 1), dtype=np.uint8))


def sparse_depth(w: int = 160, h: int = 120, d: float = 12.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.zeros((h, w), np.float32)
    idx = rng.choice(w * h, size=w * h // 100, replace=False)
    s.flat[idx] = d + rng.normal(0, 0.05, len(idx))
    return s


def frame_at(view: dict, seed: int, center=(0.0, 0.0, 3.0)) -> Frame:
    pose = viewpoint_pose(np.asarray(center), VP(view["r_m"], view["azimuth_rad"], view["elevation_rad"]))
    pose[:3, 3] = view["enu"]
    d = max(view["r_m"] - 1.0, 1.0)  # a surface just in front of the target centre
    return Frame(rgb=textured(seed), depth=None, pose=pose, intrinsics=INTR,
                 sparse_depth=sparse_depth(d=d, seed=seed),
                 timestamp=float(seed))


def post_frame(client, mid: str, frame: Frame, meta: dict | None = None, headers: dict | None = None):
    files, data = encode_frame(frame, meta or {})
    return client.post(f"/v1/missions/{mid}/frames", files=files, data=data, headers=headers or {})


def mission_body(**kw) -> dict:
    # the thesis envelope (views look at the target centre): what these tests' fixed geometry assumes; the
    # service's default, the inspection envelope, has its own tests (test_svc_default_planner, test_svc_nbv)
    body = {"name": "t", "planner": "orbit", "budget": {"max_views": 6, "max_path_m": 2000},
            "intrinsics": INTR.to_dict(), "target": dict(TARGET), "envelope": "thesis"}
    body.update(kw)
    return body


def fly(client, mid: str, n: int, headers: dict | None = None) -> list[dict]:
    """Ground-station loop: read next-view, 'fly' there, post a frame; returns the frame results."""
    out = []
    for i in range(n):
        nv = client.get(f"/v1/missions/{mid}/next-view", headers=headers or {}).json()
        if nv["view"] is None:
            break
        r = post_frame(client, mid, frame_at(nv["view"], seed=i), {"mission_seq": i}, headers)
        assert r.status_code == 200, r.text
        out.append(r.json())
        if out[-1]["done"]:
            break
    return out


def dumps(o) -> str:
    return json.dumps(o)


class LiveServer:
    """The app under uvicorn on a free loopback port, in a thread (for peers that need real HTTP)."""

    def __init__(self, app):
        import uvicorn
        from helpers import free_tcp_port

        self.port = free_tcp_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port, log_level="warning"))

    def __enter__(self):
        import threading
        import time

        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.thread.start()
        for _ in range(300):
            if self.server.started:
                return self
            time.sleep(0.05)
        raise RuntimeError("uvicorn did not start")

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(timeout=30)


def wait_reconstruction(client, mid: str, polls: int = 600, headers: dict | None = None) -> dict:
    """Polls the mission's reconstruction job until it is completed or failed (0.1 s apart)."""
    for _ in range(polls):
        j = client.get(f"/v1/missions/{mid}/reconstruction", headers=headers).json()
        if j["state"] in ("completed", "failed"):
            return j
        time.sleep(0.1)
    raise AssertionError("reconstruction did not finish")

