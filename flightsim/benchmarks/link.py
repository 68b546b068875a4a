"""`uavscan bench link`: a MAVSDK ground station flies a 10-item camera mission on the simulated vehicle over
UDP loopback; pymavlink, as an independent MAVLink peer on a second link, downloads the same mission. Then
pymavlink and MAVProxy, as they come, each fly a fresh vehicle (gcs_identity_ok, modes_decoded,
mavproxy_mission_ok)."""

from __future__ import annotations

import asyncio
import math
import os
import time
from pathlib import Path

import numpy as np

from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame
from flightsim.benchmarks.ports import free_udp_ports


def synthetic_render(pose: np.ndarray):
    """Stand-in camera for when no scene renderer is wanted: a gradient image, sparse depth of a flat ground."""
    from conventions.camera import Intrinsics
    from conventions.frames import Frame

    intr = Intrinsics.from_hfov(320, 240, 70)
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[..., 0] = np.linspace(0, 255, 320, dtype=np.uint8)[None, :]
    rgb[..., 1] = int(abs(pose[0, 3]) * 10) % 256
    sparse = np.zeros((240, 320), np.float32)
    sparse[::12, ::12] = max(0.5, float(pose[2, 3]))
    return Frame(rgb=rgb, depth=None, sparse_depth=sparse, pose=pose, intrinsics=intr)


def orbit_mission(n: int = 10, radius: float = 20.0, alt: float = 10.0, home: GeoPoint | None = None,
                  speed: float = 5.0, gimbal_pitch_deg: float = -15.0) -> list:
    """MAVSDK MissionItems on a circle about home, each facing the centre and taking a photo."""
    from mavsdk.plugins.mission import MissionItem

    home = home or GeoPoint(*DEFAULT_HOME)
    local = LocalFrame(home)
    items = []
    for k in range(n):
        az = 2 * math.pi * k / n
        g = local.to_geodetic((radius * math.cos(az), radius * math.sin(az), alt))
        heading = (90.0 - math.degrees(az + math.pi)) % 360.0
        items.append(MissionItem(g.lat_deg, g.lon_deg, alt, speed, False, gimbal_pitch_deg, math.nan,
                                 MissionItem.CameraAction.TAKE_PHOTO, math.nan, math.nan, 1.0, heading, math.nan,
                                 MissionItem.VehicleAction.NONE))
    return items


