"""COLMAP text model: ``images/`` + ``sparse/0/{cameras,images,points3D}.txt``, the layout `colmap
model_converter`, `point_triangulator`, nerfstudio's `ns-process-data` and Gaussian-splatting trainers read.

COLMAP's camera axes are OpenCV's (x right, y down, z forward), so a pose needs no axis change, only
inversion: COLMAP stores world→camera (``R_cw``, ``t_cw = −R_cw·C``) with the rotation as a unit quaternion
QW QX QY QZ. COLMAP puts pixel centres at +0.5 (the image's corner is (0, 0)); ours are at integers
(cx = (w − 1)/2 for a centred camera), so the principal point moves by +0.5.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from conventions.camera import Intrinsics
from service.exports.base import ExportSource

PIXEL_CENTRE_SHIFT = 0.5


def world_to_camera(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q = [qw, qx, qy, qz], t) of COLMAP's world→camera transform from a world_from_camera pose."""
    pose = np.asarray(pose, dtype=np.float64)
    r_cw = pose[:3, :3].T
    t_cw = -r_cw @ pose[:3, 3]
    x, y, z, w = Rotation.from_matrix(r_cw).as_quat()
    q = np.array([w, x, y, z])
    return (q if w >= 0 else -q), t_cw  # q and −q are the same rotation; COLMAP writes qw ≥ 0


def camera_params(intr: Intrinsics) -> list[float]:
    return [intr.fx, intr.fy, intr.cx + PIXEL_CENTRE_SHIFT, intr.cy + PIXEL_CENTRE_SHIFT]


def _num(v: float) -> str:
    return repr(float(v))  # shortest exact round-trip of the double


def write(src: ExportSource, out: Path) -> Path:
    src.need_frames("colmap")
    images, model = out / "images", out / "sparse" / "0"
    images.mkdir(parents=True, exist_ok=True)
    model.mkdir(parents=True, exist_ok=True)
    # image ids follow the sorted names, as `colmap feature_extractor` numbers them in a fresh database:
    # point_triangulator then finds each model image under the same id
    frames = sorted(src.frames, key=lambda f: f.name)
    cams: dict[Intrinsics, int] = {}
    for f in frames:
        cams.setdefault(f.intrinsics, len(cams) + 1)
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cams)}"]
    lines += [f"{cid} PINHOLE {i.width} {i.height} " + " ".join(_num(p) for p in camera_params(i))
              for i, cid in cams.items()]
    (model / "cameras.txt").write_text("\n".join(lines) + "\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(frames)}"]
    for k, f in enumerate(frames, start=1):
        q, t = world_to_camera(f.pose)
        lines.append(" ".join([str(k), *(_num(v) for v in q), *(_num(v) for v in t), str(cams[f.intrinsics]),
                               f.name]))
        lines.append("")  # no 2D observations: the poses are known, features come from COLMAP itself
        shutil.copyfile(f.rgb, images / f.name)
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    cloud = src.cloud()
    n = 0 if cloud is None else len(cloud.points)
    with open(model / "points3D.txt", "w") as fh:
        fh.write("# 3D point list with one line of data per point:\n"
                 "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                 f"# Number of points: {n}\n")
        if n:
            cols = cloud.colors if cloud.colors is not None else np.full((n, 3), 128, np.uint8)
            # the fused surface has no 2D tracks: points with empty tracks, error 0; micrometre decimals
            rows = np.column_stack([np.arange(1, n + 1), cloud.points, cols, np.zeros(n)])
            np.savetxt(fh, rows, fmt="%d %.6f %.6f %.6f %d %d %d %d")
    return out
