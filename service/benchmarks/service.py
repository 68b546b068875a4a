"""`uavscan bench service`: concurrent simulated missions through the real REST API of `uavscan serve`.

Paced phase: every mission posts a frame every 2 s (a drone between waypoints) → p95 of frame received → next
view proposed, as the service measures it (queueing behind earlier frames, decoding, perception, BoV,
planner, persistence); p95_roundtrip_ms adds the client's upload and the answer.
Saturated phase: every mission posts as fast as it can → frames_per_s. lost_frames counts frames that were
not acknowledged or that are missing from the mission afterwards (must be 0).
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from conventions.camera import Viewpoint, viewpoint_pose
from conventions.wire import encode_frame

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


def _frames(scene_name: str, n: int) -> tuple[list, np.ndarray]:
    """Pre-rendered frames on an orbit (rendering is not what this benchmark measures)."""
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    scene = load_scene(scene_name)
    ren, sensor = Renderer(scene), SparseDepthSensor()
    r = scene.default_radius()
    out = []
    for k in range(n):
        vp = Viewpoint(r, 2 * math.pi * k / n, math.radians(20 + 10 * (k % 2)))
        f = ren.frame(viewpoint_pose(scene.target_center, vp), sensor)
        f.depth = None
        out.append(f)
    return out, scene.target_bbox


def _mission(c: httpx.Client, bbox: np.ndarray, planner: str | None, views: int) -> str:
    lo, hi = bbox
    body = {"name": "bench", "budget": {"max_views": views, "max_path_m": 100000},
            "target": {**ORIGIN, "radius_m": float(max(hi[0] - lo[0], hi[1] - lo[1]) / 2),
                       "height_m": float(hi[2])}}
    if planner:
        body["planner"] = planner
    r = c.post("/v1/missions", json=body)
    r.raise_for_status()
    mid = r.json()["id"]
    c.post(f"/v1/missions/{mid}/start").raise_for_status()
    return mid


def _client_loop(base: str, mid: str, frames: list, n: int, period_s: float, offset: int, lat: list,
                 stats: dict, lock: threading.Lock) -> None:
    with httpx.Client(base_url=base, timeout=120) as c:
        t_next = time.monotonic()
        for i in range(n):
            if period_s > 0:
                time.sleep(max(0.0, t_next - time.monotonic()))
                t_next += period_s
            f = frames[(offset + i) % len(frames)]
            f.timestamp = float(i)
            files, data = encode_frame(f, {"origin": ORIGIN, "mission_seq": i})
            t0 = time.perf_counter()
            try:
                r = c.post(f"/v1/missions/{mid}/frames", files=files, data=data)
                ok = r.status_code == 200
            except httpx.HTTPError:
                ok = False
            dt = (time.perf_counter() - t0) * 1000.0
            with lock:
                if ok:
                    lat.append(dt)
                    stats["acked"] += 1
                    stats["server_ms"].append(r.json()["latency_ms"])
                else:
                    stats["failed"] += 1


def _phase(base: str, bbox, frames, missions: int, n: int, period_s: float, planner: str | None,
           progress=None) -> dict:
    with httpx.Client(base_url=base, timeout=120) as c:
        mids = [_mission(c, bbox, planner, n + 1) for _ in range(missions)]
    lat: list[float] = []
    stats = {"acked": 0, "failed": 0, "server_ms": []}
    lock = threading.Lock()
    threads = [threading.Thread(target=_client_loop, args=(base, mid, frames, n, period_s, 3 * k, lat, stats, lock))
               for k, mid in enumerate(mids)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
        if period_s > 0:
            time.sleep(period_s / missions)  # drones do not all trigger at the same instant
    while any(t.is_alive() for t in threads):
        time.sleep(0.25)
        if progress:
            progress(stats["acked"] + stats["failed"], missions * n)
    wall = time.perf_counter() - t0
    with httpx.Client(base_url=base, timeout=120) as c:
        stored = sum(len(c.get(f"/v1/missions/{m}/frames").json()["frames"]) for m in mids)
        planner_used = c.get(f"/v1/missions/{mids[0]}").json()["planner"]
    return {"lat": lat, "wall": wall, "acked": stats["acked"], "failed": stats["failed"], "stored": stored,
            "server_ms": stats["server_ms"], "posted": missions * n, "planner": planner_used}


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    import logging

    from rich.progress import Progress

    from service.demo import ServiceProcess

    logging.getLogger("httpx").setLevel(logging.WARNING)
    missions = int(options.get("missions", 4 if quick else 8))
    n = int(options.get("frames", 4 if quick else 15))
    period = float(options.get("period_s", 2.0))
    planner = options.get("planner")
    scene = str(meshes[0]) if meshes else options.get("scene", "tavern")
    frames, bbox = _frames(scene, 12 if quick else 24)
    out_dir.mkdir(parents=True, exist_ok=True)
    data_dir = out_dir / "service-data"
    import shutil

    shutil.rmtree(data_dir, ignore_errors=True)
    # --set perception=classical|network|auto, mc_samples=N, perception_threads=N configure the served process
    for opt in ("perception", "perception_mc_samples", "perception_threads", "workers"):
        if opt in options:
            os.environ[f"UAVSCAN_{opt.upper()}"] = str(options[opt])
    # its clients post a fixed orbit, not the proposed views: without this every frame but the first would be
    # stale (not perceived, not planned), and the figure would time less than a mission's frame costs
    os.environ.setdefault("UAVSCAN_CAPTURE_TOLERANCE_M", "1e9")
    svc = ServiceProcess(data_dir, out_dir / "service.log")
    try:
        health = svc.wait_ready()
        with Progress() as bar:
            t1 = bar.add_task(f"paced: {missions} missions, a frame every {period:g} s", total=missions * n)
            paced = _phase(svc.base, bbox, frames, missions, n, period, planner,
                           lambda d, t: bar.update(t1, completed=d, total=t))
            t2 = bar.add_task(f"saturated: {missions} missions, back to back", total=missions * n)
            sat = _phase(svc.base, bbox, frames, missions, n, 0.0, planner,
                         lambda d, t: bar.update(t2, completed=d, total=t))
    finally:
        svc.stop()
    lost = sum(p["posted"] - p["stored"] for p in (paced, sat))
    return {
        "missions": missions, "frames": paced["posted"] + sat["posted"],
        "frames_per_s": round(sat["acked"] / sat["wall"], 2),
        # the bar's definition: frame received by the service → next view proposed (queueing included)
        "p95_frame_ms": round(float(np.percentile(paced["server_ms"], 95)), 1) if paced["server_ms"] else None,
        "p50_frame_ms": round(float(np.percentile(paced["server_ms"], 50)), 1) if paced["server_ms"] else None,
        "p95_roundtrip_ms": round(float(np.percentile(paced["lat"], 95)), 1) if paced["lat"] else None,
        "p95_saturated_ms": round(float(np.percentile(sat["lat"], 95)), 1) if sat["lat"] else None,
        "lost_frames": int(lost), "failed_posts": paced["failed"] + sat["failed"],
        "period_s": period, "frames_per_mission": n, "planner": paced["planner"],
        "perception": health["perception"], "mc_samples": int(os.environ.get("UAVSCAN_PERCEPTION_MC_SAMPLES", 4)),
        "scene": scene,
    }
