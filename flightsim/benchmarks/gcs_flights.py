"""Flights by ground stations as they come (gcs_clients.py), each against a fresh simulated vehicle on free ports:
what `bench link` reports as gcs_identity_ok, modes_decoded and mavproxy_mission_ok, and what
tests/flightsim/test_px4_*.py assert."""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from flightsim.benchmarks.gcs_clients import (
    MAV_AUTOPILOT_PX4,
    MAV_TYPE_QUADROTOR,
    MavproxySession,
    PymavlinkGcs,
    VehicleThread,
    wpl_file,
)
from flightsim.benchmarks.ports import free_udp_ports

CMD_ARM = 400
MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED = 0, 3
MODES_FLOWN = ("TAKEOFF", "LOITER", "MISSION", "LAND")


def mavproxy_mission(work: Path | None = None, speedup: float = 10.0, timeout_s: float = 120.0) -> dict:
    """MAVProxy loads a 3-waypoint mission file, arms, switches to Mission, then to RTL after the second leg;
    ok when the vehicle disarms on the ground within 1 m of home."""
    work = work or Path(tempfile.mkdtemp(prefix="mavproxy-"))
    work.mkdir(parents=True, exist_ok=True)
    port, = free_udp_ports(1)
    res: dict = {"mavproxy_mission_ok": False}
    t0 = time.monotonic()
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=speedup) as v:
        h = v.ap.home
        wpl = wpl_file(work / "mission.txt", h.lat_deg, h.lon_deg, [(0.0, 25.0), (20.0, 25.0), (20.0, 5.0)], 10.0)
        mp = MavproxySession(port, work / "mavproxy")
        try:
            steps = res["steps"] = {}
            m = mp.expect(r"Received (\d+) parameters", 30)
            steps["params"] = int(m.group(1)) if m else 0
            at = mp.send(f"wp load {wpl}")
            steps["uploaded"] = mp.expect(r"MISSION_ACK: TYPE_MISSION: ACCEPTED", 15, at) is not None
            at = mp.send("arm throttle")
            steps["armed"] = mp.expect(r"(?<![A-Z])ARMED", 10, at) is not None
            at = mp.mark()
            steps["mission_by"] = mp.set_mode("MISSION", 4, 4)
            steps["second_leg"] = mp.expect(r"waypoint 2\b", timeout_s / 2, at) is not None
            at = mp.mark()
            steps["rtl_by"] = mp.set_mode("RTL", 4, 5)
            steps["disarmed"] = mp.expect(r"DISARMED", timeout_s / 2, at) is not None
            st = v.ap.vehicle.state
            res["home_error_m"] = round(v.home_distance_m(), 3)
            res["mavproxy_mission_ok"] = bool(
                steps["uploaded"] and steps["armed"] and steps["mission_by"] and steps["second_leg"]
                and steps["rtl_by"] and steps["disarmed"] and st.on_ground and not st.armed
                and res["home_error_m"] <= 1.0)
        finally:
            mp.close()
            # what MAVProxy said of the vehicle over the whole session (the transcript kept is its tail only)
            text = "\n".join(mp.lines)
            res["said"] = {"mode_loiter": "Mode LOITER" in text, "no_mode_mapping": "No mode mapping" in text,
                           "fence_breach": "fence breach" in text}
            res["transcript"] = mp.lines[-60:]
    res["seconds"] = round(time.monotonic() - t0, 1)
    return res


def _leg_items(home, legs_enu: list[tuple[float, float]], alt: float) -> list[dict]:
    from conventions.geo import LocalFrame

    local = LocalFrame(home)
    items = []
    for k, (e, n) in enumerate(legs_enu):
        g = local.to_geodetic((e, n, 0.0))
        items.append({"seq": k, "frame": 6, "command": 16, "current": int(k == 0), "autocontinue": 1,
                      "param1": 0.0, "param2": 1.0, "param3": 0.0, "param4": math.nan,
                      "x": int(round(g.lat_deg * 1e7)), "y": int(round(g.lon_deg * 1e7)), "z": alt})
    return items


