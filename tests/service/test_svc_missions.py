import math

import numpy as np
import pytest
from svc_helpers import INTR, fly, frame_at, mission_body, post_frame


def test_create_start_fly_to_budget(client):
    r = client.post("/v1/missions", json=mission_body())
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["state"] == "created" and m["target"]["source"] == "explicit"
    assert m["target"]["bbox_enu"] == [[-4.0, -4.0, 0.0], [4.0, 4.0, 6.0]]
    mid = m["id"]
    r = client.post(f"/v1/missions/{mid}/start")
    assert r.status_code == 200, r.text
    v0 = r.json()["next_view"]
    assert v0 is not None and v0["safety"]["ok"]
    # the view looks at the target: heading from the view towards the origin, gimbal pitched down by elevation
    e, n = v0["enu"][0], v0["enu"][1]
    want_heading = (math.degrees(math.atan2(-e, -n))) % 360.0
    assert abs((v0["yaw_deg"] - want_heading + 180) % 360 - 180) < 1.0
    assert v0["gimbal_pitch_deg"] == -math.degrees(v0["elevation_rad"])
    assert abs(v0["lat_deg"] - 47.3977) < 0.01 and v0["alt_m"] > 488.0
    results = fly(client, mid, 20)
    assert len(results) == 6
    assert results[-1]["done"] and results[-1]["mission_state"] == "completed"
    assert results[0]["accepted"] and results[0]["utility"] > 0
    assert all(r["next_view"] is not None for r in results[:-1])
    got = client.get(f"/v1/missions/{mid}").json()
    assert got["frames"] == 6 and got["state"] == "completed" and got["path_m"] > 0
    # a finished mission takes no more frames
    r = post_frame(client, mid, frame_at(v0, 99))
    assert r.status_code == 409
    frames = client.get(f"/v1/missions/{mid}/frames").json()["frames"]
    assert [f["seq"] for f in frames] == list(range(6))
    img = client.get(f"/v1/missions/{mid}/frames/0/completed.png")
    assert img.status_code == 200 and img.content[:4] == b"\x89PNG"


def test_retry_with_same_mission_seq_is_idempotent(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    v = client.post(f"/v1/missions/{mid}/start").json()["next_view"]
    f = frame_at(v, 1)
    a = post_frame(client, mid, f, {"mission_seq": 7}).json()
    b = post_frame(client, mid, f, {"mission_seq": 7}).json()
    assert b["duplicate"] and b["seq"] == a["seq"] and b["next_view"] == a["next_view"]
    assert client.get(f"/v1/missions/{mid}").json()["frames"] == 1


def test_bad_inputs(client):
    r = client.post("/v1/missions", json=mission_body(planner="nope"))
    assert r.status_code == 422 and "planner" in r.text
    r = client.post("/v1/missions", json=mission_body(target={"lat_deg": 1, "lon_deg": 2, "alt_m": 0,
                                                              "height_m": 5}))
    assert r.status_code == 422 and "radius_m" in r.text
    assert client.get("/v1/missions/ffffffffffffffff").status_code == 404
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    v = {"r_m": 15.0, "azimuth_rad": 0.0, "elevation_rad": 0.3,
         "enu": [15 * math.cos(0.3), 0.0, 15 * math.sin(0.3) + 3]}
    assert post_frame(client, mid, frame_at(v, 0)).status_code == 409  # not started
    client.post(f"/v1/missions/{mid}/start")
    # NaN pose
    f = frame_at(v, 0)
    f.pose[0, 0] = np.nan
    r = post_frame(client, mid, f)
    assert r.status_code == 422 and "pose" in r.text
    # image size not matching the intrinsics
    f = frame_at(v, 0)
    r = post_frame(client, mid, f, {"intrinsics": {**INTR.to_dict(), "width": 320, "height": 240}})
    assert r.status_code == 422 and "rgb" in r.text
    # oversize upload
    big = {"rgb": ("x.png", b"\0" * 2_100_000, "image/png")}
    r = client.post(f"/v1/missions/{mid}/frames", files=big, data={"meta": "{}"})
    assert r.status_code == 413
    # nothing was counted
    assert client.get(f"/v1/missions/{mid}").json()["frames"] == 0


def test_abort_and_delete(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    r = client.post(f"/v1/missions/{mid}/abort")
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert client.post(f"/v1/missions/{mid}/abort").status_code == 409
    assert client.post(f"/v1/missions/{mid}/start").status_code == 409
    assert client.get(f"/v1/missions/{mid}/next-view").json()["done"] is True
    assert client.delete(f"/v1/missions/{mid}").status_code == 204
    assert client.get(f"/v1/missions/{mid}").status_code == 404


def test_the_mission_path_is_the_planner_contexts_metric(client):
    """One referee of the budget: the mission's path is the planner context's (straight from home to the first
    view, then around the target on the shell between the frames), the measure the planner and the safety gate
    spend the budget in."""
    from conventions.camera import position_to_viewpoint
    from planner.base import travel_m

    m = client.post("/v1/missions", json=mission_body(budget={"max_views": 4, "max_path_m": 2000})).json()
    client.post(f"/v1/missions/{m['id']}/start")
    results = fly(client, m["id"], 10)
    assert len(results) == 4 and results[-1]["end_reason"] == "budget: max_views reached"
    got = client.get(f"/v1/missions/{m['id']}").json()
    c, lo = np.asarray(m["target"]["center_enu"]), np.asarray(m["target"]["bbox_enu"][0])
    home = np.array([c[0], c[1], lo[2]])  # no home given: the ground below the target centre
    frames = client.get(f"/v1/missions/{m['id']}/frames").json()["frames"]
    pos = [np.asarray(f["position_enu"]) for f in frames]
    vps = [position_to_viewpoint(c, p) for p in pos]
    arcs = [travel_m(c, a, b) for a, b in zip(vps[:-1], vps[1:], strict=True)]
    assert got["path_m"] == pytest.approx(float(np.linalg.norm(pos[0] - home)) + sum(arcs), rel=1e-9)
    chords = [float(np.linalg.norm(b - a)) for a, b in zip(pos[:-1], pos[1:], strict=True)]
    assert sum(arcs) > sum(chords)  # around the target, not through it
