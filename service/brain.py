"""A mission's planner, Bag of Views and safety gate, and the safe next view they propose. Rebuilt from the
database (planner state, BoV state, pending initial views) after a restart or a failed commit."""

from __future__ import annotations

import math

import numpy as np

from conventions.camera import Viewpoint, position_to_viewpoint, viewpoint_position, yaw_towards
from conventions.geo import enu_to_geodetic, geodetic_to_enu, yaw_to_heading_deg
from service import engines
from service.db import Mission
from service.records import View
from service.safety import SafetyGate, SafetyVerdict

MAX_PROPOSALS = 8  # unsafe proposals tolerated per step before the mission ends for want of a safe view


class Brain:
    def __init__(self, m: Mission):
        spec, target = m.spec_rec, m.target_rec
        self.center, self.bbox, self.origin = target.center, target.bbox, target.origin
        self.intr = spec.intrinsics
        home = spec.home
        self.home = (geodetic_to_enu(home["lat_deg"], home["lon_deg"], home["alt_m"], self.origin)
                     if home else np.array([self.center[0], self.center[1], self.bbox[0][2]]))
        if m.planner_state:
            self.planner = engines.planner_from_state(m.planner_state)
        else:
            start = np.asarray(m.last_position) if m.last_position else self.home
            ctx = engines.make_context(target, self.intr, spec.budget, start, spec.envelope, spec.safety.standoff_m)
            self.planner = engines.new_planner(m.planner, ctx, spec.seed, gsd_m=spec.gsd_m)
        self.gate = SafetyGate(self.bbox, self.home, spec.safety, self.ctx)
        self.bov = engines.bov_from_bytes(m.bov_state) if m.bov_state else engines.new_bov(spec.seed)
        self.pending: list[list[float]] = list(m.pending_views or [])
        self.fresh = not m.planner_state

    @property
    def ctx(self):
        """The planner's context (planner.base.PlanContext): the referee of the mission's views and path."""
        return self.planner.ctx

    def leg_m(self, last: np.ndarray | None, pos: np.ndarray) -> float:
        """The budget's metric for the leg flown from ``last`` (None: from the start) to ``pos`` (ENU)."""
        ctx = self.ctx
        return ctx.leg_m(None if last is None else ctx.viewpoint_of(last), ctx.viewpoint_of(pos))

    def budget_spent(self, views: int, path_m: float) -> str | None:
        return self.ctx.budget_spent(views, path_m)

    def init_views(self) -> None:
        self.pending = [v.to_list() for v in self.planner.initial_views()]

    @property
    def coverage_estimate(self) -> float | None:
        """A model-based planner's live estimate of the reachable surface covered (None for the others)."""
        return float(self.planner.coverage_estimate) if hasattr(self.planner, "estimate_views") else None

    def view(self, seq: int, kind: str, pos: np.ndarray, verdict: SafetyVerdict,
             look: tuple[float, float, float] | None = None) -> View:
        """The view at ``pos``: facing ``look`` (a view aimed at one patch of surface), else where the envelope
        points the camera — the centre (thesis) or level at the wall (inspection)."""
        vp = Viewpoint(*position_to_viewpoint(self.center, pos).as_array(), look)
        lat, lon, alt = enu_to_geodetic(pos, self.origin)
        fwd = self.ctx.pose(vp)[:3, 2]
        pitch = math.degrees(math.atan2(float(fwd[2]), float(math.hypot(fwd[0], fwd[1]))))
        # heading along the camera's axis; towards the centre when it points straight down (no heading)
        yaw = math.atan2(fwd[1], fwd[0]) if math.hypot(fwd[0], fwd[1]) > 1e-6 else yaw_towards(pos, self.center)
        return View(
            seq=seq, kind=kind, r_m=vp.r, azimuth_rad=vp.azimuth, elevation_rad=vp.elevation,
            enu=[float(x) for x in pos], lat_deg=lat, lon_deg=lon, alt_m=alt,
            rel_alt_m=float(pos[2] - self.home[2]), yaw_deg=yaw_to_heading_deg(yaw),
            gimbal_pitch_deg=pitch, via=[[float(x) for x in v] for v in verdict.via],
            safety={"ok": True, "adjusted": verdict.adjusted, "reasons": verdict.reasons},
            coverage_estimate=self.coverage_estimate,
            look_enu=None if look is None else [float(x) for x in look])

    def propose(self, seq: int, current: np.ndarray | None, path_m: float) -> tuple[View | None, list, str | None]:
        """Next safe view from ``current`` (None: still at home) with ``path_m`` flown, the rejected proposals
        on the way, and the end reason when there is none."""
        rejected = []
        for _ in range(MAX_PROPOSALS):
            if self.pending:
                vp, kind = Viewpoint.from_list(self.pending.pop(0)), "initial"
            else:
                try:
                    vp, kind = self.planner.next_view(), "planned"
                except RuntimeError as e:  # e.g. sac with every initial view refused: nothing to act on
                    return None, rejected, f"the planner could not propose a view: {e}"
                if vp is None:
                    return None, rejected, "planner finished (budget, path, full pass or nothing left to cover)"
            pos = viewpoint_position(self.center, vp)
            verdict = self.gate.check(current, pos, path_m, self.center)
            if verdict.ok:
                return self.view(seq, kind, verdict.position, verdict, vp.look), rejected, None
            rejected.append({"r": vp.r, "azimuth": vp.azimuth, "elevation": vp.elevation,
                             "reasons": verdict.reasons})
        return None, rejected, "no safe view: the planner kept proposing unsafe views"
