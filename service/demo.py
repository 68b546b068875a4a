"""`uavscan demo`: the whole live mission in simulation, through the REST API like any client.

It starts `uavscan serve` (a separate process), starts the simulated vehicle (JSBSim F450 behind the MAVSDK
autopilot, flightsim.autopilot) on UDP loopback with an HTTP frame sink, takes a frame from the vehicle's
take-off point towards the structure, creates the mission from that detection, starts it (the service then
connects with MAVSDK, arms, takes off and flies view by view, each camera trigger posting a frame), follows
progress over the API, reconstructs, and writes report.html. `--teleport` skips the vehicle: the demo then
acts as the ground station, rendering each next view itself. This module may import flightsim: it is the
simulated world's client, not part of the service.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np

from conventions.camera import Viewpoint, look_at_pose, viewpoint_pose
from service.serve_process import ServeProcess, free_port


@dataclass
class DemoOptions:
    scene: str = "tavern"
    planner: str | None = None
    views: int = 15
    quick: bool = False
    out: Path = Path("out/demo")
    teleport: bool = False
    speedup: float = 8.0
    seed: int = 0
    full_views: int = 48


def _scene_world(opts: DemoOptions):
    from conventions.geo import DEFAULT_HOME
    from flightsim.render import Renderer
    from flightsim.scenes import load_scene
    from flightsim.sensors import SparseDepthSensor

    scene = load_scene(opts.scene, seed=opts.seed)
    renderer = Renderer(scene)
    sensor = SparseDepthSensor(seed=opts.seed)
    origin = {"lat_deg": DEFAULT_HOME[0], "lon_deg": DEFAULT_HOME[1], "alt_m": DEFAULT_HOME[2]}
    return scene, renderer, sensor, origin


def run_demo(opts: DemoOptions, progress=None, echo=print) -> dict:
    import logging

    from conventions.geo import geodetic_to_enu

    logging.getLogger("httpx").setLevel(logging.WARNING)
    t_start = time.perf_counter()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    scene, renderer, sensor, origin = _scene_world(opts)
    ref_path = out / "reference.ply"
    import open3d as o3d

    o3d.io.write_triangle_mesh(str(ref_path), scene.reference_mesh())
    center = scene.target_center
    from conventions.envelope import DEFAULT as ENVELOPE  # the envelope the service plans in

    r_start = ENVELOPE.radii(scene.target_bbox, None, center)[1] * 1.1
    home_enu = np.array([center[0] - r_start, center[1], 0.0])  # the pad: west of the target, outside its shell
    svc = ServeProcess(out / "service", out / "service.log")
    try:
        health = svc.start(timeout_s=120.0)
        echo(f"service up at {svc.base} (perception: {health['perception']})")
        c = httpx.Client(base_url=svc.base, timeout=120)
        ref_name = f"demo-{opts.scene}.ply"  # a name: the service reads no client paths, so upload it first
        r = c.put(f"/v1/reference-meshes/{ref_name}", content=ref_path.read_bytes(),
                  headers={"content-type": "application/octet-stream"})
        if r.status_code not in (200, 201):
            raise RuntimeError(f"reference mesh upload refused: {r.status_code} {r.text[:300]}")
        mission_opts = {"name": f"demo-{opts.scene}", "budget": {"max_views": opts.views, "max_path_m": 3000.0},
                        "reference_mesh": ref_name, "seed": opts.seed,
                        "safety": {"standoff_m": 3.0, "min_alt_m": 3.0, "max_alt_m": 120.0,
                                   "geofence_radius_m": 4 * r_start + 50}}
        if opts.planner:
            mission_opts["planner"] = opts.planner
        if opts.teleport:
            # the detection: a frame from take-off height over the pad, looking at the structure
            cam = home_enu + np.array([0.0, 0.0, 10.0])
            det = renderer.frame(look_at_pose(cam, center), sensor)
            det_meta = {"origin": origin}
            mission = _create_from_detection(c, det, det_meta, mission_opts, health, scene, echo)
            poses = _fly_teleport(c, mission["id"], renderer, sensor, origin, opts, progress)
        else:
            mission, det, det_meta, poses = _fly_vehicle(c, opts, home_enu, center, mission_opts, health, scene,
                                                         progress, echo, svc.base)
        mid = mission["id"]
        t = mission["target"]
        shift = geodetic_to_enu(origin["lat_deg"], origin["lon_deg"], origin["alt_m"], t["origin"])
        mission = c.get(f"/v1/missions/{mid}").json()
        echo(f"mission {mission['state']}: {mission['frames']} frames, {mission['accepted']} accepted, "
             f"path {mission['path_m']:.0f} m ({mission['end_reason']})")
        # 2. reconstruction through the API
        r = c.post(f"/v1/missions/{mid}/reconstruction", json={"reference_offset_enu": shift.tolist()})
        if r.status_code != 202:
            raise RuntimeError(f"reconstruction refused: {r.status_code} {r.text[:300]}")
        job = _wait_job(c, mid)
        for name in ("mesh.ply", "mesh.glb", "preview.png"):
            if job["state"] == "done":
                (out / name).write_bytes(c.get(f"/v1/missions/{mid}/reconstruction/{name}").content)
        (out / "mission.plan").write_text(c.get(f"/v1/missions/{mid}/plan").text)
        from service.exports.fetch import fetch_all

        exports = fetch_all(c, mid, out)  # colmap/, nerfstudio/, las/, mission.geojson, mission.kml
        frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
        full = _full_scan(scene, renderer, sensor, opts, shift)
        from service.demo_compare import coverage_curves, fly_orbit_beside
        from service.demo_report import write_report

        curves_of = {mission["planner"]: poses}
        orbit = None
        if mission["planner"] != "orbit":
            orbit = fly_orbit_beside(c, det, det_meta, mission_opts, health, scene, renderer, sensor, origin,
                                     opts, echo)
            curves_of["orbit"] = orbit.pop("_poses")
        curves = coverage_curves(scene, curves_of, full.pop("_poses"))

        summary = {
            "mission_id": mid, "scene": opts.scene, "planner": mission["planner"], "state": mission["state"],
            "frames": mission["frames"], "accepted": mission["accepted"], "path_m": round(mission["path_m"], 1),
            "end_reason": mission["end_reason"], "perception": health["perception"],
            "vehicle": "teleport (ground-station mode)" if opts.teleport else "JSBSim F450 over MAVSDK",
            "target": mission["target"], "reconstruction": job, "full_scan": full,
            "orbit": orbit, "coverage_curve": curves, "exports": exports,
            "wall_s": round(time.perf_counter() - t_start, 1),
        }
        write_report(out, summary, c, mid, frames, scene, shift)
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
        return summary
    finally:
        svc.stop()


def _create_from_detection(c: httpx.Client, det, meta: dict, mission_opts: dict, health: dict, scene,
                           echo) -> dict:
    from conventions.wire import encode_frame

    files, data = encode_frame(det, meta)
    data["mission"] = json.dumps(mission_opts)
    if health["perception"] != "network" and det.boxes:
        # no detector weights in this build: name the target with the simulator's ground-truth box
        tid = {o.instance_id for o in scene.annotated}
        b = next((b for b in det.boxes if b.instance_id in tid), det.boxes[0])
        data["box"] = json.dumps([b.x0, b.y0, b.x1, b.y1])
        data["label"] = "building"
    r = c.post("/v1/missions/from-detection", files=files, data=data)
    if r.status_code != 201:
        raise RuntimeError(f"mission creation failed: {r.status_code} {r.text[:500]}")
    mission = r.json()
    t = mission["target"]
    echo(f"mission {mission['id']}: planner {mission['planner']}, target from {t['source']} "
         f"(box {t['detection']['box'] if t['detection'] else '-'}, "
         f"{t['detection']['points'] if t['detection'] else 0} points): centre "
         f"{t['center']['lat_deg']:.6f}, {t['center']['lon_deg']:.6f}, radius {t['radius_m']:.1f} m, "
         f"height {t['height_m']:.1f} m")
    return mission


class _RouterSink:
    """The vehicle's camera: frames go to the demo until a mission exists, then to its frames endpoint."""

    def __init__(self) -> None:
        import threading

        self.url: str | None = None
        self._http = None
        self.captured: list = []
        self.delivered: list = []  # true poses (scene frame) of the frames sent to the mission
        self.event = threading.Event()

    def __call__(self, frame, meta: dict) -> None:
        if self.url is None:
            self.captured.append((frame, meta))
            self.event.set()
            return
        if self._http is None:
            from flightsim.frame_sink import HttpSink

            self._http = HttpSink(self.url)
        self.delivered.append(frame.pose)
        self._http.deliver(frame, meta)