def pymavlink_download(port: int, timeout_s: float = 30.0, sysid: int = 201) -> list:
    """Independent peer: MISSION_REQUEST_LIST → COUNT → REQUEST_INT per item → ITEM_INT → ACK (MAVLink 2)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=190,
                                      dialect="common")
    try:
        hb = conn.wait_heartbeat(timeout=timeout_s)
        if hb is None:
            raise TimeoutError("no heartbeat from the vehicle on the second link")
        tgt_sys, tgt_comp = conn.target_system, conn.target_component or 1
        t_end = time.monotonic() + timeout_s

        def recv(kind: str):
            while time.monotonic() < t_end:
                m = conn.recv_match(type=kind, blocking=True, timeout=0.5)
                if m is not None and getattr(m, "target_system", sysid) in (sysid, 0):
                    return m
            raise TimeoutError(f"no {kind} from the vehicle")

        conn.mav.mission_request_list_send(tgt_sys, tgt_comp, 0)
        count = recv("MISSION_COUNT").count
        items = []
        for seq in range(count):
            for _ in range(3):
                conn.mav.mission_request_int_send(tgt_sys, tgt_comp, seq, 0)
                try:
                    m = recv("MISSION_ITEM_INT")
                except TimeoutError:
                    continue
                if m.seq == seq:
                    items.append(m)
                    break
            else:
                raise TimeoutError(f"item {seq} never arrived")
        conn.mav.mission_ack_send(tgt_sys, tgt_comp, 0, 0)
        return items
    finally:
        conn.close()


def items_match(uploaded: list, downloaded: list) -> tuple[bool, str]:
    """Compares MAVSDK MissionItems with raw MISSION_ITEM_INTs: one waypoint per item at the same lat/lon/alt and
    yaw, and one photo trigger after each."""
    wps = [m for m in downloaded if m.command == 16]
    photos = [m for m in downloaded if m.command in (2000, 203)]
    if len(wps) != len(uploaded):
        return False, f"{len(wps)} waypoints downloaded, {len(uploaded)} uploaded"
    if len(photos) != sum(1 for u in uploaded if int(u.camera_action) == 1):
        return False, f"{len(photos)} photo triggers downloaded"
    for i, (u, m) in enumerate(zip(uploaded, wps, strict=True)):
        if abs(m.x - round(u.latitude_deg * 1e7)) > 1 or abs(m.y - round(u.longitude_deg * 1e7)) > 1:
            return False, f"waypoint {i}: position differs"
        if abs(m.z - u.relative_altitude_m) > 1e-3 or abs(m.param4 - u.yaw_deg) > 1e-3:
            return False, f"waypoint {i}: altitude or yaw differs"
    return True, "ok"


async def fly_link_mission(n_items: int = 10, speedup: float = 20.0, render_fn=None, sink=None,
                           timeout_s: float = 120.0) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.plugins.mission import MissionPlan

    from flightsim.autopilot import Autopilot

    gcs_port, peer_port = free_udp_ports(2)
    ap = Autopilot(f"udpout://127.0.0.1:{gcs_port}", extra_connections=(f"udpout://127.0.0.1:{peer_port}",),
                   render_fn=render_fn or synthetic_render, sink=sink, speedup=speedup)
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    res: dict = {"upload_ok": False, "items": n_items, "independent_download_ok": False, "mission_completed": False}
    await ap.start()
    try:
        await gcs.add_any_connection(f"udpin://0.0.0.0:{gcs_port}")
        drone = await gcs.first_autopilot(timeout_s=15)
        if drone is None:
            raise TimeoutError("ground station saw no autopilot")
        mission, action = MissionAsync(drone), ActionAsync(drone)
        items = orbit_mission(n_items, home=ap.home)
        t0 = time.perf_counter()
        await mission.upload_mission(MissionPlan(items))
        res["upload_ok"] = True
        res["raw_items"] = len(ap.mission)
        downloaded = await asyncio.to_thread(pymavlink_download, peer_port)
        ok, why = items_match(items, downloaded)
        res["independent_download_ok"], res["download_check"] = ok, why
        await action.arm()
        await mission.start_mission()
        while time.perf_counter() - t0 < timeout_s:
            if await mission.is_mission_finished():
                res["mission_completed"] = True
                break
            await asyncio.sleep(0.2)
        res["seconds"] = round(time.perf_counter() - t0, 2)
        res["sim_seconds"] = round(ap.vehicle.state.time_s, 1)
        res["rejections"] = list(ap.rejections)
    finally:
        gcs.destroy()
        await ap.stop()  # lets the frames still in delivery go out
    res["frames_rendered"] = ap.frames_sent
    return res


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from conventions.frames import Dataset
    from flightsim.frame_sink import DatasetSink

    speedup = float(options.get("speedup", 40.0 if quick else 10.0))
    render_fn = None
    scene = options.get("scene", "" if quick else "tavern")
    if meshes:
        scene = str(meshes[0])
    if scene:
        from flightsim.autopilot import scene_render_fn

        render_fn = scene_render_fn(scene)
    frames_dir = out_dir / "frames"
    sink = DatasetSink(frames_dir, scene={"name": scene or "synthetic"})
    res = asyncio.run(fly_link_mission(int(options.get("items", 10)), speedup, render_fn, sink))
    res["frames"] = len(Dataset(frames_dir)) if (frames_dir / "meta.json").is_file() else 0
    res["renderer"] = scene or "synthetic"
    res["speedup"] = speedup
    res.update(ground_stations(out_dir, min(speedup, 10.0)))
    return res


def ground_stations(out_dir: Path, speedup: float) -> dict:
    """pymavlink and MAVProxy as they come, each against a fresh vehicle (flightsim/benchmarks/gcs_flights.py):
    the heartbeat identity, every mode flown decoded by pymavlink's PX4 map, MAVProxy's mission flown home."""
    from flightsim.benchmarks.gcs_flights import mavproxy_mission, pymavlink_modes_flight

    t0 = time.perf_counter()
    pm = pymavlink_modes_flight(speedup=speedup)
    out = {"gcs_identity_ok": pm["gcs_identity_ok"], "modes_decoded": pm["modes_decoded"],
           "modes_seen": pm.get("modes_seen", [])}
    try:
        mp = mavproxy_mission(out_dir / "mavproxy", speedup=speedup)
        out.update(mavproxy_mission_ok=mp["mavproxy_mission_ok"], mavproxy_home_error_m=mp.get("home_error_m"),
                   mavproxy_modes_set_by=[mp["steps"].get("mission_by"), mp["steps"].get("rtl_by")])
    except FileNotFoundError as e:  # MAVProxy comes with the dev extra only
        out.update(mavproxy_mission_ok=False, mavproxy_error=str(e))
    out["ground_station_seconds"] = round(time.perf_counter() - t0, 1)
    return out
