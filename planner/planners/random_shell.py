"""`random`: viewpoints drawn uniformly on the allowed shell (area-uniform direction, uniform radius)."""

from __future__ import annotations

import math

from conventions.camera import Viewpoint
from planner.base import TWO_PI, Planner


class RandomShellPlanner(Planner):
    name = "random"

    def _propose(self) -> Viewpoint | None:
        c = self.ctx
        # uniform in sin(el) is uniform in area over the spherical zone between the elevation limits
        s = self.rng.uniform(math.sin(c.el_min), math.sin(c.el_max))
        return Viewpoint(float(self.rng.uniform(c.r_min, c.r_max)), float(self.rng.uniform(0.0, TWO_PI)),
                         math.asin(s))
