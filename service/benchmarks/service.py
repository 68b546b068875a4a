"""`uavscan bench service`: concurrent simulated missions through the real REST API of `uavscan serve`.

Every client is a ground station: it renders the scene at the view the service proposed (looking at the
target's centre) and posts that frame, so every frame is perceived, counted against its view and planned
from, as in a mission (a fixed orbit would answer other views: stale frames, which the service stores without
that work). Rendering is the client's, outside the timed upload.
Paced phase: every mission posts a frame every 2 s (a drone between waypoints) → p95 of frame received → next
view proposed, as the service measures it (queueing behind earlier frames, decoding, perception, BoV,
planner, persistence); p95_roundtrip_ms adds the client's upload and the answer.
Saturated phase: every mission posts as fast as it can → frames_per_s (the clients' rendering shares the
cores). lost_frames counts frames that were not acknowledged or that are missing from the mission afterwards
(must be 0); stale_frames counts frames the service did not take as their view (must be 0). mc_samples is
what the served perception runs, read from its /metrics.
``--set replicas=N`` runs the same phases on one process and then on N replicas sharing PostgreSQL
(service/benchmarks/service_scale.py); the keys are service.benchmarks.options.ServiceOptions.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from conventions.camera import look_at_pose
from conventions.wire import encode_frame

ORIGIN = {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0}


class _Camera:
    """The scene rendered at a proposed view; one renderer shared by the client threads (under a lock). The
    mission's ENU frame is the scene's: its target is given at ORIGIN with the scene's box about the origin."""

    def __init__(self, scene_name: str):
        from flightsim.render import Renderer
        from flightsim.scenes import load_scene
        from flightsim.sensors import SparseDepthSensor

        self.scene = load_scene(scene_name)
        self.renderer, self.sensor = Renderer(self.scene), SparseDepthSensor()
        self.bbox = self.scene.target_bbox
        self.lock = threading.Lock()

    def frame(self, view: dict, center_enu: list[float], timestamp: float):
        with self.lock:
            f = self.renderer.frame(look_at_pose(np.asarray(view["enu"], float), np.asarray(center_enu, float)),
                                    self.sensor, timestamp=timestamp)
        f.depth = None  # a drone has no ground truth
        return f


def served_mc_samples(base: str) -> int | None:
    """The MC-dropout passes the served perception runs per frame, from its Prometheus /metrics."""
    for line in httpx.get(f"{base}/metrics", timeout=30).text.splitlines():
        if line.startswith("uavscan_perception_mc_samples "):
            return int(float(line.split()[1]))
    return None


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


def _client_loop(base: str, mid: str, camera: _Camera, n: int, period_s: float, lat: list,
                 stats: dict, lock: threading.Lock) -> None:
    with httpx.Client(base_url=base, timeout=120) as c:
        center = c.get(f"/v1/missions/{mid}").json()["target"]["center_enu"]
        view = c.get(f"/v1/missions/{mid}/next-view").json()["view"]
        t_next = time.monotonic()
        for i in range(n):
            if view is None:
                break
            if period_s > 0:
                time.sleep(max(0.0, t_next - time.monotonic()))
                t_next += period_s
            f = camera.frame(view, center, float(i))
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
                    res = r.json()
                    lat.append(dt)
                    stats["acked"] += 1
                    stats["server_ms"].append(res["latency_ms"])
                    stats["stale"] += bool(res.get("stale"))
                    view = res.get("next_view")
                else:
                    stats["failed"] += 1
            if not ok:
                view = c.get(f"/v1/missions/{mid}/next-view").json()["view"]


def _phase(base: str, camera: _Camera, missions: int, n: int, period_s: float, planner: str | None,
           progress=None) -> dict:
    with httpx.Client(base_url=base, timeout=120) as c:
        mids = [_mission(c, camera.bbox, planner, n + 1) for _ in range(missions)]
    lat: list[float] = []
    stats = {"acked": 0, "failed": 0, "stale": 0, "server_ms": []}
    lock = threading.Lock()
    threads = [threading.Thread(target=_client_loop, args=(base, mid, camera, n, period_s, lat, stats, lock))
               for mid in mids]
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
            "stale": stats["stale"],
            "server_ms": stats["server_ms"], "posted": missions * n, "planner": planner_used}


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    """The missions on one `uavscan serve`; with ``replicas=N`` also on N replicas beside it
    (service/benchmarks/service_scale.py), whose JSON that run returns."""
    import logging

    from rich.progress import Progress

    from service.serve_process import ServeProcess

    if "replicas" in options:
        from service.benchmarks import service_scale

        return service_scale.run(quick, meshes, out_dir, options)
    logging.getLogger("httpx").setLevel(logging.WARNING)
    missions = int(options.get("missions", 4 if quick else 8))
    n = int(options.get("frames", 4 if quick else 15))
    period = float(options.get("period_s", 2.0))
    planner = options.get("planner")
    scene = str(meshes[0]) if meshes else options.get("scene", "tavern")
    camera = _Camera(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    data_dir = out_dir / "service-data"
    import shutil

    shutil.rmtree(data_dir, ignore_errors=True)
    # --set perception=classical|network|auto, perception_mc_samples=N, perception_threads=N, workers=N
    # configure the served process
    for opt in ("perception", "perception_mc_samples", "perception_threads", "workers"):
        if opt in options:
            os.environ[f"UAVSCAN_{opt.upper()}"] = str(options[opt])
    svc = ServeProcess(data_dir, out_dir / "service.log")
    try:
        health = svc.start(timeout_s=120.0)
        mc_samples = served_mc_samples(svc.base)
        with Progress() as bar:
            t1 = bar.add_task(f"paced: {missions} missions, a frame every {period:g} s", total=missions * n)
            paced = _phase(svc.base, camera, missions, n, period, planner,
                           lambda d, t: bar.update(t1, completed=d, total=t))
            t2 = bar.add_task(f"saturated: {missions} missions, back to back", total=missions * n)
            sat = _phase(svc.base, camera, missions, n, 0.0, planner,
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
        "stale_frames": paced["stale"] + sat["stale"],
        "period_s": period, "frames_per_mission": n, "planner": paced["planner"],
        "perception": health["perception"], "mc_samples": mc_samples,
        "scene": scene,
    }
