"""The service on a real PostgreSQL server (the database URL is configuration): a mission flown half-way, the
service restarted on the same database, the mission finished with every frame present, reconstructed, and its
event log, API-key isolation and 409/404 answers the same as on SQLite."""

import json
import time

import pytest
from fastapi.testclient import TestClient
from svc_helpers import fly, frame_at, mission_body, post_frame

from service.app import create_app
from service.benchmarks.local_cluster import pg_bin
from service.benchmarks.local_cluster import postgres as postgres_server
from service.config import Settings

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="no PostgreSQL binaries here (scripts/setup.sh installs them)")


@pytest.fixture(scope="module")
def pg_url():
    pytest.importorskip("psycopg2")
    with postgres_server() as url:
        yield url


def _settings(tmp_path, url: str) -> Settings:
    return Settings(data_dir=tmp_path / "data", database_url=url, perception="classical", perception_threads=1)


def test_mission_survives_restart_on_postgres(tmp_path, pg_url):
    s = _settings(tmp_path, pg_url)
    with TestClient(create_app(s)) as c:
        assert c.get("/healthz").status_code == 200
        mid = c.post("/v1/missions", json=mission_body(budget={"max_views": 5, "max_path_m": 2000})).json()["id"]
        assert c.post(f"/v1/missions/{mid}/start").status_code == 200
        first = fly(c, mid, 3)
        assert [r["seq"] for r in first] == [0, 1, 2]
        before = c.get(f"/v1/missions/{mid}").json()
    with TestClient(create_app(s)) as c:  # a new process would see the same: the state lives in the database
        m = c.get(f"/v1/missions/{mid}").json()
        assert m["state"] == "running" and m["frames"] == 3 and m["accepted"] == before["accepted"]
        assert m["next_view"] == before["next_view"]
        rest = []
        for i in range(3, 6):  # the ground station keeps its own frame numbering across the restart
            nv = c.get(f"/v1/missions/{mid}/next-view").json()["view"]
            if nv is None:
                break
            r = post_frame(c, mid, frame_at(nv, seed=i), {"mission_seq": i})
            assert r.status_code == 200, r.text
            rest.append(r.json())
            if rest[-1]["done"]:
                break
        assert rest and rest[-1]["done"] and rest[-1]["end_reason"].startswith("budget")
        frames = c.get(f"/v1/missions/{mid}/frames").json()["frames"]
        assert [f["seq"] for f in frames] == [0, 1, 2, 3, 4]
        r = post_frame(c, mid, frame_at(before["next_view"], seed=9), {"mission_seq": 9})
        assert r.status_code == 409  # finished missions take no more frames
        kinds = [e["type"] for e in _events(c, mid)]
        assert kinds.count("frame") == 5 and "state" in kinds
        assert c.post(f"/v1/missions/{mid}/reconstruction", json={"voxel_size_m": 0.25}).status_code == 202
        for _ in range(300):
            j = c.get(f"/v1/missions/{mid}/reconstruction").json()
            if j["state"] in ("completed", "failed"):
                break
            time.sleep(0.1)
        assert j["state"] == "completed" and j["metrics"]["frames"] == 5, j
        assert c.get("/v1/missions/0123456789abcdef").status_code == 404
    # the rows really are in PostgreSQL (not a silent SQLite fallback)
    import sqlalchemy as sa

    eng = sa.create_engine(pg_url)
    with eng.connect() as conn:
        assert conn.dialect.name == "postgresql"
        n = conn.execute(sa.text("SELECT count(*) FROM frames WHERE mission_id = :m"), {"m": mid}).scalar()
        blob = conn.execute(sa.text("SELECT length(bov_state) FROM missions WHERE id = :m"), {"m": mid}).scalar()
    eng.dispose()
    assert n == 5 and blob and blob > 1000
    assert not (tmp_path / "data" / "uavscan.db").exists()


def _events(c, mid: str) -> list[dict]:
    """The mission's event log as replayed by SSE (``follow=false``): one dict per event, its type included."""
    out, event = [], None
    for line in c.get(f"/v1/missions/{mid}/events?follow=false").text.splitlines():
        if line.startswith("event:"):
            event = line[6:].strip()
        elif line.startswith("data:") and event is not None:
            out.append({**json.loads(line[5:]), "type": event})
            event = None
    return out


def test_two_missions_on_postgres_do_not_mix(tmp_path, pg_url):
    with TestClient(create_app(_settings(tmp_path, pg_url))) as c:
        a = c.post("/v1/missions", json=mission_body(name="a")).json()["id"]
        b = c.post("/v1/missions", json=mission_body(name="b")).json()["id"]
        for mid in (a, b):
            c.post(f"/v1/missions/{mid}/start")
        fly(c, a, 2)
        fly(c, b, 1)
        assert c.get(f"/v1/missions/{a}").json()["frames"] == 2
        assert c.get(f"/v1/missions/{b}").json()["frames"] == 1
        assert c.delete(f"/v1/missions/{b}").status_code in (200, 204)
        assert c.get(f"/v1/missions/{b}").status_code == 404
        assert c.get(f"/v1/missions/{a}").json()["frames"] == 2
