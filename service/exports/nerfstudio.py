"""nerfstudio dataset: ``transforms.json`` + ``images/`` + ``depths/`` (+ ``sparse_pc.ply``), the layout
`ns-train nerfacto --data DIR` (nerfstudio's `nerfstudio-data` parser) reads.

The parser takes ``fl_x fl_y cx cy w h`` at the top level (or per frame when cameras differ), per frame
``file_path``, ``transform_matrix`` (camera→world, OpenGL camera axes: x right, y up, z backwards) and
``depth_file_path`` (16-bit PNG, millimetres: its default ``depth_unit_scale_factor`` is 1e-3), and at the
top level ``ply_file_path`` (the seed cloud splatfacto loads, in the same world frame as the poses). Our
camera axes are OpenCV's, so y and z of the camera frame flip. nerfstudio puts pixel centres at +0.5, as
COLMAP does, so the principal point moves by +0.5 (service.exports.colmap).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from conventions.camera import Intrinsics
from service.exports.base import ExportSource
from service.exports.colmap import PIXEL_CENTRE_SHIFT

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")


def camera_fields(intr: Intrinsics) -> dict:
    return {"fl_x": intr.fx, "fl_y": intr.fy, "cx": intr.cx + PIXEL_CENTRE_SHIFT,
            "cy": intr.cy + PIXEL_CENTRE_SHIFT, "w": intr.width, "h": intr.height}


def transform_matrix(pose: np.ndarray) -> np.ndarray:
    """nerfstudio's camera→world (OpenGL axes) from our world_from_camera (OpenCV axes)."""
    return np.asarray(pose, dtype=np.float64) @ OPENCV_TO_OPENGL


def write(src: ExportSource, out: Path) -> Path:
    src.need_frames("nerfstudio")
    (out / "images").mkdir(parents=True, exist_ok=True)
    shared = len({f.intrinsics for f in src.frames}) == 1
    doc: dict = {"camera_model": "PINHOLE"}
    if shared:
        doc.update(camera_fields(src.frames[0].intrinsics))
    with_depth = all(f.depth is not None for f in src.frames)  # nerfstudio wants depth on all frames or none
    frames = []
    for f in src.frames:
        rec: dict = {"file_path": f"images/{f.name}",
                     "transform_matrix": transform_matrix(f.pose).tolist()}
        if not shared:
            rec.update(camera_fields(f.intrinsics))
        shutil.copyfile(f.rgb, out / rec["file_path"])
        if with_depth:
            rec["depth_file_path"] = f"depths/{Path(f.name).stem}.png"
            (out / "depths").mkdir(exist_ok=True)
            shutil.copyfile(f.depth, out / rec["depth_file_path"])
        frames.append(rec)
    doc["frames"] = frames
    cloud = src.cloud()
    if cloud is not None and len(cloud.points):
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
        if cloud.colors is not None:
            pc.colors = o3d.utility.Vector3dVector(cloud.colors.astype(np.float64) / 255.0)
        o3d.io.write_point_cloud(str(out / "sparse_pc.ply"), pc)
        doc["ply_file_path"] = "sparse_pc.ply"
    # ignored by nerfstudio; says where the world frame is, so results can be put back on the map
    doc["uavscan"] = {"world": "ENU metres about origin", "origin": src.origin.to_dict(), "mission": src.name}
    (out / "transforms.json").write_text(json.dumps(doc, indent=2, allow_nan=False))
    return out
