"""The vehicle link (MAVSDK 4, `mavsdk.asyncio`, GROUND_STATION): connect, wait for the autopilot, take
home, arm, take off, then upload each proposed view as a mission item (lat, lon, relative altitude, yaw
towards the target, gimbal pitch, one photo) and start it; the vehicle's camera trigger posts the frame to
the frames endpoint, whose answer is the next view. Link loss pauses the mission; reconnecting resumes it
(re-uploading the current view). At the end: return to launch."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math

from service.db import Mission
from service.models import FINISHED_STATES

log = logging.getLogger(__name__)

CRUISE_M_S = 4.0
ACCEPT_RADIUS_M = 0.7


def mission_items(view: dict, home_alt_offset: float = 0.0) -> list:
    """MAVSDK MissionItems for one view: its detour points (no photo) then the view itself (photo)."""
    from mavsdk.plugins.mission import MissionItem

    nan = math.nan
    items = []
    for via in view.get("via_geo", []):
        items.append(MissionItem(via["lat_deg"], via["lon_deg"], via["rel_alt_m"], CRUISE_M_S, True, nan, nan,
                                 MissionItem.CameraAction.NONE, nan, nan, ACCEPT_RADIUS_M * 2, nan, nan,
                                 MissionItem.VehicleAction.NONE))
    items.append(MissionItem(view["lat_deg"], view["lon_deg"], view["rel_alt_m"], CRUISE_M_S, False,
                             view["gimbal_pitch_deg"], nan, MissionItem.CameraAction.TAKE_PHOTO, 1.0, nan,
                             ACCEPT_RADIUS_M, view["yaw_deg"], nan, MissionItem.VehicleAction.NONE))
    return items


def _with_via_geo(view: dict, origin: dict, home_z: float) -> dict:
    import numpy as np

    from conventions.geo import enu_to_geodetic

    out = dict(view)
    out["via_geo"] = []
    for p in view.get("via", []):
        lat, lon, _ = enu_to_geodetic(np.asarray(p), origin)
        out["via_geo"].append({"lat_deg": lat, "lon_deg": lon, "rel_alt_m": float(p[2] - home_z)})
    return out


async def run_link(manager, rt, url: str) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mav = Mavsdk(cfg)
    link = {"url": url, "state": "connecting", "detail": ""}
    manager.set_link(rt.id, link)
    try:
        await mav.add_any_connection(url)
        while True:
            drone = await mav.first_autopilot(timeout_s=10.0)
            if drone is not None:
                break
            manager.set_link(rt.id, {**link, "state": "waiting", "detail": "no autopilot heard yet"})
        await _fly(manager, rt, drone, link)
    except asyncio.CancelledError:
        raise
    except Exception as e:
        log.exception("vehicle link of mission %s failed", rt.id)
        manager.set_link(rt.id, {**link, "state": "failed", "detail": str(e)[:300]})
        await manager._finish(rt.id, "failed", f"vehicle link failed: {e}")
    finally:
        with contextlib.suppress(Exception):
            mav.destroy()


def _mission(manager, mid: str) -> Mission | None:
    with manager.db.session() as s:
        return s.get(Mission, mid)


async def _fly(manager, rt, drone, link: dict) -> None:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    action, mission, tel = ActionAsync(drone), MissionAsync(drone), TelemetryAsync(drone)
    home_d = await _home(tel)
    manager.set_home_if_unset(rt.id, home_d)
    manager.set_link(rt.id, {**link, "state": "connected", "detail": "autopilot found", "position": home_d})
    await rt.ready.wait()
    m = _mission(manager, rt.id)
    if m is None or m.state in FINISHED_STATES:
        return
    await _airborne(action, mission, tel, m)
    manager.set_link(rt.id, {**link, "state": "flying", "detail": "airborne"})
    tele_task = asyncio.create_task(_telemetry(manager, rt, tel, link))
    uploaded: int | None = None
    connected = True
    try:
        while True:
            m = _mission(manager, rt.id)
            if m is None or m.state in FINISHED_STATES:
                break
            ok = await drone.is_connected()
            try:
                if not ok and connected:
                    connected = False
                    manager.set_link(rt.id, {**link, "state": "lost", "detail": "no heartbeat"}, state="paused")
                elif ok and not connected:
                    uploaded = None  # the vehicle may have lost its mission: upload again
                    await _airborne(action, mission, tel, m)  # or come back on the ground
                    connected = True
                    manager.set_link(rt.id, {**link, "state": "flying", "detail": "reconnected"}, state="running")
                view = m.next_view
                if connected and view is not None and view["seq"] != uploaded:
                    home_z = float(view["enu"][2] - view["rel_alt_m"])
                    items = mission_items(_with_via_geo(view, m.target["origin"], home_z))
                    await mission.upload_mission(MissionPlan(items))
                    await mission.start_mission()
                    uploaded = view["seq"]
                    manager.set_link(rt.id, {**link, "state": "flying", "detail": f"flying to view {view['seq']}"})
            except Exception as e:  # a command lost with the link: pause, and retry once the vehicle is back
                log.warning("mission %s: vehicle command failed (%s); pausing until the link is back", rt.id, e)
                if connected:
                    connected = False
                    manager.set_link(rt.id, {**link, "state": "lost", "detail": f"command failed: {e}"[:200]},
                                     state="paused")
                await asyncio.sleep(0.5)
            rt.view_changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(rt.view_changed.wait(), timeout=1.0)
    finally:
        tele_task.cancel()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(action.return_to_launch(), timeout=10)
            manager.set_link(rt.id, {**link, "state": "returning", "detail": "return to launch"})


async def _airborne(action, mission, tel, m: Mission) -> None:
    with contextlib.suppress(Exception):
        await mission.set_return_to_launch_after_mission(False)
    if not await tel.armed():
        await action.arm()
    if not await tel.in_air():
        await action.set_takeoff_altitude(float(max(m.spec["safety"]["min_alt_m"] + 3.0, 8.0)))
        await action.takeoff()
        for _ in range(600):
            if await tel.in_air():
                break
            await asyncio.sleep(0.1)


async def _home(tel, timeout_s: float = 30.0) -> dict:
    """Home from telemetry: the first readings are NaN until the autopilot has published, and HOME_POSITION's
    altitude may be unset (0) while POSITION's AMSL − relative altitude is right, so that is what we use."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    while loop.time() - t0 < timeout_s:
        home, pos = await tel.home(), await tel.position()
        alt = pos.absolute_altitude_m - pos.relative_altitude_m
        if all(math.isfinite(v) for v in (home.latitude_deg, home.longitude_deg, alt)):
            return {"lat_deg": home.latitude_deg, "lon_deg": home.longitude_deg, "alt_m": float(alt)}
        await asyncio.sleep(0.2)
    raise TimeoutError("the autopilot published no home position")


async def _telemetry(manager, rt, tel, link: dict) -> None:
    last = 0.0
    loop = asyncio.get_running_loop()
    async for p in tel.subscribe_position():
        if loop.time() - last < 2.0:
            continue
        last = loop.time()
        manager.set_link(rt.id, {**link, "state": "flying", "position": {
            "lat_deg": p.latitude_deg, "lon_deg": p.longitude_deg, "alt_m": p.absolute_altitude_m}},
            event=False)
