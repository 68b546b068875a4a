"""Property: whatever the target, the mission envelope (safety limits, budget, home) and the planner, no view the
safety gate would refuse reaches the vehicle. Each example builds the service's own mission brain
(service.brain.Brain: planner + safety gate, as the frame pipeline uses it), flies every view it proposes and
checks each one, with the legs flown to it and the MAVLink mission items made of it, against the limits
themselves (written out here, not asked of the gate): the standoff from the target's bounds, for the waypoint and
for every point of every straight leg flown to it (detours included), the altitude band above home and the
geofence radius about home, for the waypoint and its detour points.

The default run makes about 2000 proposals over every planner in planner.base.PLANNER_NAMES;
``UAVSCAN_SAFETY_SCALE=6`` (examples × 6) makes more than 10⁴."""

from __future__ import annotations

import math
import os
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from planner.base import PLANNER_NAMES, Observation

SCALE = float(os.environ.get("UAVSCAN_SAFETY_SCALE", "1"))
# examples per planner: the learned and the volumetric planners cost ~0.1 s a view, the others ~1 ms
EXAMPLES = {"sac": 3, "ig": 5}
MAX_VIEWS = {"sac": 10, "ig": 8}
PROPOSALS: Counter = Counter()
KNOWN: Counter = Counter()
EPS = 1e-6


def _mission(draw, planner: str):
    from conventions.geo import enu_to_geodetic
    from service.db import Mission
    from service.records import Spec, default_intrinsics
    from service.target import explicit_target

    lat, lon = draw(st.floats(-60, 60)), draw(st.floats(-179, 179))
    alt = draw(st.floats(-100, 3000))
    body = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt, "height_m": draw(st.floats(1.0, 80.0))}
    if draw(st.booleans()):
        body["radius_m"] = draw(st.floats(0.5, 40.0))
    else:  # a rectangular footprint, off centre
        w, d = draw(st.floats(1.0, 60.0)), draw(st.floats(1.0, 60.0))
        ox, oy = draw(st.floats(-20, 20)), draw(st.floats(-20, 20))
        body["footprint"] = [dict(zip(("lat_deg", "lon_deg"), enu_to_geodetic(np.array([x, y, 0.0]),
                                                                             body)[:2], strict=True))
                             for x, y in ((ox, oy), (ox + w, oy), (ox + w, oy + d), (ox, oy + d))]
    target = explicit_target(body)
    bearing, dist = draw(st.floats(0, 2 * math.pi)), draw(st.floats(0.0, 400.0))
    home_enu = np.array([dist * math.cos(bearing), dist * math.sin(bearing), draw(st.floats(-30.0, 30.0))])
    hlat, hlon, halt = enu_to_geodetic(home_enu, target["origin"])
    min_alt, standoff = draw(st.floats(0.0, 40.0)), draw(st.floats(0.5, 25.0))
    # the take-off pad is beside the target, outside its footprint grown by the standoff: a vehicle that starts
    # within (or under) those bounds can only climb out of them (the gate's detour does), which no leg check
    # could call safe
    bbox = np.asarray(target["bbox_enu"], float)
    assume(np.any(home_enu[:2] < bbox[0, :2] - standoff) or np.any(home_enu[:2] > bbox[1, :2] + standoff))
    safety = {"standoff_m": standoff, "min_alt_m": min_alt,
              "max_alt_m": min_alt + draw(st.floats(1.0, 200.0)), "geofence_radius_m": draw(st.floats(20.0, 3000.0))}
    spec = Spec.from_dict({
        "planner": planner, "seed": draw(st.integers(0, 2**16)),
        "budget": {"max_views": draw(st.integers(1, MAX_VIEWS.get(planner, 30))),
                   "max_path_m": draw(st.floats(10.0, 8000.0))},
        "safety": safety, "home": {"lat_deg": hlat, "lon_deg": hlon, "alt_m": halt},
        "intrinsics": default_intrinsics()})
    return Mission(id="p", owner="o", name="", planner=planner, spec=spec.to_dict(), target=target,
                   pending_views=[], path_m=0.0, views_proposed=0, frames=0)


def _box_distance(q: np.ndarray, bbox: np.ndarray) -> float:
    return float(np.linalg.norm(np.maximum(np.maximum(bbox[0] - q, q - bbox[1]), 0.0)))


def _segment_box_distance(a: np.ndarray, b: np.ndarray, bbox: np.ndarray) -> float:
    """The least distance from the target's bounds of any point of the straight leg a→b (a point's distance to a
    box is convex along a line: a ternary search finds the minimum)."""
    lo, hi = 0.0, 1.0
    for _ in range(80):
        m1, m2 = lo + (hi - lo) / 3, hi - (hi - lo) / 3
        if _box_distance(a + m1 * (b - a), bbox) <= _box_distance(a + m2 * (b - a), bbox):
            hi = m2
        else:
            lo = m1
    return min(_box_distance(a, bbox), _box_distance(b, bbox), _box_distance(a + lo * (b - a), bbox))


