"""`full`: the thesis's baseline, a dense hemisphere scan (288 views: 24 azimuths × 12 elevations).

It ignores ``ctx.budget_views`` (it is the full-coverage reference, not a budgeted planner); ``views`` or
``viewpoints`` (an explicit list, e.g. ``flightsim.survey.hemisphere_viewpoints``) override the pattern.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import TWO_PI, PlanContext, Planner


def hemisphere_grid(ctx: PlanContext, n_views: int = 288, radius: float | None = None) -> list[Viewpoint]:
    """Rings of equal view count between the elevation limits (n_az = 2·n_el as for 288 = 24 × 12), each ring
    flown in one direction and the next ring in the other, so the path is a continuous spiral-like sweep."""
    n_el = max(1, int(round(math.sqrt(n_views / 2.0))))
    n_az = int(math.ceil(n_views / n_el))
    r = 0.5 * (ctx.r_min + ctx.r_max) if radius is None else float(radius)
    els = np.linspace(ctx.el_min, ctx.el_max, n_el)
    out: list[Viewpoint] = []
    for i, el in enumerate(els):
        azs = np.arange(n_az) * TWO_PI / n_az + (0.5 * TWO_PI / n_az if i % 2 else 0.0)
        if i % 2:
            azs = azs[::-1]
        out.extend(Viewpoint(r, float(a), float(el)) for a in azs)
    return out[:n_views]


class FullPlanner(Planner):
    name = "full"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        if options.get("viewpoints") is not None:
            self.pattern = [v if isinstance(v, Viewpoint) else Viewpoint(*v) for v in options["viewpoints"]]
        else:
            self.pattern = hemisphere_grid(ctx, int(options.get("views", 288)), options.get("radius"))
        self.options.pop("viewpoints", None)

    @property
    def budget(self) -> int:
        return len(self.pattern)

    def _propose(self) -> Viewpoint | None:
        k = len(self.issued)
        return self.pattern[k] if k < len(self.pattern) else None

    def _extra_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        return {}, {"pattern": np.array([v.as_array() for v in self.pattern]).reshape(-1, 3)}

    def _load_extra_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.pattern = [Viewpoint(*map(float, v)) for v in arrays["pattern"]]
