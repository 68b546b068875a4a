"""What a new user trips on: `/` leads to the dashboard, /docs and /redoc work offline, `uavscan keys` finds the
service's database (or says it cannot), keys never reach the access log, a weak detection or a box of sky does
not become a target."""

from __future__ import annotations

import logging
import re
import time

import httpx
import numpy as np
import pytest
from helpers import free_tcp_port
from svc_helpers import INTR, mission_body, sparse_depth, textured

from conventions.camera import Viewpoint, viewpoint_pose
from conventions.frames import Frame
from conventions.wire import encode_frame
from service import apikeys
from service.config import Settings
from service.db import Database
from service.target import pick_box


def test_root_redirects_to_the_dashboard(client):
    r = client.get("/", follow_redirects=False)
    assert r.status_code in (302, 307) and r.headers["location"] == "/dashboard"
    assert client.get("/").status_code == 200  # followed: the dashboard page


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_pages_load_only_local_assets(client, page):
    html = client.get(page).text
    assert not re.findall(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", html, re.I), "the page names another host"
    assets = re.findall(r"""(?:src|href)=["']([^"']+)["']""", html)
    assert any(a.endswith(".js") for a in assets)
    for a in assets:
        assert a.startswith("/") and not a.startswith("//"), a
        r = client.get(a)
        assert r.status_code == 200 and len(r.content) > 1000, a
    assert client.get("/openapi.json").status_code == 200


def _keys(args: list[str]):
    import typer
    from typer.testing import CliRunner

    from service.commands import keys

    groups = {"keys": typer.Typer()}  # the command as service/cli.py registers it, without every other command
    keys.register(typer.Typer(), groups)
    return CliRunner().invoke(groups["keys"], args)


def test_keys_find_the_serve_database_or_say_so(tmp_path, monkeypatch):
    for k in ("UAVSCAN_DATA_DIR", "UAVSCAN_DATABASE_URL"):
        monkeypatch.delenv(k, raising=False)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)  # serve's default data dir is relative to it
    p = _keys(["list"])
    assert p.exit_code != 0 and "no key database" in p.output and "--data-dir" in p.output
    assert list(work.iterdir()) == [], "keys list created files in the working directory"
    # UAVSCAN_DATA_DIR is read, the way `uavscan serve` reads it; create makes the database, list finds it
    data = tmp_path / "svc"
    monkeypatch.setenv("UAVSCAN_DATA_DIR", str(data))
    p = _keys(["create", "--name", "ops"])
    assert p.exit_code == 0 and "uvs_" in p.output and str(data.resolve()) in p.output
    p = _keys(["list"])
    assert p.exit_code == 0 and "\tactive\tops" in p.output
    assert list(work.iterdir()) == []
    db = Database(Settings(data_dir=data).resolved_database_url())
    assert apikeys.any_keys(db)
    db.dispose()


def test_api_key_in_a_query_is_redacted_from_the_access_log(tmp_path, settings):
    """uvicorn's own access log, at the level `uavscan serve` runs it (info), written to a file."""
    import threading

    import uvicorn

    from service.app import create_app

    settings.data_dir.mkdir(parents=True)
    db = Database(settings.resolved_database_url())
    _, key = apikeys.create_key(db, "t")
    db.dispose()
    port = free_tcp_port()
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="info"))
    log = tmp_path / "access.log"
    handler = logging.FileHandler(log)
    handler.setFormatter(logging.Formatter("%(message)s"))
    access = logging.getLogger("uvicorn.access")
    access.addHandler(handler)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        for _ in range(600):
            if server.started:
                break
            time.sleep(0.05)
        base = f"http://127.0.0.1:{port}"
        mid = httpx.post(f"{base}/v1/missions", json=mission_body(), headers={"X-API-Key": key}).json()["id"]
        r = httpx.get(f"{base}/v1/missions/{mid}/events", params={"api_key": key, "follow": "false"})
        assert r.status_code == 200 and "event: state" in r.text
        assert httpx.get(f"{base}/v1/missions/{mid}/events", params={"api_key": key + "x"}).status_code == 401
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        access.removeHandler(handler)
        handler.close()
    text = log.read_text()
    assert f"/v1/missions/{mid}/events?api_key=[redacted]&follow=false" in text, text[-2000:]
    assert key.split("_", 2)[2] not in text


def test_our_own_log_records_are_redacted(settings, caplog):
    from service.app import create_app

    create_app(settings)  # installs the redaction
    key = "uvs_0123456789ab_" + "S" * 43
    log = logging.getLogger("service.vehicle")
    log.warning("posting to http://h/x?api_key=%s&follow=1 (%s)", key, "http://h/y?api_key=" + key)
    log.warning("key %s", key)
    msgs = [r.getMessage() for r in caplog.records[-2:]]
    assert all("S" * 43 not in m for m in msgs), msgs
    assert msgs[0] == ("posting to http://h/x?api_key=uvs_0123456789ab_[redacted]&follow=1 "
                       "(http://h/y?api_key=[redacted])")
    assert msgs[1] == "key uvs_0123456789ab_[redacted]"


def test_weak_detection_is_refused_naming_the_minimum():
    boxes, labels, scores = [[0, 0, 40, 20], [50, 50, 90, 90]], ["bridge", "building"], [0.059, 0.91]
    assert pick_box(boxes, labels, scores, None, None, 0.25) == 1
    with pytest.raises(ValueError, match=r"label: the 'bridge' detection scores 0\.059, under the minimum 0\.25"):
        pick_box(boxes, labels, scores, None, "bridge", 0.25)
    with pytest.raises(ValueError, match="box_index"):
        pick_box(boxes, labels, scores, 0, None, 0.25)
    assert Settings().detection_min_score > 0.059


def _sky_frame() -> tuple[dict, dict]:
    """A frame whose upper rows hold no measured depth (sky), the lower ones a surface 12 m away."""
    sparse = sparse_depth(d=12.0, seed=3)
    sparse[:60] = 0.0
    pose = viewpoint_pose(np.zeros(3), Viewpoint(14.0, 0.0, 0.2))
    frame = Frame(rgb=textured(3), depth=None, pose=pose, intrinsics=INTR, sparse_depth=sparse, timestamp=0.0)
    return encode_frame(frame, {"origin": {"lat_deg": 47.3977, "lon_deg": 8.5456, "alt_m": 488.0}})


def test_box_of_sky_is_not_a_target(client):
    files, data = _sky_frame()
    r = client.post("/v1/missions/from-detection", files=files, data={**data, "box": "[60, 10, 100, 30]"})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == ["body", "box"] and "measured depth points" in r.text
    r = client.post("/v1/missions/from-detection", files=files, data={**data, "box": "[40, 70, 120, 115]"})
    assert r.status_code == 201, r.text  # the same frame, a box over the measured surface

