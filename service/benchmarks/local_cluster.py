"""Throwaway local infrastructure for `bench service --set replicas=N` and the service tests: a PostgreSQL server (the machine's
binaries; its own cluster in a temporary directory, Unix socket only) and a Ray head on loopback (token
authentication with a fresh token). Both are this process's children, stopped on exit; nothing else on the
machine is touched (no `ray stop`)."""

from __future__ import annotations

import contextlib
import glob
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def pg_bin() -> Path | None:
    """The directory of the machine's PostgreSQL server binaries (initdb, pg_ctl), or None."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    which = shutil.which("initdb")
    return Path(which).parent if which else None


@contextlib.contextmanager
def postgres() -> Iterator[str]:
    """An SQLAlchemy URL of a fresh, empty database ``uavscan`` on a new local PostgreSQL server: its own
    cluster in a temporary directory, Unix socket only, stopped and removed afterwards. As root the server runs
    as the ``postgres`` user (PostgreSQL refuses to run as root). The bench and the tests share it; fsync is
    off (a throwaway cluster: a crash loses nothing anyone keeps) and 200 connections leave room for several
    replicas' pools."""
    bindir = pg_bin()
    if bindir is None:
        raise RuntimeError("no PostgreSQL server binaries (initdb) here: scripts/setup.sh installs them, or pass "
                           "--set database_url=postgresql+psycopg2://…")
    root = Path(tempfile.mkdtemp(prefix="uavscan-pg-"))  # the system temp dir: the postgres user must reach it
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    as_root = os.geteuid() == 0
    user = "postgres" if as_root else os.environ.get("USER", "postgres")
    pre = ["runuser", "-u", "postgres", "--"] if as_root else []
    if as_root:
        shutil.chown(root, "postgres")
        shutil.chown(sock, "postgres")
    port = _free_port()

    def run(*args: str) -> None:
        subprocess.run([*pre, *args], check=True, capture_output=True, timeout=180)

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", user, "-A", "trust", "--no-sync", "-E", "UTF8")
        run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(root / "server.log"), "-w", "-t", "120", "-o",
            f"-k {sock} -p {port} -c listen_addresses='' -c fsync=off -c max_connections=200", "start")
        run(str(bindir / "createdb"), "-h", str(sock), "-p", str(port), "-U", user, "uavscan")
        yield f"postgresql+psycopg2://{user}@/uavscan?host={sock}&port={port}"
    finally:
        if (data / "postmaster.pid").exists():  # immediate: nothing in a throwaway cluster needs a checkpoint
            subprocess.run([*pre, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True, timeout=120)
        shutil.rmtree(root, ignore_errors=True)


@contextlib.contextmanager
def ray_head(num_cpus: int, log_path: Path) -> Iterator[dict]:
    """A Ray head on 127.0.0.1; yields {"gcs": "127.0.0.1:P", "client": "ray://127.0.0.1:Q", "env": {...}} where
    env (the token's path) must reach every process that connects to it."""
    root = Path(tempfile.mkdtemp(prefix="uavscan-bench-ray-"))
    (root / "auth_token").write_text(secrets.token_hex(32))
    env = {"RAY_AUTH_TOKEN_PATH": str(root / "auth_token"), "RAY_USAGE_STATS_ENABLED": "0"}
    gcs, client = _free_port(), _free_port()
    exe = Path(sys.executable).with_name("ray")
    with open(log_path, "ab") as log:
        p = subprocess.Popen([str(exe), "start", "--head", "--block", "--node-ip-address=127.0.0.1",
                              f"--port={gcs}", f"--ray-client-server-port={client}", f"--num-cpus={num_cpus}",
                              "--include-dashboard=false", "--disable-usage-stats"],
                             env={**os.environ, **env, "OMP_NUM_THREADS": "1"}, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
    try:
        t0 = time.monotonic()
        while not (_port_open(gcs) and _port_open(client)):
            if p.poll() is not None or time.monotonic() - t0 > 300:
                raise RuntimeError(f"the Ray head did not come up; see {log_path}")
            time.sleep(0.5)
        yield {"gcs": f"127.0.0.1:{gcs}", "client": f"ray://127.0.0.1:{client}", "env": env}
    finally:
        p.terminate()  # --block: the head stops the processes it started
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=60)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)  # what is left of this head's own process group
        p.wait(timeout=30)
        shutil.rmtree(root, ignore_errors=True)
