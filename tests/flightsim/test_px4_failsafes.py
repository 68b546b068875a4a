"""The vehicle's own failsafes, as a pymavlink ground station sees them: a battery at its critical level and a
geofence crossed each bring the vehicle home (RTL in the decoded heartbeat, a STATUSTEXT saying why, landed at
home); and the units behind them without a socket."""

import math

import pymavlink  # noqa: F401 - required: a missing install must fail, not skip
from pymavlink import mavutil  # noqa: E402

from flightsim.autopilot import px4_modes  # noqa: E402
from flightsim.autopilot.battery import CHARGE_CRITICAL, CHARGE_EMERGENCY, CHARGE_LOW, CHARGE_OK, Battery  # noqa: E402
from flightsim.autopilot.failsafe import BatteryFailsafe, Geofence  # noqa: E402
from flightsim.benchmarks.gcs_clients import PymavlinkGcs, VehicleThread  # noqa: E402
from flightsim.benchmarks.gcs_flights import CMD_ARM, _leg_items  # noqa: E402
from flightsim.benchmarks.ports import free_udp_ports  # noqa: E402


def _fly_until_home(prepare, legs, speedup=10.0, timeout_s=40.0):
    port, = free_udp_ports(1)
    with VehicleThread(connect=f"udpout://127.0.0.1:{port}", speedup=speedup) as v:
        g = PymavlinkGcs(port)
        try:
            g.identity()
            assert g.upload(_leg_items(v.ap.home, legs, 10.0)) == 0
            prepare(v, g)
            assert g.command(CMD_ARM, 1) == 0 and g.set_mode("MISSION") == 0
            landed = g.wait_state(lambda: not v.ap.vehicle.armed and v.ap.vehicle.state.on_ground, timeout_s)
            g.pump(0.5)
            return v, g, landed, v.home_distance_m()
        finally:
            g.close()


def test_battery_critical_returns_home():
    def prepare(v, g):
        assert g.param_set("BAT1_CAPACITY", 3000.0).param_value == 3000.0
        assert math.isclose(g.param_set("BAT_EMERGEN_THR", 0.03).param_value, 0.03, rel_tol=1e-6)
        v.ap.battery.consumed_mah = 0.915 * 3000.0  # a pack inserted at 8.5 %: low already, critical soon

    v, g, landed, home_m = _fly_until_home(prepare, [(0.0, 60.0), (60.0, 60.0), (60.0, 0.0)])
    assert landed and home_m <= 1.0, (home_m, v.ap.events[-8:])
    assert "RTL" in g.modes and g.modes.index("RTL") > g.modes.index("MISSION"), g.modes
    assert any(t.startswith("Battery low") for t in g.texts), g.texts
    assert any(t.startswith("Battery critical") for t in g.texts), g.texts
    assert v.ap.current_seq < 3  # the mission was cut short
    assert g.last["BATTERY_STATUS"].charge_state >= CHARGE_CRITICAL


def test_geofence_breach_returns_home():
    def prepare(v, g):
        assert g.param_set("GF_MAX_HOR_DIST", 25.0).param_value == 25.0  # after the upload: the fence is lower now

    v, g, landed, home_m = _fly_until_home(prepare, [(0.0, 45.0)])
    assert landed and home_m <= 1.0, (home_m, v.ap.events[-8:])
    assert "RTL" in g.modes, g.modes
    assert any("Geofence breached" in t for t in g.texts), g.texts
    assert any("failsafe: Geofence" in e for e in v.ap.events)


def test_px4_mode_encoding_round_trips_through_pymavlink():
    for ours, theirs in (("HOLD", "LOITER"), ("READY", "LOITER"), ("TAKEOFF", "TAKEOFF"), ("MISSION", "MISSION"),
                         ("RTL", "RTL"), ("LAND", "LAND")):
        hb = px4_modes.heartbeat(ours, armed=True)
        assert mavutil.interpret_px4_mode(hb["base_mode"], hb["custom_mode"]) == theirs
        assert hb["base_mode"] & 128 and hb["base_mode"] & 1  # armed, custom mode enabled
        base, main, sub = mavutil.px4_map[theirs]
        if ours != "READY":
            assert px4_modes.mode_from_px4(main, sub) == ours
            assert px4_modes.mode_from_set_mode(base, (sub << 24) | (main << 16))[0] == ours
    assert px4_modes.heartbeat("READY", armed=False)["base_mode"] & 128 == 0
    base, main, sub = mavutil.px4_map["POSCTL"]
    assert px4_modes.mode_from_px4(main, sub) is None


def test_battery_failsafe_and_geofence_units():
    b = Battery(capacity_mah=1000.0)
    states = []
    for _ in range(100):
        b.drain(29.7, 3.6)  # 30 A for 3.6 s: 30 mAh, 3 % a step
        states.append(b.charge_state)
    assert states[0] == CHARGE_OK and CHARGE_LOW in states and states[-1] == CHARGE_EMERGENCY
    assert b.remaining == 0.0 and b.voltage_v < 14.5

    fs = BatteryFailsafe(action=3)
    assert fs.check(CHARGE_LOW, 14.0, True, True, "MISSION") == (None, "Battery low: 14% left")
    mode, text = fs.check(CHARGE_CRITICAL, 6.0, True, True, "MISSION")
    assert mode == "RTL" and "returning" in text
    assert fs.check(CHARGE_CRITICAL, 5.5, True, True, "RTL") is None  # once per level
    assert fs.check(CHARGE_EMERGENCY, 4.0, True, True, "RTL")[0] == "LAND"
    assert BatteryFailsafe(action=0).check(CHARGE_CRITICAL, 6.0, True, True, "MISSION")[0] is None
    assert BatteryFailsafe(action=2).check(CHARGE_CRITICAL, 6.0, True, True, "MISSION")[0] == "LAND"

    f = Geofence(max_hor_m=50.0, max_ver_m=30.0, action=3)
    assert f.check(40.0, 10.0, True, True, "MISSION") is None
    assert f.check(51.0, 10.0, True, True, "MISSION")[0] == "RTL"
    assert f.check(60.0, 10.0, True, True, "RTL") is None  # acts once while outside
    assert f.check(10.0, 10.0, True, True, "HOLD") is None and not f.breached  # back inside: re-armed
    assert f.check(10.0, 31.0, True, True, "HOLD")[0] == "RTL"  # the ceiling
    assert Geofence(0.0, 0.0, 3).enabled is False and math.isfinite(f.max_hor_m)
