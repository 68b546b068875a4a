"""`orbit`: one circle about the target at a fixed radius and elevation, the budget's views evenly spaced."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import TWO_PI, PlanContext, Planner


class OrbitPlanner(Planner):
    """Options: ``radius`` (m; default mid-shell, or in inspection mode the smallest circle clearing the
    standoff all the way round), ``elevation`` (rad, default 30°; 10° in inspection mode), ``views`` (default the
    budget), ``start_azimuth`` (rad; default facing the start position, else 0), ``direction`` (+1 CCW / −1)."""

    name = "orbit"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        # inspection faces the wall at the camera's height: circle just above mid-height (30° would look at the
        # roof line from the standoff and see little of the walls)
        default_el = max(ctx.el_min, math.radians(10.0)) if ctx.envelope.mode == "inspection" else math.radians(30.0)
        self.elevation = float(options.get("elevation", default_el))
        if "radius" in options:
            self.radius = float(options["radius"])
        elif ctx.envelope.mode == "inspection":  # as close as the standoff allows all the way round
            self.radius = min(ctx.r_max, max(ctx.r_inner(float(a), self.elevation)
                                             for a in np.linspace(0, TWO_PI, 72, endpoint=False)))
        else:
            self.radius = 0.5 * (ctx.r_min + ctx.r_max)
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
