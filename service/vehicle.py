"""The vehicle link (MAVSDK 4, `mavsdk.asyncio`, GROUND_STATION): connect, wait for the autopilot, take
home, then launch (arm, take off) or, when the vehicle is already airborne (the service restarted during
a mission), take it over without arming; upload each proposed view as a mission item (lat, lon, relative
altitude, yaw towards the target, gimbal pitch, one photo) and start it; the vehicle's camera trigger posts
the frame to the frames endpoint, whose answer is the next view. Link loss pauses the mission; reconnecting
resumes it (re-uploading the current view). At the end: return to launch, followed until the vehicle has
landed (commanded again if the vehicle drops out of it), so the link state never stays "returning"."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math

import numpy as np

from conventions.geo import enu_to_geodetic, geodetic_to_enu
from service.records import FINISHED_STATES, LinkState, MissionState, View

log = logging.getLogger(__name__)

CRUISE_M_S = 4.0
ACCEPT_RADIUS_M = 0.7
RTL_TIMEOUT_S = 600.0  # wall time the link follows a returning vehicle before it gives up on seeing it land
RTL_RETRIES = 5
VIEW_RETRY_S = 8.0  # a view flown, no frame in the pipeline and none answered this long: fly it again
VIEW_RETRIES = 3


def mission_items(view: View, origin: dict) -> list:
    """MAVSDK MissionItems for one view: its detour points (no photo) then the view itself (photo)."""
    from mavsdk.plugins.mission import MissionItem

    nan = math.nan
    items = []
    for p in view.via:
        lat, lon, _ = enu_to_geodetic(np.asarray(p), origin)
        items.append(MissionItem(lat, lon, float(p[2] - view.home_z), CRUISE_M_S, True, nan, nan,
                                 MissionItem.CameraAction.NONE, nan, nan, ACCEPT_RADIUS_M * 2, nan, nan,
                                 MissionItem.VehicleAction.NONE))
    items.append(MissionItem(view.lat_deg, view.lon_deg, view.rel_alt_m, CRUISE_M_S, False,
                             view.gimbal_pitch_deg, nan, MissionItem.CameraAction.TAKE_PHOTO, 1.0, nan,
                             ACCEPT_RADIUS_M, view.yaw_deg, nan, MissionItem.VehicleAction.NONE))
    return items


class Link:
    """The link's state as the API shows it (Mission.link), written through the manager."""

    def __init__(self, manager, rt, url: str):
        self.manager, self.rt, self.url = manager, rt, url

    async def set(self, state: LinkState, detail: str = "", mission_state: MissionState | None = None,
                  event: bool = True, **extra) -> None:
        await self.manager.set_link(self.rt.id, {"url": self.url, "state": state, "detail": detail, **extra},
                                    state=mission_state, event=event)


async def run_link(manager, rt, url: str) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    mav = Mavsdk(cfg)
    link = Link(manager, rt, url)
    await link.set(LinkState.CONNECTING)
    try:
        await mav.add_any_connection(url)
        while True:
            drone = await mav.first_autopilot(timeout_s=10.0)
            if drone is not None:
                break
            await link.set(LinkState.WAITING, "no autopilot heard yet")
        await _fly(manager, rt, drone, link)
    except asyncio.CancelledError:
        raise
    except Exception as e:
        log.exception("vehicle link of mission %s failed", rt.id)
        await link.set(LinkState.FAILED, str(e)[:300])
        await manager.finish(rt.id, MissionState.FAILED, f"vehicle link failed: {e}")
    finally:
        with contextlib.suppress(Exception):
            mav.destroy()


