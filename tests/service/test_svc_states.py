"""One state vocabulary: a reconstruction job succeeds with the mission's word, `completed`; both vocabularies
are enums in the OpenAPI document and one table in docs/service.md; a database written when a job's success
was stored as `done` reads back `completed` (the row, its events, the API)."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import text
from svc_helpers import mission_body

from service.app import create_app
from service.db import Database, ReconJob
from service.openapi_doc import PATH
from service.records import JobState, LinkState, MissionState

DOC = Path(__file__).resolve().parents[2] / "docs" / "service.md"


def test_a_job_succeeds_with_the_missions_word():
    assert JobState.COMPLETED.value == MissionState.COMPLETED.value == "completed"
    assert [s.value for s in JobState] == ["none", "queued", "running", "completed", "failed"]
    assert [s.value for s in MissionState] == ["created", "running", "paused", "completed", "aborted", "failed"]


def test_openapi_shows_both_vocabularies_as_enums():
    schemas = json.loads(PATH.read_text())["components"]["schemas"]
    for model, prop, enum in (("MissionOut", "state", MissionState), ("FrameResult", "mission_state", MissionState),
                              ("NextView", "mission_state", MissionState), ("ReconOut", "state", JobState),
                              ("LinkOut", "state", LinkState)):
        ref = schemas[model]["properties"][prop]["$ref"]
        assert ref == f"#/components/schemas/{enum.__name__}", (model, prop)
        assert schemas[enum.__name__]["enum"] == [s.value for s in enum]
    assert "done" not in schemas["JobState"]["enum"]


def test_docs_table_names_every_state_once():
    text_ = DOC.read_text()
    table = text_[text_.index("| resource | state |"):].split("\n\n")[0]
    rows = [[c.strip(" `") for c in line.strip("|").split("|")] for line in table.splitlines()[2:]]
    named = {(r[0], r[1]) for r in rows}
    assert named == {("mission", s.value) for s in MissionState} | {("reconstruction job", s.value)
                                                                   for s in JobState}
    terminal = {(r[0], r[1]) for r in rows if r[3].startswith("yes")}
    assert terminal == {("mission", "completed"), ("mission", "aborted"), ("mission", "failed"),
                        ("reconstruction job", "completed"), ("reconstruction job", "failed")}


def _db_file(settings) -> str:
    return settings.resolved_database_url()[len("sqlite:///"):]


def test_a_stored_done_job_reads_completed(settings):
    with TestClient(create_app(settings)) as c:
        mid = c.post("/v1/missions", json=mission_body()).json()["id"]
    # what an older version left behind: a finished job stored `done`, and its event
    con = sqlite3.connect(_db_file(settings))
    with con:
        con.execute("INSERT INTO recon_jobs (id, mission_id, state, params, metrics, created_at, finished_at) "
                    "VALUES ('oldjob', ?, 'done', '{}', '{\"frames\": 5}', ?, ?)", (mid, time.time(), time.time()))
        con.execute("INSERT INTO events (mission_id, type, data, ts) VALUES (?, 'reconstruction', ?, ?)",
                    (mid, json.dumps({"job": "oldjob", "state": "done", "metrics": {"frames": 5}}), time.time()))
    con.close()
    with TestClient(create_app(settings)) as c:  # opening the database migrates the row
        j = c.get(f"/v1/missions/{mid}/reconstruction").json()
        assert j["id"] == "oldjob" and j["state"] == "completed", j
        assert set(j["downloads"]) == {"ply", "glb", "preview"}  # a finished job's downloads, as today's
        events = c.get(f"/v1/missions/{mid}/events?follow=false").text
        recon = [json.loads(line[len("data: "):]) for line in events.splitlines()
                 if line.startswith("data: ") and '"job"' in line]
        assert [e["state"] for e in recon] == ["completed"], events
    con = sqlite3.connect(_db_file(settings))
    assert con.execute("SELECT state FROM recon_jobs WHERE id = 'oldjob'").fetchone() == ("completed",)
    con.close()


def test_a_done_written_after_the_migration_still_reads_completed(settings):
    """A row another (older) process writes into a database already open here reads as today's word too."""
    with TestClient(create_app(settings)) as c:
        mid = c.post("/v1/missions", json=mission_body()).json()["id"]
    db = Database(settings.resolved_database_url())
    try:
        with db.session() as s:
            s.execute(text("INSERT INTO recon_jobs (id, mission_id, state, params, metrics, created_at) "
                           "VALUES ('late', :m, 'done', '{}', '{}', 0)"), {"m": mid})
        with db.session() as s:
            j = s.get(ReconJob, "late")
            assert j.state is JobState.COMPLETED
            j.state = JobState.FAILED  # and writes go out as the enum's value
        with db.session() as s:
            assert s.execute(text("SELECT state FROM recon_jobs WHERE id = 'late'")).scalar() == "failed"
    finally:
        db.dispose()
