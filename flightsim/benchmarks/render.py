"""`uavscan bench render`: rendering speed at 320×240 and SIFT keypoints per view of every scene.

fps counts ``Renderer.render`` only (raycast + shading + shadow rays + labels + boxes), over hemisphere views
of every scene; SIFT (OpenCV) runs on the same frames afterwards. On a shared machine wall-clock fps drops
with the load of others, so the result also carries the process CPU time per frame (``cpu_ms_per_frame``,
``fps_cpu`` = frames per CPU-second: what one otherwise idle core sustains) and the 1-minute load average. ``sift_median`` is the minimum over scenes of
each scene's median, so one weak scene shows.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import cv2
import numpy as np

from conventions.camera import Intrinsics, viewpoint_pose
from flightsim.plots import contact_sheet, draw_boxes
from flightsim.render import Renderer
from flightsim.scenes import SCENE_NAMES, load_scene
from flightsim.survey import hemisphere_viewpoints


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from rich.progress import Progress

    views = int(options.get("views", 8 if quick else 48))
    seed = int(options.get("seed", 0))
    up = options.get("up", "z")
    intr = Intrinsics.from_hfov()
    sources: list = [str(m) for m in meshes] if meshes else list(SCENE_NAMES)
    sift = cv2.SIFT_create()
    per_scene: dict[str, float] = {}
    fps_scene: dict[str, float] = {}
    times: list[float] = []
    cpu = 0.0
    gallery, labels = [], []
    with Progress(transient=True) as prog:
        task = prog.add_task("bench render", total=len(sources) * views)
        for src in sources:
            scene = load_scene(Path(src) if meshes else src, seed=seed, up=up)
            r = Renderer(scene, intr)
            vps = hemisphere_viewpoints(scene, views, seed=seed)
            r.render(viewpoint_pose(scene.target_center, vps[0]))  # warm-up: first-call allocations
            counts, frames, st = [], [], []
            for vp in vps:
                pose = viewpoint_pose(scene.target_center, vp)
                t0, c0 = time.perf_counter(), time.process_time()
                out = r.render(pose)
                st.append(time.perf_counter() - t0)
                cpu += time.process_time() - c0
                frames.append(out)
                prog.advance(task)
            for out in frames:
                counts.append(len(sift.detect(cv2.cvtColor(out.rgb, cv2.COLOR_RGB2GRAY), None)))
            times += st
            per_scene[scene.name] = float(np.median(counts))
            fps_scene[scene.name] = round(len(st) / sum(st), 1)
            best = frames[int(np.argmin([abs(v.elevation - math.radians(25)) for v in vps]))]
            gallery.append(draw_boxes(best.rgb, best.boxes))
            labels.append(f"{scene.name}: {per_scene[scene.name]:.0f} SIFT")
    out_dir.mkdir(parents=True, exist_ok=True)
    contact_sheet(gallery, out_dir / "scenes.png", cols=3, scale=1.0, labels=labels)
    total = float(sum(times))
    return {
        "fps": round(len(times) / total, 1), "width": intr.width, "height": intr.height,
        "sift_median": float(min(per_scene.values())), "sift_median_per_scene": per_scene,
        "ms_per_frame": round(1000 * total / len(times), 2),
        "p95_ms": round(1000 * float(np.percentile(times, 95)), 2), "fps_per_scene": fps_scene,
        "cpu_ms_per_frame": round(1000 * cpu / len(times), 2), "fps_cpu": round(len(times) / max(cpu, 1e-9), 1),
        "load_avg_1m": round(os.getloadavg()[0], 2), "frames": len(times), "scenes": list(per_scene), "cpu_count": os.cpu_count(),
        "gallery": str(out_dir / "scenes.png"),
    }
