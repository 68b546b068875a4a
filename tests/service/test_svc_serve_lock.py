"""One service per data directory: a second lifespan (or `uavscan serve`) on a directory in use refuses to
start, since both would resume the same missions; the lock goes with the holder."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import DataDirInUse, create_app, lock_data_dir, unlock_data_dir


def test_second_lifespan_on_locked_dir_fails_and_lock_is_released(settings):
    with TestClient(create_app(settings)) as c:
        assert c.get("/healthz").status_code == 200
        with pytest.raises(DataDirInUse, match="in use by another uavscan service") as e:
            with TestClient(create_app(settings)):
                pass
        assert f"pid {os.getpid()}" in str(e.value) and "--data-dir" in str(e.value)
        assert c.get("/healthz").status_code == 200  # the refused one did not disturb the holder
        # `uavscan serve` says so before starting uvicorn
        exe = Path(sys.executable).parent / "uavscan"
        r = subprocess.run([str(exe), "serve", "--data-dir", str(settings.data_dir), "--port", "0"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and "refusing to start" in r.stderr and "in use" in r.stderr, r.stderr
    with TestClient(create_app(settings)) as c:  # released at shutdown
        assert c.get("/healthz").status_code == 200


def test_lock_of_a_killed_process_does_not_block(tmp_path):
    code = ("import sys, time; from service.app import lock_data_dir; lock_data_dir(sys.argv[1]); "
            "print('locked', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "locked"
        with pytest.raises(DataDirInUse, match=f"pid {p.pid}"):
            lock_data_dir(tmp_path)
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    assert (tmp_path / ".serve.lock").is_file()  # the stale file is still there, and does not matter
    unlock_data_dir(lock_data_dir(tmp_path))
