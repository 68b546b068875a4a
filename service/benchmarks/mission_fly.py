"""One mission of `uavscan bench mission`: create it over the REST API for the scene's target in the bench's
envelope (``inspection``: views at the 3 m standoff, level at the wall, coverage at the GSD), put a vehicle
on the pad, start it, follow it to the end and to the ground (injecting faults when asked), then score it:
its frames three ways (dense depth at the true poses, the service's completed depth, the views teleported,
each fused), its views' coverage under the envelope's rule flown (the true capture poses) and teleported (the
proposed views, looking where the envelope points the camera), the planner's live coverage_estimate against
that ground truth view by view, and the flown track's minimum distance to the structure's surface."""

from __future__ import annotations

import json
import math
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from conventions.camera import Intrinsics, gimbal_camera_pose, viewpoint_pose
from conventions.geo import DEFAULT_HOME, GeoPoint, enu_to_geodetic, geodetic_to_enu, heading_deg_to_yaw
from perception.gate import DEFAULT_GATE
from perception.reconstruction import ReconFrame, gate_frame
from service.benchmarks.mission_world import RecordingSink, UdpRelay, VehicleThread
from service.serve_process import free_port

FINAL = ("completed", "aborted", "failed")


class World:
    """A scene with its reference points (those visible from the full hemisphere survey) and the pad."""

    def __init__(self, scene_name: str, seed: int, full_views: int, envelope: str = "inspection",
                 gsd_m: float = 0.05):
        import open3d as o3d

        from conventions.envelope import DEFAULT as ENVELOPE
        from flightsim.render import Renderer
        from flightsim.scenes import load_scene
        from flightsim.survey import hemisphere_viewpoints
        from perception.metrics import reference_points
        from perception.tsdf import default_voxel

        self.name, self.seed = scene_name, seed
        self.scene = load_scene(scene_name, seed=seed)
        self.intr = Intrinsics.from_hfov()  # the vehicle camera's (scene_render_fn's renderer default)
        self.renderer = Renderer(self.scene, self.intr)
        self.origin = {"lat_deg": DEFAULT_HOME[0], "lon_deg": DEFAULT_HOME[1], "alt_m": DEFAULT_HOME[2]}
        self.bbox = np.asarray(self.scene.target_bbox, dtype=np.float64)
        center = np.asarray(self.scene.target_center, dtype=np.float64)
        self.voxel = default_voxel(self.bbox)
        vps = hemisphere_viewpoints(self.scene, full_views, intrinsics=self.intr)
        poses = [viewpoint_pose(center, v) for v in vps]
        self.ref_pts = reference_points(self.scene.reference_mesh(), self.voxel, 4000 if full_views < 288 else
                                        12000, poses[:: max(1, len(poses) // 96)], seed=0, intrinsics=self.intr,
                                        target_bbox=self.bbox)
        self.r_start = float(ENVELOPE.radii(self.bbox, None, center)[1]) * 1.1
        self.pad_enu = np.array([center[0] - self.r_start, center[1], 0.0])
        # the views' coverage under the envelope's rule, out of what the hemisphere scan has in line of sight
        from service.demo_compare import describe, scene_coverage

        self.envelope, self.gsd_m = envelope, float(gsd_m)
        self.coverage_rule = describe(envelope, gsd_m)
        self.cov = scene_coverage(self.scene, poses, 4000, envelope, gsd_m)
        self._surface = o3d.t.geometry.RaycastingScene()  # the reference surface, for the track's distance
        self._surface.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.scene.reference_mesh()))

    def view_coverage(self, poses: list[np.ndarray]) -> list[float]:
        """Coverage after each of ``poses`` (world_from_camera, scene frame) under the envelope's rule."""
        from planner.benchmarks.coverage import coverage_curve

        if not poses:
            return []
        return [round(float(x), 4) for x in coverage_curve(self.cov.covered(poses), self.cov.n_reference)]

    def min_distance_m(self, track: np.ndarray, step_m: float = 0.2) -> float | None:
        """The smallest distance from a flown track (positions in order, scene ENU) to the reference surface;
        between consecutive samples the track is taken as straight, sampled every ``step_m``."""
        closest = self.closest_approach(track, step_m)
        return None if closest is None else closest[0]

    def closest_approach(self, track: np.ndarray, step_m: float = 0.2) -> tuple[float, list[float]] | None:
        """(distance, where: scene ENU) of the track's closest approach to the reference surface."""
        import open3d as o3d

        track = np.asarray(track, np.float64).reshape(-1, 3)
        if not len(track):
            return None
        pts = [track[:1]]
        for a, b in zip(track[:-1], track[1:], strict=True):
            n = int(np.ceil(np.linalg.norm(b - a) / step_m))
            if n > 1:
                pts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
            else:
                pts.append(b[None])
        pts = np.concatenate(pts)
        d = self._surface.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
        i = int(np.argmin(d))
        return round(float(d[i]), 3), [round(float(x), 2) for x in pts[i]]

    def target(self) -> dict:
        """The explicit target: the scene's target box (the detection path is measured elsewhere)."""
        lo, hi = self.bbox
        c = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        lat, lon, alt = enu_to_geodetic(c, self.origin)
        return {"lat_deg": lat, "lon_deg": lon, "alt_m": alt, "height_m": float(hi[2] - lo[2]),
                "radius_m": float(max(hi[0] - lo[0], hi[1] - lo[1]) / 2)}

    def metrics(self, frames: list) -> dict:
        from planner.benchmarks.missions import fused_metrics

        if not frames:
            return {}
        m = fused_metrics(frames, self.bbox, self.ref_pts, self.intr, self.voxel)
        return {k: m.get(k) for k in ("coverage", "chamfer_m", "hausdorff_m")}


