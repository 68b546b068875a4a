"""A mission survives `kill -9` of the service: every acknowledged frame is still there after a restart, and
the mission finishes from where it was."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from helpers import free_tcp_port as _free_port
from svc_helpers import frame_at, mission_body

from conventions.wire import encode_frame


def _serve(data_dir: Path, port: int, log: Path | None = None) -> subprocess.Popen:
    """`uavscan serve` on data_dir; its stderr to ``log`` when given (a vehicle link's MAVSDK logging would
    fill an unread pipe and block the service)."""
    exe = Path(sys.executable).parent / "uavscan"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    err = open(log, "ab") if log is not None else subprocess.PIPE  # noqa: SIM115 (the child holds it)
    p = subprocess.Popen([str(exe), "serve", "--port", str(port), "--data-dir", str(data_dir),
                          "--perception", "classical", "--log-level", "warning"], env=env,
                         stdout=subprocess.DEVNULL, stderr=err)
    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return p
        except httpx.HTTPError:
            pass
        if p.poll() is not None:
            tail = p.stderr.read() if p.stderr is not None else Path(log).read_bytes()
            raise AssertionError(f"serve exited: {tail.decode()[-2000:]}")
        time.sleep(0.1)
    p.kill()
    raise AssertionError("serve did not come up")


def _post(base: str, mid: str, view: dict, i: int) -> httpx.Response:
    files, data = encode_frame(frame_at(view, i), {"mission_seq": i})
    return httpx.post(f"{base}/v1/missions/{mid}/frames", files=files, data=data, timeout=60)


def test_sigkill_mid_mission_loses_nothing(tmp_path):
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    p = _serve(tmp_path, port)
    try:
        mid = httpx.post(f"{base}/v1/missions", json=mission_body(), timeout=30).json()["id"]
        view = httpx.post(f"{base}/v1/missions/{mid}/start", timeout=60).json()["next_view"]
        acked, flown = [], []
        for i in range(3):
            flown.append(view)
            r = _post(base, mid, view, i)
            assert r.status_code == 200, r.text
            acked.append(r.json()["seq"])
            view = r.json()["next_view"]
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
        p = _serve(tmp_path, port)
        m = httpx.get(f"{base}/v1/missions/{mid}", timeout=30).json()
        assert m["state"] == "running" and m["frames"] == 3
        assert m["next_view"] == view  # the view proposed before the kill is still the one to fly
        # a retry of the last acknowledged frame (same number, capture time and pose) is recognised, not
        # counted twice
        r = _post(base, mid, flown[2], 2)
        assert r.json()["duplicate"] is True and r.json()["seq"] == 2
        assert httpx.get(f"{base}/v1/missions/{mid}", timeout=30).json()["frames"] == 3
        # the same number and time from another place is another frame (a vehicle numbers items per upload)
        r = _post(base, mid, view, 2)
        assert r.status_code == 200 and r.json()["duplicate"] is False and r.json()["seq"] == 3, r.text
        acked.append(r.json()["seq"])
        view, i = r.json()["next_view"], 3
        while True:
            r = _post(base, mid, view, i)
            assert r.status_code == 200, r.text
            acked.append(r.json()["seq"])
            if r.json()["done"]:
                break
            view, i = r.json()["next_view"], i + 1
        frames = httpx.get(f"{base}/v1/missions/{mid}/frames", timeout=30).json()["frames"]
        assert [f["seq"] for f in frames] == acked == list(range(6))
        for f in frames:
            assert httpx.get(f"{base}/v1/missions/{mid}/frames/{f['seq']}/rgb.png", timeout=30).status_code == 200
        assert httpx.get(f"{base}/v1/missions/{mid}", timeout=30).json()["state"] == "completed"
    finally:
        p.kill()
        p.wait(timeout=10)
