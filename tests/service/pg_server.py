"""A throwaway PostgreSQL server for the service tests: its own cluster in a temp dir, Unix socket only, a free
port number, stopped and removed afterwards. Uses the machine's PostgreSQL binaries (setup.sh installs them);
as root, the server runs as the ``postgres`` user because PostgreSQL refuses to run as root."""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from contextlib import contextmanager
from pathlib import Path

from helpers import free_tcp_port


def pg_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    which = shutil.which("initdb")
    return Path(which).parent if which else None


@contextmanager
def postgres_server():
    """Yields an SQLAlchemy URL of a fresh, empty database ``uavscan``."""
    bindir = pg_bin()
    if bindir is None:
        raise RuntimeError("no PostgreSQL binaries (initdb) on this machine: run scripts/setup.sh")
    root = Path(tempfile.mkdtemp(prefix="uavscan-pg-"))  # under /tmp: the postgres user must reach it
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    as_root = os.geteuid() == 0
    user = "postgres" if as_root else os.environ.get("USER", "postgres")
    if as_root:
        shutil.chown(root, "postgres")
        shutil.chown(sock, "postgres")
    pre = ["runuser", "-u", "postgres", "--"] if as_root else []
    port = free_tcp_port()
    log = root / "server.log"

    def run(*args: str) -> None:
        subprocess.run([*pre, *args], check=True, capture_output=True, timeout=120)

    try:
        run(str(bindir / "initdb"), "-D", str(data), "-U", user, "-A", "trust", "--no-sync", "-E", "UTF8")
        run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(log), "-w", "-t", "60", "-o",
            f"-k {sock} -p {port} -c listen_addresses='' -c fsync=off", "start")
        run(str(bindir / "createdb"), "-h", str(sock), "-p", str(port), "-U", user, "uavscan")
        yield f"postgresql+psycopg2://{user}@/uavscan?host={sock}&port={port}"
    finally:
        if (data / "postmaster.pid").exists():
            subprocess.run([*pre, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop"],
                           capture_output=True, timeout=60)
        shutil.rmtree(root, ignore_errors=True)
