"""Mission targets in the mission's ENU frame (origin at the target's ground centre, docs/design.md).

From an explicit description (centre + radius/height or footprint), or from a *target detection*: the
estimate itself (ground and background rejection, robust percentiles, the single-view depth assumption) is
perception.target.estimate_target; this module only picks the box and places the result on the map.
"""

from __future__ import annotations

import numpy as np

from conventions.camera import Intrinsics
from conventions.geo import enu_to_geodetic, geodetic_to_enu
from perception.target import estimate_target


def _out(origin: dict, bbox: np.ndarray, source: str, detection: dict | None = None) -> dict:
    center = bbox.mean(axis=0)
    lat, lon, alt = enu_to_geodetic(center, origin)
    return {
        "source": source, "origin": origin, "center_enu": center.tolist(), "bbox_enu": bbox.tolist(),
        "center": {"lat_deg": lat, "lon_deg": lon, "alt_m": alt},
        "radius_m": 0.5 * float(np.linalg.norm(bbox[1, :2] - bbox[0, :2])),
        "height_m": float(bbox[1, 2] - bbox[0, 2]), "detection": detection,
    }


def explicit_target(t: dict) -> dict:
    origin = {"lat_deg": t["lat_deg"], "lon_deg": t["lon_deg"], "alt_m": t["alt_m"]}
    h = float(t["height_m"])
    if t.get("footprint"):
        xy = np.array([geodetic_to_enu(p["lat_deg"], p["lon_deg"], t["alt_m"], origin)[:2]
                       for p in t["footprint"]])
        if np.abs(xy).max() > 1000.0:
            raise ValueError("target.footprint: vertices lie over 1 km from the target centre (lat_deg/lon_deg)")
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        if np.any(hi - lo < 0.1):
            raise ValueError("target.footprint: polygon is degenerate (under 0.1 m across)")
        bbox = np.array([[lo[0], lo[1], 0.0], [hi[0], hi[1], h]])
    else:
        r = float(t["radius_m"])
        bbox = np.array([[-r, -r, 0.0], [r, r, h]])
    return _out(origin, bbox, "explicit")


def pick_box(boxes: list[list[float]], labels: list[str], scores: list[float], box_index: int | None,
             label: str | None) -> int:
    if not boxes:
        raise ValueError("detection: perception found no target in the frame (pass `box` to name it)")
    if box_index is not None:
        if not 0 <= box_index < len(boxes):
            raise ValueError(f"box_index: {box_index} out of range, the frame has {len(boxes)} detections")
        return box_index
    cands = [i for i in range(len(boxes)) if label is None or labels[i] == label]
    if not cands:
        raise ValueError(f"label: no detection of class {label!r} (found {sorted(set(labels))})")
    return max(cands, key=lambda i: scores[i])


def detection_target(depth: np.ndarray, pose: np.ndarray, intr: Intrinsics, box: list[float],
                     frame_origin: dict, label: str, score: float) -> dict:
    """The mission target from a detection (perception.target.estimate_target), re-centred: the mission frame's
    origin is the estimated ground centre, geodetic through the frame's own origin."""
    est = estimate_target(depth, pose, intr, box)
    ground = est.ground_center
    lat, lon, alt = enu_to_geodetic(ground, frame_origin)
    origin = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}
    return _out(origin, est.bbox_enu - ground, "detection",
                {"box": [float(x) for x in est.box], "label": label, "score": score, "points": est.n_points,
                 "seen_depth_m": round(est.seen_depth_m, 2), "assumed_depth_m": round(est.depth_m, 2),
                 "notes": est.notes})
