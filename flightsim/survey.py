"""Survey patterns and survey datasets: place (teleport) or fly the camera over a full-coverage hemisphere or
an orbit and write a conventions.frames dataset + reference mesh + contact sheet + trajectory plot."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from conventions.bench import scene_tag
from conventions.camera import (
    Intrinsics,
    Viewpoint,
    gimbal_camera_pose,
    position_to_viewpoint,
    viewpoint_pose,
    viewpoint_position,
    yaw_towards,
)
from conventions.frames import DatasetWriter
from conventions.hemisphere import hemisphere_pattern
from flightsim.scenes import Scene, load_scene
from flightsim.sensors import PoseNoise, SparseDepthSensor

CONTACT_SHEET_MAX = 48
SURVEY_SOURCES = ("flightsim/survey.py", "conventions/hemisphere.py")  # beside flightsim.datasets.code_version


def hemisphere_viewpoints(scene: Scene, n_views: int = 288, radius: float | None = None, min_el_deg: float = 5.0,
                          max_el_deg: float = 80.0, seed: int = 0,
                          intrinsics: Intrinsics | None = None) -> list[Viewpoint]:
    """Full-coverage hemisphere (conventions.hemisphere): rings at one radius between the elevation limits,
    views per ring from the footprint of the FOV (∝ cos el), exactly ``n_views`` in all; each ring starts at a
    seeded azimuth so neighbouring rings interleave. At the defaults it is the metrics' reference scan."""
    r = float(radius) if radius is not None else scene.default_radius(intrinsics)
    return hemisphere_pattern(r, n_views, min_el_deg, max_el_deg, seed)


def orbit_viewpoints(scene: Scene, n_views: int, radius: float | None = None,
                     elevation: float = math.radians(20.0), intrinsics: Intrinsics | None = None) -> list[Viewpoint]:
    """One ring: ``n_views`` equally spaced azimuths at one elevation (radians)."""
    if n_views < 1:
        raise ValueError(f"n_views must be at least 1, got {n_views}")
    r = float(radius) if radius is not None else scene.default_radius(intrinsics)
    return [Viewpoint(r, float(2 * math.pi * i / n_views), float(elevation)) for i in range(n_views)]


def _flight(scene: Scene, viewpoints: list[Viewpoint], dt: float, acceptance_m: float, settle_s: float):
    """Flies the JSBSim F450 from the ground below the first view through every view; yields
    (camera pose, viewpoint, sim time) on arrival at each, plus the flown path at the end."""
    from flightsim.vehicle import F450

    c = scene.target_center
    first = viewpoint_position(c, viewpoints[0])
    v = F450(dt=dt, start_position=(float(first[0]), float(first[1]), 0.0), start_yaw=yaw_towards(first, c))
    v.arm()
    path = [v.state.position.copy()]
    for vp in viewpoints:
        goal = viewpoint_position(c, vp)
        for wp in _arc(c, v.state.position, goal):  # along the sphere, never through the target
            last = wp is goal
            v.set_target(wp, yaw_towards(wp, c))
            t_end = v.state.time_s + 60.0
            while True:
                st = v.step(0.2)
                path.append(st.position.copy())
                if np.linalg.norm(st.position - wp) <= (acceptance_m if last else 2.0) or st.time_s >= t_end:
                    break
        st = v.step(settle_s) if settle_s > 0 else v.state
        p = st.position.copy()
        actual = position_to_viewpoint(c, p)
        # the gimbal points at the target from where the vehicle really is; the heading is the vehicle's
        pose = gimbal_camera_pose(p, yaw_towards(p, c), -actual.elevation)
        yield pose, actual, st.time_s
    yield np.asarray(path)