def _fly_teleport(c: httpx.Client, mid: str, renderer, sensor, origin, opts: DemoOptions, progress) -> list:
    """Ground-station mode: renders each proposed view and posts it; returns the frames' poses (scene frame)."""
    from conventions.geo import enu_to_geodetic, geodetic_to_enu
    from conventions.wire import encode_frame

    m = c.post(f"/v1/missions/{mid}/start").json()
    if m["state"] not in ("running", "completed"):
        raise RuntimeError(f"mission did not start: {m['state']} {m['end_reason']}")
    t_origin = m["target"]["origin"]
    center_scene = np.asarray(m["target"]["center_enu"]) + geodetic_to_enu(
        *enu_to_geodetic(np.zeros(3), t_origin), origin)
    i, poses = 0, []
    while True:
        nv = c.get(f"/v1/missions/{mid}/next-view").json()
        v = nv["view"]
        if v is None:
            break
        # the view in the scene's frame: through its geodetic position, as a GPS-guided drone would fly it
        p = geodetic_to_enu(v["lat_deg"], v["lon_deg"], v["alt_m"], origin)
        frame = renderer.frame(look_at_pose(p, center_scene), sensor, timestamp=float(i))
        files, data = encode_frame(frame, {"origin": origin, "mission_seq": i})
        r = c.post(f"/v1/missions/{mid}/frames", files=files, data=data)
        if r.status_code != 200:
            raise RuntimeError(f"frame {i} refused: {r.status_code} {r.text[:300]}")
        poses.append(frame.pose)
        i += 1
        if progress:
            progress(r.json()["seq"] + 1, opts.views)
        if r.json()["done"]:
            break
    return poses


