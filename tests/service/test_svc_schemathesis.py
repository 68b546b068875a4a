"""schemathesis `--checks all` on the committed OpenAPI document (test_committed_openapi_is_current keeps it equal
to the served one), as a user runs it: the CLI against a live server, with an API key, `/start` and the endless
SSE stream left out, tests/service/schemathesis.toml's stated exceptions. Every check must pass: no 5xx, no
undocumented status code or header, no schema-valid request rejected, no created resource missing. Without that
file, only the rejections JSON Schema cannot state remain (UNSTATABLE).

Everything it makes (data dir, lock, database, the CLI's .schemathesis/ cache, the report) lives in the test's
tmp_path: nothing is created when the module is collected."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

from svc_helpers import LiveServer

from service import apikeys
from service.app import create_app
from service.config import Settings
from service.db import Database
from service.openapi_doc import PATH

CONFIG = Path(__file__).with_name("schemathesis.toml")
EXAMPLES = 12  # per operation and phase; the coverage phase adds its own boundary cases
# Without the config: what JSON Schema cannot state (a rule between two fields, a file's content, a rotation's
# determinant) is a 422 to a schema-valid request, and positive_data_acceptance reads only the config's statuses,
# never the documented responses. Exactly these operations, for that reason alone; nothing else fails.
UNSTATABLE = {"POST /v1/missions", "POST /v1/missions/from-detection", "PUT /v1/reference-meshes/{name}"}


def _run(tmp_path, config: bool) -> tuple[subprocess.CompletedProcess, dict]:
    settings = Settings(data_dir=tmp_path / "data", perception="classical", perception_threads=1,
                        max_upload_bytes=1_000_000)
    settings.data_dir.mkdir(parents=True)
    db = Database(settings.resolved_database_url())
    _, key = apikeys.create_key(db, "fuzz")
    db.dispose()
    exe = Path(sys.executable).with_name("schemathesis")
    report = tmp_path / "report"
    with LiveServer(create_app(settings)) as srv:
        p = subprocess.run(  # cwd tmp_path: no schemathesis.toml above it is found by itself
            [str(exe), *(["--config-file", str(CONFIG)] if config else []), "run", str(PATH), "--url", srv.base,
             "-H", f"X-API-Key: {key}",
             "--checks", "all", "--exclude-path-regex", ".*/(start|events)$", "--workers", "1", "--seed", "1",
             "--request-timeout", "60",  # the CLI's 10 s default timed out once on a machine at load 29
             "--max-examples", str(EXAMPLES), "--no-shrink", "--report", "json", "--report-dir", str(report)],
            cwd=tmp_path, capture_output=True, text=True, timeout=600)
    out = json.loads(next(report.glob("json-*.json")).read_text())
    cases = out["test_cases"]
    print(json.dumps({"schemathesis": {"config": config, "cases": cases["generated"],
                                       "failures": cases["unique_failures"], "operations": out["operations"]["tested"],
                                       "failed": out["failures"]}}))
    assert out["operations"]["tested"] >= 20 and cases["generated"] > 500
    return p, out


def test_schemathesis_all_checks_pass(tmp_path):
    p, out = _run(tmp_path, config=True)
    assert p.returncode == 0 and out["test_cases"]["unique_failures"] == 0, p.stdout[-6000:]


def test_schemathesis_without_the_config_rejects_only_what_json_schema_cannot_state(tmp_path):
    p, out = _run(tmp_path, config=False)
    failed = {(f["code"], op) for f in out["failures"] for op in f["operations"]}
    assert {code for code, _ in failed} <= {"ST202"}, p.stdout[-6000:]
    assert {op for _, op in failed} <= UNSTATABLE, p.stdout[-6000:]
    # each failure's answer (the report's "[status] Reason:" line): a 422, never a 5xx or another status
    statuses = set(re.findall(r"^\[(\d{3})\] ", p.stdout, re.MULTILINE))
    assert statuses == ({"422"} if failed else set()), p.stdout[-6000:]