def _arc(c: np.ndarray, p: np.ndarray, goal: np.ndarray, max_step: float = math.radians(15.0)) -> list:
    """Intermediate waypoints from p to goal on the sphere about c (radius interpolated), then goal itself."""
    a, b = p - c, goal - c
    ra, rb = np.linalg.norm(a), np.linalg.norm(b)
    if ra < 1e-6 or p[2] < 1.0:  # on the ground: climb straight to the first view
        return [goal]
    ua, ub = a / ra, b / rb
    ang = math.acos(float(np.clip(ua @ ub, -1, 1)))
    n = int(ang // max_step)
    out = []
    for k in range(1, n + 1):
        t = k / (n + 1)
        s0, s1 = math.sin((1 - t) * ang), math.sin(t * ang)
        u = (s0 * ua + s1 * ub) / math.sin(ang)
        out.append(c + u * (ra + t * (rb - ra)))
    return [*out, goal]


def run_survey(scene: Scene, viewpoints: list[Viewpoint], out_dir: Path, sensor: SparseDepthSensor | None = None,
               pose_noise: PoseNoise | None = None, teleport: bool = True, progress: bool = True,
               intrinsics: Intrinsics | None = None, overwrite: bool = False,
               on_frame: Callable[[int], None] | None = None) -> Path:
    """Renders every viewpoint into a dataset at ``out_dir``. It is written into a temporary sibling directory
    and moved into place at the end, so a failure leaves nothing half-written."""
    from flightsim.plots import contact_sheet, draw_boxes, trajectory_plot
    from flightsim.render import Renderer

    if not viewpoints:
        raise ValueError("a survey needs at least one viewpoint")
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir} exists and is not empty (pass overwrite=True to replace it)")
    sensor = sensor if sensor is not None else SparseDepthSensor(seed=scene.seed)
    renderer = Renderer(scene, intrinsics)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    bar = _progress(progress, len(viewpoints), f"survey {scene.name}")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".partial", dir=out_dir.parent))
    try:
        meta = scene.meta()
        meta["survey"] = {"views": len(viewpoints), "mode": "teleport" if teleport else "fly",
                          "pose_noise": None if pose_noise is None else
                          {"pos_sigma_m": pose_noise.pos_sigma_m, "rot_sigma_deg": math.degrees(pose_noise.rot_sigma)},
                          "sparse": {"fraction": sensor.fraction, "noise_rel": sensor.noise_rel,
                                     "noise_abs": sensor.noise_abs, "dropout": sensor.dropout,
                                     "max_range": sensor.max_range}}
        writer = DatasetWriter(tmp, renderer.intrinsics, scene=meta, target=scene.target_meta())
        if teleport:
            shots = ((viewpoint_pose(scene.target_center, vp), vp, float(i)) for i, vp in enumerate(viewpoints))
            flown = None
        else:
            gen = _flight(scene, viewpoints, dt=0.01, acceptance_m=1.0, settle_s=0.5)
            shots = (next(gen) for _ in viewpoints)
        sheet_every = max(1, math.ceil(len(viewpoints) / CONTACT_SHEET_MAX))
        thumbs, labels, positions = [], [], []
        for i, (pose, vp, t) in enumerate(shots):
            f = renderer.frame(pose, sensor=sensor, pose_noise=pose_noise, timestamp=t, viewpoint=vp)
            writer.add(f)
            positions.append(pose[:3, 3].copy())
            if i % sheet_every == 0:
                thumbs.append(draw_boxes(f.rgb, f.boxes))
                labels.append(f"{i}")
            bar(i)
            if on_frame is not None:
                on_frame(i)
        if not teleport:
            flown = next(gen)
        import open3d as o3d

        if not o3d.io.write_triangle_mesh(str(tmp / "reference.ply"), scene.reference_mesh()):
            raise OSError(f"could not write {tmp / 'reference.ply'}")
        contact_sheet(thumbs, tmp / "contact_sheet.png", labels=labels)
        trajectory_plot(np.asarray(positions), scene.target_center, scene.target_bbox, tmp / "trajectory.png",
                        flown=flown, title=f"{scene.name} (seed {scene.seed}): {len(viewpoints)} views")
        bar(None)
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            out_dir.rename(old)
            tmp.rename(out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(out_dir)
    except BaseException:
        bar(None)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def _progress(enabled: bool, total: int, label: str) -> Callable[[int | None], None]:
    """A rich progress bar (or nothing); call with the index after each step and None at the end."""
    if not enabled:
        return lambda i: None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    prog = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    transient=False)
    task = prog.add_task(label, total=total)
    prog.start()

    def step(i: int | None) -> None:
        if i is None:
            prog.stop()
        else:
            prog.update(task, completed=i + 1)

    return step


def cached_hemisphere_survey(scene: str, views: int, cache_dir: Path, seed: int = 0) -> Path:
    """A hemisphere survey of ``scene`` with ``views`` views (flightsim.survey, teleporting camera), cached in
    ``cache_dir``; the reference surface of the target is written beside it as reference.ply. The cache is keyed
    like flightsim.datasets' splits: by the survey's settings, the scene (a mesh file by its content) and the
    simulator's code version; a cache made by anything else is logged as stale and rendered again."""
    import hashlib

    import open3d as o3d

    from flightsim.datasets import cached, code_version, source_hash

    out = Path(cache_dir) / f"{scene_tag(scene)}_s{seed}_hemisphere{views}"
    src = Path(scene)
    params = {"code": code_version(), "survey_code": source_hash(SURVEY_SOURCES), "pattern": "hemisphere", "scene": str(scene), "seed": int(seed),
              "views": int(views), "intrinsics": Intrinsics.from_hfov().to_dict(),
              "mesh_sha1": hashlib.sha1(src.read_bytes()).hexdigest() if src.is_file() else None}
    marker = out / "generator.json"
    if (out / "meta.json").is_file() and (out / "reference.ply").is_file() and cached(marker, params, str(out)):
        return out
    sc = load_scene(scene, seed=seed)
    run_survey(sc, hemisphere_viewpoints(sc, views), out, overwrite=True, progress=False)
    if not (out / "reference.ply").is_file():
        o3d.io.write_triangle_mesh(str(out / "reference.ply"), sc.reference_mesh())
    marker.write_text(json.dumps({**params, "complete": True}))
    return out
