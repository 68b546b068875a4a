"""The HTTP edge: bad numbers are 422s naming their field (never 500s), 5xx are counted, the frame meta may be
uploaded as a file, 405s list every method of the path, a new mission's reconstruction resource exists."""

from __future__ import annotations

import dataclasses
import json

import pytest
from fastapi.testclient import TestClient
from svc_helpers import frame_at, mission_body, post_frame

from conventions.wire import encode_frame
from service.app import create_app


def _json_post(client, path: str, text: str):
    return client.post(path, content=text, headers={"content-type": "application/json"})


def _field(resp) -> list:
    """The 422's first loc; the body must be JSON at all (a NaN echoed back made it a 500)."""
    assert resp.status_code == 422, (resp.status_code, resp.text[:300])
    return [str(x) for x in resp.json()["detail"][0]["loc"]]


@pytest.fixture
def lax_client(settings):
    """A client that shows a server error as the 500 a user gets, instead of raising it in the test."""
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_target_numbers_are_422_naming_the_field(lax_client, bad):
    for field in ("radius_m", "lat_deg", "height_m"):
        body = mission_body()
        body["target"][field] = "@"
        r = _json_post(lax_client, "/v1/missions", json.dumps(body).replace('"@"', bad))
        assert _field(r) == ["body", "target", field]


def test_bad_numbers_in_frames_events_and_reconstruction(lax_client):
    c = lax_client
    mid = c.post("/v1/missions", json=mission_body()).json()["id"]
    assert c.post(f"/v1/missions/{mid}/start").status_code == 200
    r = _json_post(c, f"/v1/missions/{mid}/reconstruction", '{"reference_offset_enu": [NaN, 0, 0]}')
    assert _field(r) == ["body", "reference_offset_enu", "0"]
    r = _json_post(c, f"/v1/missions/{mid}/reconstruction", '{"reference_offset_enu": [1e999, 0, 0]}')
    assert _field(r)[:2] == ["body", "reference_offset_enu"]
    # an integer past SQLite's 64-bit range: OverflowError at the query before
    r = c.get(f"/v1/missions/{mid}/events", params={"after": str(10**29), "follow": "false"})
    assert _field(r) == ["query", "after"]
    view = c.get(f"/v1/missions/{mid}/next-view").json()["view"]
    frame = frame_at(view, seed=0)
    for seq in (1e30, 10**30):
        assert _field(post_frame(c, mid, frame, {"mission_seq": seq})) == ["body", "meta", "mission_seq"]
    pose = frame.pose.copy()
    pose[0, 3] = 1e300
    assert _field(post_frame(c, mid, dataclasses.replace(frame, pose=pose)))[:3] == ["body", "meta", "pose"]
    files, data = encode_frame(frame, {})
    r = c.post(f"/v1/missions/{mid}/frames", files=files, data={"meta": data["meta"].replace(
        '"timestamp": 0.0', '"timestamp": NaN')})
    assert _field(r)[:2] == ["body", "meta"]
    # none of it was a server error, and the mission still takes a good frame
    assert post_frame(c, mid, frame, {"mission_seq": 0}).status_code == 200
    assert 'status="5' not in c.get("/metrics").text


def test_server_errors_are_counted_by_route(settings):
    app = create_app(settings)

    @app.get("/v1/boom/{n}")
    def boom(n: int):  # a route that fails like a bug would: the counter must see what the user saw
        return 1 // (n - n)

    with TestClient(app, raise_server_exceptions=False) as c:
        assert c.get("/v1/boom/3").status_code == 500
        assert c.get("/v1/boom/4").status_code == 500
        metrics = c.get("/metrics").text
    assert 'uavscan_http_server_errors_total{route="/v1/boom/{n}",status="500"} 2.0' in metrics
    assert 'uavscan_http_requests_total{method="GET",status="500"} 2.0' in metrics


