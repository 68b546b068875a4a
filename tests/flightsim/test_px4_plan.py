"""The service's own QGroundControl `.plan` export (service.plan_export.build_plan, not the running service),
uploaded item by item through pymavlink's mission protocol and flown: every item reached, one photo per view,
its RTL item lands the vehicle at home."""

import json

import pymavlink  # noqa: F401 - required: a missing install must fail, not skip

from conventions.geo import DEFAULT_HOME, GeoPoint, LocalFrame  # noqa: E402
from flightsim.benchmarks.gcs_flights import plan_flight  # noqa: E402
from flightsim.benchmarks.link import synthetic_render  # noqa: E402
from service.plan_export import build_plan, dumps_plan  # noqa: E402


def _views(home: GeoPoint) -> list[dict]:
    local = LocalFrame(home)
    out = []
    for e, n, yaw in ((0.0, 20.0, 0.0), (15.0, 20.0, 90.0), (15.0, 5.0, 180.0)):
        g = local.to_geodetic((e, n, 0.0))
        out.append({"lat_deg": g.lat_deg, "lon_deg": g.lon_deg, "rel_alt_m": 9.0, "yaw_deg": yaw,
                    "gimbal_pitch_deg": -20.0})
    out[1]["via_geo"] = [{**out[0], "rel_alt_m": 12.0}]  # a detour point, as the safety gate adds them
    return out


def test_service_plan_export_uploaded_with_pymavlink_and_flown():
    home = GeoPoint(*DEFAULT_HOME)
    plan = json.loads(dumps_plan(build_plan({"lat_deg": home.lat_deg, "lon_deg": home.lon_deg,
                                             "alt_m": home.alt_m}, _views(home))))
    assert plan["mission"]["firmwareType"] == 12 and plan["mission"]["vehicleType"] == 2  # PX4, quadrotor
    res = plan_flight(plan, speedup=10.0, render_fn=synthetic_render)
    n = res["items"]
    assert res["upload"] == 0 and res["vehicle_items"] == n == 3 * 3 + 1 + 1, res  # views, detour, RTL
    assert res["arm"] == 0 and res["mission"] == 0, res
    assert res["landed"], res
    assert res["reached"] == list(range(n)), res
    assert res["frames_taken"] == 3, res
    assert res["home_error_m"] <= 1.0, res
    assert "MISSION" in res["modes_seen"] and "UNKNOWN" not in res["modes_seen"], res
