"""Camera model and the spherical viewpoint convention shared by every part (docs/design.md §Conventions).

World frame: local ENU in metres. Camera: pinhole, OpenCV axes (x right, y down, z forward).
A pose is ``world_from_camera`` (4x4). A viewpoint is ``(r, azimuth, elevation)`` about a centre ``c``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_WIDTH = 320
DEFAULT_HEIGHT = 240
DEFAULT_HFOV_DEG = 70.0


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_hfov(
        cls, width: int = DEFAULT_WIDTH, height: int = DEFAULT_HEIGHT, hfov_deg: float = DEFAULT_HFOV_DEG
    ) -> Intrinsics:
        if width <= 0 or height <= 0:
            raise ValueError(f"image size must be positive, got {width}x{height}")
        if not 1.0 <= hfov_deg <= 179.0:
            raise ValueError(f"hfov_deg must be in [1, 179], got {hfov_deg}")
        fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(fx=fx, fy=fx, cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=width, height=height)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name of the matrix
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov(self) -> float:
        return 2.0 * math.atan((self.width / 2.0) / self.fx)

    @property
    def vfov(self) -> float:
        return 2.0 * math.atan((self.height / 2.0) / self.fy)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Intrinsics:
        return cls(
            fx=float(d["fx"]), fy=float(d["fy"]), cx=float(d["cx"]), cy=float(d["cy"]),
            width=int(d["width"]), height=int(d["height"]),
        )


@dataclass(frozen=True)
class Viewpoint:
    """Spherical viewpoint about the target centre: azimuth from +x (east) CCW, elevation above horizontal."""

    r: float
    azimuth: float
    elevation: float
    # the ENU point the camera faces, for a view aimed at one patch of surface; None: the envelope's rule
    look: tuple[float, float, float] | None = None

    def normalised(self) -> Viewpoint:
        return Viewpoint(self.r, self.azimuth % (2.0 * math.pi), self.elevation, self.look)

    def as_array(self) -> np.ndarray:
        """(r, azimuth, elevation): where the camera is (``to_list`` keeps where it looks too)."""
        return np.array([self.r, self.azimuth, self.elevation], dtype=np.float64)

    def to_list(self) -> list[float]:
        """[r, azimuth, elevation] or, for an aimed view, [r, azimuth, elevation, look x, y, z]."""
        return [float(self.r), float(self.azimuth), float(self.elevation), *map(float, self.look or ())]

    @classmethod
    def from_list(cls, v: list[float] | np.ndarray) -> Viewpoint:
        """The inverse of ``to_list``."""
        v = [float(x) for x in v]
        if len(v) not in (3, 6):
            raise ValueError(f"a viewpoint is 3 numbers (r, azimuth, elevation) or 6 (+ look-at), got {len(v)}")
        return cls(v[0], v[1], v[2], tuple(v[3:]) if len(v) == 6 else None)


def viewpoint_position(center: np.ndarray, vp: Viewpoint) -> np.ndarray:
    """p = c + r·(cos el·cos az, cos el·sin az, sin el)."""
    ce = math.cos(vp.elevation)
    d = np.array([ce * math.cos(vp.azimuth), ce * math.sin(vp.azimuth), math.sin(vp.elevation)])
    return np.asarray(center, dtype=np.float64) + vp.r * d


def position_to_viewpoint(center: np.ndarray, position: np.ndarray) -> Viewpoint:
    d = np.asarray(position, dtype=np.float64) - np.asarray(center, dtype=np.float64)
    r = float(np.linalg.norm(d))
    if r < 1e-9:
        raise ValueError("position coincides with the target centre: no viewing direction is defined")
    az = math.atan2(d[1], d[0]) % (2.0 * math.pi)
    el = math.asin(max(-1.0, min(1.0, d[2] / r)))
    return Viewpoint(r, az, el)


def look_at_pose(position: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """world_from_camera with OpenCV axes: z towards the target, x right, y down (image rows)."""
    p = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - p
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("camera position coincides with its look-at target")
    z /= n
    up_v = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    x = np.cross(z, up_v)
    if np.linalg.norm(x) < 1e-6:  # looking straight up/down: any horizontal x will do
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T


def viewpoint_pose(center: np.ndarray, vp: Viewpoint) -> np.ndarray:
    return look_at_pose(viewpoint_position(center, vp), center)


def yaw_towards(position: np.ndarray, target: np.ndarray) -> float:
    """ENU yaw (rad, CCW from east) of the horizontal direction from position to target."""
    d = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    return math.atan2(d[1], d[0])


def backproject(depth: np.ndarray, intr: Intrinsics, pose: np.ndarray | None = None) -> np.ndarray:
    """Valid depth pixels (z > 0, finite) → N×3 points, in world frame when ``pose`` is given."""
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z], axis=1)
    if pose is not None:
        pts = pts @ pose[:3, :3].T + pose[:3, 3]
    return pts


def project(points_world: np.ndarray, intr: Intrinsics, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points → (pixel uv N×2, depth z N) in the camera of ``pose`` (world_from_camera)."""
    cam_from_world = np.linalg.inv(pose)
    pc = np.asarray(points_world, dtype=np.float64) @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intr.fx * pc[:, 0] / z + intr.cx, intr.fy * pc[:, 1] / z + intr.cy], axis=1)
    return uv, z


