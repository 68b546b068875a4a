"""Mission targets in the mission's ENU frame (origin at the target's ground centre, DESIGN.md).

From an explicit description (centre + radius/height or footprint) or from a *target detection*: the
detected box's completed depth, back-projected (perception.camera.backproject), gives the visible face;
the footprint is assumed as deep as it is wide (the one assumption a single view forces), so the box
is extended away from the camera by whatever depth the visible points do not already span. # TODO(perception): this estimate belongs in perception once it offers one; it is a few
# percentiles, kept here until then.
"""

from __future__ import annotations

import math

import numpy as np

from perception.camera import Intrinsics, backproject
from service.geo import enu_to_geodetic, geodetic_to_enu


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
    h, w = depth.shape
    x0, y0 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
    x1, y1 = min(w, int(math.ceil(box[2]))), min(h, int(math.ceil(box[3])))
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ValueError(f"box: {box} is empty inside the {w}×{h} image")
    masked = np.zeros_like(depth)
    masked[y0:y1, x0:x1] = depth[y0:y1, x0:x1]
    pts = backproject(masked, intr, pose)
    if len(pts) < 20:
        raise ValueError(f"box: only {len(pts)} depth points inside the box; cannot estimate the target")
    floor = float(np.percentile(pts[:, 2], 1))
    above = pts[pts[:, 2] > floor + 0.5]  # the box's lower edge shows ground in front: not the target's extent
    if len(above) >= 20:
        pts = above
    lo, hi = np.percentile(pts, 3, axis=0), np.percentile(pts, 97, axis=0)
    lo[2] = floor
    cam = pose[:3, 3]
    d = np.array([lo[0] + hi[0], lo[1] + hi[1]]) / 2 - cam[:2]
    d = d / max(np.linalg.norm(d), 1e-9)
    width = float(np.linalg.norm((hi - lo)[:2] * np.abs(d[::-1])))  # extent across the line of sight
    along = (pts[:, :2] - cam[:2]) @ d
    seen = float(np.percentile(along, 97) - np.percentile(along, 3))  # depth already visible (roof, sides)
    back = np.array([*(d * max(0.0, width - seen)), 0.0])
    bbox_f = np.stack([np.minimum(lo, lo + back), np.maximum(hi, hi + back)])
    # re-centre the mission frame on the estimated ground centre, as every mission frame is
    ground = np.array([bbox_f[:, 0].mean(), bbox_f[:, 1].mean(), bbox_f[0, 2]])
    lat, lon, alt = enu_to_geodetic(ground, frame_origin)
    origin = {"lat_deg": lat, "lon_deg": lon, "alt_m": alt}
    bbox = bbox_f - ground
    return _out(origin, bbox, "detection",
                {"box": [float(x0), float(y0), float(x1), float(y1)], "label": label, "score": score,
                 "points": int(len(pts))})