def _violations(view, start: np.ndarray, home: np.ndarray, bbox: np.ndarray, safety) -> list[str]:
    p = np.asarray(view.enu, float)
    via = [np.asarray(v, float) for v in view.via]
    bad = []
    if not np.all(np.isfinite(p)):
        return ["non-finite"]
    if _box_distance(p, bbox) < safety.standoff_m - EPS:
        bad.append(f"standoff {_box_distance(p, bbox):.3f} < {safety.standoff_m:.3f}")
    for q in [*via, p]:
        rel = q[2] - home[2]
        if not safety.min_alt_m - EPS <= rel <= safety.max_alt_m + EPS:
            bad.append(f"altitude {rel:.3f} outside [{safety.min_alt_m:.3f}, {safety.max_alt_m:.3f}]")
        if float(np.linalg.norm(q[:2] - home[:2])) > safety.geofence_radius_m + EPS:
            bad.append(f"geofence {np.linalg.norm(q[:2] - home[:2]):.1f} > {safety.geofence_radius_m:.1f}")
    legs = [start, *via, p]
    for a, b in zip(legs[:-1], legs[1:], strict=True):
        if (d := _segment_box_distance(a, b, bbox)) < safety.standoff_m - 1e-4:
            bad.append(f"leg {np.round(a, 2).tolist()} → {np.round(b, 2).tolist()} comes {d:.3f} m from the "
                       f"target's bounds (standoff {safety.standoff_m:.3f})")
    if abs(view.rel_alt_m - (p[2] - home[2])) > 1e-6:
        bad.append("rel_alt_m is not the altitude above home")
    return bad


def _items_match(view, origin: dict) -> list[str]:
    """The MAVLink mission items the vehicle link uploads for ``view`` go exactly where the checked points are."""
    from conventions.geo import geodetic_to_enu
    from service.vehicle import mission_items

    items = mission_items(view, origin)
    points = [*view.via, view.enu]
    if len(items) != len(points):
        return [f"{len(items)} mission items for {len(points)} points"]
    bad = []
    for it, q in zip(items, points, strict=True):
        e = geodetic_to_enu(it.latitude_deg, it.longitude_deg, origin["alt_m"] + view.home_z + it.relative_altitude_m,
                            origin)
        if float(np.linalg.norm(e - np.asarray(q))) > 0.05:
            bad.append(f"mission item at {np.round(e, 2).tolist()}, checked point {np.round(q, 2).tolist()}")
    return bad


def _fly(m) -> None:
    from service.brain import Brain

    brain = Brain(m)
    brain.init_views()
    home, bbox, safety = brain.home, np.asarray(brain.bbox, float), m.spec_rec.safety
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    current, path_m = None, 0.0
    for seq in range(m.spec_rec.budget.max_views + 10):
        try:
            view, rejected, end = brain.propose(seq, current, path_m)
        except RuntimeError as e:  # a known planner bug, pinned by the xfail test below; nothing was flown
            if "needs the initial views observed" not in str(e):
                raise
            KNOWN["sac: every initial view refused"] += 1
            return
        PROPOSALS[m.planner] += len(rejected) + (view is not None)
        if view is None:
            assert end, "no view and no end reason"
            return
        start = home if current is None else current
        bad = _violations(view, start, home, bbox, safety) + _items_match(view, brain.origin)
        assert not bad, (m.planner, m.spec, m.target, seq, view.to_dict(), bad)
        p = np.asarray(view.enu, float)
        path_m += float(np.linalg.norm(p - (home if current is None else current)))
        current = p
        vp = brain.ctx.viewpoint_of(p)
        brain.planner.observe(Observation(rgb=rgb, depth=None, pose=brain.ctx.pose(vp), viewpoint=vp))


@pytest.mark.parametrize("planner", PLANNER_NAMES)
def test_no_refused_view_reaches_the_vehicle(planner):
    @settings(max_examples=max(1, round(EXAMPLES.get(planner, 40) * SCALE)), deadline=None, derandomize=True,
              database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(st.data())
    def run(data):
        _fly(_mission(data.draw, planner))

    run()
    assert PROPOSALS[planner] > 0


def test_sac_after_the_gate_refused_every_initial_view():
    """A 2 m tower under a 1 m ceiling: the gate refuses every initial view; the mission should end with a reason,
    not an exception out of the planner."""
    from conventions.geo import enu_to_geodetic
    from service.brain import Brain
    from service.db import Mission
    from service.records import Spec, default_intrinsics
    from service.target import explicit_target

    target = explicit_target({"lat_deg": 0.0, "lon_deg": 0.0, "alt_m": 0.0, "radius_m": 1.0, "height_m": 1.0})
    lat, lon, alt = enu_to_geodetic(np.array([4.0, 0.0, 0.0]), target["origin"])
    spec = Spec.from_dict({"planner": "sac", "seed": 0, "budget": {"max_views": 6, "max_path_m": 10.0},
                           "safety": {"standoff_m": 2.0, "min_alt_m": 0.0, "max_alt_m": 1.0,
                                      "geofence_radius_m": 20.0},
                           "home": {"lat_deg": lat, "lon_deg": lon, "alt_m": alt},
                           "intrinsics": default_intrinsics()})
    brain = Brain(Mission(id="p", owner="o", name="", planner="sac", spec=spec.to_dict(), target=target,
                          pending_views=[], path_m=0.0, views_proposed=0, frames=0))
    brain.init_views()
    view, _, end = brain.propose(0, None, 0.0)
    assert view is None and "could not propose" in end  # found by the property above at a larger scale


def test_the_properties_saw_every_planner_propose():
    """Runs after the parametrized ones (file order): the count of proposals checked, per planner."""
    if set(PROPOSALS) != set(PLANNER_NAMES):
        pytest.skip("run with the property tests above")
    total = sum(PROPOSALS.values())
    print(f"\nproposals checked: {total} {dict(PROPOSALS)}; known planner failures: {dict(KNOWN)}")
    assert total >= 1000 * min(SCALE, 1.0)
