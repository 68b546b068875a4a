"""`uavscan serve` as a child process on a loopback port, for the demo and the benchmarks that drive the
service as its users do (over HTTP, in another process). One port and data directory for the object's life,
so a restart after `kill` is the same service to its clients."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServeProcess:
    """``start`` launches `uavscan serve` and waits for /healthz (returning its JSON), ``kill`` is a SIGKILL (no
    shutdown code runs, as in a crash), ``stop`` a SIGTERM and wait. ``env`` is added to this process's."""

    def __init__(self, data_dir: Path, log_path: Path, env: dict[str, str] | None = None):
        self.port, self.data_dir, self.log_path = free_port(), Path(data_dir), Path(log_path)
        self.env = dict(env or {})
        self.base = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen | None = None
        self.health: dict = {}

    def start(self, timeout_s: float = 180.0) -> dict:
        exe = Path(sys.executable).parent / "uavscan"
        cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "service.cli"]),
               "serve", "--port", str(self.port), "--data-dir", str(self.data_dir), "--log-level", "warning"]
        with open(self.log_path, "ab") as log:  # the child keeps its own descriptor
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **self.env})
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.proc.poll() is not None:
                raise RuntimeError(f"uavscan serve exited with {self.proc.returncode}; see {self.log_path}")
            try:
                r = httpx.get(f"{self.base}/healthz", timeout=2)
                if r.status_code == 200:
                    self.health = r.json()
                    return self.health
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise TimeoutError(f"uavscan serve did not become ready in {timeout_s:.0f} s; see {self.log_path}")

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
            self.proc.wait(timeout=20)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.kill()
