"""The mission's memory as the policy observes it: a summary of every view flown so far, not only the last five.

The 5-frame window cannot remember what the first views covered; the thesis's mission already holds the whole
pose history, so the policy gets it as a fixed-size map: the view directions binned into ``AZ_BINS`` azimuth
sectors (relative to the newest view in the relative action frame) × ``EL_BINS`` elevation bands, two channels
per cell (how often it was viewed, 1 − 2^−count; how close the closest view came, 0 = r_max … 1 = the inner
radius), plus the share of the budget spent and the path flown so far per view budget. All of it is known at
flight time (view locations only), so training and the service see the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from conventions.angles import TWO_PI, wrap_angle
from conventions.camera import Viewpoint

AZ_BINS, EL_BINS = 12, 3
MEMORY_DIM = AZ_BINS * EL_BINS * 2 + 2


def pose_memory(ctx: object, views: Sequence[Viewpoint], path_m: float, relative: bool) -> np.ndarray:
    """(MEMORY_DIM,) float32 in [−1, 1] from the mission's views in order (``ctx``: a PlanContext)."""
    count = np.zeros((AZ_BINS, EL_BINS))
    near = np.zeros((AZ_BINS, EL_BINS))
    if views:
        az_ref = views[-1].azimuth if relative else 0.0
        span_el = max(ctx.el_max - ctx.el_min, 1e-9)
        for v in views:
            a = (wrap_angle(v.azimuth - az_ref) + math.pi) if relative else v.azimuth % TWO_PI
            # relative frame: the newest view sits at the centre of a sector, not on a boundary
            i = int(((a + (math.pi / AZ_BINS if relative else 0.0)) % TWO_PI) // (TWO_PI / AZ_BINS)) % AZ_BINS
            j = min(EL_BINS - 1, max(0, int((v.elevation - ctx.el_min) / span_el * EL_BINS)))
            r_lo = ctx.r_inner(v.azimuth, v.elevation)
            closeness = 1.0 - (v.r - r_lo) / max(ctx.r_max - r_lo, 1e-9)
            count[i, j] += 1
            near[i, j] = max(near[i, j], float(np.clip(closeness, 0.0, 1.0)) * 0.9 + 0.1)
    visited = 1.0 - 0.5 ** count
    budget = max(1, int(ctx.budget_views))
    half_orbit = math.pi * 0.5 * (ctx.r_min + ctx.r_max)
    extra = [len(views) / budget, min(1.0, path_m / (budget * half_orbit) * 2.0)]
    m = np.concatenate([visited.ravel(), near.ravel(), extra])
    return (2.0 * m - 1.0).astype(np.float32)
