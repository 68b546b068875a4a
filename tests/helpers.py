"""Helpers shared by every test package (tests/ is on sys.path through tests/conftest.py): free loopback ports,
running the `uavscan` command line as a subprocess, the way a user runs it, and the exact depth of a box."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def box_depth(bbox, pose, intr):
    """Exact z-depth image of an axis-aligned box seen from ``pose`` (world_from_camera, OpenCV axes) by slab
    tests, 0 where a ray misses: a sensor stand-in when the geometry is a box and the renderer is not needed."""
    import numpy as np

    bbox = np.asarray(bbox, np.float64)
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u, float)], -1).reshape(-1, 3)
    d = cam @ np.asarray(pose)[:3, :3].T
    o = np.asarray(pose)[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (bbox[0] - o) / d, (bbox[1] - o) / d
    tn, tf = np.nanmax(np.minimum(t0, t1), 1), np.nanmin(np.maximum(t0, t1), 1)
    hit = (tf > tn) & (tn > 0)
    return np.where(hit, tn, 0.0).reshape(intr.height, intr.width).astype(np.float32)  # t is z-depth: cam z = 1


def free_tcp_port() -> int:
    """A loopback TCP port nobody listens on right now (the OS picks it, so parallel workers do not collide)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A loopback UDP port nobody is bound to right now (MAVLink links)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def uavscan_exe() -> list[str]:
    """The installed `uavscan` console script of this interpreter's venv (what the README runs)."""
    exe = Path(sys.executable).with_name("uavscan")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "service.cli"]


def run_uavscan(args: list[str], cwd: Path, timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    """`uavscan ARGS` in ``cwd`` with one math thread; raises with the output's tail when it fails."""
    full_env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", **(env or {})}
    p = subprocess.run([*uavscan_exe(), *args], cwd=cwd, env=full_env, capture_output=True, text=True,
                       timeout=timeout)
    if p.returncode != 0:
        raise AssertionError(f"uavscan {' '.join(args)} exited {p.returncode}:\n{p.stdout[-3000:]}\n"
                             f"{p.stderr[-3000:]}")
    return p


def last_json_line(text: str) -> dict:
    """The one JSON object a benchmark or the demo prints last (docs/design.md §Benchmarks)."""
    for line in reversed(text.strip().splitlines()):
        line = line.strip()
        if line.startswith("{"):
            return json.loads(line)
    raise AssertionError(f"no JSON line in the output:\n{text[-2000:]}")
