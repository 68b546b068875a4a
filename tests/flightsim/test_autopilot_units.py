"""The autopilot's units driven directly, without a socket: the mission protocol with a recording ``send``, the
executor and mode machine on a real JSBSim F450 stepped by the test, telemetry and camera maths."""

import asyncio
import logging
import math

import numpy as np
import pytest

from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame
from flightsim.autopilot.battery import Battery
from flightsim.autopilot.capture import frame_meta, trigger_pose
from flightsim.autopilot.executor import ItemExecutor
from flightsim.autopilot.items import MISSION_STATE_COMPLETE, MissionValidator, RawItem
from flightsim.autopilot.modes import ModeMachine
from flightsim.autopilot.protocol import MissionProtocol
from flightsim.autopilot.rtl import ReturnToLaunch
from flightsim.autopilot.telemetry import landed_state, snapshot
from flightsim.vehicle import F450, VehicleState

HOME = GeoPoint(*DEFAULT_HOME)
LOCAL = LocalFrame(HOME)


def _wp(seq, e, n, up, command=16, **kw):
    g = LOCAL.to_geodetic((e, n, 0.0))
    return RawItem(seq=seq, frame=6, command=command, x=int(round(g.lat_deg * 1e7)), y=int(round(g.lon_deg * 1e7)),
                   z=up, **kw)


class Link:
    """Records what the protocol sends; plays the vehicle's mission store."""

    def __init__(self, clock=None):
        self.sent: list[tuple[str, dict]] = []
        self.mission: list[RawItem] = []
        self.changed = 0
        self.events: list[str] = []
        kw = {"clock": clock} if clock else {}
        self.proto = MissionProtocol(MissionValidator(LOCAL, HOME), self.send, lambda: self.mission, self.adopt,
                                     lambda s: s < len(self.mission), lambda: {"seq": 0}, self.on_changed,
                                     lambda t, lvl=logging.INFO: self.events.append(t), **kw)

    async def send(self, name, fields):
        self.sent.append((name, fields))

    def adopt(self, items):
        self.mission = list(items)

    async def on_changed(self):
        self.changed += 1

    async def upload(self, items, peer=(245, 190)):
        await self.proto.handle("MISSION_COUNT", {"count": len(items), "mission_type": 0}, peer)
        for _ in range(len(items) + 1):
            name, f = self.sent[-1]
            if name != "MISSION_REQUEST_INT":
                break
            await self.proto.handle("MISSION_ITEM_INT", items[f["seq"]].to_fields(), peer)
        return self.sent[-1]


def test_protocol_upload_download_and_nack_without_a_socket():
    async def main():
        link = Link()
        good = [_wp(0, 10, 0, 8.0), _wp(1, 0, 10, 8.0), RawItem(seq=2, frame=2, command=2000)]
        name, ack = await link.upload(good)
        assert name == "MISSION_ACK" and ack["type"] == 0 and ack["target_system"] == 245
        assert [i.seq for i in link.mission] == [0, 1, 2] and link.changed == 1
        # a bad second item NACKs the whole upload with the field's code; the flown mission stays
        bad = [_wp(0, 5, 5, 6.0), _wp(1, 5, 5, -3.0)]
        name, nack = await link.upload(bad)
        assert name == "STATUSTEXT" and "below" in nack["text"]
        assert ("MISSION_ACK", {"target_system": 245, "target_component": 190, "type": 12, "mission_type": 0}) \
            in link.sent
        assert len(link.mission) == 3 and "below ground" in link.proto.rejections[-1]
        # download: the count, then each item; a sequence past the end is refused
        await link.proto.handle("MISSION_REQUEST_LIST", {"mission_type": 0}, (1, 1))
        assert link.sent[-1] == ("MISSION_COUNT", {"target_system": 1, "target_component": 1, "count": 3,
                                                   "mission_type": 0})
        await link.proto.handle("MISSION_REQUEST_INT", {"seq": 1, "mission_type": 0}, (1, 1))
        assert link.sent[-1][0] == "MISSION_ITEM_INT" and link.sent[-1][1]["x"] == good[1].x
        await link.proto.handle("MISSION_REQUEST_INT", {"seq": 7, "mission_type": 0}, (1, 1))
        assert link.sent[-1][1]["type"] == 13  # MAV_MISSION_INVALID_SEQUENCE
        # another peer's items do not join an upload in progress
        await link.proto.handle("MISSION_COUNT", {"count": 2, "mission_type": 0}, (245, 190))
        n = len(link.sent)
        await link.proto.handle("MISSION_ITEM_INT", good[0].to_fields(), (9, 9))
        assert len(link.sent) == n and link.proto.upload is not None
        # fence uploads are refused, clearing them is fine
        await link.proto.handle("MISSION_COUNT", {"count": 2, "mission_type": 1}, (245, 190))
        assert link.sent[-2][1]["type"] == 3

    asyncio.run(main())


