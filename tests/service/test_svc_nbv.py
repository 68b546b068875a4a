"""A mission created with the defaults flies the model-based nbv planner in the inspection envelope: its views
keep the standoff, look level at the walls or face the patch of wall they were aimed at, go round the target
from what its depth has shown, and report the planner's live coverage estimate."""

from __future__ import annotations

import math

import numpy as np
from helpers import box_depth
from svc_helpers import INTR, TARGET, post_frame, textured

from conventions.camera import look_at_pose
from conventions.frames import Frame

BOX = np.array([[-4.0, -4.0, 0.0], [4.0, 4.0, 6.0]])  # the target's bounds in the mission's ENU frame


def _pose(view: dict) -> np.ndarray:
    """The camera the view asks for: at its ENU position, heading yaw_deg (compass), pitched gimbal_pitch_deg."""
    h, p = math.radians(view["yaw_deg"]), math.radians(view["gimbal_pitch_deg"])
    fwd = np.array([math.sin(h) * math.cos(p), math.cos(h) * math.cos(p), math.sin(p)])
    pos = np.asarray(view["enu"], float)
    return look_at_pose(pos, pos + fwd)


def _box_frame(view: dict, seed: int) -> Frame:
    """What a depth camera at the view sees of the box (slab test), thinned to the sparse returns a drone
    carries (every 3rd pixel)."""
    pose = _pose(view)
    depth = box_depth(BOX, pose, INTR)
    sparse = np.zeros_like(depth)
    sparse[::3, ::3] = depth[::3, ::3]
    return Frame(rgb=textured(seed), depth=None, pose=pose, intrinsics=INTR, sparse_depth=sparse,
                 timestamp=float(seed))


def _box_distance(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.maximum(0.0, np.maximum(BOX[0] - p, p - BOX[1]))))


def test_default_mission_flies_nbv_round_the_box_in_the_inspection_envelope(client):
    body = {"name": "box", "budget": {"max_views": 10, "max_path_m": 2000}, "intrinsics": INTR.to_dict(),
            "target": dict(TARGET)}
    r = client.post("/v1/missions", json=body)
    assert r.status_code == 201, r.text
    m = r.json()
    assert (m["planner"], m["envelope"], m["gsd_m"]) == ("nbv", "inspection", 0.05)
    mid = m["id"]
    assert client.post(f"/v1/missions/{mid}/start").status_code == 200
    views, estimates = [], []
    for i in range(12):
        view = client.get(f"/v1/missions/{mid}/next-view").json()["view"]
        if view is None:
            break
        views.append(view)
        estimates.append(view["coverage_estimate"])
        res = post_frame(client, mid, _box_frame(view, i), {"mission_seq": i})
        assert res.status_code == 200, res.text
        if res.json()["done"]:
            break
    assert len(views) >= 6
    standoff = m["safety"]["standoff_m"]
    for v in views:
        p = np.asarray(v["enu"])
        assert _box_distance(p) >= standoff - 0.05, v
        if v["look_enu"] is not None:
            # aimed from the model at a patch of the box's surface, and the commanded camera faces it
            q = np.asarray(v["look_enu"])
            assert _box_distance(q) < 0.5 and np.all(q >= BOX[0] - 0.5) and np.all(q <= BOX[1] + 0.5), v
            axis = _pose(v)[:3, 2]
            assert np.dot(axis, (q - p) / np.linalg.norm(q - p)) > math.cos(math.radians(1.0)), v
        elif p[2] <= BOX[1, 2]:  # beside the walls the camera looks level at them, not down at the centre
            assert abs(v["gimbal_pitch_deg"]) < 1.0, v
    assert any(v["look_enu"] is not None for v in views)  # the planner aims some views from its model
    # it goes round: views on at least three sides of the box
    sides = {int(((math.degrees(v["azimuth_rad"]) + 45) % 360) // 90) for v in views}
    assert len(sides) >= 3
    assert all(e is not None and 0.0 <= e <= 1.0 for e in estimates[1:])
    got = client.get(f"/v1/missions/{mid}").json()
    assert got["coverage_estimate"] is not None and got["coverage_estimate"] > estimates[1]


def test_gsd_and_envelope_are_checked(client):
    base = {"budget": {"max_views": 5}, "intrinsics": INTR.to_dict(), "target": dict(TARGET)}
    for bad, field in (({"gsd_m": 0.0}, "gsd_m"), ({"gsd_m": "fine"}, "gsd_m"), ({"envelope": "orbit"}, "envelope")):
        r = client.post("/v1/missions", json={**base, **bad})
        assert r.status_code == 422 and field in r.text, r.text
    r = client.post("/v1/missions", json={**base, "envelope": "thesis", "planner": "orbit"})
    assert r.status_code == 201 and r.json()["envelope"] == "thesis"
