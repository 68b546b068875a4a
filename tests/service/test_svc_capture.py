"""Frames answer views: a frame taken away from the view it answers is stored but flagged stale and not
counted; the flown plan lists where photos were taken beside the proposed views; the reconstruction's
coverage estimate counts only the sides that were photographed."""

import json
import math

import numpy as np
from svc_helpers import fly, frame_at, mission_body, post_frame, wait_reconstruction

from service.recon import azimuth_coverage


def _off(view: dict, dx: float) -> dict:
    return {**view, "enu": [view["enu"][0] + dx, view["enu"][1], view["enu"][2]]}


def test_frame_away_from_its_view_is_stale_and_not_counted(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    v0 = client.post(f"/v1/missions/{mid}/start").json()["next_view"]
    # taken 6 m from the pending view (a vehicle that fired on its way there): answered, flagged, not counted
    r = post_frame(client, mid, frame_at(_off(v0, 6.0), 0), {"mission_seq": 0})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["stale"] is True and abs(res["capture_error_m"] - 6.0) < 1e-6
    assert res["next_view"] == v0 and res["done"] is False and res["accepted"] is False
    m = client.get(f"/v1/missions/{mid}").json()
    assert m["frames"] == 0 and m["next_view"] == v0
    # within the tolerance (2 m by default): this one is the view's frame
    r = post_frame(client, mid, frame_at(_off(v0, 1.0), 1), {"mission_seq": 1}).json()
    assert r["stale"] is False and abs(r["capture_error_m"] - 1.0) < 1e-6 and r["next_view"]["seq"] == v0["seq"] + 1
    assert client.get(f"/v1/missions/{mid}").json()["frames"] == 1
    frames = client.get(f"/v1/missions/{mid}/frames").json()["frames"]
    assert [(f["seq"], f["stale"], f["view_seq"]) for f in frames] == [(0, True, None), (1, False, v0["seq"])]
    # the stale frame got no perception: nothing of it is fused
    assert "completed" not in frames[0]["files"] and "completed" in frames[1]["files"]
    events = client.get(f"/v1/missions/{mid}/events?follow=false").text
    assert "event: stale_frame" in events


def test_flown_plan_lists_where_photos_were_taken(client):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    v0 = client.post(f"/v1/missions/{mid}/start").json()["next_view"]
    r = post_frame(client, mid, frame_at(_off(v0, 1.5), 0), {"mission_seq": 0}).json()
    fly(client, mid, 5)
    plan = json.loads(client.get(f"/v1/missions/{mid}/plan?include=flown").text)
    caps = plan["captures"]
    assert [c["frame_seq"] for c in caps] == [0, 1, 2] and not any(c["stale"] for c in caps)
    first = caps[0]
    assert first["view_seq"] == v0["seq"] and first["proposed"]["enu"] == v0["enu"]
    assert np.allclose(first["taken"]["enu"], _off(v0, 1.5)["enu"])
    assert abs(first["capture_error_m"] - 1.5) < 1e-6 and r["capture_error_m"] == first["capture_error_m"]
    assert first["taken"]["lat_deg"] != first["proposed"]["lat_deg"] or first["taken"]["lon_deg"] != \
        first["proposed"]["lon_deg"]


def _reconstruct(client, mid: str) -> dict:
    assert client.post(f"/v1/missions/{mid}/reconstruction", json={"voxel_size_m": 0.25}).status_code == 202
    return wait_reconstruction(client, mid)


def test_coverage_estimate_of_three_positions_is_not_full(client):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 3)
    j = _reconstruct(client, mid)
    assert j["state"] == "completed", j
    frames = client.get(f"/v1/missions/{mid}/frames").json()["frames"]
    az = sorted(math.atan2(f["position_enu"][1], f["position_enu"][0]) for f in frames)
    # three cameras see at most 3 × (90° + one 10° sector) of the circumference
    assert len(az) == 3 and 0.0 < j["metrics"]["coverage_estimate"] <= 3 * 100 / 360


def test_azimuth_coverage_counts_photographed_sides():
    ring = np.array([[10 * math.cos(a), 10 * math.sin(a), 1.0] for a in np.linspace(0, 2 * math.pi, 720,
                                                                                       endpoint=False)])
    center = np.zeros(3)
    one = np.array([[30.0, 0.0, 10.0]])
    around = np.array([[30 * math.cos(a), 30 * math.sin(a), 10.0] for a in np.linspace(0, 2 * math.pi, 8,
                                                                                         endpoint=False)])
    assert azimuth_coverage(ring, center, one) <= 100 / 360
    assert azimuth_coverage(ring, center, around) == 1.0
    assert azimuth_coverage(ring[:10], center, around) < 0.1  # photographed, but no surface there