def test_protocol_stalled_upload_is_re_requested_then_given_up():
    t = [0.0]

    async def main():
        link = Link(clock=lambda: t[0])
        await link.proto.handle("MISSION_COUNT", {"count": 3, "mission_type": 0}, (245, 190))
        for _ in range(link.proto.max_retries):
            t[0] += 1.5
            link.proto.check_timeout()
            await asyncio.sleep(0)
        assert sum(1 for n, f in link.sent if n == "MISSION_REQUEST_INT" and f["seq"] == 0) == 1 + link.proto.max_retries
        t[0] += 1.5
        link.proto.check_timeout()
        assert link.proto.upload is None and any("timed out" in e for e in link.events)

    asyncio.run(main())


class Flight:
    """Executor + mode machine + RTL on a real F450, stepped by the test (sim time only)."""

    def __init__(self, home_enu=(0.0, 0.0, 0.0)):
        self.vehicle = F450(dt=0.01, start_position=home_enu)
        self.sent: list[tuple[str, dict]] = []
        self.shots: list[np.ndarray] = []
        self.events: list[str] = []
        self.rtl = ReturnToLaunch(self.vehicle, np.asarray(home_enu), 6.0)
        self.ex = ItemExecutor(self.vehicle, LOCAL, MissionValidator(LOCAL, HOME), self.rtl, self.send, self.shoot,
                               lambda: self.modes.mission_complete())
        self.modes = ModeMachine(self.vehicle, self.ex, self.rtl, 6.0, self.events.append, lambda m: None,
                                 self.disarmed)

    async def send(self, name, fields):
        self.sent.append((name, fields))

    def shoot(self):
        self.shots.append(self.vehicle.state.position.copy())

    async def disarmed(self):
        self.events.append("link told: disarmed")

    async def run(self, until, sim_s=120.0, dt=0.05):
        t_end = self.vehicle.state.time_s + sim_s
        while self.vehicle.state.time_s < t_end:
            self.vehicle.step(dt)
            await self.modes.control()
            if until():
                return True
        return False


def test_executor_flies_items_and_mode_machine_lands_without_a_socket():
    async def main():
        f = Flight()
        f.ex.adopt([_wp(0, 0, 0, 6.0, command=22), _wp(1, 8, 0, 6.0, param2=1.0),
                    RawItem(seq=2, frame=2, command=1000, param1=-30.0), RawItem(seq=3, frame=2, command=2000),
                    RawItem(seq=4, frame=2, command=20)])
        f.vehicle.arm()
        f.modes.enter("MISSION")
        assert f.modes.mode == "MISSION"
        assert await f.run(lambda: not f.vehicle.armed, sim_s=180)
        reached = [fl["seq"] for n, fl in f.sent if n == "MISSION_ITEM_REACHED"]
        assert reached == [0, 1, 2, 3, 4] and f.ex.mission_state == MISSION_STATE_COMPLETE
        assert len(f.shots) == 1 and f.shots[0] == pytest.approx([8.0, 0.0, 6.0], abs=1.1)
        assert f.ex.gimbal_pitch_deg == -30.0
        st = f.vehicle.state
        assert st.on_ground and np.hypot(*st.position[:2]) < 1.0 and f.modes.mode == "READY"
        assert "link told: disarmed" in f.events

    asyncio.run(main())


def test_completion_from_a_replaced_mission_is_dropped():
    """A new mission adopted while the link is told of the old one's item: the new mission flies from item 0."""
    async def main():
        f = Flight()
        new = [_wp(0, -8, 0, 6.0), RawItem(seq=1, frame=2, command=2000)]
        plain_send = f.send

        async def send(name, fields):
            await plain_send(name, fields)
            if name == "MISSION_ITEM_REACHED" and len(f.ex.mission) == 3:  # an upload lands during this send
                f.ex.adopt(new)
                f.modes.enter("MISSION")

        f.ex._send = send
        f.ex.adopt([_wp(0, 0, 0, 6.0, command=22), _wp(1, 8, 0, 6.0), RawItem(seq=2, frame=2, command=2000)])
        f.vehicle.arm()
        f.modes.enter("MISSION")
        assert await f.run(lambda: f.ex.mission_state == MISSION_STATE_COMPLETE and f.ex.mission == new, sim_s=120)
        assert len(f.shots) == 1 and f.shots[0] == pytest.approx([-8.0, 0.0, 6.0], abs=1.1)

    asyncio.run(main())


def test_rtl_entered_during_the_last_completion_is_flown_to_the_ground():
    async def main():
        f = Flight(home_enu=(2.0, 3.0, 0.0))
        plain_send = f.send

        async def send(name, fields):
            await plain_send(name, fields)
            if name == "MISSION_ITEM_REACHED" and fields["seq"] == 1:  # the ground station's RTL arrives now
                f.modes.enter("RTL")

        f.ex._send = send
        f.ex.adopt([_wp(0, 0, 0, 6.0, command=22), _wp(1, 10, 0, 8.0)])
        f.vehicle.arm()
        f.modes.enter("MISSION")
        assert await f.run(lambda: f.modes.mode == "RTL", sim_s=60)
        phases = set()
        assert await f.run(lambda: phases.add(f.rtl.phase) or not f.vehicle.armed, sim_s=120), f.events
        st = f.vehicle.state
        assert st.on_ground and np.hypot(st.position[0] - 2.0, st.position[1] - 3.0) < 1.0
        assert {"return", "land"} <= phases and "mode HOLD" not in f.events[-3:]

    asyncio.run(main())


