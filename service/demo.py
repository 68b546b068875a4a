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

from conventions.camera import Viewpoint, gimbal_camera_pose, look_at_pose, viewpoint_pose
from service.records import JOB_FINISHED_STATES, JobState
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
    envelope: str = "inspection"  # the missions' envelope (service.models.MissionOptions.envelope)
    gsd_m: float = 0.05
    baseline: str = "structure_scan"  # flown beside the mission in ground-station mode (service.demo_compare)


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


VEHICLE_LOGGERS = ("flightsim", "mavsdk")  # the simulated vehicle and MAVSDK's core: out/vehicle.log


def run_demo(opts: DemoOptions, echo=print) -> dict:
    """Flies the demo and returns its summary. ``echo`` gets the lines a person follows: the service and the
    mission coming up, one line per view (:class:`ViewLog`), the reconstruction; the service's log goes to
    ``out/service.log``, the vehicle's and MAVSDK's to ``out/vehicle.log``."""
    import logging

    from service.logging_setup import route_mavsdk, route_to_file, unroute

    logging.getLogger("httpx").setLevel(logging.WARNING)
    t_start = time.perf_counter()
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    route_mavsdk()  # MAVSDK's core prints to stdout by itself; routed, it is the `mavsdk` logger
    handler = route_to_file(VEHICLE_LOGGERS, out / "vehicle.log")
    try:
        return _run(opts, out, echo, t_start)
    finally:
        unroute(VEHICLE_LOGGERS, handler)