def test_meta_uploaded_as_a_file_is_accepted(client):
    """docs/service.md's `curl -F meta=@meta.json` sends the meta as a file part."""
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    view = client.get(f"/v1/missions/{mid}/next-view").json()["view"]
    files, data = encode_frame(frame_at(view, seed=1), {"mission_seq": 0})
    files["meta"] = ("meta.json", data["meta"].encode(), "application/json")
    r = client.post(f"/v1/missions/{mid}/frames", files=files)
    assert r.status_code == 200, r.text
    assert r.json()["seq"] == 0
    # a meta that is not JSON names the part and says nothing of upload objects
    files["meta"] = ("meta.json", b"{not json", "application/json")
    r = client.post(f"/v1/missions/{mid}/frames", files=files)
    assert _field(r) == ["body", "meta"] and "UploadFile" not in r.text and "not valid JSON" in r.text


def test_frames_to_a_mission_not_started_are_409(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    r = client.post(f"/v1/missions/{mid}/frames", files={"rgb": ("x.png", b"")}, data={"meta": ""})
    assert r.status_code == 409 and "start" in r.json()["detail"]


def test_405_lists_every_method_of_the_path(client):
    r = client.request("PATCH", "/v1/missions")
    assert r.status_code == 405
    assert sorted(x.strip() for x in r.headers["allow"].split(",")) == ["GET", "POST"]
    r = client.request("PATCH", "/v1/missions/from-detection")  # not /v1/missions/{mission_id}'s methods
    assert r.status_code == 405 and r.headers["allow"] == "POST"


def test_target_without_a_size_is_invalid_in_the_schema_too(client):
    schema = client.get("/openapi.json").json()["components"]["schemas"]["ExplicitTarget"]
    assert {tuple(a["required"]) for a in schema["anyOf"]} == {("radius_m",), ("footprint",)}
    body = mission_body()
    del body["target"]["radius_m"]
    assert _field(client.post("/v1/missions", json=body)) == ["body", "target"]


def test_new_mission_has_an_empty_reconstruction(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    r = client.get(f"/v1/missions/{mid}/reconstruction")
    assert r.status_code == 200 and r.json()["state"] == "none" and r.json()["id"] is None


def test_link_position_comes_with_its_enu(client, settings):
    """The dashboard draws the vehicle from link.position_enu: the server converts with conventions.geo."""
    import numpy as np

    from conventions.geo import enu_to_geodetic
    from service.db import Database, Mission

    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    origin = client.get(f"/v1/missions/{mid}").json()["target"]["origin"]
    want = np.array([120.0, -340.0, 25.0])
    lat, lon, alt = enu_to_geodetic(want, origin)
    db = Database(settings.resolved_database_url())
    with db.session() as s:  # what the vehicle task stores from telemetry
        s.get(Mission, mid).link = {"url": "udpin://0.0.0.0:14540", "state": "flying", "detail": "",
                                    "position": {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}}
    db.dispose()
    link = client.get(f"/v1/missions/{mid}").json()["link"]
    assert np.allclose(link["position_enu"], want, atol=1e-3)
    assert np.allclose(client.get("/v1/missions").json()["missions"][0]["link"]["position_enu"], want, atol=1e-3)


def test_pose_schema_states_the_last_row_the_server_checks(client):
    """The committed schema's last pose row holds exactly the server's bounds: a row on them is accepted, one
    just past them (or a rotation of determinant 2, which no schema can state) is a 422 naming meta.pose."""
    from service.openapi_doc import PATH

    pose_schema = json.loads(PATH.read_text())["components"]["schemas"]["FrameMeta"]["properties"]["pose"]
    last = [(e["minimum"], e["maximum"]) for e in pose_schema["prefixItems"][3]["prefixItems"]]
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    view = client.get(f"/v1/missions/{mid}/next-view").json()["view"]
    frame = frame_at(view, seed=0)
    for i, (lo, hi) in enumerate(last):
        for edge, ok in ((lo, True), (hi, True), (hi + 1e-5, False), (lo - 1e-5, False)):
            pose = frame.pose.copy()
            pose[3, i] = edge
            r = post_frame(client, mid, dataclasses.replace(frame, pose=pose))
            if ok:
                assert r.status_code == 200, (i, edge, r.text)
            else:
                assert _field(r)[:3] == ["body", "meta", "pose"], (i, edge)
    pose = frame.pose.copy()
    pose[:3, 0] *= 2.0
    assert _field(post_frame(client, mid, dataclasses.replace(frame, pose=pose)))[:3] == ["body", "meta", "pose"]