def pymavlink_modes_flight(speedup: float = 10.0, timeout_s: float = 90.0) -> dict:
    """pymavlink alone: identity; TAKEOFF → (Hold) → MISSION → Hold by SET_MODE → MISSION → LAND, each mode set
    by name through pymavlink's PX4 map and every heartbeat mode decoded by it; an unsupported mode is refused."""
    port, = free_udp_ports(1)
    res: dict = {"gcs_identity_ok": False, "modes_decoded": False}
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=speedup) as v:
        g = PymavlinkGcs(port)
        try:
            hb = g.identity()
            res["heartbeat"] = {"type": hb.type, "autopilot": hb.autopilot, "base_mode": hb.base_mode,
                                "custom_mode": hb.custom_mode}
            res["gcs_identity_ok"] = hb.type == MAV_TYPE_QUADROTOR and hb.autopilot == MAV_AUTOPILOT_PX4
            acks = res["acks"] = {}
            acks["upload"] = g.upload(_leg_items(v.ap.home, [(0.0, 20.0), (15.0, 20.0)], 8.0))
            acks["POSCTL"] = g.set_mode("POSCTL")  # a PX4 mode this vehicle does not fly
            acks["arm"] = g.command(CMD_ARM, 1)
            acks["TAKEOFF"] = g.set_mode("TAKEOFF")
            climbed = g.wait_state(lambda: v.ap.mode == "HOLD" and v.ap.vehicle.state.position[2] > 5.0, 30)
            acks["MISSION"] = g.set_mode("MISSION")
            g.wait_state(lambda: v.ap.current_seq >= 1, timeout_s / 3)
            g.set_mode_message("LOITER")  # SET_MODE: the message form, unacknowledged
            held = g.wait_state(lambda: v.ap.mode == "HOLD", 5)
            acks["MISSION again"] = g.set_mode("MISSION")
            g.wait_state(lambda: 1 in g.reached, timeout_s / 3)
            acks["LAND"] = g.set_mode("LAND")
            landed = g.wait_state(lambda: not v.ap.vehicle.armed and g.last["HEARTBEAT"].base_mode & 128 == 0,
                                  timeout_s / 3)
            g.pump(1.5)
            res["modes_seen"] = list(g.modes)
            expect_acks = {"upload": 0, "POSCTL": MAV_RESULT_UNSUPPORTED, "arm": 0, "TAKEOFF": 0, "MISSION": 0,
                           "MISSION again": 0, "LAND": 0}
            res["modes_decoded"] = bool(
                "UNKNOWN" not in g.modes and set(MODES_FLOWN) <= set(g.modes) and acks == expect_acks
                and climbed and held and landed)
        finally:
            g.close()
    return res


def plan_flight(plan: dict, speedup: float = 20.0, timeout_s: float = 120.0, **vehicle_kw) -> dict:
    """A QGroundControl `.plan` (the service's export) uploaded by pymavlink item by item and flown: arm,
    MISSION; its RTL item brings the vehicle home."""
    from flightsim.benchmarks.gcs_clients import plan_items

    port, = free_udp_ports(1)
    items = plan_items(plan)
    res: dict = {"items": len(items)}
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=speedup, **vehicle_kw) as v:
        g = PymavlinkGcs(port)
        try:
            g.identity()
            res["upload"] = g.upload(items)
            res["vehicle_items"] = len(v.ap.mission)
            res["arm"] = g.command(CMD_ARM, 1)
            res["mission"] = g.set_mode("MISSION")
            res["landed"] = g.wait_state(lambda: len(g.reached) > 0 and not v.ap.vehicle.armed, timeout_s)
            # the RTL item is reported reached after the vehicle has disarmed: give its message time to arrive
            g.wait_state(lambda: len(items) - 1 in g.reached, 5.0)
            res["reached"] = sorted(set(g.reached))
            res["modes_seen"] = list(g.modes)
            res["home_error_m"] = round(v.home_distance_m(), 3)
            res["frames_taken"] = v.ap.camera.frames_taken
        finally:
            g.close()
    return res
