"""The safety gate every proposed view passes before it reaches a vehicle or a client: standoff from the
target's bounds (for the waypoint and for the straight leg flown to it), altitude limits above home, a
geofence radius about home and the path budget. A planner cannot command a collision: an unsafe leg gets a
detour over the target, an unsafe waypoint is pushed outwards or rejected. The path budget is not the gate's
own count: it asks the mission's planning context (planner.base.PlanContext), the one referee of views and
path for the planner and the frame pipeline too."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from conventions.camera import Viewpoint
from service.records import Safety


class PathBudget(Protocol):
    """What the gate asks of the budget's referee (planner.base.PlanContext)."""

    def viewpoint_of(self, position: np.ndarray) -> Viewpoint: ...

    def leg_m(self, a: Viewpoint | None, b: Viewpoint) -> float: ...

    def leg_fits(self, path_m: float, leg_m: float) -> bool: ...


@dataclass
class SafetyVerdict:
    ok: bool
    position: np.ndarray  # possibly adjusted waypoint (ENU)
    via: list[np.ndarray] = field(default_factory=list)  # detour waypoints flown before it
    adjusted: bool = False
    reasons: list[str] = field(default_factory=list)
    leg_m: float = 0.0  # the leg in the budget's metric (PathBudget.leg_m)


def point_box_distance(p: np.ndarray, bbox: np.ndarray) -> float:
    lo, hi = bbox
    d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
    return float(np.linalg.norm(d))


def segment_hits_box(a: np.ndarray, b: np.ndarray, bbox: np.ndarray) -> bool:
    """Slab test of segment a→b against an axis-aligned box (hand-written: 10 lines, no dependency has it)."""
    lo, hi = bbox
    d = b - a
    t0, t1 = 0.0, 1.0
    for k in range(3):
        if abs(d[k]) < 1e-12:
            if a[k] < lo[k] or a[k] > hi[k]:
                return False
            continue
        ta, tb = (lo[k] - a[k]) / d[k], (hi[k] - a[k]) / d[k]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 > t1:
            return False
    return True


class SafetyGate:
    def __init__(self, bbox: np.ndarray, home: np.ndarray, limits: Safety | dict, budget: PathBudget):
        self.bbox = np.asarray(bbox, dtype=np.float64)
        self.home = np.asarray(home, dtype=np.float64)
        self.limits = limits if isinstance(limits, Safety) else Safety(**limits)
        self.budget = budget
        s = float(self.limits.standoff_m)
        self.keepout = np.stack([self.bbox[0] - s, self.bbox[1] + s])  # target bounds grown by the standoff

    def _alt_ok(self, p: np.ndarray) -> bool:
        rel = p[2] - self.home[2]
        return self.limits.min_alt_m - 1e-6 <= rel <= self.limits.max_alt_m + 1e-6

    def _fence_ok(self, p: np.ndarray) -> bool:
        return float(np.linalg.norm(p[:2] - self.home[:2])) <= self.limits.geofence_radius_m + 1e-6

    def point_ok(self, p: np.ndarray) -> list[str]:
        bad = []
        if point_box_distance(p, self.bbox) < self.limits.standoff_m - 1e-6:
            bad.append("standoff")
        if not self._alt_ok(p):
            bad.append("altitude")
        if not self._fence_ok(p):
            bad.append("geofence")
        return bad

    def check(self, current: np.ndarray | None, proposed: np.ndarray, path_so_far: float,
              look_at: np.ndarray) -> SafetyVerdict:
        """The verdict on flying from ``current`` (None: still at home, the mission's start) to ``proposed``
        with ``path_so_far`` metres (the budget's metric) flown."""
        p = np.asarray(proposed, dtype=np.float64).copy()
        reasons: list[str] = []
        adjusted = False
        if not np.all(np.isfinite(p)):
            return SafetyVerdict(False, p, reasons=["non-finite position"])
        # altitude: clamp into the band (a view slightly too low is still worth taking from the limit)
        lo_z = self.home[2] + self.limits.min_alt_m
        hi_z = self.home[2] + self.limits.max_alt_m
        if not lo_z <= p[2] <= hi_z:
            p[2] = min(max(p[2], lo_z), hi_z)
            adjusted, reasons = True, reasons + ["altitude clamped"]
        # standoff: push the waypoint away from the look-at point until it clears the grown bounds
        if point_box_distance(p, self.bbox) < self.limits.standoff_m:
            d = p - look_at
            n = float(np.linalg.norm(d))
            d = d / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
            for _ in range(200):
                if point_box_distance(p, self.bbox) >= self.limits.standoff_m:
                    break
                p = p + 0.5 * d
            adjusted, reasons = True, reasons + ["pushed out to the standoff"]
        bad = self.point_ok(p)
        if bad:
            return SafetyVerdict(False, p, adjusted=adjusted, reasons=reasons + [f"unsafe: {', '.join(bad)}"])
        via: list[np.ndarray] = []
        start = self.home if current is None else np.asarray(current, float)
        if segment_hits_box(start, p, self.keepout):
            # detour over the top of the keep-out box: climb, cross, then descend onto the waypoint
            z = max(self.keepout[1][2] + 1.0, start[2], p[2])
            via = [np.array([start[0], start[1], z]), np.array([p[0], p[1], z])]
            if any(self.point_ok(v) for v in via):
                return SafetyVerdict(False, p, adjusted=adjusted,
                                     reasons=reasons + ["no safe detour around the target"])
            reasons.append("detour over the target")
        b = self.budget
        leg = b.leg_m(None if current is None else b.viewpoint_of(start), b.viewpoint_of(p))
        if not b.leg_fits(path_so_far, leg):
            return SafetyVerdict(False, p, via, adjusted, reasons + ["path budget exceeded"], leg)
        return SafetyVerdict(True, p, via, adjusted, reasons, leg)
