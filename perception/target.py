"""A target's position and extent from one view: the detected box's (completed) depth, back-projected.

One view shows only the faces turned towards the camera, so the estimate rests on stated assumptions:

- **Ground**: the target stands on a horizontal ground plane. Its height ``ground_z`` is given by the caller
  (the mission frame puts it at z = 0) or taken from the frame itself: the median z of the lowest 10 % of all
  back-projected points, ground being what an oblique aerial view shows below any structure. Points within
  ``ground_clearance`` of it are the ground in front of / beside the target and are left out.
- **Background**: the box also covers what lies behind the target (far ground, or sky that a completion such
  as IP-Basic fills with the depth of the nearest return above). Points farther along the line of sight than
  the nearest target face plus ``max(width, height)`` cannot belong to a target no deeper than it is large.
- **Extent across the line of sight and in height**: robust percentiles (``pct``, default 5–95 %; the top
  uses 98 %) of the remaining points: completion smears depth across the box's edges, and single stray points
  must not set the box.
- **Near face**: the upper half's along-sight distances, with outliers beyond 3 robust standard deviations
  (MAD) of their median dropped first: IP-Basic's nearest-wins dilation spreads one noisy near sample over a
  31×31 window, patches several metres in front of the face.
- **Extent along the line of sight** (the one a single view cannot measure): the footprint is assumed as deep
  as it is wide (square footprint), unless the visible points (a roof seen from above, a side face) already
  span more. The visible span is measured from the near face's percentile to the far percentile of the
  points on the *upper* half of the target only: the lower half of a box is where completion blends the
  front face into the ground behind, which inflated the depth about twofold.

The result is an axis-aligned ENU box (the target's orientation is not estimated): the line-of-sight
rectangle's corners, bounded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from conventions.camera import Intrinsics, backproject

MIN_POINTS = 20
INLIER_K = 2.5


@dataclass
class TargetEstimate:
    bbox_enu: np.ndarray  # (2, 3) min / max corner, the frame's world (ENU) coordinates
    center: np.ndarray  # (3,) bbox centre
    n_points: int  # points the estimate rests on (ground and background removed)
    ground_z: float
    line_of_sight: np.ndarray  # (2,) horizontal unit vector camera → target
    width_m: float  # across the line of sight
    seen_depth_m: float  # along the line of sight, visible
    depth_m: float  # along the line of sight, after the square-footprint assumption
    box: tuple[int, int, int, int] = (0, 0, 0, 0)  # the pixel box used (clipped to the image)
    notes: list[str] = field(default_factory=list)

    @property
    def ground_center(self) -> np.ndarray:
        return np.array([self.center[0], self.center[1], self.bbox_enu[0, 2]])


def estimate_ground_z(depth: np.ndarray, pose: np.ndarray, intrinsics: Intrinsics) -> float:
    """Ground height from a frame: median z of its lowest 10 % of back-projected points."""
    pts = backproject(depth, intrinsics, pose)
    if len(pts) < MIN_POINTS:
        raise ValueError("depth: too few valid pixels to find the ground")
    z = np.sort(pts[:, 2])
    return float(np.median(z[: max(1, len(z) // 10)]))


def estimate_target(depth: np.ndarray, pose: np.ndarray, intrinsics: Intrinsics, box, mask: np.ndarray | None = None,
                    ground_z: float | None = None, ground_clearance: float = 0.4,
                    pct: tuple[float, float] = (5.0, 95.0)) -> TargetEstimate:
    """Estimate the target inside pixel ``box`` (x0, y0, x1, y1) of a depth map (m, 0 = none) seen from
    ``pose`` (world_from_camera). ``mask`` (H×W bool, e.g. an instance mask) narrows the box further.
    Raises ValueError (naming ``box`` or ``depth``) when the box holds too little depth."""
    depth = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    pose = np.asarray(pose, np.float64)
    h, w = depth.shape
    x0, y0 = max(0, int(math.floor(box[0]))), max(0, int(math.floor(box[1])))
    x1, y1 = min(w, int(math.ceil(box[2]))), min(h, int(math.ceil(box[3])))
    if x1 - x0 < 2 or y1 - y0 < 2:
        raise ValueError(f"box: {list(box)} is empty inside the {w}×{h} image")
    sel = np.zeros((h, w), bool)
    sel[y0:y1, x0:x1] = True
    if mask is not None:
        sel &= np.asarray(mask, bool)
    notes: list[str] = []
    gz = float(ground_z) if ground_z is not None else estimate_ground_z(depth, pose, intrinsics)
    sd = np.where(sel, depth, 0.0)
    rows = np.nonzero(np.isfinite(sd) & (sd > 0))[0]  # backproject's pixel order
    pts = backproject(sd, intrinsics, pose)
    if len(pts) < MIN_POINTS:
        raise ValueError(f"box: only {len(pts)} depth points inside the box; cannot estimate the target")
    up = pts[:, 2] > gz + ground_clearance
    above, rows = pts[up], rows[up]
    if len(above) < MIN_POINTS:
        raise ValueError(f"box: only {len(above)} points stand above the ground (z {gz:.2f} m); "
                         "the box shows ground only")
    cam = pose[:3, 3]
    rel = above[:, :2] - cam[:2]
    d = np.median(rel, axis=0)
    d = d / max(float(np.linalg.norm(d)), 1e-9)  # line of sight, horizontal
    across = np.array([-d[1], d[0]])
    along, lat = rel @ d, rel @ across
    # the near face from the box's upper rows (the lower ones blend into the ground in front)
    upper = rows < 0.5 * (y0 + y1)
    a_up = _inliers(along[upper] if upper.sum() >= MIN_POINTS else along)
    front = float(np.percentile(a_up, pct[0]))
    size = max(float(np.percentile(lat, pct[1]) - np.percentile(lat, pct[0])),
               float(np.percentile(above[:, 2], pct[1])) - gz, 1.0)
    # in front of the near face: completion bleed; beyond it by more than the target's size: background
    keep = (along >= front - 0.05 * size) & (along <= front + size)
    if keep.sum() >= MIN_POINTS:
        if (~keep).any():
            notes.append(f"{int((~keep).sum())} points off the target's range [{front:.1f}, {front + size:.1f}] m "
                         "dropped")
        above, along, lat, upper = above[keep], along[keep], lat[keep], upper[keep]
    lat_lo, lat_hi = np.percentile(lat, pct[0]), np.percentile(lat, pct[1])
    width = float(lat_hi - lat_lo)
    z_top = float(np.percentile(above[:, 2], 98.0))
    a_far = along[upper] if upper.sum() >= MIN_POINTS else along
    seen = max(0.0, float(np.percentile(a_far, pct[1])) - front)
    depth_los = max(seen, width)  # the single-view assumption: a footprint as deep as it is wide
    if depth_los > seen:
        notes.append(f"footprint assumed {depth_los:.1f} m deep (visible {seen:.1f} m)")
    corners = np.array([cam[:2] + d * a + across * b for a in (front, front + depth_los) for b in (lat_lo, lat_hi)])
    bbox = np.array([[*corners.min(axis=0), gz], [*corners.max(axis=0), z_top]])
    return TargetEstimate(bbox_enu=bbox, center=bbox.mean(axis=0), n_points=int(len(above)), ground_z=gz,
                          line_of_sight=d, width_m=width, seen_depth_m=seen, depth_m=depth_los,
                          box=(x0, y0, x1, y1), notes=notes)


def _inliers(x: np.ndarray, k: float = INLIER_K) -> np.ndarray:
    """Values within k robust standard deviations (1.4826 MAD) of the median; a completion spreads a
    single outlying sample over a whole dilation window, so outliers come in patches, not as single pixels."""
    med = float(np.median(x))
    s = 1.4826 * float(np.median(np.abs(x - med)))
    keep = np.abs(x - med) <= max(k * s, 0.25)
    return x[keep] if keep.sum() >= MIN_POINTS else x


def crop_to_range(depth: np.ndarray, pose: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """Depth with every return farther than the target's far side (camera → centre distance + ``radius``) set
    to 0: what a completion fills beyond the target (sky, far ground) is not evidence about it."""
    d = np.asarray(depth, np.float32)
    r_max = float(np.linalg.norm(np.asarray(pose, np.float64)[:3, 3] - np.asarray(center, np.float64))) + radius
    return np.where(d <= r_max, d, 0.0).astype(np.float32)
