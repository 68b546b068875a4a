"""`structure_scan`: QGroundControl-style Structure Scan, the pattern practitioners fly today.

QGC flies layered loops around the structure's footprint offset by a scan distance: layer spacing from the
image's vertical footprint and the front overlap, shots per layer from the loop's perimeter and the image's
horizontal footprint with the side overlap. Two departures, both forced by the planner contract: the camera
looks at the target centre (our Viewpoint convention) instead of a level gimbal, and the pattern is thinned to
fit the view budget — overlaps drop and the scan distance grows (within the shell) until it fits.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import TWO_PI, PlanContext, Planner


def _loop_points(half_x: float, half_y: float, offset: float, n: int, phase: float) -> np.ndarray:
    """``n`` points evenly spaced by arc length on the footprint rectangle offset by ``offset`` (rounded
    corners, as QGC's offset polygon), in the footprint frame, starting at ``phase`` ∈ [0, 1)."""
    straight = [2 * half_y, 2 * half_x, 2 * half_y, 2 * half_x]
    perim = sum(straight) + TWO_PI * offset
    out = []
    for k in range(n):
        s = ((k / n + phase) % 1.0) * perim
        # walk: east side (going +y), north corner, north side (−x), …; each side followed by a quarter arc
        corners = [(half_x, -half_y, 0.0), (half_x, half_y, 0.5 * math.pi), (-half_x, half_y, math.pi),
                   (-half_x, -half_y, 1.5 * math.pi)]
        dirs = [(0, 1), (-1, 0), (0, -1), (1, 0)]
        for i in range(4):
            cx, cy, a0 = corners[i]
            if s <= straight[i]:
                p = np.array([cx + offset * math.cos(a0), cy + offset * math.sin(a0)])
                out.append(p + s * np.array(dirs[i], dtype=float))
                break
            s -= straight[i]
            arc = 0.5 * math.pi * offset
            ex, ey, _ = corners[(i + 1) % 4]
            if s <= arc:
                a = a0 + (s / max(offset, 1e-9))
                out.append(np.array([ex + offset * math.cos(a), ey + offset * math.sin(a)]))
                break
            s -= arc
        else:
            out.append(np.array([half_x + offset, -half_y]))
    return np.array(out)


GSD_RANGE_M = 0.05 * 228.5  # where a pixel of the mission camera (320×240, 70°) reaches 5 cm


def gsd_distance(tan_h: float, tan_v: float, gsd_range_m: float = GSD_RANGE_M) -> float:
    """The farthest wall distance at which the whole frame is at the GSD: the image corners' rays are the
    longest, ``d·√(1 + tan²(hfov/2) + tan²(vfov/2))``, so they set it (8.6 m for the mission camera), not the
    image centre (11.4 m, where only the centre pixel reaches 5 cm/px)."""
    return gsd_range_m / math.sqrt(1.0 + tan_h ** 2 + tan_v ** 2)


def inspection_distance(ctx: PlanContext, half_x: float, half_y: float, height: float, tan_h: float, tan_v: float,
                        budget: int, max_m: float | None = None) -> float:
    """What a QGC user inspecting at a GSD would set: the closest scan distance, from the envelope's standoff
    out to the distance where the whole frame is at 5 cm/px (``max_m``, ``gsd_distance``), at which a gap-free
    pattern (no overlap) fits the view budget; beyond that the overlaps go negative (gaps) at ``max_m``.

    ``max_m`` is not the centre pixel's 5 cm range (11.4 m), which scores 0.00 on annex_tower#1003: where
    no gap-free pattern fit (a tall target), every view sat at that range, where no surface but the point
    straight ahead is within it, so the scan inspected nothing."""
    max_m = gsd_distance(tan_h, tan_v) if max_m is None else max_m
    d = ctx.envelope.standoff_m
    while d < max_m:
        layers = max(1, math.ceil(height / (2 * d * tan_v)))
        per_layer = max(3, math.ceil((4 * (half_x + half_y) + TWO_PI * d) / (2 * d * tan_h)))
        if layers * per_layer <= budget:
            return d
        d += 0.25
    return max_m


def structure_scan_pattern(ctx: PlanContext, side_overlap: float = 0.7, front_overlap: float = 0.7,
                           budget: int | None = None, distance: float | None = None) -> tuple[list[Viewpoint], dict]:
    budget = ctx.budget_views if budget is None else budget
    lo, hi = ctx.target_bbox
    half_x, half_y = 0.5 * (hi[0] - lo[0]), 0.5 * (hi[1] - lo[1])
    z_lo, z_hi = lo[2], hi[2]
    height = max(z_hi - z_lo, 1e-3)
    foot_r = math.hypot(half_x, half_y)
    tan_h, tan_v = math.tan(0.5 * ctx.intrinsics.hfov), math.tan(0.5 * ctx.intrinsics.vfov)
    # scan distance: the offset loop sits mid-shell (as the orbit does); overlaps drop until the pattern fits
    if distance is not None:
        d = float(distance)
    elif ctx.envelope.mode == "inspection":
        d = inspection_distance(ctx, half_x, half_y, height, tan_h, tan_v, budget)
    else:
        d = max(0.0, 0.5 * (ctx.r_min + ctx.r_max) - foot_r)
    ov_s, ov_f = side_overlap, front_overlap
    fp_w, fp_h = 2 * d * tan_h, 2 * d * tan_v  # one image's footprint on a facade ≈ d away
    while True:
        n_layers = max(1, math.ceil(height / max(fp_h * (1 - ov_f), 1e-6)))
        perim = 4 * (half_x + half_y) + TWO_PI * d
        per_layer = max(3, math.ceil(perim / max(fp_w * (1 - ov_s), 1e-6)))
        if n_layers * per_layer <= budget or ov_s <= -1.0:
            break
        # negative overlap means gaps between shots: the budget is below a gap-free pattern
        ov_s, ov_f = round(ov_s - 0.05, 2), round(max(-1.0, ov_f - 0.05), 2)
    n_layers = max(1, min(n_layers, budget // 3))
    per_layer = max(1, budget // n_layers)  # spend the whole budget: the spare shots raise the side overlap
    # The camera is pitched at the centre (not level), so a layer below the centre would fall under the
    # shell's lowest elevation: layers span from that lowest allowed altitude up to the roof.
    z_c = ctx.center[2]
    z_bottom = max(z_lo, z_c + (foot_r + d) * math.tan(ctx.el_min))
    z_top = max(z_bottom, z_hi)
    views: list[Viewpoint] = []
    for k in range(n_layers):
        z = 0.5 * (z_bottom + z_top) if n_layers == 1 else z_bottom + k * (z_top - z_bottom) / (n_layers - 1)
        pts = _loop_points(half_x, half_y, d, per_layer, phase=0.5 * k / per_layer)
        direction = 1 if k % 2 == 0 else -1  # alternate loop direction so layers join without a long hop
        pts = pts[::direction]
        for x, y in pts:
            pos = np.array([0.5 * (lo[0] + hi[0]) + x, 0.5 * (lo[1] + hi[1]) + y, z])
            views.append(ctx.clamp(ctx.viewpoint_of(pos)))
    info = {"layers": n_layers, "per_layer": per_layer, "scan_distance_m": d, "side_overlap": ov_s,
            "front_overlap": ov_f}
    return views[:budget], info


class StructureScanPlanner(Planner):
    """Options: ``side_overlap`` and ``front_overlap`` (QGC's, default 0.7 each; lowered to fit the budget),
    ``distance`` (scan distance from the footprint, m; default puts the loop mid-shell)."""

    name = "structure_scan"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        self.pattern, self.info = structure_scan_pattern(
            ctx, float(options.get("side_overlap", 0.7)), float(options.get("front_overlap", 0.7)),
            distance=options.get("distance"))

    def _propose(self) -> Viewpoint | None:
        k = len(self.issued)
        return self.pattern[k] if k < len(self.pattern) else None
