"""The MAVLink vehicle end to end over UDP loopback: a MAVSDK ground station on one side (free ports, so tests
run in parallel), our Autopilot on the other."""

import asyncio
import math

import mavsdk  # noqa: F401 - required: a missing install must fail, not skip
import numpy as np
import pytest

from conventions.camera import Intrinsics  # noqa: E402
from conventions.frames import Frame  # noqa: E402
from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame  # noqa: E402
from flightsim.autopilot import Autopilot, MissionRejected, MissionValidator, RawItem  # noqa: E402
from flightsim.benchmarks.link import orbit_mission  # noqa: E402
from flightsim.benchmarks.ports import free_udp_ports  # noqa: E402


def fake_render(pose):
    """Mock camera (the scene renderer is tested on its own): a tiny frame at the requested pose."""
    return Frame(rgb=np.full((24, 32, 3), 7, np.uint8), depth=None, pose=pose, intrinsics=Intrinsics.from_hfov(32, 24))


HOME = GeoPoint(*DEFAULT_HOME)


async def _connect(port):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await gcs.add_any_connection(f"udpin://0.0.0.0:{port}")
    drone = await gcs.first_autopilot(timeout_s=15)
    assert drone is not None
    return gcs, ActionAsync(drone), MissionAsync(drone), MissionRawAsync(drone), TelemetryAsync(drone)


async def _wait(cond, timeout_s=30.0):
    t_end = asyncio.get_running_loop().time() + timeout_s
    while asyncio.get_running_loop().time() < t_end:
        if await cond():
            return True
        await asyncio.sleep(0.1)
    return False


def _raw(seq, command, frame=6, x=0, y=0, z=10.0, **params):
    from mavsdk.plugins.mission_raw import MissionItem

    p = [params.get(f"p{i}", math.nan) for i in range(1, 5)]
    return MissionItem(seq, frame, command, 1 if seq == 0 else 0, 1, p[0], p[1], p[2], p[3], x, y, z, 0)


def _latlon(e, n):
    g = LocalFrame(HOME).to_geodetic((e, n, 0.0))
    return int(round(g.lat_deg * 1e7)), int(round(g.lon_deg * 1e7))


def test_round_trip_upload_download_fly_and_frames():
    frames = []

    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render,
                             sink=lambda f, m: frames.append((f, m)), speedup=40) as ap:
            gcs, action, mission, _, tel = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionPlan

                items = orbit_mission(4, radius=10.0, alt=8.0)
                await mission.upload_mission(MissionPlan(items))
                down = await mission.download_mission()
                assert len(down.mission_items) == 4
                assert down.mission_items[2].latitude_deg == pytest.approx(items[2].latitude_deg, abs=1e-7)
                await action.arm()
                await mission.start_mission()
                assert await _wait(mission.is_mission_finished, 60)
                pos = await tel.position()
                assert pos.relative_altitude_m == pytest.approx(8.0, abs=1.0)
                await action.return_to_launch()
                assert await _wait(lambda: _async(not ap.vehicle.armed), 60)
                st = ap.vehicle.state
                assert st.on_ground and np.hypot(*st.position[:2]) < 1.0
            finally:
                gcs.destroy()
        return ap

    ap = asyncio.run(main())
    assert len(frames) == 4 and ap.frames_sent == 4
    f, m = frames[1]
    assert m["mission_seq"] > 0 and m["origin"]["lat_deg"] == pytest.approx(HOME.lat_deg)
    assert m["gimbal_pitch_deg"] == pytest.approx(-15.0)
    # item 1 is at azimuth 90°: camera at (0, 10, 8) looking at the centre (south): heading 180°
    assert f.pose[:3, 3] == pytest.approx([0.0, 10.0, 8.0], abs=1.2)
    assert m["yaw_deg"] == pytest.approx(180.0, abs=10.0)
    assert f.pose[2, 2] == pytest.approx(math.sin(math.radians(-15.0)), abs=0.05)  # optical axis pitched down


async def _async(v):
    return v