def gimbal_camera_pose(position: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """world_from_camera of a stabilised gimbal camera: heading ``yaw`` (ENU, CCW from east) and ``pitch``
    (rad, negative looks down; a viewpoint at elevation el uses pitch = −el)."""
    fwd = np.array([math.cos(pitch) * math.cos(yaw), math.cos(pitch) * math.sin(yaw), math.sin(pitch)])
    return look_at_pose(np.asarray(position, dtype=np.float64), np.asarray(position, dtype=np.float64) + fwd)


def radius_for_fill(bbox: np.ndarray, fill: float, intr: Intrinsics | None = None,
                    center: np.ndarray | None = None) -> float:
    """Viewpoint radius at which the target bbox (2×3), seen from 48 directions over the hemisphere, fills on
    average ``fill`` of the frame (the larger of its projected width and height fractions)."""
    intr = intr or Intrinsics.from_hfov()
    lo, hi = np.asarray(bbox, dtype=np.float64)
    rad = float(np.linalg.norm(hi - lo) / 2)
    if rad <= 0:
        raise ValueError("target bbox is empty")
    if not 0.0 < fill < 1.5:
        raise ValueError(f"fill must be in (0, 1.5), got {fill}")
    c = (lo + hi) / 2 if center is None else np.asarray(center, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    az, el = np.meshgrid(np.linspace(0, 2 * np.pi, 12, endpoint=False), np.radians([5, 30, 55, 80]))
    # camera-frame corners at r = 0; moving the camera back by r along its axis adds r to every z
    q = []
    for a_, e_ in zip(az.ravel(), el.ravel(), strict=True):
        d = np.array([math.cos(e_) * math.cos(a_), math.cos(e_) * math.sin(a_), math.sin(e_)])
        T = np.linalg.inv(look_at_pose(c + d, c))
        q.append((corners @ T[:3, :3].T + T[:3, 3]) - [0.0, 0.0, 1.0])
    q = np.asarray(q)

    def mean_fill(r: float) -> float:
        z = np.maximum(q[..., 2] + r, 1e-3)
        u, v = intr.fx * q[..., 0] / z, intr.fy * q[..., 1] / z
        f = np.maximum((u.max(1) - u.min(1)) / intr.width, (v.max(1) - v.min(1)) / intr.height)
        return float(f.mean())

    a, b = rad * 1.05, rad * 60.0
    for _ in range(40):  # bisection in log r: the mean fill falls monotonically with r
        m = math.sqrt(a * b)
        if mean_fill(m) > fill:
            a = m
        else:
            b = m
    return math.sqrt(a * b)


def shell_radius_range(
    bbox: np.ndarray, intr: Intrinsics | None = None, fill_max: float = 0.9, fill_min: float = 0.4,
    center: np.ndarray | None = None,
) -> tuple[float, float]:
    """Allowed viewpoint radii about a target bbox (2×3): the target fills ``fill_max`` of the frame at the
    near end and ``fill_min`` at the far end. The one shell definition shared by scenes, planners and service."""
    return radius_for_fill(bbox, fill_max, intr, center), radius_for_fill(bbox, fill_min, intr, center)
