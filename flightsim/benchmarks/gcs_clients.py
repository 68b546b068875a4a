"""Ground stations as they come, pointed at the simulated vehicle: pymavlink by hand (identity, PX4 modes decoded
with pymavlink's own map, the mission and parameter protocols) and a scripted MAVProxy session. Used by
`bench link` and tests/flightsim/test_px4_*.py."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402 - MAVLINK20 must be set first

MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 = 2, 12


class VehicleThread:
    """An Autopilot on its own event loop thread, so blocking clients (pymavlink, a subprocess) drive it."""

    def __init__(self, **kw):
        self.kw = kw
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.ap = None

    def __enter__(self) -> VehicleThread:
        from flightsim.autopilot import Autopilot

        self.thread.start()

        async def up():
            self.ap = Autopilot(**self.kw)
            await self.ap.start()

        asyncio.run_coroutine_threadsafe(up(), self.loop).result(30)
        return self

    def __exit__(self, *exc) -> None:
        if self.ap is not None:
            asyncio.run_coroutine_threadsafe(self.ap.stop(), self.loop).result(30)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)

    def home_distance_m(self) -> float:
        st = self.ap.vehicle.state
        return float(math.hypot(*(st.position[:2] - self.ap.home_enu[:2])))


def px4_mode(hb) -> str:
    """The mode a heartbeat says, as pymavlink decodes it (UNKNOWN unless it is PX4-encoded)."""
    if hb.autopilot != MAV_AUTOPILOT_PX4:
        return "UNKNOWN"
    return mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode)


def plan_items(plan: dict) -> list[dict]:
    """MISSION_ITEM_INT fields for a QGroundControl `.plan` (SimpleItems; null params are NaN), as a ground
    station loading the file sends them."""
    out = []
    for k, it in enumerate(plan["mission"]["items"]):
        if it.get("type") != "SimpleItem":
            raise ValueError(f"item {k}: only SimpleItems are flown, got {it.get('type')}")
        p = [math.nan if v is None else float(v) for v in it["params"]]
        out.append({"seq": k, "frame": int(it["frame"]), "command": int(it["command"]), "current": int(k == 0),
                    "autocontinue": int(bool(it.get("autoContinue", True))), "param1": p[0], "param2": p[1],
                    "param3": p[2], "param4": p[3], "x": int(round(p[4] * 1e7)) if math.isfinite(p[4]) else 0,
                    "y": int(round(p[5] * 1e7)) if math.isfinite(p[5]) else 0, "z": p[6] if math.isfinite(p[6]) else 0.0})
    return out


class PymavlinkGcs:
    """A ground station written against pymavlink alone. ``pump`` reads the link (sending our GCS heartbeat every
    second) and keeps what it saw: ``modes`` (each change of the decoded heartbeat mode), ``last`` (per type)."""

    def __init__(self, port: int, sysid: int = 245):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=190)
        self.sysid = sysid
        self.modes: list[str] = []
        self.heartbeats: list = []
        self.last: dict = {}
        self.reached: list[int] = []
        self.texts: list[str] = []
        self._hb_at = 0.0

    def close(self) -> None:
        self.conn.close()

    def _handle(self, m) -> None:
        t = m.get_type()
        if m.get_srcSystem() != 1:
            return
        self.last[t] = m
        if t == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.heartbeats.append(m)
            mode = px4_mode(m)
            if not self.modes or self.modes[-1] != mode:
                self.modes.append(mode)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append(int(m.seq))
        elif t == "STATUSTEXT":
            self.texts.append(m.text)

    def pump(self, seconds: float = 0.1, until=None):
        """Reads for ``seconds`` or until ``until(msg)`` is true for a message (returned)."""
        t_end = time.monotonic() + seconds
        while True:
            now = time.monotonic()
            if now - self._hb_at >= 1.0:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
                self._hb_at = now
            left = t_end - now
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(0.2, left))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self._handle(m)
            if until is not None and until(m):
                return m

    def wait(self, kind: str, timeout: float, cond=lambda m: True):
        m = self.pump(timeout, lambda m: m.get_type() == kind and m.get_srcSystem() == 1 and cond(m))
        if m is None:
            raise TimeoutError(f"no {kind} within {timeout} s")
        return m

    def wait_state(self, pred, timeout: float) -> bool:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return True
            self.pump(0.2)
        return pred()

    def identity(self, timeout: float = 15.0):
        hb = self.wait("HEARTBEAT", timeout, lambda m: m.get_srcComponent() == 1)
        self.conn.target_system, self.conn.target_component = 1, 1
        return hb

    def command(self, cmd: int, *params: float, timeout: float = 5.0) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        return int(self.wait("COMMAND_ACK", timeout, lambda m: m.command == cmd).result)

    def set_mode(self, name: str, timeout: float = 5.0) -> int:
        """pymavlink's own PX4 path: its px4_map by name → MAV_CMD_DO_SET_MODE; the COMMAND_ACK's result."""
        self.conn.set_mode(name)
        return int(self.wait("COMMAND_ACK", timeout, lambda m: m.command == 176).result)

    def set_mode_message(self, name: str) -> None:
        """The SET_MODE message (no acknowledgement in MAVLink): base mode + PX4 custom mode from px4_map."""
        base, main, sub = mavutil.px4_map[name]
        self.conn.mav.set_mode_send(1, base, (sub << 24) | (main << 16))

    def upload(self, items: list[dict], timeout: float = 20.0) -> int:
        """The mission protocol: COUNT, then every item the vehicle requests; the MISSION_ACK type."""
        self.conn.mav.mission_count_send(1, 1, len(items), 0)
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            m = self.pump(t_end - time.monotonic(), lambda m: m.get_type() in (
                "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") and m.get_srcSystem() == 1)
            if m is None:
                break
            if m.get_type() == "MISSION_ACK":
                return int(m.type)
            f = items[m.seq]
            self.conn.mav.mission_item_int_send(1, 1, f["seq"], f["frame"], f["command"], f["current"],
                                                f["autocontinue"], f["param1"], f["param2"], f["param3"],
                                                f["param4"], f["x"], f["y"], f["z"], 0)
        raise TimeoutError("mission upload: no MISSION_ACK")

    def param_set(self, name: str, value: float, kind: int = 9, timeout: float = 5.0):
        """PARAM_SET; the answer: a PARAM_VALUE for the name or a PARAM_ERROR."""
        self.conn.mav.param_set_send(1, 1, name.encode(), value, kind)
        return self.pump(timeout, lambda m: m.get_srcSystem() == 1 and (
            (m.get_type() == "PARAM_VALUE" and m.param_id == name) or m.get_type() == "PARAM_ERROR"))

    def param_list(self, timeout: float = 10.0) -> dict[str, object]:
        self.conn.mav.param_request_list_send(1, 1)
        got: dict = {}
        count = [None]

        def done(m) -> bool:
            if m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 1:
                got[m.param_id] = m
                count[0] = m.param_count
            return count[0] is not None and len(got) >= count[0]

        self.pump(timeout, done)
        return got


def wpl_file(path: Path, home_lat: float, home_lon: float, legs_enu: list[tuple[float, float]], alt: float) -> Path:
    """A QGC WPL 110 mission for MAVProxy's `wp load`. MAVProxy sends line 0 as an item (not as home), so it is a
    NAV_TAKEOFF at home; then waypoints at ``legs_enu`` metres east/north of home."""
    from conventions.geo import GeoPoint, LocalFrame

    local = LocalFrame(GeoPoint(home_lat, home_lon, 0.0))
    lines = ["QGC WPL 110", f"0\t1\t3\t22\t0\t0\t0\t0\t{home_lat:.7f}\t{home_lon:.7f}\t{alt:.1f}\t1"]
    for k, (e, n) in enumerate(legs_enu, start=1):
        g = local.to_geodetic((e, n, 0.0))
        lines.append(f"{k}\t0\t3\t16\t0\t0\t0\t0\t{g.lat_deg:.7f}\t{g.lon_deg:.7f}\t{alt:.1f}\t1")
    path.write_text("\n".join(lines) + "\n")
    return path


class MavproxySession:
    """`mavproxy.py --master=udpin:…` as a subprocess, driven through its stdin like a person at its prompt."""

    def __init__(self, port: int, state_dir: Path):
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) or shutil.which("mavproxy.py")
        if exe is None:
            raise FileNotFoundError("mavproxy.py not installed (pip install mavproxy: the dev extra)")
        state_dir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={state_dir}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1,
            env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []  # its output and our commands (">>> …"), in order
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def mark(self) -> int:
        return len(self.lines)

    def send(self, cmd: str) -> int:
        """Types ``cmd`` at the prompt; returns the mark its output starts at."""
        at = self.mark()
        self.lines.append(f">>> {cmd}")
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return at

    def expect(self, pattern: str, timeout: float, since: int = 0) -> re.Match | None:
        """The first output line from mark ``since`` on that matches ``pattern``; None after ``timeout``."""
        rx = re.compile(pattern)
        t_end, i = time.monotonic() + timeout, since
        while True:
            while i < len(self.lines):
                m = None if self.lines[i].startswith(">>> ") else rx.search(self.lines[i])
                i += 1
                if m:
                    return m
            if time.monotonic() >= t_end:
                return None
            time.sleep(0.05)

    def set_mode(self, name: str, main: int, sub: int, timeout: float = 10.0) -> str:
        """`mode NAME`; MAVProxy 1.8.75 with pymavlink 2.4.50 fails that for PX4 in the client ('required argument
        is not a float': it passes px4_map's tuple as a number), so then the same DO_SET_MODE goes out through
        `long`. Returns how the mode was set ("mode" / "long") or "" if MAVProxy never showed it."""
        shown = rf"Mode {name}\b|^{name}> "
        at = self.send(f"mode {name}")
        m = self.expect(rf"{shown}|ERROR in command \['{name}'\]", timeout, at)
        if m is not None and not m.group(0).startswith("ERROR"):
            return "mode"
        at = self.send(f"long DO_SET_MODE 29 {main} {sub}")
        return "long" if self.expect(shown, timeout, at) is not None else ""

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.proc.stdin.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
