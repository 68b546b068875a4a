"""Two `uavscan serve` replicas on one PostgreSQL server and one data directory. Replica A drives a vehicle
mission (flightsim's JSBSim autopilot over MAVLink), replica B a ground-station mission whose frames are posted
to A (and forwarded to B). A is killed with SIGKILL mid-mission: within the takeover deadline B holds A's
mission's lease, takes the airborne vehicle over without arming it, and completes both missions; every
acknowledged frame is stored exactly once."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from helpers import free_tcp_port, free_udp_port
from svc_helpers import fly, frame_at, mission_body, post_frame
from test_svc_takeover import Vehicle, _wait

from conventions.wire import encode_frame
from flightsim.frame_sink import HttpSink
from service.benchmarks.local_cluster import pg_bin
from service.benchmarks.local_cluster import postgres as postgres_server

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="no PostgreSQL binaries here (scripts/setup.sh installs them)")
TAKEOVER_S = 8.0  # a lease period of 6 s: a loaded 2-core machine stalls a heartbeat by seconds


@pytest.fixture(scope="module")
def pg_server_url():
    pytest.importorskip("psycopg2")
    with postgres_server() as url:
        yield url


@pytest.fixture
def pg_url(pg_server_url):
    """A fresh database per test on the module's server: replicas of one test never see another's."""
    import sqlalchemy as sa

    name = "t" + os.urandom(6).hex()
    eng = sa.create_engine(pg_server_url, isolation_level="AUTOCOMMIT")
    with eng.connect() as c:
        c.execute(sa.text(f'CREATE DATABASE "{name}"'))
    eng.dispose()
    return pg_server_url.replace("/uavscan?", f"/{name}?")


def _replica(data_dir: Path, port: int, url: str, log: Path) -> subprocess.Popen:
    exe = Path(sys.executable).parent / "uavscan"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "UAVSCAN_TAKEOVER_S": str(TAKEOVER_S)}
    p = subprocess.Popen([str(exe), "serve", "--port", str(port), "--data-dir", str(data_dir), "--database-url",
                          url, "--perception", "classical", "--log-level", "warning"], env=env,
                         stdout=subprocess.DEVNULL, stderr=open(log, "ab"))  # noqa: SIM115 (the child holds it)
    for _ in range(600):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return p
        except httpx.HTTPError:
            pass
        assert p.poll() is None, f"serve exited: {log.read_text()[-2000:]}"
        time.sleep(0.1)
    raise AssertionError("serve did not come up")


def two_replicas(tmp_path: Path, url: str) -> tuple:
    """Replicas A and B on one store and database: (data, (port_a, port_b), (base_a, base_b), (proc_a, proc_b),
    (id_a, id_b), logs)."""
    data = tmp_path / "store"
    ports = free_tcp_port(), free_tcp_port()
    bases = tuple(f"http://127.0.0.1:{p}" for p in ports)
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    procs = tuple(_replica(data, p, url, log) for p, log in zip(ports, logs, strict=True))
    ids = tuple(httpx.get(f"{b}/healthz").headers["x-uavscan-replica"] for b in bases)
    return data, ports, bases, procs, ids, logs


class FailoverSink(HttpSink):
    """The vehicle's frames through a 'load balancer': the first replica that answers (another on a refused
    connection or a 5xx). Remembers every acknowledged answer."""

    def __init__(self, bases: list[str], path: str):
        super().__init__(bases[0] + path, retries=1)
        self.urls = [b + path for b in bases]
        self.acked: list[dict] = []
        self.captured: list[tuple[float, float]] = []  # the takeover test's Vehicle reads this

    def deliver(self, frame, meta: dict) -> None:
        self.captured.append((time.monotonic(), float(meta["timestamp"])))
        files, data = encode_frame(frame, meta)
        for attempt in range(120):
            url = self.urls[attempt % len(self.urls)]
            try:
                r = self._client.post(url, files=files, data=data, timeout=30)
            except httpx.HTTPError:
                time.sleep(0.25)
                continue
            if r.status_code == 200:
                self.acked.append(r.json() | {"timestamp": float(meta["timestamp"])})
                self.delivered += 1
                return
            if r.status_code < 500:
                break
            time.sleep(0.25)
        self.failed += 1


def _post_any(bases: list[str], mid: str, view: dict, i: int) -> tuple[httpx.Response, str]:
    """The frame posted to the first replica that answers; the answer and where it was posted."""
    files, data = encode_frame(frame_at(view, i), {"mission_seq": i})
    for attempt in range(200):
        base = bases[attempt % len(bases)]
        try:
            r = httpx.post(f"{base}/v1/missions/{mid}/frames", files=files, data=data, timeout=60)
            if r.status_code < 500:
                return r, base
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("no replica took the frame")


def _events(base: str, mid: str) -> list[tuple[str, str]]:
    text = httpx.get(f"{base}/v1/missions/{mid}/events?follow=false", timeout=30).text
    return re.findall(r"event: (\w+)\r?\ndata: (.*)", text)


def _frames(base: str, mid: str) -> list[dict]:
    return httpx.get(f"{base}/v1/missions/{mid}/frames", timeout=30).json()["frames"]


def test_kill_one_replica_the_other_completes_both_missions(tmp_path, pg_url):
    data = tmp_path / "store"  # the shared data directory
    pa, pb, udp = free_tcp_port(), free_tcp_port(), free_udp_port()
    a, b = f"http://127.0.0.1:{pa}", f"http://127.0.0.1:{pb}"
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    ra, rb = _replica(data, pa, pg_url, logs[0]), _replica(data, pb, pg_url, logs[1])
    ida = httpx.get(f"{a}/healthz").headers["x-uavscan-replica"]
    idb = httpx.get(f"{b}/healthz").headers["x-uavscan-replica"]
    veh, gs_thread = None, None
    try:
        assert ida != idb
        body = mission_body(budget={"max_views": 5, "max_path_m": 2000}, vehicle_url=f"udpin://127.0.0.1:{udp}")
        vm = httpx.post(f"{a}/v1/missions", json=body, timeout=30).json()["id"]
        veh = Vehicle(udp, "unused")
        veh.sink = FailoverSink([a, b], f"/v1/missions/{vm}/frames")
        veh.up()
        assert httpx.post(f"{a}/v1/missions/{vm}/start", timeout=60).status_code == 200  # A holds it
        gm = httpx.post(f"{a}/v1/missions", json=mission_body(budget={"max_views": 8, "max_path_m": 2000}),
                        timeout=30).json()["id"]
        view = httpx.post(f"{b}/v1/missions/{gm}/start", timeout=60).json()["next_view"]  # B holds it

        # the ground station posts to A; A forwards to B; after the kill it fails over to B
        gs = {"acked": [], "served_by": [], "posted_to": [], "error": None}
        go = threading.Event()

        def ground_station(view=view):
            try:
                for i in range(20):
                    if i == 3:
                        go.wait(300)
                    r, base = _post_any([a, b], gm, view, i)
                    assert r.status_code == 200, r.text
                    gs["acked"].append(r.json())
                    gs["posted_to"].append(base)
                    gs["served_by"].append(r.headers.get("x-uavscan-served-by") or r.headers["x-uavscan-replica"])
                    if r.json()["done"]:
                        return
                    view = r.json()["next_view"]
                    time.sleep(0.2)
            except Exception as e:  # noqa: BLE001 - reported by the main thread
                gs["error"] = repr(e)

        gs_thread = threading.Thread(target=ground_station, daemon=True)
        gs_thread.start()
        get = lambda: httpx.get(f"{b}/v1/missions/{vm}", timeout=10).json()  # noqa: E731
        _wait(lambda: (lambda m: m["frames"] >= 2 and m["next_view"] is not None and m["link"]["detail"]
                       == f"flying to view {m['next_view']['seq']}")(get()), 180, "two vehicle frames, next view up")
        _wait(lambda: len(gs["acked"]) >= 3 or gs["error"], 120, "three ground-station frames")
        assert gs["error"] is None, gs["error"]
        # posted to A, answered through A, driven by B
        assert gs["posted_to"] == [a] * 3 and gs["served_by"] == [idb] * 3, gs
        go.set()
        time.sleep(0.3)  # a ground-station frame is on its way through A
        t_kill = time.time()
        os.kill(ra.pid, signal.SIGKILL)
        ra.wait(timeout=10)
        assert veh.ap.vehicle.state.armed and not veh.ap.vehicle.state.on_ground

        end = lambda mid: (lambda m: m if m["state"] in ("completed", "failed", "aborted") else None)(  # noqa: E731
            httpx.get(f"{b}/v1/missions/{mid}", timeout=10).json())
        mv = _wait(lambda: end(vm), 240, "the vehicle mission's end")
        gs_thread.join(timeout=120)
        assert gs["error"] is None, gs["error"]
        mg = _wait(lambda: end(gm), 60, "the ground-station mission's end")
        assert mv["state"] == "completed" and mv["frames"] == 5, mv
        assert mg["state"] == "completed" and mg["frames"] == 8, mg

        # the takeover: B took A's lease within the deadline and took the airborne vehicle over without arming
        ev = _events(b, vm)
        leases = [json.loads(d) for t, d in ev if t == "lease"]
        assert [x["replica"] for x in leases] == [ida, idb], leases
        assert leases[1]["previous"] == ida and leases[1]["ts"] - t_kill <= TAKEOVER_S + 1.0, (leases, t_kill)
        text = " ".join(d for _, d in ev)
        assert "took over the airborne vehicle" in text and "COMMAND_DENIED" not in text
        assert [json.loads(d)["replica"] for t, d in _events(b, gm) if t == "lease"] == [idb]

        # every acknowledged frame is stored, once
        vf, gf = _frames(b, vm), _frames(b, gm)
        assert [f["seq"] for f in vf] == list(range(5)) and [f["seq"] for f in gf] == list(range(8))
        stamps = [f["timestamp"] for f in vf]
        assert len(set(stamps)) == len(stamps), stamps
        assert {x["timestamp"] for x in veh.sink.acked} <= set(stamps)
        assert {x["seq"] for x in veh.sink.acked} == set(range(5)) and veh.sink.failed == 0
        assert sorted({x["seq"] for x in gs["acked"]}) == list(range(8))
        for mid, frames in ((vm, vf), (gm, gf)):  # and its images are in the shared store, served by B
            for f in frames:
                assert httpx.get(f"{b}/v1/missions/{mid}/frames/{f['seq']}/rgb.png", timeout=30).status_code == 200
    except AssertionError:
        for log in logs:
            print(log.name, log.read_text(errors="replace")[-4000:])
        if veh is not None and veh.ap is not None:
            print("\n".join(veh.ap.events[-30:]))
        raise
    finally:
        if veh is not None and veh.ap is not None:
            veh.close()
        for p in (ra, rb):
            p.kill()
            p.wait(timeout=10)


def test_replicas_refuse_a_data_directory_that_is_not_shared(tmp_path, pg_url):
    """Two hosts with their own local directories on one database would each hold half the frames."""
    pa, pb = free_tcp_port(), free_tcp_port()
    ra = _replica(tmp_path / "one", pa, pg_url, tmp_path / "a.log")
    try:
        exe = Path(sys.executable).parent / "uavscan"
        r = subprocess.run([str(exe), "serve", "--port", str(pb), "--data-dir", str(tmp_path / "two"),
                            "--database-url", pg_url, "--perception", "classical"], capture_output=True,
                           text=True, timeout=120, env={**os.environ, "UAVSCAN_TAKEOVER_S": str(TAKEOVER_S)})
        assert r.returncode != 0 and "another data store" in r.stderr, r.stderr[-2000:]
    finally:
        ra.kill()
        ra.wait(timeout=10)


def test_lease_one_holder_takeover_after_silence_fence_and_release(pg_url):
    """The lease rules in-process, on the same PostgreSQL: one holder; nobody takes a beating holder's
    mission; a silent holder's is taken, but not while its commit holds the row (SKIP LOCKED), and after the
    takeover the old holder's fence says no; a released lease is taken at once."""
    from concurrent.futures import ThreadPoolExecutor

    from service.db import Database, Mission
    from service.lease import LeaseMoved, Leases
    from service.records import MissionState

    db = Database(pg_url)
    mid = os.urandom(8).hex()
    with db.session() as s:
        s.add(Mission(id=mid, owner="t", planner="orbit", spec={}, target={}, state=MissionState.RUNNING,
                      updated_at=time.time()))
    r1, r2, r3 = (Leases(db, f"lease-test-{i}", ttl_s=1.0) for i in (1, 2, 3))
    for r in (r1, r2, r3):
        r.register(f"http://{r.me}", "store")
    pool = ThreadPoolExecutor(1)
    conn = None
    try:
        assert r1.acquire(mid) is True and r1.acquire(mid) is False
        with pytest.raises(LeaseMoved):
            r2.acquire(mid)
        assert r2.claim_expired() == [] and r1.heartbeat() == {mid}
        time.sleep(1.3)  # r1 falls silent past the lease period; the others beat
        r2.heartbeat()
        r3.heartbeat()
        assert r2.holder(mid).live is False
        conn = db.engine.connect()
        tx = conn.begin()
        assert r1.holds(conn, mid)  # r1's pipeline is committing a frame: the row is locked by its fence
        assert pool.submit(r2.claim_expired).result(timeout=10) == []  # skipped, not waited for
        tx.commit()
        assert r2.claim_expired() == [mid]
        with db.engine.connect() as c2, c2.begin():
            assert not r1.holds(c2, mid)  # r1's next transaction is refused
        assert r1.heartbeat() == set() and r2.holder(mid).replica_id == r2.me
        with pytest.raises(LeaseMoved):
            r1.acquire(mid)
        r2.release_all()  # a graceful stop
        assert r3.claim_expired() == [mid]
        with db.session() as s:
            from service.store import events_after

            ev = [e.data for e in events_after(s, mid, 0) if e.type == "lease"]
        assert [(e["replica"], e["previous"], e["epoch"], e["reason"]) for e in ev] == [
            (r1.me, None, 1, "start"), (r2.me, r1.me, 2, "expired"), (r3.me, r2.me, 3, "released")]
        assert ev[1]["holder_silent_s"] >= 1.0
    finally:
        if conn is not None:
            conn.close()
        pool.shutdown()
        db.dispose()