def test_mode_machine_rules():
    f = Flight()
    f.modes.enter("MISSION")  # no mission loaded: the machine holds instead
    assert f.modes.mode == "HOLD"
    with pytest.raises(ValueError):
        f.modes.enter("ACRO")
    f.modes.set_takeoff_alt(12.0)
    assert f.rtl.min_alt_m == 12.0


def _state(**kw):
    base = dict(time_s=1.0, position=np.array([0.0, 0.0, 5.0]), velocity=np.array([1.0, 2.0, -0.5]), roll=0.0,
                pitch=0.0, yaw=0.0, on_ground=False, armed=True)
    base.update(kw)
    return VehicleState(**base)


def test_telemetry_landed_state_snapshot_and_battery():
    assert landed_state("TAKEOFF", "", _state()) == "TAKING_OFF"
    assert landed_state("RTL", "land", _state()) == "LANDING"
    assert landed_state("RTL", "return", _state()) == "IN_AIR"
    assert landed_state("HOLD", "", _state(on_ground=True)) == "ON_GROUND"
    s = snapshot(_state(), LOCAL, HOME, "HOLD", "")
    assert s.vel_ned == (2.0, 1.0, 0.5) and s.rel_alt_m == pytest.approx(5.0, abs=1e-3)
    assert s.heading_deg == pytest.approx(90.0)  # ENU yaw 0 = facing east
    b = Battery(capacity_mah=1000.0)  # drained by current now (battery.py): 1 Ah at 36 A lasts 100 s
    b.drain(0.0, 100.0)  # motors stopped: the avionics' 0.3 A only
    assert b.percent == pytest.approx(100.0 - 100.0 * 0.3 * 100.0 / 3600.0)
    b.drain(35.7, 50.0)
    assert b.percent == pytest.approx(49.2, abs=0.1) and 14.0 < b.voltage_v < 16.8


def test_camera_pose_and_meta():
    st = _state(position=np.array([3.0, 4.0, 10.0]), yaw=math.pi / 2)
    pose = trigger_pose(st, -90.0, 0.0)
    assert pose[:3, 3] == pytest.approx([3.0, 4.0, 10.0])
    assert pose[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)  # looking straight down
    meta = frame_meta(st, pose, LOCAL, -90.0, 0.0, 7)
    assert meta["mission_seq"] == 7 and meta["yaw_deg"] == pytest.approx(0.0)  # facing north
    assert meta["alt_m"] == pytest.approx(HOME.alt_m + 10.0, abs=1e-3)


def test_camera_trigger_never_waits_on_delivery():
    import threading
    import time

    from conventions.camera import Intrinsics
    from conventions.frames import Frame
    from flightsim.autopilot.capture import Camera
    from flightsim.frame_sink import CallbackSink

    gate, got = threading.Event(), []

    def slow(frame, meta):
        gate.wait(10)
        got.append(meta["mission_seq"])

    def render(pose):
        return Frame(rgb=np.zeros((4, 4, 3), np.uint8), depth=None, pose=pose, intrinsics=Intrinsics.from_hfov(4, 4))

    cam = Camera(LOCAL, render, CallbackSink(slow), lambda t, lvl=logging.INFO: None, max_queue=2)
    t0 = time.monotonic()
    for seq in range(4):  # one in delivery, two queued, the fourth finds the queue full
        cam.trigger(_state(), -15.0, 0.0, seq)
        time.sleep(0.05)
    assert time.monotonic() - t0 < 1.0 and cam.frames_taken == 4 and cam.frames_dropped == 1
    gate.set()
    cam.close(timeout_s=10)
    assert got == [0, 1, 2] and cam.frames_sent == 3


def test_link_loss_failsafe():
    from flightsim.autopilot.failsafe import MAV_TYPE_GCS, LinkLossFailsafe

    t = [0.0]
    fs = LinkLossFailsafe(5.0, clock=lambda: t[0])
    t[0] = 100.0
    assert not fs.check(True, True, "MISSION")  # no ground station seen yet: nothing to lose
    fs.heartbeat(1)  # another vehicle's heartbeat is not the ground station
    assert fs.last_heartbeat is None
    fs.heartbeat(MAV_TYPE_GCS)
    t[0] += 4.0
    assert not fs.check(True, True, "MISSION")
    t[0] += 2.0
    assert not fs.check(True, False, "MISSION") and not fs.check(True, True, "RTL")  # landed / returning already
    assert fs.check(True, True, "HOLD") and not fs.check(True, True, "HOLD")  # once
    fs.heartbeat(MAV_TYPE_GCS)  # the ground station is back: the failsafe is armed again
    t[0] += 6.0
    assert fs.check(True, True, "MISSION")
