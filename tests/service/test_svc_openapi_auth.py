import json

from svc_helpers import fly, mission_body

from service import apikeys
from service.openapi_doc import PATH, current


def test_committed_openapi_is_current():
    assert PATH.is_file(), "openapi/openapi.json missing: run python -m service.openapi_doc"
    assert json.loads(PATH.read_text()) == json.loads(current()), \
        "openapi/openapi.json is stale: run python -m service.openapi_doc"


def test_keys_isolate_missions(client, settings):
    from service.db import Database

    db = Database(settings.resolved_database_url())
    _, k1 = apikeys.create_key(db, "a")
    _, k2 = apikeys.create_key(db, "b")
    db.dispose()
    # once keys exist, a request without one is refused
    assert client.post("/v1/missions", json=mission_body()).status_code == 401
    assert client.get("/v1/missions", headers={"X-API-Key": "uvs_bogus"}).status_code == 401
    h1, h2 = {"X-API-Key": k1}, {"X-API-Key": k2}
    mid = client.post("/v1/missions", json=mission_body(), headers=h1).json()["id"]
    assert client.get(f"/v1/missions/{mid}", headers=h1).status_code == 200
    for path in ("", "/next-view", "/events?follow=false", "/plan"):
        assert client.get(f"/v1/missions/{mid}{path}", headers=h2).status_code == 404, path
    assert client.post(f"/v1/missions/{mid}/start", headers=h2).status_code == 404
    assert client.delete(f"/v1/missions/{mid}", headers=h2).status_code == 404
    assert client.get("/v1/missions", headers=h2).json()["missions"] == []
    assert [m["id"] for m in client.get("/v1/missions", headers=h1).json()["missions"]] == [mid]


def test_keys_are_stored_hashed(settings):
    from sqlalchemy import select

    from service.db import ApiKey, Database

    db = Database(settings.resolved_database_url())
    _, secret = apikeys.create_key(db)
    with db.session() as s:
        stored = [k.key_hash for k in s.scalars(select(ApiKey))]
    db.dispose()
    assert secret not in stored and apikeys.hash_key(secret) in stored


def test_sse_events_replay_and_health_metrics(client):
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 5)
    with client.stream("GET", f"/v1/missions/{mid}/events") as r:  # ends by itself: the mission is finished
        assert r.headers["content-type"].startswith("text/event-stream")
        text = "".join(r.iter_text())
    kinds = [ln.split(": ", 1)[1] for ln in text.splitlines() if ln.startswith("event: ")]
    assert kinds[0] == "state" and kinds.count("frame") == 3 and "view" in kinds
    assert kinds[-1] == "state" and '"completed"' in text
    ids = [int(ln.split(": ")[1]) for ln in text.splitlines() if ln.startswith("id: ")]
    with client.stream("GET", f"/v1/missions/{mid}/events?after={ids[-2]}") as r:
        tail = "".join(r.iter_text())
    assert tail.count("event: ") == 1
    h = client.get("/healthz").json()
    assert h["status"] == "ok" and h["perception"] == "classical"
    metrics = client.get("/metrics").text
    assert 'uavscan_frames_total{accepted="true"}' in metrics and "uavscan_frame_seconds_bucket" in metrics