async def _fly(manager, rt, drone, link: Link) -> None:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    action, mission, tel = ActionAsync(drone), MissionAsync(drone), TelemetryAsync(drone)
    home_d = await _home(tel)
    await manager.set_home_if_unset(rt.id, home_d)
    await link.set(LinkState.CONNECTED, "autopilot found", position=home_d)
    await rt.ready.wait()
    m = await manager.mission(rt.id)
    if m is None or m.state in FINISHED_STATES:
        return
    detail = await _launch_or_take_over(action, mission, tel, m)
    uploaded: int | None = None
    watch = ViewWatch()
    if (flown := await _flown_before(manager, mission, tel, m)) is not None:
        uploaded, detail = flown, f"{detail}; it has flown view {flown}: waiting for that frame"
        watch.uploaded(False)
    await link.set(LinkState.FLYING, detail)
    tele_task = asyncio.create_task(_telemetry(link, tel))
    connected = True
    try:
        while True:
            m = await manager.mission(rt.id)
            if m is None or m.state in FINISHED_STATES:
                break
            ok = await drone.is_connected()
            try:
                if not ok and connected:
                    connected = False
                    await link.set(LinkState.LOST, "no heartbeat", MissionState.PAUSED)
                elif ok and not connected:
                    uploaded = None  # the vehicle may have lost its mission: upload again
                    detail = await _launch_or_take_over(action, mission, tel, m)  # it may have landed meanwhile
                    if (flown := await _flown_before(manager, mission, tel, m)) is not None:
                        uploaded, detail = flown, f"{detail}; it has flown view {flown}: waiting for that frame"
                        watch.uploaded(False)
                    connected = True
                    await link.set(LinkState.FLYING, f"reconnected; {detail}", MissionState.RUNNING)
                view = m.next_view_rec
                again = (connected and view is not None and view.seq == uploaded
                         and watch.lapsed(await mission.is_mission_finished(), rt.quiet_for()))
                if connected and view is not None and (view.seq != uploaded or again):
                    await mission.upload_mission(MissionPlan(mission_items(view, m.target_rec.origin)))
                    await mission.start_mission()
                    watch.uploaded(again)
                    uploaded = view.seq
                    await link.set(LinkState.FLYING, f"flying to view {view.seq}" + (
                        f" again (no frame came {VIEW_RETRY_S:g} s after it was flown)" if again else ""))
            except Exception as e:  # a command lost with the link: pause, and retry once the vehicle is back
                log.warning("mission %s: vehicle command failed (%s); pausing until the link is back", rt.id, e)
                if connected:
                    connected = False
                    await link.set(LinkState.LOST, f"command failed: {e}"[:200], MissionState.PAUSED)
                await asyncio.sleep(0.5)
            rt.view_changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(rt.view_changed.wait(), timeout=1.0)
    finally:
        tele_task.cancel()
        await _return_home(drone, action, tel, link)


class ViewWatch:
    """Notices a view the vehicle has flown without a frame answering it (its upload was refused, or the
    frame lost), so the link can fly it again; a few times per view, never while the vehicle still flies it."""

    def __init__(self) -> None:
        self.at, self.finished_since, self.retries = 0.0, None, 0

    def uploaded(self, again: bool) -> None:
        self.at, self.finished_since = asyncio.get_running_loop().time(), None
        self.retries = self.retries + 1 if again else 0

    def lapsed(self, finished: bool, quiet_s: float) -> bool:
        """``finished``: the vehicle reports its mission done; ``quiet_s``: seconds without a frame in the
        pipeline (a slow perception must not look like a lost frame: its view would be photographed twice)."""
        now = asyncio.get_running_loop().time()
        if not finished or now - self.at < 2.0:  # the previous mission's progress may still be reported
            self.finished_since = None
            return False
        self.finished_since = self.finished_since or now
        return (self.retries < VIEW_RETRIES and now - self.finished_since > VIEW_RETRY_S
                and quiet_s > VIEW_RETRY_S)


async def _first(gen, accept=lambda v: True, timeout_s: float = 3.0):
    """The first value of a telemetry subscription that ``accept`` takes, or None after the timeout (a
    polled value may still be the plugin's default when no message has arrived since it was created)."""
    async def first():
        async for v in gen:
            if accept(v):
                return v
        return None

    try:
        return await asyncio.wait_for(first(), timeout=timeout_s)
    except TimeoutError:
        return None
    finally:
        with contextlib.suppress(Exception):
            await gen.aclose()


async def vehicle_airborne(tel) -> tuple[bool, bool]:
    """(armed, in the air) from fresh telemetry: the landed state of EXTENDED_SYS_STATE, the heartbeat's arm bit."""
    from mavsdk.plugins.telemetry import LandedState

    landed = await _first(tel.subscribe_landed_state(), lambda v: v != LandedState.UNKNOWN)
    armed = await _first(tel.subscribe_armed())
    if armed is None:
        armed = await tel.armed()
    in_air = (landed in (LandedState.IN_AIR, LandedState.TAKING_OFF, LandedState.LANDING) if landed is not None
              else await tel.in_air())
    return bool(armed), bool(in_air)


async def _flown_before(manager, mission, tel, m) -> int | None:
    """After a takeover or a reconnect: the seq of the mission's next view when the vehicle is holding at it
    (within the capture tolerance, at rest): it has flown that view's mission, or is about to finish it, and
    either way it still holds the mission and takes the photo itself (its frame sink retries a refused
    upload); flying the view again would photograph it twice. MISSION_CURRENT cannot say this: a new MAVSDK
    ground station reports a finished mission as unfinished for up to 8 s."""
    view = m.next_view_rec
    if view is None:
        return None
    try:
        p = await _first(tel.subscribe_position())
        v = await _first(tel.subscribe_velocity_ned())
    except Exception:  # no answer: fly the view
        return None
    if p is None or v is None:
        return None
    enu = geodetic_to_enu(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m, m.target_rec.origin)
    at_view = float(np.linalg.norm(enu - np.asarray(view.enu, dtype=np.float64))) <= manager.pipeline.tolerance
    at_rest = math.hypot(v.north_m_s, v.east_m_s, v.down_m_s) < 0.5
    return view.seq if at_view and at_rest else None


