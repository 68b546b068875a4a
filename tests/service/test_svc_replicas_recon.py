"""A reconstruction job survives the replica running it: two `uavscan serve` replicas on one PostgreSQL server;
the job is posted to replica B, and B is killed with SIGKILL while the job runs. Once B's heartbeat is dead,
replica A takes the job over through the database (its row names its replica) and runs it again from the
start: the same job finishes, once, with its mesh in the shared store and no run's leftovers beside it."""

import json
import os
import signal
import time

import httpx
import pytest
from svc_helpers import frame_at, mission_body
from test_svc_replicas import TAKEOVER_S, _events, pg_server_url, pg_url, two_replicas  # noqa: F401
from test_svc_takeover import _wait

from conventions.wire import encode_frame
from service.benchmarks.local_cluster import pg_bin
from service.store import MissionFiles

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="no PostgreSQL binaries here (scripts/setup.sh installs them)")


def test_kill_the_replica_running_a_reconstruction_the_survivor_finishes_it(tmp_path, pg_url):  # noqa: F811
    data, (pa, pb), (a, b), (ra, rb), (ida, idb), logs = two_replicas(tmp_path, pg_url)
    try:
        mid = httpx.post(f"{b}/v1/missions", json=mission_body(budget={"max_views": 6, "max_path_m": 2000}),
                         timeout=30).json()["id"]
        view = httpx.post(f"{b}/v1/missions/{mid}/start", timeout=60).json()["next_view"]
        for i in range(6):
            files, form = encode_frame(frame_at(view, i), {"mission_seq": i})
            r = httpx.post(f"{b}/v1/missions/{mid}/frames", files=files, data=form, timeout=60)
            assert r.status_code == 200, r.text
            view = r.json()["next_view"]
        assert r.json()["done"]

        r = httpx.post(f"{b}/v1/missions/{mid}/reconstruction", json={}, timeout=30)  # runs on B
        assert r.status_code == 202, r.text
        job = r.json()["id"]
        recon = lambda base: httpx.get(f"{base}/v1/missions/{mid}/reconstruction", timeout=30).json()  # noqa: E731
        _wait(lambda: recon(b)["state"] == "running", 60, "the job running on B")
        os.kill(rb.pid, signal.SIGKILL)
        t_kill = time.monotonic()
        rb.wait(timeout=10)
        assert recon(a)["state"] == "running"  # interrupted: B died with the job half-done

        j = _wait(lambda: (lambda x: x if x["state"] in ("completed", "failed") else None)(recon(a)),
                  TAKEOVER_S + 120, "the job's end on A")
        assert j["id"] == job and j["state"] == "completed", j  # the same job, not a new one
        assert j["metrics"]["frames"] == 6 and j["metrics"]["triangles"] > 0, j["metrics"]
        ev = [json.loads(d) for t, d in _events(a, mid) if t == "reconstruction"]
        mine = [e for e in ev if e["job"] == job]
        assert [e["state"] for e in mine].count("completed") == 1, mine  # its result, once
        taken = [e for e in mine if e.get("replica")]
        assert [(e["replica"], e["previous"], e["reason"]) for e in taken] == [(ida, idb, "expired")], mine
        assert taken[0]["holder_silent_s"] >= TAKEOVER_S * 3 / 4  # not before B's heartbeat had lapsed
        assert time.monotonic() - t_kill < TAKEOVER_S + 120
        ply = httpx.get(f"{a}/v1/missions/{mid}/reconstruction/mesh.ply", timeout=60)
        assert ply.status_code == 200 and len(ply.content) > 1000
        assert sorted(p.name for p in MissionFiles(data, mid).recon_dir.iterdir()) == [job]  # no run's leftovers
    except AssertionError:
        for log in logs:
            print(log.name, log.read_text(errors="replace")[-4000:])
        raise
    finally:
        for p in (ra, rb):
            p.kill()
            p.wait(timeout=10)
