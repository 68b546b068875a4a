import numpy as np
from svc_helpers import mission_body

from planner.base import PlanContext
from service.safety import SafetyGate, point_box_distance, segment_hits_box

BBOX = np.array([[-4.0, -4.0, 0.0], [4.0, 4.0, 6.0]])
LIMITS = {"standoff_m": 3.0, "min_alt_m": 2.0, "max_alt_m": 40.0, "geofence_radius_m": 60.0}
C = np.array([0.0, 0.0, 3.0])


def _budget(max_path_m: float, start=None) -> PlanContext:
    """The path budget's referee, as a mission's planner holds it."""
    return PlanContext.from_bbox(BBOX, center=C, max_path_m=max_path_m, start_position=start)


def test_view_inside_the_target_is_pushed_out_to_the_standoff():
    g = SafetyGate(BBOX, np.zeros(3), LIMITS, _budget(1000))
    v = g.check(np.array([20.0, 0, 5]), np.array([1.0, 0.5, 4.0]), 0.0, C)
    assert v.ok and v.adjusted and point_box_distance(v.position, BBOX) >= 3.0 - 1e-9


def test_leg_through_the_target_gets_a_detour_over_it():
    g = SafetyGate(BBOX, np.zeros(3), LIMITS, _budget(1000))
    a, b = np.array([-20.0, 0, 5]), np.array([20.0, 0, 5])
    v = g.check(a, b, 0.0, C)
    assert v.ok and len(v.via) == 2
    legs = [a, *v.via, v.position]
    grown = np.stack([BBOX[0] - 3.0, BBOX[1] + 3.0])
    assert not any(segment_hits_box(p, q, grown) for p, q in zip(legs[:-1], legs[1:], strict=False))


def test_altitude_geofence_and_path_budget():
    g = SafetyGate(BBOX, np.zeros(3), LIMITS, _budget(100))
    v = g.check(None, np.array([20.0, 0, 100.0]), 0.0, C)
    assert v.ok and v.position[2] == 40.0  # clamped to max_alt above home
    assert not g.check(None, np.array([80.0, 0, 10.0]), 0.0, C).ok  # outside the geofence
    assert not g.check(np.array([-20.0, 0, 5]), np.array([20.0, 20, 5]), 90.0, C).ok  # over the path budget


def test_the_gate_counts_the_path_as_the_planner_does():
    """One referee: the gate's leg is the planner context's (around the target on the shell), not the
    straight chord, and its first leg is the context's straight one from the start."""
    home = np.array([0.0, -30.0, 0.0])
    ctx = _budget(1000, start=home)
    g = SafetyGate(BBOX, home, LIMITS, ctx)
    a, b = np.array([-20.0, 0, 5]), np.array([20.0, 0, 5])
    v = g.check(a, b, 0.0, C)
    assert v.ok and v.leg_m == ctx.leg_m(ctx.viewpoint_of(a), ctx.viewpoint_of(b))
    assert v.leg_m > np.linalg.norm(b - a)  # the arc, not the chord
    first = g.check(None, b, 0.0, C)
    assert first.leg_m == ctx.leg_m(None, ctx.viewpoint_of(b)) == np.linalg.norm(b - home)
    tight = SafetyGate(BBOX, home, LIMITS, _budget(v.leg_m + 10.0, start=home))
    assert tight.check(a, b, 10.0, C).ok and not tight.check(a, b, 10.5, C).ok


def test_footprint_target_and_every_view_is_safe(client):
    fp = [{"lat_deg": 47.39765, "lon_deg": 8.54550}, {"lat_deg": 47.39765, "lon_deg": 8.54570},
          {"lat_deg": 47.39780, "lon_deg": 8.54570}]
    body = mission_body(target={"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0, "height_m": 6.0,
                                "footprint": fp}, planner="random", budget={"max_views": 8, "max_path_m": 5000})
    m = client.post("/v1/missions", json=body).json()
    lo, hi = np.asarray(m["target"]["bbox_enu"])
    assert 14 < hi[0] - lo[0] < 17 and 15 < hi[1] - lo[1] < 18  # ~15 m × ~17 m
    from svc_helpers import fly

    v0 = client.post(f"/v1/missions/{m['id']}/start").json()["next_view"]
    views = [v0] + [r["next_view"] for r in fly(client, m["id"], 8) if r["next_view"]]
    bbox = np.asarray(m["target"]["bbox_enu"])
    for v in views:
        assert point_box_distance(np.asarray(v["enu"]), bbox) >= m["safety"]["standoff_m"] - 1e-6
        assert m["safety"]["min_alt_m"] - 1e-6 <= v["rel_alt_m"] <= m["safety"]["max_alt_m"] + 1e-6