def _fly_vehicle(c: httpx.Client, opts: DemoOptions, home_enu: np.ndarray, center: np.ndarray, mission_opts: dict,
                 health: dict, scene, progress, echo, base: str) -> tuple[dict, object, dict, list]:
    """Vehicle up; a scout ground station (the demo) takes off and steps towards the structure until it is in
    view, the frame becomes the detection, the service takes over the vehicle for the mission."""
    from conventions.geo import DEFAULT_HOME, GeoPoint, enu_to_geodetic, yaw_to_heading_deg
    from flightsim.autopilot import Autopilot, scene_render_fn

    render_fn = scene_render_fn(opts.scene, seed=opts.seed)
    origin = {"lat_deg": DEFAULT_HOME[0], "lon_deg": DEFAULT_HOME[1], "alt_m": DEFAULT_HOME[2]}
    # the pad's geodetic position such that the vehicle's scene origin is the demo's origin (DEFAULT_HOME)
    pad = GeoPoint(*enu_to_geodetic(home_enu, origin))
    svc_udp, scout_udp = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    sink = _RouterSink()
    tid = {o.instance_id for o in scene.annotated}

    async def scout() -> tuple:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mission import MissionAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.mission import MissionItem, MissionPlan

        gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await gcs.add_any_connection(f"udpin://127.0.0.1:{scout_udp}")
            drone = await gcs.first_autopilot(timeout_s=30)
            if drone is None:
                raise RuntimeError("the scout ground station heard no autopilot")
            action, mission, tel = ActionAsync(drone), MissionAsync(drone), TelemetryAsync(drone)
            await action.arm()
            await action.set_takeoff_altitude(10.0)
            await action.takeoff()
            while not await tel.in_air():
                await asyncio.sleep(0.1)
            nan = math.nan
            for step in range(6):  # fly towards the structure until the camera sees it
                p = home_enu + (center - home_enu) * np.array([0.15 * step, 0.15 * step, 0.0])
                p[2] = 10.0
                lat, lon, _ = enu_to_geodetic(p, origin)
                d = center - p
                pitch = math.degrees(math.atan2(d[2], float(np.linalg.norm(d[:2]))))  # negative: down
                heading = yaw_to_heading_deg(math.atan2(d[1], d[0]))
                item = MissionItem(lat, lon, 10.0, 4.0, False, pitch, nan,
                                   MissionItem.CameraAction.TAKE_PHOTO, 1.0, nan, 0.7, heading, nan,
                                   MissionItem.VehicleAction.NONE)
                n0 = len(sink.captured)
                sink.event.clear()
                await mission.upload_mission(MissionPlan([item]))
                await mission.start_mission()
                for _ in range(600):
                    if len(sink.captured) > n0:
                        break
                    await asyncio.sleep(0.1)
                frame, meta = sink.captured[-1]
                seen = [b for b in frame.boxes if b.instance_id in tid and (b.x1 - b.x0) * (b.y1 - b.y0) > 400]
                echo(f"scout step {step}: {'target in view' if seen else 'target not in view yet'}")
                if seen:
                    return frame, meta
            raise RuntimeError("the scout never saw the target")
        finally:
            gcs.destroy()

    async def main() -> tuple[dict, object, dict, list]:
        ap = Autopilot(f"udpout://127.0.0.1:{svc_udp}", extra_connections=(f"udpout://127.0.0.1:{scout_udp}",),
                       render_fn=render_fn, sink=sink, speedup=opts.speedup, home=pad, home_enu=tuple(home_enu),
                       seed=opts.seed)
        await ap.start()
        try:
            det, meta = await scout()
            mopts = {**mission_opts, "vehicle_url": f"udpin://127.0.0.1:{svc_udp}"}
            mission = await asyncio.to_thread(_create_from_detection, c, det, {"origin": meta["origin"]}, mopts,
                                              health, scene, echo)
            mid = mission["id"]
            sink.url = f"{base}/v1/missions/{mid}/frames"
            r = await asyncio.to_thread(c.post, f"/v1/missions/{mid}/start")
            if r.status_code != 200:
                raise RuntimeError(f"start refused: {r.status_code} {r.text[:300]}")
            t0 = time.monotonic()
            limit = 240 if opts.quick else 900
            while time.monotonic() - t0 < limit:
                m = (await asyncio.to_thread(c.get, f"/v1/missions/{mid}")).json()
                if progress:
                    progress(m["frames"], opts.views, m["link"].get("detail", ""))
                if m["state"] in ("completed", "aborted", "failed"):
                    if m["state"] == "failed":
                        raise RuntimeError(f"mission failed: {m['end_reason']}")
                    return m, det, {"origin": meta["origin"]}, list(sink.delivered)
                await asyncio.sleep(0.5)
            await asyncio.to_thread(c.post, f"/v1/missions/{mid}/abort")
            raise TimeoutError(f"the flight did not finish within {limit} s")
        finally:
            await ap.stop()

    return asyncio.run(main())