def test_graceful_stop_hands_the_mission_over_at_once(tmp_path, pg_url):
    """A replica that stops (SIGTERM: the app's shutdown) releases its leases: the next replica takes the
    mission on its first beat, without waiting out the deadline, and finishes it with every frame once."""
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.config import Settings

    s = Settings(data_dir=tmp_path / "store", database_url=pg_url, perception="classical", perception_threads=1,
                 takeover_s=60.0, port=free_tcp_port())
    with TestClient(create_app(s)) as c:
        mid = c.post("/v1/missions", json=mission_body(budget={"max_views": 5, "max_path_m": 2000})).json()["id"]
        assert c.post(f"/v1/missions/{mid}/start").status_code == 200
        assert len(fly(c, mid, 2)) == 2
        first = c.get("/healthz").headers["x-uavscan-replica"]
    t0 = time.monotonic()
    with TestClient(create_app(s.model_copy(update={"port": free_tcp_port()}))) as c:
        assert time.monotonic() - t0 < 30  # far below the 60 s deadline: released, not expired
        second = c.get("/healthz").headers["x-uavscan-replica"]
        assert c.get("/healthz").json()["missions_running"] == 1  # taken at start-up
        rest = []
        for i in range(2, 6):
            nv = c.get(f"/v1/missions/{mid}/next-view").json()["view"]
            r = post_frame(c, mid, frame_at(nv, seed=i), {"mission_seq": i})
            assert r.status_code == 200, r.text
            rest.append(r.json())
            if r.json()["done"]:
                break
        assert rest[-1]["done"] and [f["seq"] for f in c.get(f"/v1/missions/{mid}/frames").json()["frames"]] \
            == list(range(5))
        text = c.get(f"/v1/missions/{mid}/events?follow=false").text
        leases = [json.loads(d) for t, d in re.findall(r"event: (\w+)\r?\ndata: (.*)", text) if t == "lease"]
    assert [(x["replica"], x["reason"]) for x in leases] == [(first, "start"), (second, "released")]