@pytest.mark.parametrize("bad,code,reason", [
    (dict(command=31999), "UNSUPPORTED", "command 31999 not supported"),
    (dict(command=16, z=math.nan), "INVALID_ARGUMENT", "altitude is not a number"),
    (dict(command=16, lat=95e7), "INVALID_ARGUMENT", "latitude"),
    (dict(command=16, z=-5.0), "INVALID_ARGUMENT", "below ground"),
])
def test_bad_mission_is_rejected_and_old_mission_keeps_flying(bad, code, reason):
    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render, speedup=30) as ap:
            gcs, action, mission, raw, _ = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionPlan
                from mavsdk.plugins.mission_raw import MissionRawError

                good = orbit_mission(6, radius=10.0, alt=8.0)
                await mission.upload_mission(MissionPlan(good))
                n_good = len(ap.mission)
                await action.arm()
                await mission.start_mission()
                assert await _wait(lambda: _async(ap.current_seq >= 5), 30)
                seq_before = ap.current_seq
                x, y = _latlon(5.0, 5.0)
                x = int(bad.get("lat", x))
                items = [_raw(0, 16, x=_latlon(3, 3)[0], y=_latlon(3, 3)[1], z=6.0),
                         _raw(1, bad["command"], x=x, y=y, z=bad.get("z", 6.0))]
                with pytest.raises(MissionRawError) as ei:
                    await raw.upload_mission(items)
                assert ei.value.result.name == code
                assert any(reason in r for r in ap.rejections)
                assert len(ap.mission) == n_good and ap.mode == "MISSION"
                assert await _wait(lambda: _async(ap.current_seq > seq_before), 30)  # still progressing
                down = await mission.download_mission()  # and still serving the mission it flies
                assert len(down.mission_items) == 6
                assert await _wait(mission.is_mission_finished, 60)
            finally:
                gcs.destroy()

    asyncio.run(main())


def test_arm_and_takeoff_rules():
    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", speedup=30, takeoff_alt_m=6.0) as ap:
            gcs, action, mission, _, _ = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionError

                await action.takeoff()  # disarmed: the vehicle refuses and stays on the ground
                await asyncio.sleep(0.8)
                assert ap.vehicle.state.on_ground and not ap.vehicle.armed and ap.mode == "READY"
                assert any("takeoff refused" in e for e in ap.events)
                with pytest.raises(MissionError):
                    await mission.start_mission()  # no mission loaded
                await action.arm()
                await action.takeoff()
                assert await _wait(lambda: _async(ap.vehicle.state.position[2] > 5.5), 20)
                from mavsdk.plugins.action import ActionError

                with pytest.raises(ActionError):
                    await action.arm()  # already armed and flying
                n_refused = sum("takeoff refused" in e for e in ap.events)
                try:
                    await action.takeoff()  # in the air already
                except ActionError:
                    pass
                else:  # MAVSDK's ActionServer now and then acks it despite set_allow_takeoff(False) (seen on the
                    # code before the autopilot split too); the vehicle's own rule must still refuse it
                    assert await _wait(lambda: _async(sum("takeoff refused" in e for e in ap.events) > n_refused), 5)
                assert ap.mode == "HOLD"
                await action.land()
                assert await _wait(lambda: _async(not ap.vehicle.armed), 30)
                assert ap.vehicle.state.on_ground
            finally:
                gcs.destroy()

    asyncio.run(main())


def _item(**kw):
    x, y = _latlon(10.0, 0.0)
    base = dict(seq=3, frame=6, command=16, x=x, y=y, z=10.0)
    base.update(kw)
    return RawItem(**base)