def _run(opts: DemoOptions, out: Path, echo, t_start: float) -> dict:
    from conventions.geo import geodetic_to_enu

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
        echo(f"service up at {svc.base} (perception: {health['perception']}); logs: {out / 'service.log'}, "
             f"{out / 'vehicle.log'}")
        c = httpx.Client(base_url=svc.base, timeout=120)
        ref_name = f"demo-{opts.scene}.ply"  # a name: the service reads no client paths, so upload it first
        r = c.put(f"/v1/reference-meshes/{ref_name}", content=ref_path.read_bytes(),
                  headers={"content-type": "application/octet-stream"})
        if r.status_code not in (200, 201):
            raise RuntimeError(f"reference mesh upload refused: {r.status_code} {r.text[:300]}")
        mission_opts = {"name": f"demo-{opts.scene}", "budget": {"max_views": opts.views, "max_path_m": 3000.0},
                        "reference_mesh": ref_name, "seed": opts.seed, "envelope": opts.envelope,
                        "gsd_m": opts.gsd_m,
                        "safety": {"standoff_m": 3.0, "min_alt_m": 3.0, "max_alt_m": 120.0,
                                   "geofence_radius_m": 4 * r_start + 50}}
        if opts.planner:
            mission_opts["planner"] = opts.planner
        views = ViewLog(scene, _full_scan_poses(scene, opts), opts.views, echo, envelope=opts.envelope,
                        gsd_m=opts.gsd_m)
        if opts.teleport:
            # the detection: a frame from take-off height over the pad, looking at the structure
            cam = home_enu + np.array([0.0, 0.0, 10.0])
            det = renderer.frame(look_at_pose(cam, center), sensor)
            det_meta = {"origin": origin}
            mission = _create_from_detection(c, det, det_meta, mission_opts, health, scene, echo)
            poses = _fly_teleport(c, mission["id"], renderer, sensor, origin, opts, views)
        else:
            mission, det, det_meta, poses = _fly_vehicle(c, opts, home_enu, center, mission_opts, health, scene,
                                                         views, echo, svc.base)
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
        rm = job.get("metrics") or {}
        done = (f": {rm.get('vertices', 0)} vertices, coverage {_fmt(rm.get('coverage'))}, Chamfer "
                f"{_fmt(rm.get('chamfer_m'))} m")
        echo(f"reconstruction {job['state']}"
             + (done if job["state"] == JobState.COMPLETED else f" ({job.get('error')})"))
        for name in ("mesh.ply", "mesh.glb", "preview.png"):
            if job["state"] == JobState.COMPLETED:
                (out / name).write_bytes(c.get(f"/v1/missions/{mid}/reconstruction/{name}").content)
        (out / "mission.plan").write_text(c.get(f"/v1/missions/{mid}/plan").text)
        from service.exports.fetch import fetch_all

        exports = fetch_all(c, mid, out)  # colmap/, nerfstudio/, las/, mission.geojson, mission.kml
        frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
        full = _full_scan(scene, renderer, sensor, opts, shift)
        from service.demo_compare import coverage_curves, describe
        from service.demo_report import write_report

        curves_of = {mission["planner"]: poses}
        baseline = None
        if opts.baseline and mission["planner"] != opts.baseline:
            baseline = _fly_baseline_beside(c, det, det_meta, mission_opts, health, scene, renderer, sensor,
                                            origin, opts, echo)
            curves_of[baseline["planner"]] = baseline.pop("_poses")
        full_poses = full.pop("_poses")
        envelope, gsd_m = mission.get("envelope", opts.envelope), float(mission.get("gsd_m", opts.gsd_m))
        curves = coverage_curves(scene, {**curves_of, "_full": full_poses}, full_poses, envelope=envelope,
                                 gsd_m=gsd_m)
        full["view_coverage"] = (curves.pop("_full") or [None])[-1]  # the full scan under the same rule

        summary = {
            "mission_id": mid, "scene": opts.scene, "planner": mission["planner"], "state": mission["state"],
            "frames": mission["frames"], "accepted": mission["accepted"], "path_m": round(mission["path_m"], 1),
            "end_reason": mission["end_reason"], "perception": health["perception"],
            "vehicle": "teleport (ground-station mode)" if opts.teleport else "JSBSim F450 over MAVSDK",
            "target": mission["target"], "reconstruction": job, "full_scan": full,
            "envelope": envelope, "gsd_m": gsd_m, "coverage_rule": describe(envelope, gsd_m),
            "baseline": baseline, "coverage_curve": curves,
            "coverage_estimate": views.estimates if any(e is not None for e in views.estimates) else None,
            "exports": exports,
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


def _fly_teleport(c: httpx.Client, mid: str, renderer, sensor, origin, opts: DemoOptions,
                  views: ViewLog | None) -> list:
    """Ground-station mode: renders each proposed view and posts it (a line per view to ``views``); returns
    the frames' poses (scene frame)."""
    from conventions.geo import geodetic_to_enu, heading_deg_to_yaw
    from conventions.wire import encode_frame

    m = c.post(f"/v1/missions/{mid}/start").json()
    if m["state"] not in ("running", "completed"):
        raise RuntimeError(f"mission did not start: {m['state']} {m['end_reason']}")
    i, poses = 0, []
    while True:
        nv = c.get(f"/v1/missions/{mid}/next-view").json()
        v = nv["view"]
        if v is None:
            break
        # the view in the scene's frame: through its geodetic position, as a GPS-guided drone would fly it, the
        # camera where the view points it (heading and gimbal pitch: the centre, or level at the wall)
        p = geodetic_to_enu(v["lat_deg"], v["lon_deg"], v["alt_m"], origin)
        pose = gimbal_camera_pose(p, heading_deg_to_yaw(v["yaw_deg"]), math.radians(v["gimbal_pitch_deg"]))
        frame = renderer.frame(pose, sensor, timestamp=float(i))
        files, data = encode_frame(frame, {"origin": origin, "mission_seq": i})
        r = c.post(f"/v1/missions/{mid}/frames", files=files, data=data)
        if r.status_code != 200:
            raise RuntimeError(f"frame {i} refused: {r.status_code} {r.text[:300]}")
        poses.append(frame.pose)
        i += 1
        res = r.json()
        if views is not None:
            # the planner's own estimate after this frame: on the view it proposes next, or the mission's last
            nxt = res.get("next_view")
            est = nxt.get("coverage_estimate") if nxt else c.get(f"/v1/missions/{mid}").json().get(
                "coverage_estimate")
            views.add(frame.pose, est)
        if res["done"]:
            break
    return poses


def _fly_baseline_beside(c: httpx.Client, det, meta: dict, mission_opts: dict, health: dict, scene, renderer,
                         sensor, origin: dict, opts: DemoOptions, echo) -> dict:
    """The comparison (service.demo_compare): the baseline (``opts.baseline``, structure_scan: the pattern
    people fly today) from the same detection frame (so its target is estimated the same way), in the same
    envelope and budget, planned by the service like any mission and flown in ground-station mode. Creates,
    flies and reconstructs it; returns its figures and the poses of its frames (scene frame)."""
    from conventions.geo import geodetic_to_enu

    name = opts.baseline
    mopts = {k: v for k, v in mission_opts.items() if k != "vehicle_url"}
    mopts.update(planner=name, name=f"{mission_opts.get('name', 'demo')}-{name}")
    m = _create_from_detection(c, det, meta, mopts, health, scene, echo)
    mid = m["id"]
    poses = _fly_teleport(c, mid, renderer, sensor, origin, opts, None)
    m = c.get(f"/v1/missions/{mid}").json()
    shift = geodetic_to_enu(origin["lat_deg"], origin["lon_deg"], origin["alt_m"], m["target"]["origin"])
    r = c.post(f"/v1/missions/{mid}/reconstruction", json={"reference_offset_enu": shift.tolist()})
    job = _wait_job(c, mid) if r.status_code == 202 else {"state": "failed", "error": r.text[:300]}
    frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
    echo(f"{name} beside it (mission {mid}, ground-station mode): {m['frames']} frames, "
         f"path {m['path_m']:.0f} m, reconstruction {job['state']}")
    return {"mission_id": mid, "planner": m["planner"], "state": m["state"], "frames": m["frames"],
            "path_m": round(m["path_m"], 1), "end_reason": m["end_reason"], "flown": "ground-station (teleport)",
            "reconstruction": job, "positions_enu": [list(np.asarray(f["position_enu"]) - shift) for f in frames],
            "_poses": poses}


def _fly_vehicle(c: httpx.Client, opts: DemoOptions, home_enu: np.ndarray, center: np.ndarray, mission_opts: dict,
                 health: dict, scene, views: ViewLog, echo, base: str) -> tuple[dict, object, dict, list]:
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
                if seen:
                    echo(f"scout: the target is in view after {step + 1} step(s) towards it; that frame is "
                         "the detection")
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
                final = m["state"] in ("completed", "aborted", "failed")
                # a line for each frame the camera sent (recorded before it is posted), once the service counted
                # it, with the planner's live estimate as of then
                upto = len(sink.delivered) if final else min(len(sink.delivered), int(m["frames"]))
                for pose in list(sink.delivered[views.count:upto]):
                    await asyncio.to_thread(views.add, pose, m.get("coverage_estimate"))
                if final:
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
        if j["state"] in JOB_FINISHED_STATES:
            return j
        time.sleep(0.3)
    raise TimeoutError("reconstruction did not finish")


def _full_scan(scene, renderer, sensor, opts: DemoOptions, shift: np.ndarray) -> dict:
    """The comparison everyone wants: a dense hemisphere survey with ground-truth depth, fused the same way
    (perception.reconstruction)."""
    from perception.reconstruction import ReconFrame, Reconstructor

    rec = Reconstructor(scene.target_bbox)
    poses = []
    for pose in _full_scan_poses(scene, opts):
        f = renderer.frame(pose, sensor)
        rec.add(ReconFrame(f.depth, f.pose, f.intrinsics, f.rgb))
        poses.append(f.pose)
    # the reconstruction endpoint's definition (the reference's own box): the mission's figures compare
    m = rec.metrics(scene.reference_mesh())
    scalars = {k: v for k, v in m.items() if isinstance(v, int | float | str) or v is None}
    return {"views": len(poses), **scalars, "_poses": poses}


def _full_scan_poses(scene, opts: DemoOptions) -> list[np.ndarray]:
    """The full scan's views: two rings (15° and 40° elevation) at the scene's default radius."""
    n = 24 if opts.quick else opts.full_views
    r = scene.default_radius()
    rings = (math.radians(15), math.radians(40))
    return [viewpoint_pose(scene.target_center, Viewpoint(r, 2 * math.pi * k / n, rings[k % 2]))
            for k in range(n)]


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3f}"