@dataclass
class Fault:
    """The fault run: capture 1 refused by the service, SIGKILL + restart after 3 frames, 10 s link cut after 5."""

    refuse_capture: int = 1
    kill_after: int = 3
    cut_after: int = 5
    cut_s: float = 10.0
    log: list[str] = field(default_factory=list)
    killed: bool = False
    cut: bool = False


def fly_mission(svc, world: World, planner: str, views: int, cfg: dict, out_dir: Path,
                fault: Fault | None) -> dict:
    svc_udp = free_port(socket.SOCK_DGRAM)
    relay = UdpRelay(svc_udp)
    sink = RecordingSink(refuse_capture=fault.refuse_capture if fault else None)
    c = httpx.Client(base_url=svc.base, timeout=60)
    body = {"name": f"bench-{planner}-{world.name}", "planner": planner, "seed": cfg["seed"],
            "envelope": world.envelope, "gsd_m": world.gsd_m,
            "budget": {"max_views": views, "max_path_m": 3000.0}, "target": world.target(),
            "safety": {"standoff_m": 3.0, "min_alt_m": 3.0, "max_alt_m": 120.0,
                       "geofence_radius_m": 4 * world.r_start + 50},
            "vehicle_url": f"udpin://127.0.0.1:{svc_udp}"}
    r = c.post("/v1/missions", json=body)
    if r.status_code != 201:
        raise RuntimeError(f"mission refused: {r.status_code} {r.text[:300]}")
    mid = r.json()["id"]
    sink.url = f"{svc.base}/v1/missions/{mid}/frames"
    pad = GeoPoint(*enu_to_geodetic(world.pad_enu, world.origin))
    veh = VehicleThread(f"udpout://127.0.0.1:{relay.port}", world.name, world.seed, sink, pad, world.pad_enu,
                        cfg["speedup"], cfg["wind_enu"], cfg["turbulence"])
    try:
        t_sim0 = veh.state.time_s
        if c.post(f"/v1/missions/{mid}/start").status_code != 200:
            raise RuntimeError("start refused")
        m = _follow(c, svc, mid, relay, fault)
        n_mission = len(veh.track())  # the track up to the mission's end; the rest is the return home
        landed = _landed(c, mid, veh, world.pad_enu)
        flight_s = veh.state.time_s - t_sim0
        # where the vehicle came down and what it last said: a mission that did not land at home says why
        down_at = veh.state.position.copy()
        vehicle_events = list(veh.ap.events[-12:])
        m = c.get(f"/v1/missions/{mid}").json()
        frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
        plan = json.loads(c.get(f"/v1/missions/{mid}/plan?include=flown").text)
        views_by_seq = {cap["view_seq"]: cap["proposed"] for cap in plan["captures"] if cap["proposed"]}
        completed = _completed_depths(c, mid, frames, out_dir)
        track = veh.track()  # every simulation tick from the pad to the ground, wind on
        np.save(Path(out_dir) / f"track-{planner}.npy", track)  # beside the plan: what was flown
        (Path(out_dir) / f"plan-{planner}.json").write_text(json.dumps(plan))
    finally:
        veh.close()
        relay.close()
    by_ts = {cap.timestamp: cap for cap in sink.captures}
    counted = [f for f in frames if not f["stale"]]
    dense, comp, tele = [], [], []
    shift = geodetic_to_enu(m["target"]["origin"]["lat_deg"], m["target"]["origin"]["lon_deg"],
                            m["target"]["origin"]["alt_m"], world.origin)
    flown_poses, tele_poses, estimates = [], [], []
    for f in counted:
        cap = by_ts.get(f["timestamp"])
        if cap is None:
            continue
        dense.append((cap.depth, cap.pose, cap.rgb, cap.pose))
        flown_poses.append(cap.pose)
        # the planner's own estimate after this frame: on the view it proposed next (None: it keeps no model)
        nxt = (cap.result or {}).get("next_view")
        estimates.append(nxt.get("coverage_estimate") if nxt else m.get("coverage_estimate"))
        if f["seq"] in completed:
            # gated as the service's reconstruction gates it (perception.reconstruction): the product's figure
            depth, sigma, sparse = completed[f["seq"]]
            g = gate_frame(ReconFrame(depth, cap.pose, world.intr, cap.rgb, completed=True, sigma=sigma,
                                      sparse=sparse), world.bbox, DEFAULT_GATE)
            comp.append((g.depth, cap.pose, cap.rgb, cap.pose, g.confidence))
        v = views_by_seq.get(f["view_seq"])
        if v is not None:
            # the camera as the brain commanded it: at the view's position, its heading and gimbal pitch
            pos = np.asarray(v["enu"]) + shift
            pose = gimbal_camera_pose(pos, heading_deg_to_yaw(v["yaw_deg"]), math.radians(v["gimbal_pitch_deg"]))
            rend = world.renderer.render(pose)
            tele.append((rend.depth.astype(np.float32), pose, rend.rgb, pose))
            tele_poses.append(pose)
    acked = {cap.result["seq"] for cap in sink.captures if cap.status == 200 and cap.result}
    stored = {f["seq"] for f in frames}
    flown_curve = world.view_coverage(flown_poses)
    est_err = [abs(e - t) for e, t in zip(estimates, flown_curve, strict=True) if e is not None]
    return {
        "planner": planner, "scene": world.name, "envelope": m.get("envelope"), "state": m["state"],
        "end_reason": m["end_reason"],
        "frames": m["frames"], "stale_frames": sum(f["stale"] for f in frames), "path_m": m["path_m"],
        "flight_s": float(flight_s), "landed": bool(landed), "link": m["link"].get("state"),
        "from_pad_m": round(float(np.hypot(*(down_at[:2] - world.pad_enu[:2]))), 2),
        **({} if landed else {"vehicle_events": vehicle_events}),
        "capture_errors_m": [f["capture_error_m"] for f in frames if f["capture_error_m"] is not None],
        "dense": world.metrics(dense), "completed": world.metrics(comp), "teleport": world.metrics(tele),
        "view_coverage": flown_curve, "teleport_view_coverage": world.view_coverage(tele_poses),
        "coverage_estimates": estimates, "estimate_errors": est_err,
        "track_samples": int(len(track)), **_closest(world, track, n_mission),
        "frames_lost": len(acked - stored), "fault_log": fault.log if fault else [],
    }