@pytest.mark.parametrize("kw,code,text", [
    (dict(command=177), 3, "command 177 not supported"),
    (dict(frame=1), 2, "frame 1"),
    (dict(z=math.nan), 12, "not a number"),
    (dict(x=int(-91e7)), 10, "latitude"),
    (dict(y=int(181e7)), 11, "longitude"),
    (dict(z=-0.5), 12, "below ground"),
    (dict(frame=5, z=480.0), 12, "below ground"),
    (dict(z=1000.0), 12, "ceiling"),
    (dict(x=int(47.5e7)), 10, "beyond"),
    (dict(command=178, frame=2, p2=0), 7, "speed"),
])
def test_validator_names_the_field(kw, code, text):
    v = MissionValidator(LocalFrame(HOME), HOME)
    if "p2" in kw:
        kw["param2"] = kw.pop("p2")
    with pytest.raises(MissionRejected) as ei:
        v.check(_item(**kw))
    assert ei.value.code == code and text in ei.value.reason and "item 3" in ei.value.reason


def test_validator_accepts_good_items_and_home_offset():
    v = MissionValidator(LocalFrame(HOME), HOME)
    v.check(_item())
    v.check(_item(command=22, x=0, y=0, z=5.0))  # takeoff here
    v.check(_item(command=2000, frame=2, x=0, y=0, z=math.nan))
    # a home 30 m east of the scene origin: home maps to (30, 0, 0)
    local = LocalFrame.from_home(HOME, (30.0, 0.0, 0.0))
    assert local.to_enu(HOME.lat_deg, HOME.lon_deg, HOME.alt_m) == pytest.approx([30.0, 0.0, 0.0], abs=1e-3)


def test_pause_holds_position_and_resume_finishes():
    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render, speedup=30) as ap:
            gcs, action, mission, _, _ = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionPlan

                await mission.upload_mission(MissionPlan(orbit_mission(5, radius=15.0, alt=8.0)))
                await action.arm()
                await mission.start_mission()
                assert await _wait(lambda: _async(ap.current_seq >= 6), 30)
                from mavsdk.plugins.mission import MissionError

                try:  # MAVSDK's ActionServer acks HOLD with DENIED before the vehicle's own ACCEPTED
                    await mission.pause_mission()
                except MissionError:
                    pass
                await asyncio.sleep(0.3)
                seq, p0 = ap.current_seq, ap.vehicle.state.position.copy()
                await asyncio.sleep(1.0)  # 30 s of sim time in HOLD
                assert ap.mode == "HOLD" and ap.current_seq == seq
                assert np.linalg.norm(ap.vehicle.state.position - p0) < 1.5
                await mission.start_mission()
                assert await _wait(mission.is_mission_finished, 60)
                assert await _wait(lambda: _async(ap.frames_sent == 5), 10)
            finally:
                gcs.destroy()

    asyncio.run(main())


def _view(e, n, alt=8.0):
    """One MAVSDK MissionItem: fly to (e, n, alt), face north, take a photo."""
    from mavsdk.plugins.mission import MissionItem

    g = LocalFrame(HOME).to_geodetic((e, n, alt))
    return MissionItem(g.lat_deg, g.lon_deg, alt, 5.0, False, -15.0, math.nan, MissionItem.CameraAction.TAKE_PHOTO,
                       math.nan, math.nan, 1.0, 0.0, math.nan, MissionItem.VehicleAction.NONE)


def test_slow_frame_delivery_does_not_stall_the_flight_or_skip_the_next_view():
    """The receiver holds the first frame while the ground station uploads and starts the next view (what the
    service does): the vehicle flies on, and the next frame is taken at the next view, not the previous one."""
    import threading

    gate, got = threading.Event(), []

    def sink(frame, meta):
        got.append(frame.pose[:3, 3].copy())
        if len(got) == 1:
            gate.wait(20)

    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render, sink=sink, speedup=20):
            gcs, action, mission, _, _ = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionPlan

                await mission.upload_mission(MissionPlan([_view(10.0, 0.0)]))
                await action.arm()
                await mission.start_mission()
                assert await _wait(lambda: _async(len(got) == 1), 60)
                await mission.upload_mission(MissionPlan([_view(-10.0, 0.0)]))
                await mission.start_mission()
                await asyncio.sleep(2.0)  # 40 s of sim time: the next view is flown while frame 1 is held
                gate.set()
                assert await _wait(lambda: _async(len(got) == 2), 30)
            finally:
                gate.set()
                gcs.destroy()

    asyncio.run(main())
    assert got[0] == pytest.approx([10.0, 0.0, 8.0], abs=1.2)
    assert got[1] == pytest.approx([-10.0, 0.0, 8.0], abs=1.2)