def test_replicas_starting_at_once_create_the_schema_once(pg_url):
    """Replicas started together on a fresh database: the schema is created under an advisory lock, so none of
    them fails on another's CREATE TABLE (seen in `bench service --set replicas=2`: one replica exited)."""
    from service.db import Database

    barrier = threading.Barrier(4)
    errors: list = []

    def start() -> None:
        barrier.wait()
        try:
            Database(pg_url).dispose()
        except Exception as e:  # noqa: BLE001 - the assertion reports it
            errors.append(repr(e)[:300])

    threads = [threading.Thread(target=start) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert not errors, errors


def test_reconstruction_job_claimed_only_from_a_dead_replica_and_fenced(pg_url):
    """A job names its replica: nobody takes it while that replica beats; once it is silent another takes it
    (once: a third finds nothing), and the old replica's fence no longer finds the job its own."""
    from service.db import Database, Mission, ReconJob
    from service.lease import Leases

    db = Database(pg_url)
    mid, job = os.urandom(8).hex(), os.urandom(6).hex()
    r1, r2, r3 = (Leases(db, f"job-test-{i}", ttl_s=1.0) for i in (1, 2, 3))
    for r in (r1, r2, r3):
        r.register(f"http://{r.me}", "store")
    try:
        with db.session() as s:
            s.add(Mission(id=mid, owner="t", planner="orbit", spec={}, target={}, updated_at=time.time()))
            s.flush()
            s.add(ReconJob(id=job, mission_id=mid, state="running", params={}, metrics={}, created_at=time.time(),
                           replica_id=r1.me))
        assert r2.claim_jobs() == []  # r1 beats
        time.sleep(1.3)
        r2.heartbeat()
        r3.heartbeat()
        assert r2.claim_jobs() == [job] and r3.claim_jobs() == []
        with db.session() as s:
            assert r1.holds_job(s, job) is None and r2.holds_job(s, job) is not None
        with db.session() as s:
            s.get(ReconJob, job).state = "completed"
        r2.release_all()
        assert r3.claim_jobs() == []  # a finished job is nobody's to rerun
    finally:
        db.dispose()
