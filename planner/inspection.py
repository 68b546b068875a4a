"""What an inspection mission must capture, and where it may look from: the coverage criterion and the
envelope's candidate viewpoints, shared by the model-based planner (it scores candidates by the criterion on
its own surface model) and the planner benchmark (it scores missions by the same criterion on ground truth).

A surface point is *covered* by a view when the view sees it in detail: ground sampling distance ≤
``gsd_max_m`` at the mission camera (320×240, 70°: range ≤ 0.05 × fx ≈ 11.4 m) and incidence ≤ 60° between
the surface normal and the ray, with line of sight. In ``thesis`` mode seen is covered (the full-frame shell).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from conventions.camera import Intrinsics, Viewpoint

GSD_MAX_M = 0.05
INCIDENCE_MAX_DEG = 60.0
MISSION_CAMERA = Intrinsics.from_hfov()  # the criterion is stated at the mission camera, whatever is rendered


@dataclass
class CoverageCriterion:
    mode: str = "inspection"  # inspection | thesis
    gsd_max_m: float = GSD_MAX_M
    incidence_max_deg: float = INCIDENCE_MAX_DEG

    @property
    def max_range_m(self) -> float:
        return math.inf if self.mode == "thesis" else self.gsd_max_m * MISSION_CAMERA.fx

    @property
    def min_cos(self) -> float:
        return -1.0 if self.mode == "thesis" else math.cos(math.radians(self.incidence_max_deg))


def candidate_views(ctx, n_az: int = 36, elevations_deg: Sequence[float] = (5, 20, 35, 50, 65, 80),
                    offsets_m: Sequence[float] = (0.0, 3.0, 7.0)) -> list[Viewpoint]:
    """A dense set of viewpoints in the mission envelope: azimuths × elevations × radii from the closest allowed
    (the standoff in inspection mode) outward by ``offsets_m``; in thesis mode the radii span the shell."""
    out: list[Viewpoint] = []
    els = [math.radians(e) for e in elevations_deg if ctx.el_min - 1e-9 <= math.radians(e) <= ctx.el_max + 1e-9]
    for el in els or [0.5 * (ctx.el_min + ctx.el_max)]:
        for a in np.arange(n_az) * 2 * math.pi / n_az:
            r0 = min(ctx.r_inner(float(a), el), ctx.r_max)
            if ctx.envelope.mode == "thesis":
                radii = np.linspace(ctx.r_min, ctx.r_max, len(offsets_m))
            else:
                radii = [min(r0 + o, ctx.r_max) for o in offsets_m]
            for r in sorted(set(float(x) for x in radii)):
                out.append(ctx.clamp(Viewpoint(r, float(a), el)))
    return out