def _closest(world: World, track: np.ndarray, n_mission: int) -> dict:
    """The whole track's closest approach to the structure, where it was, and in which phase: ``mission``
    (take-off to the mission's end) or ``return`` (the return to launch and landing); and each phase's own."""
    phases = {"mission": track[:n_mission], "return": track[max(n_mission - 1, 0):]}
    by = {k: world.closest_approach(t) for k, t in phases.items()}
    best = min((v[0], k, v[1]) for k, v in by.items() if v is not None) if any(by.values()) else None
    return {"min_track_distance_m": best[0] if best else None, "closest_track_enu": best[2] if best else None,
            "closest_phase": best[1] if best else None,
            "min_distance_by_phase_m": {k: (v[0] if v else None) for k, v in by.items()}}


def _follow(c: httpx.Client, svc, mid: str, relay: UdpRelay, fault: Fault | None,
            timeout_s: float = 900.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        try:
            m = c.get(f"/v1/missions/{mid}").json()
        except httpx.HTTPError:  # the service is restarting
            time.sleep(0.5)
            continue
        if m["state"] in FINAL:
            return m
        if fault is not None:
            nv = m["next_view"]
            uploaded = nv is not None and m["link"].get("detail", "").startswith(f"flying to view {nv['seq']}")
            if not fault.killed and m["frames"] >= fault.kill_after and uploaded:
                svc.kill()
                fault.log.append(f"SIGKILL after {m['frames']} frames")
                time.sleep(2.0)
                svc.start()
                fault.killed = True
                fault.log.append("service restarted")
            elif fault.killed and not fault.cut and m["frames"] >= fault.cut_after:
                relay.cut(fault.cut_s)
                fault.cut = True
                fault.log.append(f"link cut for {fault.cut_s:g} s after {m['frames']} frames")
        time.sleep(0.3)
    c.post(f"/v1/missions/{mid}/abort")
    raise TimeoutError(f"mission {mid} did not finish within {timeout_s:.0f} s")


def _landed(c: httpx.Client, mid: str, veh: VehicleThread, pad_enu: np.ndarray, timeout_s: float = 240.0) -> bool:
    """The link says landed and the vehicle is down, disarmed, within 3 m of its pad."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        link = c.get(f"/v1/missions/{mid}").json()["link"]
        st = veh.state
        if link.get("state") == "landed" and st.on_ground and not st.armed:
            return bool(np.hypot(*(st.position[:2] - pad_enu[:2])) < 3.0)
        if link.get("state") == "failed":
            return False
        time.sleep(0.3)
    return False


def _completed_depths(c: httpx.Client, mid: str, frames: list[dict], out_dir: Path
                      ) -> dict[int, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]]:
    """Per counted frame: the service's completed depth, its MC-dropout σ and the sensor's sparse returns (the
    last two None when the service stored none), as its reconstruction job reads them."""
    from conventions.frames import png16_to_depth, read_png

    out: dict[int, tuple] = {}
    tmp = Path(out_dir) / "completed.png"

    def get(seq: int, kind: str) -> np.ndarray:
        tmp.write_bytes(c.get(f"/v1/missions/{mid}/frames/{seq}/{kind}.png").content)
        return png16_to_depth(read_png(tmp)).astype(np.float32)

    for f in frames:
        if f["stale"] or "completed" not in f["files"]:
            continue
        sigma = get(f["seq"], "uncertainty") if "uncertainty" in f["files"] else None
        sparse = get(f["seq"], "sparse") if "sparse" in f["files"] else None
        out[f["seq"]] = (get(f["seq"], "completed"), sigma, sparse)
    return out
