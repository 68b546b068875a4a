"""The MAVLink mission protocol (upload, download, clear, set current) as this vehicle speaks it.

It runs on MavlinkDirectServer messages rather than MissionRawServer: MissionRawServer acknowledges and stores
every upload, so a vehicle behind it could neither NACK a mission it cannot fly nor keep serving the one it is
flying. Here every MISSION_ITEM_INT is validated as it arrives and a bad one NACKs the whole upload.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from flightsim.autopilot.items import (
    MAV_MISSION_ACCEPTED,
    MAV_MISSION_INVALID_SEQUENCE,
    MAV_MISSION_NO_SPACE,
    MAV_MISSION_UNSUPPORTED,
    MAV_SEVERITY_ERROR,
    MAX_ITEMS,
    MissionRejected,
    MissionValidator,
    RawItem,
)

Peer = tuple[int, int]
MESSAGES = ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST",
            "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL")


@dataclass
class _Upload:
    count: int
    sysid: int
    compid: int
    items: list[RawItem] = field(default_factory=list)
    last_activity: float = 0.0
    retries: int = 0


class MissionProtocol:
    """``handle(name, fields, peer)`` for each incoming mission message; replies go out through ``send``.

    ``mission()`` is the mission being flown (served to downloads), ``adopt(items)`` replaces it after a complete
    valid upload (or a clear), ``set_current(seq)`` moves the current item (``current()`` is the MISSION_CURRENT it then sends), ``changed()`` is awaited after the
    mission changed and before the ACK (a ground station may start the mission the moment it sees the ACK).
    """

    def __init__(self, validator: MissionValidator, send: Callable[[str, dict], Awaitable[None]],
                 mission: Callable[[], list[RawItem]], adopt: Callable[[list[RawItem]], None],
                 set_current: Callable[[int], bool], current: Callable[[], dict], changed: Callable[[], Awaitable[None]],
                 event: Callable[[str, int], None], item_timeout_s: float = 1.0, max_retries: int = 5,
                 clock: Callable[[], float] = time.monotonic):
        self.validator = validator
        self._send, self._mission, self._adopt = send, mission, adopt
        self._set_current, self._current = set_current, current
        self._changed, self._event, self._clock = changed, event, clock
        self.item_timeout_s, self.max_retries = item_timeout_s, max_retries
        self.rejections: list[str] = []
        self.upload: _Upload | None = None
        self._pending: set[asyncio.Future] = set()

    async def handle(self, name: str, f: dict, peer: Peer) -> None:
        mtype = int(f.get("mission_type", 0) or 0)
        if name == "MISSION_COUNT":
            await self._on_count(int(f["count"]), mtype, peer)
        elif name == "MISSION_ITEM_INT":
            await self._on_item(RawItem.from_fields(f), peer)
        elif name == "MISSION_REQUEST_LIST":
            items = self._mission() if mtype == 0 else []
            await self._send("MISSION_COUNT", {"target_system": peer[0], "target_component": peer[1],
                                               "count": len(items), "mission_type": mtype})
        elif name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(f["seq"])
            items = self._mission() if mtype == 0 else []
            if seq >= len(items):
                await self.ack(peer, MAV_MISSION_INVALID_SEQUENCE, mtype)
                return
            fields = items[seq].to_fields()
            fields.update(target_system=peer[0], target_component=peer[1])
            await self._send("MISSION_ITEM_INT", fields)
        elif name == "MISSION_SET_CURRENT":
            seq = int(f["seq"])
            if self._set_current(seq):
                self._event(f"current mission item set to {seq}", logging.INFO)
                await self._send("MISSION_CURRENT", self._current())
            else:
                await self.statustext(f"no mission item {seq}", MAV_SEVERITY_ERROR)
        elif name == "MISSION_CLEAR_ALL":
            if mtype in (0, 255):
                self._adopt([])
                await self._changed()
            await self.ack(peer, MAV_MISSION_ACCEPTED, mtype)

    async def _on_count(self, count: int, mtype: int, peer: Peer) -> None:
        if mtype != 0:
            if count == 0:
                await self.ack(peer, MAV_MISSION_ACCEPTED, mtype)
            else:
                await self.reject(peer, MissionRejected(MAV_MISSION_UNSUPPORTED,
                                                        f"mission_type {mtype} (fence/rally) not supported"), mtype)
            return
        if count == 0:
            self._adopt([])
            await self._changed()
            await self.ack(peer, MAV_MISSION_ACCEPTED)
            return
        if count > MAX_ITEMS:
            await self.reject(peer, MissionRejected(MAV_MISSION_NO_SPACE, f"{count} items, at most {MAX_ITEMS}"))
            return
        self.upload = _Upload(count=count, sysid=peer[0], compid=peer[1], last_activity=self._clock())
        await self._request_item(0)

    async def _on_item(self, item: RawItem, peer: Peer) -> None:
        up = self.upload
        if up is None or peer != (up.sysid, up.compid):
            return
        expected = len(up.items)
        up.last_activity, up.retries = self._clock(), 0
        if item.seq != expected:
            await self._request_item(expected)
            return
        try:
            self.validator.check(item)
        except MissionRejected as e:
            self.upload = None
            await self.reject(peer, e)
            return
        up.items.append(item)
        if len(up.items) < up.count:
            await self._request_item(len(up.items))
        else:
            self.upload = None
            self._adopt(up.items)
            await self._changed()
            await self.ack(peer, MAV_MISSION_ACCEPTED)

    async def _request_item(self, seq: int) -> None:
        up = self.upload
        if up is not None:
            await self._send("MISSION_REQUEST_INT", {"target_system": up.sysid, "target_component": up.compid,
                                                     "seq": seq, "mission_type": 0})

    async def ack(self, peer: Peer, code: int, mtype: int = 0) -> None:
        await self._send("MISSION_ACK", {"target_system": peer[0], "target_component": peer[1], "type": code,
                                         "mission_type": mtype})

    async def statustext(self, text: str, severity: int) -> None:
        await self._send("STATUSTEXT", {"severity": severity, "text": text[:50], "id": 0, "chunk_seq": 0})

    async def reject(self, peer: Peer, e: MissionRejected, mtype: int = 0) -> None:
        self.rejections.append(e.reason)
        n = len(self._mission())
        self._event(f"mission rejected: {e.reason}" + (f"; still flying the previous {n}-item mission" if n else ""),
                    logging.WARNING)
        await self.ack(peer, e.code, mtype)
        await self.statustext(f"Mission rejected: {e.reason}", MAV_SEVERITY_ERROR)

    def check_timeout(self) -> None:
        """Called periodically: re-requests a stalled item, gives the upload up after ``max_retries``."""
        up = self.upload
        if up is None or self._clock() - up.last_activity < self.item_timeout_s:
            return
        if up.retries >= self.max_retries:
            self._event(f"mission upload from {up.sysid}/{up.compid} timed out at item {len(up.items)}",
                        logging.WARNING)
            self.upload = None
            return
        up.retries += 1
        up.last_activity = self._clock()
        t = asyncio.ensure_future(self._request_item(len(up.items)))  # held: the loop keeps tasks only weakly
        self._pending.add(t)
        t.add_done_callback(self._pending.discard)