def _wait_job(c: httpx.Client, mid: str, timeout: float = 300) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        j = c.get(f"/v1/missions/{mid}/reconstruction").json()
        if j["state"] in ("done", "failed"):
            return j
        time.sleep(0.3)
    raise TimeoutError("reconstruction did not finish")


def _full_scan(scene, renderer, sensor, opts: DemoOptions, shift: np.ndarray) -> dict:
    """The comparison everyone wants: a dense hemisphere survey with ground-truth depth, fused the same way."""
    from perception.metrics import target_metrics
    from perception.tsdf import TSDFFusion

    n = 24 if opts.quick else opts.full_views
    r = scene.default_radius()
    fusion = TSDFFusion(scene.target_bbox)
    rings = (math.radians(15), math.radians(40))
    poses = []
    for k in range(n):
        el = rings[k % 2]
        vp = Viewpoint(r, 2 * math.pi * k / n, el)
        f = renderer.frame(viewpoint_pose(scene.target_center, vp), sensor)
        fusion.integrate(f.depth, f.pose, f.intrinsics, f.rgb)
        poses.append(f.pose)
    mesh = fusion.mesh()
    # the reconstruction endpoint's definition (perception.metrics.target_metrics, the reference's own box):
    # the mission's figures and this one compare
    m = target_metrics(mesh, scene.reference_mesh(), fusion.voxel_size)
    return {"views": n, **{k: v for k, v in m.items() if isinstance(v, int | float | str) or v is None},
            "_poses": poses}
