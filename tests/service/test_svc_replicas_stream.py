"""The WebSocket frame stream on replicas: two `uavscan serve` replicas on one PostgreSQL server; a mission held
by replica B streamed to replica A. Each frame reaches B's pipeline (answered with the next view, stored once,
a retried frame answered as a duplicate, a bad one answered with B's 422 on the open stream). B is killed with
SIGKILL mid-stream: a stream connected to B ends, the stream on A goes on, its next frame waits out B's lease
and A takes the mission over and completes it. A replica that stops gracefully closes its streams with 1012."""

import contextlib
import json
import os
import signal
import time

import httpx
import pytest
from svc_helpers import frame_at, mission_body
from test_svc_replicas import TAKEOVER_S, _events, _frames, pg_server_url, pg_url, two_replicas  # noqa: F401

from conventions.wire import encode_frame
from service.benchmarks.local_cluster import pg_bin

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="no PostgreSQL binaries here (scripts/setup.sh installs them)")
websockets = pytest.importorskip("websockets.sync.client")
from websockets.exceptions import ConnectionClosed  # noqa: E402


def _send(ws, view: dict, i: int, rgb: bytes | None = None) -> dict:
    files, data = encode_frame(frame_at(view, i), {"has_depth": True, "mission_seq": i})
    ws.send(data["meta"])
    ws.send(rgb if rgb is not None else files["rgb"][1])
    ws.send(files["sparse_depth"][1])
    return json.loads(ws.recv(timeout=120))


def test_stream_to_a_replica_that_does_not_hold_the_mission(tmp_path, pg_url):  # noqa: F811
    data, (pa, pb), (a, b), (ra, rb), (ida, idb), logs = two_replicas(tmp_path, pg_url)
    stack = contextlib.ExitStack()
    connect = lambda port: stack.enter_context(websockets.connect(  # noqa: E731
        f"ws://127.0.0.1:{port}/v1/missions/{gm}/stream", open_timeout=30))
    try:
        gm = httpx.post(f"{a}/v1/missions", json=mission_body(budget={"max_views": 7, "max_path_m": 2000}),
                        timeout=30).json()["id"]
        view = httpx.post(f"{b}/v1/missions/{gm}/start", timeout=60).json()["next_view"]  # B holds it
        ws_a, ws_b = connect(pa), connect(pb)
        answers = []
        for i in range(3):
            res = _send(ws_a, view, i)
            assert res.get("seq") == i and res["next_view"] is not None, res
            answers.append(res)
            view = res["next_view"]
        again = _send(ws_a, answers[1]["next_view"], 2)  # frame 2 again: taken at the view frame 1 was answered
        assert again["duplicate"] is True and again["seq"] == 2, again  # a retried frame: B's stored answer
        bad = _send(ws_a, view, 3, rgb=b"not an image")
        assert bad["status"] == 422 and "rgb" in json.dumps(bad["error"]), bad  # B's answer, the stream stays open
        assert [f["seq"] for f in _frames(a, gm)] == [0, 1, 2]
        assert [json.loads(d)["replica"] for t, d in _events(a, gm) if t == "lease"] == [idb]  # B drove them all

        t_kill = time.monotonic()
        os.kill(rb.pid, signal.SIGKILL)
        rb.wait(timeout=10)
        with pytest.raises(ConnectionClosed):  # a stream on the dead replica ends; its client reconnects anywhere
            _send(ws_b, view, 3)
        i = 3
        while True:  # the same stream on A: the next frame waits out B's lease, then A drives the mission
            res = _send(ws_a, view, i)
            assert res.get("seq") == i, res
            if i == 3:
                assert time.monotonic() - t_kill <= TAKEOVER_S + 10, "the takeover took too long"
            if res["done"]:
                break
            view, i = res["next_view"], i + 1
        m = httpx.get(f"{a}/v1/missions/{gm}", timeout=30).json()
        assert m["state"] == "completed" and m["frames"] == 7, m
        frames = _frames(a, gm)
        assert [f["seq"] for f in frames] == list(range(7))
        assert len({f["timestamp"] for f in frames}) == 7  # each frame once, the duplicate not stored
        leases = [json.loads(d) for t, d in _events(a, gm) if t == "lease"]
        assert [(x["replica"], x["reason"]) for x in leases] == [(idb, "start"), (ida, "expired")], leases

        ws_a2 = connect(pa)
        ra.send_signal(signal.SIGTERM)  # a graceful stop: its streams are closed with "service restart"
        with pytest.raises(ConnectionClosed) as closed:
            ws_a2.recv(timeout=60)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012, closed.value
        ra.wait(timeout=60)
    except AssertionError:
        for log in logs:
            print(log.name, log.read_text(errors="replace")[-4000:])
        raise
    finally:
        with contextlib.suppress(Exception):
            stack.close()
        for p in (ra, rb):
            p.kill()
            p.wait(timeout=10)