def test_lost_ground_station_failsafe_rtl_then_a_new_ground_station_takes_over_airborne():
    """The ground station dies mid-mission: after COM_DL_LOSS_T the vehicle returns on its own; a new ground
    station (a restarted service) sees it in the air and armed, uploads a mission and starts it, no arming."""
    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render, speedup=2,
                             link_loss_s=2.5) as ap:
            gcs, action, mission, _, _ = await _connect(port)
            from mavsdk.plugins.mission import MissionPlan

            await mission.upload_mission(MissionPlan([_view(60.0, 0.0)]))
            await action.arm()
            await mission.start_mission()
            assert await _wait(lambda: _async(ap.vehicle.state.position[2] > 5.0), 30)
            gcs.destroy()
            assert await _wait(lambda: _async(ap.mode == "RTL"), 15), (ap.events[-5:], ap.failsafe.silent_s())
            assert any("failsafe return to launch" in e for e in ap.events)
            gcs, action, mission, _, tel = await _connect(port)
            try:
                assert ap.mode == "RTL" and not ap.vehicle.state.on_ground
                assert await _wait(tel.armed, 5) and await _wait(tel.in_air, 5)
                await mission.upload_mission(MissionPlan([_view(-10.0, 5.0)]))
                await mission.start_mission()
                assert await _wait(lambda: _async(ap.mode == "MISSION"), 10)
                assert await _wait(lambda: _async(ap.camera.frames_taken == 1), 60), ap.events[-6:]
                assert ap.vehicle.state.position[:2] == pytest.approx([-10.0, 5.0], abs=1.2)
                assert ap.vehicle.armed and ap.mode in ("MISSION", "HOLD")
                assert not any("arm" in e and "refused" in e for e in ap.events)
            finally:
                gcs.destroy()

    asyncio.run(main())


def test_rtl_state_as_the_ground_station_sees_it():
    """After the mission, RTL: EXTENDED_SYS_STATE goes IN_AIR → LANDING → ON_GROUND and the vehicle disarms at
    home; no mission-complete HOLD takes over on the way."""
    async def main():
        port, = free_udp_ports(1)
        async with Autopilot(f"udpout://127.0.0.1:{port}", render_fn=fake_render, speedup=10,
                             home_enu=(3.0, -4.0, 0.0)) as ap:
            gcs, action, mission, _, tel = await _connect(port)
            try:
                from mavsdk.plugins.mission import MissionPlan
                from mavsdk.plugins.telemetry import LandedState

                await mission.upload_mission(MissionPlan([_view(15.0, 10.0, alt=12.0)]))
                await action.arm()
                await mission.start_mission()
                assert await _wait(mission.is_mission_finished, 60)
                seen_landed, modes = [], []
                await action.return_to_launch()

                async def landed():
                    s = await tel.landed_state()  # the ground station's latest EXTENDED_SYS_STATE
                    if not seen_landed or seen_landed[-1] != s:
                        seen_landed.append(s)
                    if not modes or modes[-1] != ap.mode:
                        modes.append(ap.mode)
                    return s == LandedState.ON_GROUND and not ap.vehicle.armed

                assert await _wait(landed, 60), ap.events[-5:]

                async def settled():  # the mode follows the disarm within a tick: sampled every 0.1 s, it may lag
                    if modes[-1] != ap.mode:
                        modes.append(ap.mode)
                    return ap.mode != "RTL"

                await _wait(settled, 10)
                assert modes[0] == "RTL" and "HOLD" not in modes and modes[-1] == "READY", modes
                assert seen_landed[-2:] == [LandedState.LANDING, LandedState.ON_GROUND], seen_landed
                assert LandedState.IN_AIR in seen_landed
                st = ap.vehicle.state
                assert st.on_ground and np.hypot(st.position[0] - 3.0, st.position[1] + 4.0) < 1.0
            finally:
                gcs.destroy()

    asyncio.run(main())
