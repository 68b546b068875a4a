"""`orbit`: one circle about the target at a fixed radius and elevation, the budget's views evenly spaced."""

from __future__ import annotations

import math
from typing import Any

from conventions.camera import Viewpoint
from planner.base import TWO_PI, PlanContext, Planner


class OrbitPlanner(Planner):
    """Options: ``radius`` (m, default mid-shell), ``elevation`` (rad, default 30°), ``views`` (default the
    budget), ``start_azimuth`` (rad; default facing the start position, else 0), ``direction`` (+1 CCW / −1)."""

    name = "orbit"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        self.radius = float(options.get("radius", 0.5 * (ctx.r_min + ctx.r_max)))
        self.elevation = float(options.get("elevation", math.radians(30.0)))
        self.n_views = int(options.get("views", ctx.budget_views))
        if "start_azimuth" in options:
            self.az0 = float(options["start_azimuth"])
        elif ctx.start_position is not None:
            self.az0 = ctx.viewpoint_of(ctx.start_position).azimuth
        else:
            self.az0 = 0.0
        self.direction = 1.0 if float(options.get("direction", 1.0)) >= 0 else -1.0

    def _propose(self) -> Viewpoint | None:
        k = len(self.issued)
        if k >= self.n_views:
            return None
        return Viewpoint(self.radius, self.az0 + self.direction * k * TWO_PI / self.n_views, self.elevation)