class ViewLog:
    """The demo's line per view: ``view k/N``, where it was taken (azimuth, elevation and range about the
    target's centre, and its ENU position in the scene's frame), the coverage so far — the share of the
    reference-surface samples the full scan has in line of sight that some view of the mission has covered under
    the envelope's rule, the rule of the report's coverage curve (service.demo_compare), so the last line's
    figure is the curve's last point — and, for a planner that keeps a model (nbv), its own live
    ``coverage_estimate`` beside it."""

    def __init__(self, scene, full_poses: list[np.ndarray], total: int, echo, samples: int = 4000,
                 envelope: str = "inspection", gsd_m: float = 0.05):
        from service.demo_compare import scene_coverage

        self.cov = scene_coverage(scene, full_poses, samples, envelope, gsd_m)
        self.seen = np.zeros(len(self.cov.reference), bool)
        self.center = np.asarray(scene.target_center, np.float64)
        self.total, self.echo, self.count = int(total), echo, 0
        self.estimates: list[float | None] = []

    def add(self, pose: np.ndarray, estimate: float | None = None) -> float:
        """Counts one view taken at ``pose`` (world_from_camera, scene frame), prints its line (with the
        planner's ``estimate`` after it, when it has one), returns the coverage so far."""
        self.seen |= self.cov.covered([pose])[0]
        self.count += 1
        self.estimates.append(None if estimate is None else round(float(estimate), 4))
        coverage = float(self.seen.sum()) / max(self.cov.n_reference, 1)
        position = np.asarray(pose, np.float64)[:3, 3]
        self.echo(self.line(self.count, self.total, position, self.center, coverage, estimate))
        return coverage

    @staticmethod
    def line(k: int, total: int, position: np.ndarray, center: np.ndarray, coverage: float,
             estimate: float | None = None) -> str:
        d = position - center
        r = float(np.linalg.norm(d))
        az = math.degrees(math.atan2(d[1], d[0])) % 360.0
        el = math.degrees(math.asin(d[2] / r)) if r > 0 else 0.0
        est = "" if estimate is None else f" (planner's estimate {estimate:.2f})"
        return (f"view {k}/{total}: az {az:5.1f}° el {el:4.1f}° r {r:5.1f} m "
                f"(E {position[0]:+.1f} N {position[1]:+.1f} U {position[2]:.1f}), coverage {coverage:.2f}{est}")
