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
             label: str | None, min_score: float = 0.0) -> int:
    """The detection to make the target from. One scored under ``min_score`` is refused: the detector reports
    its noise too (a 0.06 'bridge' in a frame without one), and a mission planned around noise flies nowhere."""
    if not boxes:
        raise ValueError("detection: perception found no target in the frame (pass `box` to name it)")
    if box_index is not None:
        if not 0 <= box_index < len(boxes):
            raise ValueError(f"box_index: {box_index} out of range, the frame has {len(boxes)} detections")
        i, field = box_index, "box_index"
    else:
        cands = [i for i in range(len(boxes)) if label is None or labels[i] == label]
        if not cands:
            raise ValueError(f"label: no detection of class {label!r} (found {sorted(set(labels))})")
        i, field = max(cands, key=lambda i: scores[i]), "label" if label is not None else "detection"
    if scores[i] < min_score:
        raise ValueError(f"{field}: the {labels[i]!r} detection scores {scores[i]:.3f}, under the minimum "
                         f"{min_score:g} (UAVSCAN_DETECTION_MIN_SCORE): too weak to be a target; pass `box` to "
                         "name the target yourself")
    return i


def depth_support(sparse: np.ndarray | None, box: list[float], min_points: int) -> None:
    """Refuses a box with too few *measured* depth points: completion extrapolates into the sky (it extends the
    top valid depth upward), so a box of sky would otherwise become a structure at that range."""
    if sparse is None or min_points <= 0:
        return
    h, w = sparse.shape[:2]
    x0, y0 = max(0, int(np.floor(box[0]))), max(0, int(np.floor(box[1])))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    inside = np.asarray(sparse[y0:y1, x0:x1], np.float64) if x1 > x0 and y1 > y0 else np.zeros(0)
    n = int(np.count_nonzero(np.isfinite(inside) & (inside > 0)))
    if n < min_points:
        raise ValueError(f"box: {n} measured depth points inside the box (need at least {min_points}, "
                         "UAVSCAN_DETECTION_MIN_DEPTH_POINTS): it shows no surface the sensor reached (sky?)")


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
