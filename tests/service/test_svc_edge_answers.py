"""One answer per kind of bad input, the same in the service, docs/service.md and the OpenAPI document: a body that
cannot be parsed is a 400, a bad field a 422 naming it; `Last-Event-ID` is validated as `?after` is; no 4xx body
carries an exception's class or a library's own words."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from svc_helpers import mission_body

from service.api.errors import public
from service.openapi_doc import PATH as OPENAPI

DOCS = Path(__file__).resolve().parents[2] / "docs" / "service.md"
PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8
INTERNAL = re.compile(r"[A-Z]\w*(Error|Exception)\b|NoneType|subscriptable|unpack|Traceback|object at 0x")


@pytest.mark.parametrize("body, ctype", [
    (b"{not json", "application/json"), (b'{"planner": "orbit",', "application/json"),
    (b"\xff\xfe", "application/json"), (json.dumps(mission_body()).encode(), "text/plain"),
])
def test_a_body_that_does_not_parse_is_a_400(client, body, ctype):
    r = client.post("/v1/missions", content=body, headers={"content-type": ctype})
    assert r.status_code == 400, (r.status_code, r.text)
    assert "detail" in r.json()


def test_a_json_body_with_a_bad_field_stays_a_422(client):
    r = client.post("/v1/missions", json=mission_body(budget={"max_views": "many"}))
    assert r.status_code == 422 and "max_views" in json.dumps(r.json())


def test_a_multipart_route_given_json_is_a_400_and_a_bad_part_a_422(client):
    r = client.post("/v1/missions/from-detection", json={"meta": {}})
    assert r.status_code == 400, r.text
    r = client.post("/v1/missions/from-detection", files={"rgb": ("rgb.png", PNG, "image/png")},
                    data={"meta": "{not json"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "meta"], r.text


def test_docs_and_openapi_say_400_for_an_unparseable_body():
    doc = json.loads(OPENAPI.read_text())
    for path, method in (("/v1/missions", "post"), ("/v1/missions/from-detection", "post"),
                         ("/v1/missions/{mission_id}/frames", "post"), ("/v1/reference-meshes/{name}", "put")):
        op = doc["paths"][path][method]
        assert "400" in op["responses"], (path, method)
        assert "not JSON" in op["responses"]["400"]["description"]
    text = " ".join(DOCS.read_text().split())
    assert "400 for a body that cannot be parsed at all" in text
    assert "(`meta` that is not JSON) is a 422" in text


@pytest.mark.parametrize("value", ["1e29", "-1", "abc", str(2**63), "1.5", ""])
def test_last_event_id_is_validated_as_after_is(client, value):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    by_query = client.get(f"/v1/missions/{mid}/events", params={"after": value, "follow": "false"})
    by_header = client.get(f"/v1/missions/{mid}/events?follow=false", headers={"Last-Event-ID": value})
    assert by_query.status_code == 422, by_query.text
    assert by_header.status_code == 422, by_header.text
    assert by_header.json()["detail"][0]["loc"] == ["header", "Last-Event-ID"]


def test_last_event_id_replays_after_it_and_wins_over_after(client):
    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    ids = [int(x) for x in re.findall(r"^id: (\d+)$", client.get(f"/v1/missions/{mid}/events?follow=false").text,
                                      re.M)]
    assert len(ids) >= 2
    r = client.get(f"/v1/missions/{mid}/events?follow=false&after=0", headers={"Last-Event-ID": str(ids[0])})
    assert r.status_code == 200
    assert [int(x) for x in re.findall(r"^id: (\d+)$", r.text, re.M)] == ids[1:]


@pytest.mark.parametrize("suffix", [".gltf", ".glb", ".ply", ".obj", ".stl", ".off"])
def test_a_mesh_that_does_not_parse_says_so_in_our_words(client, suffix):
    r = client.put(f"/v1/reference-meshes/x{suffix}", content=PNG,
                   headers={"content-type": "application/octet-stream"})
    assert r.status_code == 422, r.text
    msg = r.json()["detail"][0]["msg"]
    assert not INTERNAL.search(r.text), r.text
    assert msg.startswith("body: not ") and suffix in msg, msg


def test_a_frame_that_does_not_decode_says_so_in_our_words(client):
    from svc_helpers import INTR

    mid = client.post("/v1/missions", json=mission_body()).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    meta = {"intrinsics": INTR.to_dict(), "pose": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
    for rgb in (PNG, b"\xff\xd8\xff" + b"0" * 300, b"GIF89a" + b"\0" * 50):
        r = client.post(f"/v1/missions/{mid}/frames", files={"rgb": ("rgb.png", rgb, "image/png")},
                        data={"meta": json.dumps(meta)})
        assert r.status_code == 422, r.text
        assert not INTERNAL.search(r.text), r.text


def test_public_keeps_our_words_and_drops_python_s():
    assert public("body: not a readable .gltf mesh (TypeError: 'NoneType' object is not subscriptable)") \
        == "body: not a readable .gltf mesh"
    assert public("rgb: 'NoneType' object is not subscriptable") == "rgb: could not be read"
    assert public("body.target.radius_m: Input should be a finite number") \
        == "body.target.radius_m: Input should be a finite number"
    assert public("meta: not valid JSON (Expecting value: line 1 column 1 (char 0))").startswith("meta: not valid")
    assert public("mission is completed; it takes no more frames") == "mission is completed; it takes no more frames"


def test_the_schema_says_a_detection_needs_an_origin_or_the_camera_s_fix(client):
    doc = json.loads(OPENAPI.read_text())
    body = doc["paths"]["/v1/missions/from-detection"]["post"]["requestBody"]["content"]["multipart/form-data"]
    meta = body["schema"]["properties"]["meta"]
    assert [sorted(b["required"]) for b in meta["anyOf"]] == [["origin"], ["alt_m", "lat_deg", "lon_deg"]]
    from svc_helpers import INTR

    no_fix = {"intrinsics": INTR.to_dict(), "pose": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}
    r = client.post("/v1/missions/from-detection", files={"rgb": ("rgb.png", PNG, "image/png")},
                    data={"meta": json.dumps(no_fix)})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "meta", "origin"], r.text
