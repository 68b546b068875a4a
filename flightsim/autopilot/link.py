"""The vehicle's MAVLink transport: UDP sockets of our own between MAVSDK (on a ``raw://`` connection) and the
ground stations.

MAVSDK 4's server component sends the heartbeat itself, and always as ``MAV_AUTOPILOT_GENERIC`` (only the MAV_TYPE
is configurable, and not from Python); a ground station picks its firmware plugin and its flight-mode map from
that heartbeat. So the vehicle owns the wire: every outgoing message passes ``rewrite`` (the heartbeat and
AUTOPILOT_VERSION are re-encoded with this vehicle's identity, keeping MAVSDK's sequence numbers), and incoming
messages the vehicle answers itself (``intercept``: mode setting, parameters, MAVFTP) never reach MAVSDK, so no
second, contradicting answer goes out.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import threading
from collections.abc import Callable
from urllib.parse import urlsplit

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402 - MAVLINK20 must be set first

log = logging.getLogger(__name__)
_IDS = {name: cls.id for cls in mavlink2.mavlink_map.values() for name in [cls.msgname]}


def frames(data: bytes) -> list[tuple[int, bytes]]:
    """Splits a datagram into MAVLink frames by their headers alone: (msgid, frame bytes); a tail that is not a
    whole frame comes back as (-1, rest). Cheaper than decoding: most traffic is only passed on."""
    out, i, n = [], 0, len(data)
    while i < n:
        stx = data[i]
        if stx == 0xFD and i + 10 <= n:
            length = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif stx == 0xFE and i + 6 <= n:
            length, msgid = 8 + data[i + 1], data[i + 5]
        else:
            out.append((-1, data[i:]))
            break
        out.append((msgid, data[i:i + length]))
        i += length
    return out

Rewrite = Callable[[object], object | None]  # a decoded message → the message to send instead (None: unchanged)
Intercept = Callable[[object], bool]  # on the receive thread: True when the vehicle takes the message itself


def parse_url(url: str) -> tuple[str, str, int]:
    """``udpout://HOST:PORT`` (send there) or ``udpin://HOST:PORT`` / ``udp://HOST:PORT`` (listen there)."""
    u = urlsplit(url)
    if u.scheme not in ("udpout", "udpin", "udp") or u.port is None:
        raise ValueError(f"connection {url!r}: only udpout://HOST:PORT and udpin://HOST:PORT are supported")
    return ("out" if u.scheme == "udpout" else "in"), (u.hostname or "0.0.0.0"), int(u.port)


class _Endpoint:
    def __init__(self, url: str):
        self.url = url
        kind, host, port = parse_url(url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.3)
        self.peers: set[tuple[str, int]] = set()
        if kind == "out":
            self.sock.bind(("0.0.0.0", 0))
            self.peers.add((socket.gethostbyname(host), port))
        else:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind((host, port))
        self.kind = kind
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True


class RawLink:
    """Bridges a MAVSDK instance with a ``raw://`` connection to UDP endpoints (one per URL)."""

    def __init__(self, urls: tuple[str, ...], rewrite: dict[str, Rewrite], intercept: dict[str, Intercept]):
        self.urls = urls
        self.rewrite, self.intercept = rewrite, intercept
        self._rewrite_ids = {_IDS[k] for k in rewrite}
        self._intercept_ids = {_IDS[k] for k in intercept}
        for u in urls:
            parse_url(u)  # fail before anything is bound
        self._eps: list[_Endpoint] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._out_parser = mavlink2.MAVLink(None)
        self._out_parser.robust_parsing = True
        self._lock = threading.Lock()
        self._mavsdk = None
        self.sent = self.received = self.rewritten = 0

    def start(self, mavsdk) -> None:
        self._mavsdk = mavsdk
        self._eps = [_Endpoint(u) for u in self.urls]
        mavsdk.subscribe_raw_bytes_to_be_sent(self._on_outgoing)
        for ep in self._eps:
            t = threading.Thread(target=self._receive, args=(ep,), name=f"mavlink-rx {ep.url}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        for ep in self._eps:
            with contextlib.suppress(OSError):
                ep.sock.close()
        self._eps = []

    # --- MAVSDK → ground stations ----------------------------------------------------------------------------
    def _on_outgoing(self, data: bytes) -> None:
        try:
            data = self._rewritten(data)
        except Exception:  # a bad rewrite must not silence the link: send MAVSDK's original
            log.exception("could not rewrite an outgoing message")
        for ep in self._eps:
            for peer in tuple(ep.peers):
                with contextlib.suppress(OSError):
                    ep.sock.sendto(data, peer)
        self.sent += 1

    def _rewritten(self, data: bytes) -> bytes:
        if not any(mid in self._rewrite_ids for mid, _ in frames(data)):
            return data
        with self._lock:
            msgs = self._out_parser.parse_buffer(data) or []
            out = []
            for m in msgs:
                fn = self.rewrite.get(m.get_type())
                new = fn(m) if fn is not None else None
                if new is None:
                    out.append(m.get_msgbuf())
                    continue
                # same source and sequence number as MAVSDK's original: ground stations count lost packets by seq
                p = self._out_parser
                p.seq, p.srcSystem, p.srcComponent = m.get_seq(), m.get_srcSystem(), m.get_srcComponent()
                out.append(new.pack(p))
                self.rewritten += 1
            return b"".join(bytes(b) for b in out) if msgs else data

    # --- ground stations → MAVSDK (or the vehicle's own handlers) --------------------------------------------
    def _receive(self, ep: _Endpoint) -> None:
        while not self._stop.is_set():
            try:
                data, addr = ep.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            if ep.kind == "in":
                ep.peers.add(addr)
            self.received += 1
            if not any(mid in self._intercept_ids for mid, _ in frames(data)):
                self._pass(data)
                continue
            try:
                msgs = ep.parser.parse_buffer(data) or []
            except Exception:
                msgs = []
            taken = [self._take(m) for m in msgs]
            if not any(taken):
                self._pass(data)
                continue
            for m, t in zip(msgs, taken, strict=True):
                if not t:
                    self._pass(bytes(m.get_msgbuf()))

    def _take(self, m) -> bool:
        fn = self.intercept.get(m.get_type())
        if fn is None:
            return False
        try:
            return bool(fn(m))
        except Exception:
            log.exception("error handling %s", m.get_type())
            return False

    def _pass(self, data: bytes) -> None:
        if self._mavsdk is not None and not self._stop.is_set():
            self._mavsdk.pass_received_raw_bytes(data)
