"""The parameter protocol (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET → PARAM_VALUE), PX4 style.

The vehicle serves only the parameters it really uses (``DEFS``); a PARAM_SET of a name it does not have, of the
wrong type or out of range is refused with PARAM_ERROR and a STATUSTEXT naming it (and, for a known name, the
unchanged PARAM_VALUE, which is what a waiting ground station compares against). INT32 values travel
byte-wise in the float field, as PX4 sends them (AUTOPILOT_VERSION announces PARAM_ENCODE_BYTEWISE).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

REAL32, INT32 = 9, 6
PARAM_ERROR_DOES_NOT_EXIST, PARAM_ERROR_VALUE_OUT_OF_RANGE = 1, 2
MAV_SEVERITY_ERROR = 3


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


@dataclass
class Param:
    name: str
    kind: int
    value: float
    lo: float
    hi: float
    doc: str
    choices: tuple[int, ...] = ()

    def accepts(self, v: float) -> bool:
        # bounds as float32, as the value travelled: 0.03 arrives as 0.0299999993
        if not math.isfinite(v) or not _f32(self.lo) <= v <= _f32(self.hi):
            return False
        return not self.choices or int(v) in self.choices


def defs(takeoff_alt_m: float, cruise_speed: float, link_loss_s: float) -> list[Param]:
    """The served set, PX4's names and units; defaults follow the vehicle's constructor."""
    return [
        Param("MIS_TAKEOFF_ALT", REAL32, takeoff_alt_m, 1.0, 300.0, "takeoff altitude, m above home"),
        Param("RTL_RETURN_ALT", REAL32, takeoff_alt_m, 1.0, 300.0, "lowest altitude a return to launch flies home at"),
        Param("MPC_XY_CRUISE", REAL32, cruise_speed, 0.5, 20.0, "horizontal speed of missions, RTL and hold, m/s"),
        Param("GF_MAX_HOR_DIST", REAL32, 2000.0, 0.0, 2000.0, "geofence radius about home, m (0: off)"),
        Param("GF_MAX_VER_DIST", REAL32, 300.0, 0.0, 300.0, "geofence ceiling above home, m (0: off)"),
        Param("GF_ACTION", INT32, 3, 0, 5, "geofence breach: 0 none, 1 warning, 3 return, 5 land", (0, 1, 3, 5)),
        Param("COM_DL_LOSS_T", INT32, round(link_loss_s), 1, 300, "data link loss timeout, s"),
        Param("NAV_DLL_ACT", INT32, 3, 0, 3, "data link loss: 0 disabled, 3 return", (0, 3)),
        Param("COM_LOW_BAT_ACT", INT32, 3, 0, 3, "battery failsafe: 0 warning, 2 land, 3 return then land",
              (0, 2, 3)),
        Param("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "low battery warning, fraction of capacity"),
        Param("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.25, "critical battery: return (COM_LOW_BAT_ACT 3) or land"),
        Param("BAT_EMERGEN_THR", REAL32, 0.05, 0.03, 0.1, "emergency battery: land where it is"),
        Param("BAT1_CAPACITY", REAL32, 30000.0, 100.0, 100000.0, "pack capacity, mAh"),
        Param("BAT1_N_CELLS", INT32, 4, 2, 12, "cells in series"),
    ]


def encode(p: Param) -> float:
    """The PARAM_VALUE float for ``p``: INT32 byte-wise (PX4)."""
    if p.kind == INT32:
        return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
    return float(p.value)


def decode(value: float, kind: int) -> float:
    if kind == INT32:
        return float(struct.unpack("<i", struct.pack("<f", float(value)))[0])
    return float(value)


def _name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamTable:
    """``handle(msg, peer)`` answers one PARAM_* message (a decoded pymavlink message); ``apply(name, value)`` is
    called after an accepted set, before the PARAM_VALUE goes out."""

    def __init__(self, params: list[Param], send: Callable[[str, dict], Awaitable[None]],
                 apply: Callable[[str, float], None], event: Callable[[str], None]):
        self.params = params
        self.by_name = {p.name: i for i, p in enumerate(params)}
        self._send, self._apply, self._event = send, apply, event
        self.refused: list[str] = []

    def __getitem__(self, name: str) -> float:
        return self.params[self.by_name[name]].value

    def set(self, name: str, value: float) -> None:
        """Sets (and applies) a served parameter from the vehicle's side (constructor arguments, tests)."""
        p = self.params[self.by_name[name]]
        if not p.accepts(value):
            raise ValueError(f"{name} = {value} outside [{p.lo:g}, {p.hi:g}]")
        p.value = float(value)
        self._apply(name, p.value)

    async def handle(self, msg, peer: tuple[int, int]) -> None:
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            for i in range(len(self.params)):
                await self._value(i)
        elif t == "PARAM_REQUEST_READ":
            i = int(msg.param_index) if int(msg.param_index) >= 0 else self.by_name.get(_name(msg.param_id))
            if i is None or not 0 <= i < len(self.params):
                await self._error(peer, _name(msg.param_id), int(msg.param_index), PARAM_ERROR_DOES_NOT_EXIST,
                                  "unknown parameter")
                return
            await self._value(i)
        elif t == "PARAM_SET":
            await self._on_set(_name(msg.param_id), float(msg.param_value), int(msg.param_type), peer)

    async def _on_set(self, name: str, raw: float, kind: int, peer: tuple[int, int]) -> None:
        i = self.by_name.get(name)
        if i is None:
            await self._error(peer, name, -1, PARAM_ERROR_DOES_NOT_EXIST, "unknown parameter")
            return
        p = self.params[i]
        if kind != p.kind:
            await self._error(peer, name, i, PARAM_ERROR_VALUE_OUT_OF_RANGE,
                              f"is {'INT32' if p.kind == INT32 else 'REAL32'}")
        else:
            v = decode(raw, kind)
            if not p.accepts(v):
                allowed = f"one of {p.choices}" if p.choices else f"in [{p.lo:g}, {p.hi:g}]"
                await self._error(peer, name, i, PARAM_ERROR_VALUE_OUT_OF_RANGE, f"{v:g} not {allowed}")
            else:
                p.value = v
                self._apply(name, v)
                self._event(f"parameter {name} set to {v:g}")
        await self._value(i)

    async def _value(self, i: int) -> None:
        p = self.params[i]
        await self._send("PARAM_VALUE", {"param_id": p.name, "param_value": encode(p), "param_type": p.kind,
                                         "param_count": len(self.params), "param_index": i})

    async def _error(self, peer: tuple[int, int], name: str, index: int, code: int, why: str) -> None:
        text = f"param {name}: {why}"
        self.refused.append(text)
        self._event(f"parameter set refused: {text}")
        await self._send("PARAM_ERROR", {"target_system": peer[0], "target_component": peer[1], "param_id": name,
                                         "param_index": index, "error": code})
        await self._send("STATUSTEXT", {"severity": MAV_SEVERITY_ERROR, "text": text[:50], "id": 0, "chunk_seq": 0})
