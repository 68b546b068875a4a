"""The service's log reads as the story of its missions: one INFO line per lifecycle event, other libraries at
WARNING unless debugging, one timestamp format, no colour codes, JSON lines on request; a client that leaves an
event stream is no error."""

from __future__ import annotations

import io
import json
import logging
import re
import socket
import struct
import threading
import time

import httpx
import pytest
from svc_helpers import fly, mission_body, wait_reconstruction
from test_svc_redact import live_server, logging_restored

from service import logging_setup

TS = r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z"


def _wait_for(pred, timeout_s: float = 20.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_a_client_leaving_the_event_stream_is_quiet(settings):
    """Followers close their streams while events flow (the server is mid-write): no ERROR, no traceback."""
    from service.db import Database
    from service.store import add_event

    with live_server(settings, "info") as (base, buf):
        mid = httpx.post(f"{base}/v1/missions", json=mission_body()).json()["id"]
        port = int(base.rsplit(":", 1)[1])
        socks = []
        for _ in range(6):
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(f"GET /v1/missions/{mid}/events HTTP/1.1\r\nHost: x\r\n\r\n".encode())
            got = b""
            while b"event: state" not in got:
                chunk = s.recv(4096)
                assert chunk, got
                got += chunk
            socks.append(s)
        db = Database(settings.resolved_database_url())
        stop = threading.Event()

        def events() -> None:  # a busy mission's events, as fast as the stream can send them
            while not stop.is_set():
                with db.session() as s:
                    for i in range(20):
                        add_event(s, mid, "progress", {"i": i, "pad": "x" * 2000})
                time.sleep(0.05)

        writer = threading.Thread(target=events)
        writer.start()
        try:
            for i, s in enumerate(socks):
                time.sleep(0.4)
                if i % 2:  # a reset rather than a close
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                s.close()
            time.sleep(1.5)
        finally:
            stop.set()
            writer.join()
            db.dispose()
        assert httpx.get(f"{base}/healthz").status_code == 200
    text = buf.getvalue()
    assert "Traceback" not in text and "ERROR" not in text and "BrokenResource" not in text, text[-3000:]


def test_text_lines_have_one_timestamp_format_and_no_colour():
    buf = io.StringIO()
    with logging_restored():
        logging_setup.configure("info", "text", stream=buf)
        logging.getLogger("service.runner").info("mission %s created", "abc")
        logging.getLogger("uvicorn.error").info("Uvicorn running")
        logging.getLogger("mavsdk").info("a MAVSDK info line")  # third party: WARNING unless debugging
        logging.getLogger("mavsdk").warning("a MAVSDK warning")
        logging.getLogger("service.runner").debug("not at info")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3, lines
    for line in lines:
        assert re.match(TS + r" (INFO|WARNING) +[\w.]+: ", line), line
        assert "\x1b[" not in line
    assert lines[0].endswith("service.runner: mission abc created")


def test_debug_lets_third_party_lines_through():
    buf = io.StringIO()
    with logging_restored():
        logging_setup.configure("debug", "text", stream=buf)
        logging.getLogger("mavsdk").debug("a MAVSDK debug line")
        logging.getLogger("httpx").info("HTTP Request: GET http://h/x?api_key=uvs_0123456789ab_SSSSSSSSSSSS")
    text = buf.getvalue()
    assert "a MAVSDK debug line" in text and "SSSSSSSS" not in text and "[redacted]" in text


def test_json_lines():
    buf = io.StringIO()
    with logging_restored():
        logging_setup.configure("info", "json", stream=buf)
        logging.getLogger("service.runner").info("mission %s started", "abc", extra={"mission_id": "abc"})
        try:
            raise RuntimeError("boom")
        except RuntimeError:
            logging.getLogger("service.runner").exception("it failed")
    recs = [json.loads(x) for x in buf.getvalue().splitlines()]
    assert recs[0]["msg"] == "mission abc started" and recs[0]["level"] == "info"
    assert recs[0]["logger"] == "service.runner" and recs[0]["mission_id"] == "abc"
    assert re.fullmatch(TS, recs[0]["ts"])
    assert "RuntimeError: boom" in recs[1]["exc"]


def test_bad_level_or_format_is_refused():
    with pytest.raises(ValueError, match="log level"):
        logging_setup.level_number("loud")
    with pytest.raises(ValueError, match="log format"):
        logging_setup.make_handler(fmt="xml")


def test_other_commands_log_as_serve_does(tmp_path):
    """`uavscan sim vehicle` (MAVSDK's core in the process), not on a terminal: every line on stderr in the one
    UTC format, no colour codes, none of MAVSDK's own lines at INFO, and nothing on stdout."""
    import os
    import signal
    import subprocess

    from helpers import free_udp_port, uavscan_exe

    err = tmp_path / "stderr.txt"
    with open(err, "wb") as f:
        p = subprocess.Popen([*uavscan_exe(), "sim", "vehicle", "--connect", f"udpout://127.0.0.1:{free_udp_port()}"],
                             cwd=tmp_path, stdout=subprocess.PIPE, stderr=f,
                             env={**os.environ, "OMP_NUM_THREADS": "1", "TERM": "xterm-256color"})
        try:
            assert _wait_for(lambda: "Ctrl-C stops" in err.read_text(), 120), err.read_text()
        finally:
            p.send_signal(signal.SIGINT)
            out, _ = p.communicate(timeout=60)
    text = err.read_text()
    lines = text.splitlines()
    assert out == b"" and lines, (out, text)
    for line in lines:
        assert re.match(TS + r" (INFO|WARNING|ERROR) +[\w.]+: ", line), line
        assert "\x1b[" not in line, line
    assert "MAVSDK version" not in text  # MAVSDK's core INFO: printed by itself unless routed into the log
    assert any("uavscan.vehicle: stopped" in ln for ln in lines), text  # the command's own INFO lines stay


def test_a_mission_reads_as_a_story(settings):
    """Created, started, each view proposed and flown (with its capture error), completed, its reconstruction
    queued and completed: one INFO line each."""
    from fastapi.testclient import TestClient

    from service.app import create_app

    buf = io.StringIO()
    with logging_restored():
        logging_setup.configure("info", "text", stream=buf)
        with TestClient(create_app(settings)) as c:
            mid = c.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
            c.post(f"/v1/missions/{mid}/start")
            fly(c, mid, 3)
            assert c.get(f"/v1/missions/{mid}").json()["state"] == "completed"
            assert c.post(f"/v1/missions/{mid}/reconstruction").status_code == 202
            assert wait_reconstruction(c, mid)["state"] == "completed"
    text = buf.getvalue()
    story = [ln for ln in text.splitlines() if f"mission {mid}" in ln]
    assert any("created" in ln for ln in story), text
    assert any("started" in ln for ln in story), text
    assert sum("proposed" in ln for ln in story) >= 3, text
    assert sum(re.search(r"view \d+ flown, frame \d+, capture error \d+\.\d+ m", ln) is not None for ln in story) == 3, text
    assert any("completed" in ln and "budget" in ln for ln in story), text
    # the reconstruction job in the same words as its state (JobState): queued, then completed
    assert any(re.search(r"reconstruction \w+ queued", ln) for ln in story), text
    assert any(re.search(r"reconstruction \w+ completed: \d+ of \d+ frames fused", ln) for ln in story), text
    assert all(" INFO " in ln for ln in story), story
