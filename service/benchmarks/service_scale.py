"""`uavscan bench service --set replicas=N [--set perception=ray]`: the service bench's missions on one
process, then on N replicas sharing a PostgreSQL server and one data directory, in one run.

Single: `uavscan serve` on SQLite with in-process perception (the plain `bench service`). Replicas: N
`uavscan serve` processes on a throwaway local PostgreSQL server (or ``--set database_url=…``); mission i is
created, started and posted to on replica i mod N (a load balancer with mission affinity, so no frame is
forwarded); with ``perception=ray`` every replica's perception runs on ``perception_replicas`` Ray actors
(default N) on a throwaway loopback Ray head (or ``--set ray_address=…``). The same paced and saturated
phases as `bench service` (service/benchmarks/service.py) give ``frames_per_s`` and ``p95_frame_ms`` for both,
side by side."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from service.benchmarks.local_cluster import _free_port, postgres, ray_head
from service.benchmarks.service import _Camera, _client_loop, _mission, served_mc_samples


class _Serve:
    def __init__(self, data_dir: Path, log: Path, env: dict[str, str]):
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        exe = Path(sys.executable).with_name("uavscan")
        with open(log, "ab") as f:
            self.proc = subprocess.Popen([str(exe), "serve", "--port", str(self.port), "--data-dir", str(data_dir),
                                          "--log-level", "warning"], stdout=f, stderr=subprocess.STDOUT,
                                         env={**os.environ, "OMP_NUM_THREADS": "1", **env})

    def ready(self, timeout_s: float = 600.0) -> dict:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.proc.poll() is not None:
                raise RuntimeError(f"uavscan serve exited with {self.proc.returncode}")
            with contextlib.suppress(httpx.HTTPError):
                r = httpx.get(f"{self.base}/healthz", timeout=2)
                if r.status_code == 200:
                    return r.json()
            time.sleep(0.3)
        raise TimeoutError("uavscan serve did not become ready")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


def _phase(bases: list[str], camera: _Camera, missions: int, n: int, period_s: float, planner: str | None) -> dict:
    """bench service's phase with mission i on bases[i % len(bases)]."""
    mids = []
    for i in range(missions):
        with httpx.Client(base_url=bases[i % len(bases)], timeout=300) as c:
            mids.append((bases[i % len(bases)], _mission(c, camera.bbox, planner, n + 1)))
    lat: list[float] = []
    stats = {"acked": 0, "failed": 0, "stale": 0, "server_ms": []}
    lock = threading.Lock()
    threads = [threading.Thread(target=_client_loop, args=(b, mid, camera, n, period_s, lat, stats, lock))
               for b, mid in mids]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
        if period_s > 0:
            time.sleep(period_s / missions)
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    per_mission = [len(httpx.get(f"{b}/v1/missions/{mid}/frames", timeout=60).json()["frames"]) for b, mid in mids]
    return {"lat": lat, "wall": wall, "stored": sum(per_mission), "posted": missions * n,
            "complete": sum(k == n for k in per_mission), "missions": missions, **stats}


def _figures(paced: dict, sat: dict) -> dict:
    pct = lambda v, q: round(float(np.percentile(v, q)), 1) if v else None  # noqa: E731
    return {"frames_per_s": round(sat["acked"] / sat["wall"], 2), "p95_frame_ms": pct(paced["server_ms"], 95),
            "p50_frame_ms": pct(paced["server_ms"], 50), "p95_roundtrip_ms": pct(paced["lat"], 95),
            "p95_saturated_ms": pct(sat["lat"], 95),
            "lost_frames": int(sum(p["posted"] - p["stored"] for p in (paced, sat))),
            "failed_posts": paced["failed"] + sat["failed"], "stale_frames": paced["stale"] + sat["stale"],
            # every frame acknowledged, every mission (both phases) with all its frames stored
            "frames_posted": paced["posted"] + sat["posted"], "frames_acked": paced["acked"] + sat["acked"],
            "missions_complete": paced["complete"] + sat["complete"], "missions_run": paced["missions"] + sat["missions"]}


def _measure(bases: list[str], camera: _Camera, missions: int, n: int, period: float, planner: str | None) -> dict:
    paced = _phase(bases, camera, missions, n, period, planner)
    sat = _phase(bases, camera, missions, n, 0.0, planner)
    return _figures(paced, sat)


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    import logging
    import shutil

    logging.getLogger("httpx").setLevel(logging.WARNING)
    replicas = int(options["replicas"])  # the service bench runs this module when replicas is given
    missions = int(options.get("missions", 4 if quick else 8))
    n = int(options.get("frames", 4 if quick else 15))
    period = float(options.get("period_s", 2.0))
    planner = options.get("planner")
    mode = options.get("perception", "auto")
    scene = str(meshes[0]) if meshes else options.get("scene", "tavern")
    camera = _Camera(scene)
    out_dir.mkdir(parents=True, exist_ok=True)
    base_env = {f"UAVSCAN_{k.upper()}": str(options[k]) for k in ("perception_mc_samples", "perception_threads",
                                                                 "workers") if k in options}
    local_mode = "auto" if mode == "ray" else mode

    # one process, SQLite, in-process perception: the figure the replicas stand beside
    shutil.rmtree(out_dir / "single-data", ignore_errors=True)
    single = _Serve(out_dir / "single-data", out_dir / "single.log", {**base_env, "UAVSCAN_PERCEPTION": local_mode})
    try:
        health = single.ready()
        mc = served_mc_samples(single.base)
        one = _measure([single.base], camera, missions, n, period, planner)
    finally:
        single.stop()

    with contextlib.ExitStack() as stack:
        url = options.get("database_url") or stack.enter_context(postgres())
        env = {**base_env, "UAVSCAN_DATABASE_URL": url, "UAVSCAN_PERCEPTION": local_mode}
        if mode == "ray":
            address = options.get("ray_address")
            if address is None:
                head = stack.enter_context(ray_head(os.cpu_count() or 2, out_dir / "ray-head.log"))
                env.update(head["env"])
                address = f"ray:{head['gcs']}"  # the replicas run on the head's node: no Ray Client hop
            env.update(UAVSCAN_PERCEPTION=address, UAVSCAN_PERCEPTION_REPLICAS=str(
                options.get("perception_replicas", replicas)), UAVSCAN_PERCEPTION_RAY_MODE=local_mode)
        shutil.rmtree(out_dir / "replica-data", ignore_errors=True)
        procs = [_Serve(out_dir / "replica-data", out_dir / f"replica{i}.log", env) for i in range(replicas)]
        try:
            for p in procs:
                rh = p.ready()
            many = _measure([p.base for p in procs], camera, missions, n, period, planner)
        finally:
            for p in procs:
                p.stop()
    return {"missions": missions, "frames": 2 * missions * n, "replicas": replicas,
            "perception": mode, "perception_method": rh["perception"], "single_perception": health["perception"],
            **many, "single": one, "speedup_frames_per_s": round(many["frames_per_s"] / one["frames_per_s"], 2),
            "mc_samples": mc, "period_s": period, "frames_per_mission": n, "scene": scene, "cpus": os.cpu_count()}