def rtl_altitude_m(m) -> float:
    """Return-to-launch altitude above home: the target's top plus the standoff, within the altitude limits."""
    spec, target = m.spec_rec, m.target_rec
    home_z = (geodetic_to_enu(spec.home["lat_deg"], spec.home["lon_deg"], spec.home["alt_m"], target.origin)[2]
              if spec.home else float(target.bbox[0][2]))
    top = float(target.bbox[1][2]) - float(home_z) + float(spec.safety.standoff_m)
    return float(min(max(top, spec.safety.min_alt_m + 3.0, 8.0), spec.safety.max_alt_m))


async def _launch_or_take_over(action, mission, tel, m) -> str:
    """Arms and takes off a vehicle on the ground; an airborne one (a restart of the service mid-mission, a
    reconnect) is taken over as it is: arming an airborne vehicle is denied and would fail the mission."""
    with contextlib.suppress(Exception):
        await mission.set_return_to_launch_after_mission(False)
    # the way home is a straight line at the return altitude: above the target's top by the standoff, or it
    # can cut through the structure from a low view on the far side (the autopilot's default is its take-off
    # height)
    try:
        await action.set_return_to_launch_altitude(rtl_altitude_m(m))
    except Exception as e:  # noqa: BLE001 - a vehicle without the parameter still flies; say so
        log.warning("mission %s: could not set the return altitude (%s)", m.id, e)
    armed, in_air = await vehicle_airborne(tel)
    if armed and in_air:
        return "took over the airborne vehicle"
    if not armed:
        await action.arm()
    await action.set_takeoff_altitude(float(max(m.spec_rec.safety.min_alt_m + 3.0, 8.0)))
    await action.takeoff()
    for _ in range(600):
        if await tel.in_air():
            break
        await asyncio.sleep(0.1)
    return "airborne"


async def _return_home(drone, action, tel, link: Link) -> None:
    """RTL, then follow the vehicle to the ground: the link says "landed" once it is down and disarmed. A
    vehicle seen hovering outside RTL (a mission item completing after the command) is told again."""
    from mavsdk.plugins.telemetry import FlightMode, LandedState

    loop = asyncio.get_running_loop()
    sent, t0 = 0, loop.time()
    last_cmd = -1e9
    last_pos = 0.0
    while loop.time() - t0 < RTL_TIMEOUT_S:
        connected = await drone.is_connected()
        if connected:
            landed, armed = await tel.landed_state(), await tel.armed()
            if landed == LandedState.ON_GROUND and not armed:
                await link.set(LinkState.LANDED, "landed and disarmed")
                return
            mode = await tel.flight_mode()
            hovering = mode in (FlightMode.HOLD, FlightMode.MISSION) and landed != LandedState.ON_GROUND
            if sent < RTL_RETRIES and (sent == 0 or (hovering and loop.time() - last_cmd > 2.0)):
                try:
                    await asyncio.wait_for(action.return_to_launch(), timeout=10)
                    sent, last_cmd = sent + 1, loop.time()
                    await link.set(LinkState.RETURNING, "return to launch" if sent == 1 else
                                   f"return to launch (commanded again: the vehicle was in {mode.name})")
                except Exception as e:  # lost with the link; the vehicle's own failsafe brings it home
                    log.warning("return to launch not acknowledged (%s)", e)
            elif loop.time() - last_pos > 2.0:
                last_pos = loop.time()
                with contextlib.suppress(Exception):
                    p = await tel.position()
                    await link.set(LinkState.RETURNING, "return to launch", event=False, position={
                        "lat_deg": p.latitude_deg, "lon_deg": p.longitude_deg, "alt_m": p.absolute_altitude_m})
        await asyncio.sleep(0.25)
    await link.set(LinkState.FAILED, f"the vehicle was not seen landing within {RTL_TIMEOUT_S:.0f} s")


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


async def _telemetry(link: Link, tel) -> None:
    last = 0.0
    loop = asyncio.get_running_loop()
    async for p in tel.subscribe_position():
        if loop.time() - last < 2.0:
            continue
        last = loop.time()
        await link.set(LinkState.FLYING, "", event=False, position={
            "lat_deg": p.latitude_deg, "lon_deg": p.longitude_deg, "alt_m": p.absolute_altitude_m})
