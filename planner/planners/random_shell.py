"""`random`: viewpoints drawn uniformly in the mission envelope (area-uniform direction, radius uniform between
the closest allowed in that direction and the outer radius)."""

from __future__ import annotations

import math

from conventions.camera import Viewpoint
from planner.base import TWO_PI, PlanContext, Planner


def envelope_radius(ctx: PlanContext, r_raw: float, az: float, el: float) -> float:
    """A radius drawn uniformly over [r_min, r_max], rescaled to [closest allowed in this direction, r_max]: the
    same draw in thesis mode (where the closest is r_min), uniform between the standoff and r_max in inspection."""
    r_lo = min(ctx.r_inner(az, el), ctx.r_max)
    u = (r_raw - ctx.r_min) / max(ctx.r_max - ctx.r_min, 1e-9)
    return r_lo + u * (ctx.r_max - r_lo)


class RandomShellPlanner(Planner):
    name = "random"

    def _propose(self) -> Viewpoint | None:
        c = self.ctx
        # uniform in sin(el) is uniform in area over the spherical zone between the elevation limits
        s = self.rng.uniform(math.sin(c.el_min), math.sin(c.el_max))
        r_raw = float(self.rng.uniform(c.r_min, c.r_max))
        az, el = float(self.rng.uniform(0.0, TWO_PI)), math.asin(s)
        return Viewpoint(envelope_radius(c, r_raw, az, el), az, el)
