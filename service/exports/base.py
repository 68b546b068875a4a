"""What every export reads and names: the formats, and the source (frames, poses, the fused cloud) one
conversion turns into files (service.exports.export writes them)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np

from conventions.camera import Intrinsics
from conventions.geo import GeoPoint


class ExportFormat(StrEnum):
    colmap = "colmap"
    nerfstudio = "nerfstudio"
    las = "las"
    geojson = "geojson"
    kml = "kml"


FORMATS = tuple(f.value for f in ExportFormat)
DIRECTORY_FORMATS = ("colmap", "nerfstudio", "las")  # zipped by the API
MEDIA_TYPES = {"geojson": "application/geo+json", "kml": "application/vnd.google-earth.kml+xml",
               **{f: "application/zip" for f in DIRECTORY_FORMATS}}


class ExportUnavailable(ValueError):
    """The source lacks what the format needs (no frames, no fused cloud): a 409 on the API."""


@dataclass
class Cloud:
    points: np.ndarray  # N×3 float64, ENU metres
    colors: np.ndarray | None = None  # N×3 uint8 RGB

    @classmethod
    def read(cls, path: Path) -> Cloud:
        """The vertices of a PLY point cloud or mesh (the TSDF mesh's vertices are the fused surface points)."""
        import open3d as o3d

        pc = o3d.io.read_point_cloud(str(path))
        pts = np.asarray(pc.points, dtype=np.float64)
        if len(pts) == 0:
            raise ExportUnavailable(f"{Path(path).name} holds no points")
        cols = (np.clip(np.asarray(pc.colors), 0, 1) * 255).round().astype(np.uint8) if pc.has_colors() else None
        return cls(pts, cols)


@dataclass
class ExportFrame:
    name: str  # the image's file name in every export (e.g. 000003.png)
    rgb: Path
    pose: np.ndarray  # 4×4 world_from_camera, OpenCV axes, ENU
    intrinsics: Intrinsics
    timestamp: float = 0.0
    depth: Path | None = None  # 16-bit PNG in millimetres, 0 = no depth
    properties: dict = field(default_factory=dict)  # seq, accepted, … (GeoJSON/KML properties)

    @property
    def position(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64)[:3, 3]


@dataclass
class ExportSource:
    name: str
    origin: GeoPoint  # the ENU frame's origin
    frames: list[ExportFrame]
    cloud_loader: Callable[[], Cloud | None] | None = None  # lazy: only LAS/COLMAP/nerfstudio read it
    meshes: list[Path] = field(default_factory=list)  # ENU mesh.ply / mesh.glb shipped with the LAS export
    planned: list[np.ndarray] = field(default_factory=list)  # ENU vertices of the planned route, in order
    target_center: np.ndarray | None = None
    cloud_missing: str = "no finished reconstruction yet"  # why cloud() may be None, for the 409
    _cloud: Cloud | None = field(default=None, init=False, repr=False)
    _loaded: bool = field(default=False, init=False, repr=False)

    def cloud(self) -> Cloud | None:
        if not self._loaded:
            self._cloud = self.cloud_loader() if self.cloud_loader else None
            self._loaded = True
        return self._cloud

    def need_frames(self, fmt: str) -> None:
        if not self.frames:
            raise ExportUnavailable(f"{fmt} needs frames: {self.name} has none yet")
