"""MAVProxy as it comes (the dev extra), driven at its prompt like a person would: it sees a PX4 vehicle (Hold on
connect, a fence that is not breached, the served parameters, no MAVFTP wait), loads a mission file, arms,
switches to Mission, then to RTL, and the vehicle lands at home."""

import pymavlink  # noqa: F401 - required: a missing install must fail, not skip

from flightsim.benchmarks.gcs_flights import mavproxy_mission  # noqa: E402


def test_mavproxy_loads_flies_and_returns_a_mission(tmp_path):
    res = mavproxy_mission(tmp_path, speedup=10.0)
    out = "\n".join(res["transcript"])
    steps = res["steps"]
    assert steps["params"] >= 10, out  # from PARAM_REQUEST_LIST after the refused MAVFTP download
    assert steps["uploaded"] and steps["armed"], out
    assert steps["mission_by"] in ("mode", "long") and steps["rtl_by"] in ("mode", "long"), out
    assert steps["second_leg"] and steps["disarmed"], out
    assert res["mavproxy_mission_ok"] and res["home_error_m"] <= 1.0, (res["home_error_m"], out)
    said = res["said"]  # over the whole session: the transcript is its last 60 lines
    assert said["mode_loiter"] and not said["no_mode_mapping"] and not said["fence_breach"], (said, out)
