"""`GET …/plan?format=wpl`: the mission as a QGC WPL 110 waypoint file, the format pymavlink's mavwp and so
MAVProxy's `wp load` read (they do not read QGC's JSON .plan). pymavlink loads it item for item as the .plan says;
MAVProxy loads it into the simulated vehicle (flightsim's PX4-like autopilot), which flies it: a photo at every
view, then home."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from fastapi.testclient import TestClient
from svc_helpers import INTR, TARGET, fly, mission_body

from conventions.frames import Frame
from conventions.geo import enu_to_geodetic
from service.app import create_app

os.environ.setdefault("MAVLINK20", "1")
PAD_ENU = np.array([-25.0, 0.0, 0.0])
LAT, LON, ALT = enu_to_geodetic(PAD_ENU, TARGET)
HOME = {"lat_deg": float(LAT), "lon_deg": float(LON), "alt_m": float(ALT)}


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """A flown mission (3 views, the client flies them): its WPL and JSON plans and its views."""
    from service.config import Settings

    settings = Settings(data_dir=tmp_path_factory.mktemp("wpl") / "data", perception="classical",
                        perception_threads=1)
    with TestClient(create_app(settings)) as c:
        body = mission_body(budget={"max_views": 3, "max_path_m": 2000}, home=HOME)
        mid = c.post("/v1/missions", json=body).json()["id"]
        assert c.post(f"/v1/missions/{mid}/start").status_code == 200
        assert len(fly(c, mid, 3)) == 3
        wpl = c.get(f"/v1/missions/{mid}/plan", params={"format": "wpl"})
        plan = c.get(f"/v1/missions/{mid}/plan").json()
        planned = c.get(f"/v1/missions/{mid}/plan", params={"format": "wpl", "include": "flown"})
        bad = c.get(f"/v1/missions/{mid}/plan", params={"format": "kml"})
        views = [v for v in c.get(f"/v1/missions/{mid}/events?follow=false").text.split("event: ")
                 if v.startswith("view\n")]
    return {"mid": mid, "wpl": wpl, "plan": plan, "flown": planned, "bad": bad, "views": len(views)}


def test_wpl_answers_as_a_waypoint_file(flown):
    r = flown["wpl"]
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    assert f'filename="{flown["mid"]}.waypoints"' in r.headers["content-disposition"]
    lines = r.text.splitlines()
    assert lines[0] == "QGC WPL 110"
    assert all(len(ln.split("\t")) == 12 for ln in lines[1:]), lines
    assert flown["flown"].status_code == 200 and flown["flown"].text.startswith("QGC WPL 110\n")
    assert flown["bad"].status_code == 422


def test_mavwp_loads_it_as_the_plan_says(flown, tmp_path):
    from pymavlink import mavwp

    path = tmp_path / "m.waypoints"
    path.write_text(flown["wpl"].text)
    wp = mavwp.MAVWPLoader()
    assert wp.load(str(path)) == len(flown["plan"]["mission"]["items"]) + 1
    first = wp.wp(0)  # line 0: a take-off at home (MAVProxy flies it as item 0 on a PX4)
    home = flown["plan"]["mission"]["plannedHomePosition"]
    assert first.command == 22 and first.frame == 3 and first.current == 1
    assert abs(first.x - home[0]) < 1e-7 and abs(first.y - home[1]) < 1e-7 and 0 < first.z < 200
    for k, item in enumerate(flown["plan"]["mission"]["items"], start=1):
        w = wp.wp(k)
        assert (w.seq, w.command, w.frame, w.autocontinue) == (k, item["command"], item["frame"], 1)
        # mavwp holds them in MISSION_ITEM's float32 fields: 1e-5° is 1 m; the file has altitudes to the mm
        tol = (1e-4, 1e-4, 1e-4, 1e-4, 1e-5, 1e-5, 2e-3)
        got_all = (w.param1, w.param2, w.param3, w.param4, w.x, w.y, w.z)
        for got, want, t in zip(got_all, item["params"], tol, strict=True):
            if want is None:  # unset: NaN in a float parameter, 0 in x, y, z (MISSION_ITEM_INT has no NaN)
                assert math.isnan(got) if t == 1e-4 else got == 0.0
            else:
                assert got == pytest.approx(want, abs=t), (k, item)
    photos = [w for w in (wp.wp(i) for i in range(wp.count())) if w.command == 2000]
    assert len(photos) == flown["views"] == 3
    assert wp.wp(wp.count() - 1).command == 20  # then return to launch


def test_mavproxy_loads_it_and_the_simulated_vehicle_flies_it(flown, tmp_path):
    """MAVProxy `wp load`, arm, Mission mode: the vehicle photographs every view near where it was planned and
    comes home by the plan's own RTL."""
    from conventions.geo import GeoPoint
    from flightsim.benchmarks.gcs_clients import MavproxySession, VehicleThread
    from flightsim.benchmarks.ports import free_udp_ports

    wpl = tmp_path / "m.waypoints"
    wpl.write_text(flown["wpl"].text)
    shots: list[np.ndarray] = []

    def render(pose: np.ndarray) -> Frame:
        shots.append(pose[:3, 3].copy())
        return Frame(rgb=np.zeros((INTR.height, INTR.width, 3), np.uint8), depth=None, pose=pose, intrinsics=INTR)

    port, = free_udp_ports(1)
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=10.0, render_fn=render,
                       home=GeoPoint(LAT, LON, ALT), home_enu=tuple(PAD_ENU)) as v:
        mp = MavproxySession(port, tmp_path / "mavproxy")
        try:
            assert mp.expect(r"Received (\d+) parameters", 60), mp.lines[-30:]
            at = mp.send(f"wp load {wpl}")
            assert mp.expect(r"MISSION_ACK: TYPE_MISSION: ACCEPTED", 20, at), "\n".join(mp.lines[-30:])
            at = mp.send("arm throttle")
            assert mp.expect(r"(?<![A-Z])ARMED", 15, at), mp.lines[-30:]
            assert mp.set_mode("MISSION", 4, 4), mp.lines[-30:]
            at = mp.mark()
            assert mp.expect(r"DISARMED", 150, at), (mp.lines[-30:], v.ap.events[-20:])
            st = v.ap.vehicle.state
            assert st.on_ground and not st.armed and v.home_distance_m() < 1.5, v.ap.events[-20:]
        finally:
            mp.close()
    views = [np.asarray(e) for e in _view_positions(flown)]
    assert len(shots) == len(views) == 3, (len(shots), v.ap.events[-30:])
    for want, got in zip(views, shots, strict=True):
        assert np.linalg.norm(want - got) < 2.0, (want, got)


def _view_positions(flown) -> list[list[float]]:
    """The views' positions in the vehicle's frame (ENU about the target), from the plan's geodetic items."""
    from conventions.geo import geodetic_to_enu

    home = flown["plan"]["mission"]["plannedHomePosition"]
    out = []
    items = flown["plan"]["mission"]["items"]
    for i, it in enumerate(items):
        if it["command"] == 16 and i + 2 < len(items) and items[i + 2]["command"] == 2000:
            p = it["params"]
            e = geodetic_to_enu(p[4], p[5], home[2] + p[6], TARGET)
            out.append([float(x) for x in e])
    return out
