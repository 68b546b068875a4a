"""A camera frame on the wire (HTTP multipart), shared by the simulated vehicle and the service.

Parts: ``rgb`` (PNG, 8-bit RGB), ``sparse_depth`` (16-bit PNG, millimetres, 0 = no sample; optional),
``meta`` (JSON)::

    {"timestamp": s, "intrinsics": {fx, fy, cx, cy, width, height},
     "pose": 4x4 world_from_camera (ENU about the scene origin, OpenCV camera axes),
     "lat_deg", "lon_deg", "alt_m" (AMSL), "yaw_deg" (compass heading, cw from north),
     "gimbal_pitch_deg", "mission_seq", "origin": {"lat_deg", "lon_deg", "alt_m"}}

Every validation error is a ``WireError`` (a ValueError) whose message starts with the offending field.
"""

from __future__ import annotations

import json
import math
from typing import Any

import cv2
import numpy as np

from conventions.camera import Intrinsics
from conventions.frames import Frame, depth_to_png16, png16_to_depth

REQUIRED_META = ("timestamp", "intrinsics", "pose")
# a rigid pose: its last row 0 0 0 1, each entry within POSE_ROW_TOL (what a computed inverse leaves), inclusive
# bounds so a schema can state them exactly; its rotation block's determinant 1 within POSE_DET_TOL
POSE_LAST_ROW = (0.0, 0.0, 0.0, 1.0)
POSE_ROW_TOL = 1e-5
POSE_LAST_ROW_BOUNDS = tuple((v - POSE_ROW_TOL, v + POSE_ROW_TOL) for v in POSE_LAST_ROW)
POSE_DET_TOL = 1e-3
_INTRINSIC_KEYS = ("fx", "fy", "cx", "cy", "width", "height")


class WireError(ValueError):
    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}")
        self.field = field


def _png(img: np.ndarray, field: str) -> bytes:
    arr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise WireError(field, "could not encode PNG")
    return buf.tobytes()


def _json_safe(v: Any) -> Any:
    """NaN/inf are not JSON: they travel as null."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    if isinstance(v, np.generic):
        return _json_safe(v.item())
    return v


def encode_frame(frame: Frame, meta: dict | None = None) -> tuple[dict, dict]:
    """→ (files, data) for ``httpx.post(url, files=files, data=data)``. ``meta`` adds/overrides JSON keys."""
    full: dict[str, Any] = {
        "timestamp": float(frame.timestamp),
        "intrinsics": frame.intrinsics.to_dict(),
        "pose": np.asarray(frame.pose, dtype=float).tolist(),
    }
    full.update(meta or {})
    files = {"rgb": ("rgb.png", _png(np.ascontiguousarray(frame.rgb, dtype=np.uint8), "rgb"), "image/png")}
    if frame.sparse_depth is not None:
        files["sparse_depth"] = ("sparse_depth.png", _png(depth_to_png16(frame.sparse_depth), "sparse_depth"),
                                 "image/png")
    return files, {"meta": json.dumps(_json_safe(full), allow_nan=False)}


def parse_meta(meta: str | bytes | dict) -> dict:
    """Validates the ``meta`` part; returns it as a dict."""
    if isinstance(meta, bytes | str):
        try:
            meta = json.loads(meta)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise WireError("meta", f"not valid JSON ({e})") from e
    if not isinstance(meta, dict):
        raise WireError("meta", f"expected a JSON object, got {type(meta).__name__}")
    for k in REQUIRED_META:
        if k not in meta:
            raise WireError(k, "missing")
    ts = meta["timestamp"]
    if isinstance(ts, bool) or not isinstance(ts, int | float) or not math.isfinite(ts):
        raise WireError("timestamp", f"expected a finite number, got {ts!r}")
    intr = meta["intrinsics"]
    if not isinstance(intr, dict):
        raise WireError("intrinsics", "expected an object with fx, fy, cx, cy, width, height")
    for k in _INTRINSIC_KEYS:
        v = intr.get(k)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise WireError(f"intrinsics.{k}", f"expected a finite number, got {v!r}")
        if k in ("fx", "fy", "width", "height") and v <= 0:
            raise WireError(f"intrinsics.{k}", f"must be positive, got {v!r}")
    try:
        pose = np.asarray(meta["pose"], dtype=float)
    except (TypeError, ValueError) as e:
        raise WireError("pose", f"expected a 4x4 array of numbers ({e})") from e
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        raise WireError("pose", f"expected a finite 4x4 matrix, got shape {pose.shape}")
    if not all(lo <= x <= hi for x, (lo, hi) in zip(pose[3], POSE_LAST_ROW_BOUNDS, strict=True)) \
            or abs(np.linalg.det(pose[:3, :3]) - 1.0) > POSE_DET_TOL:
        raise WireError("pose", "not a rigid transform (last row 0 0 0 1, rotation with det 1)")
    for k, lo, hi in (("lat_deg", -90.0, 90.0), ("lon_deg", -180.0, 180.0)):
        if meta.get(k) is not None:
            v = meta[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
                raise WireError(k, f"expected a number in [{lo}, {hi}], got {v!r}")
    return meta


def _decode_png(data: bytes, field: str) -> np.ndarray:
    if not data:
        raise WireError(field, "empty")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise WireError(field, "not a decodable PNG image")
    return img


def decode_frame(rgb_bytes: bytes, depth_bytes: bytes | None, meta: str | bytes | dict) -> Frame:
    """The inverse of ``encode_frame``: validates every part against the others (image sizes, dtypes)."""
    m = parse_meta(meta)
    intr = Intrinsics.from_dict(m["intrinsics"])
    img = _decode_png(rgb_bytes, "rgb")
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
        raise WireError("rgb", f"expected an 8-bit colour PNG, got shape {img.shape} {img.dtype}")
    rgb = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    if rgb.shape[:2] != (intr.height, intr.width):
        raise WireError("rgb", f"size {rgb.shape[1]}x{rgb.shape[0]} does not match intrinsics "
                               f"{intr.width}x{intr.height}")
    sparse = None
    if depth_bytes is not None:
        d = _decode_png(depth_bytes, "sparse_depth")
        if d.ndim != 2 or d.dtype != np.uint16:
            raise WireError("sparse_depth", f"expected a 16-bit single-channel PNG, got {d.shape} {d.dtype}")
        if d.shape != rgb.shape[:2]:
            raise WireError("sparse_depth", f"size {d.shape[1]}x{d.shape[0]} does not match rgb "
                                            f"{rgb.shape[1]}x{rgb.shape[0]}")
        sparse = png16_to_depth(d)
    return Frame(rgb=rgb, depth=None, sparse_depth=sparse, pose=np.asarray(m["pose"], dtype=float),
                 intrinsics=intr, timestamp=float(m["timestamp"]))
