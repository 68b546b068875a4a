"""Exports for the tools people already use: COLMAP, nerfstudio, LAS (georeferenced), GeoJSON and KML.

Every conversion reads one ``ExportSource`` (a mission from the service's store, or a dataset on disk:
service.exports.sources) and writes one directory or file; the API zips directories, the CLI leaves them.
World coordinates are the mission's local ENU (origin at the target's ground centre); poses are
``world_from_camera`` with OpenCV camera axes (docs/design.md §Conventions).
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from service.exports.base import (
    DIRECTORY_FORMATS,
    FORMATS,
    MEDIA_TYPES,
    Cloud,
    ExportFormat,
    ExportFrame,
    ExportSource,
    ExportUnavailable,
)

__all__ = ["DIRECTORY_FORMATS", "FORMATS", "MEDIA_TYPES", "Cloud", "ExportFormat", "ExportFrame", "ExportSource",
           "ExportUnavailable", "export", "zip_dir"]


def export(src: ExportSource, fmt: str, out: Path) -> Path:
    """Writes ``src`` as ``fmt`` under the directory ``out``; returns the directory (colmap, nerfstudio, las)
    or the file (geojson, kml) written."""
    from service.exports import colmap, geo, las, nerfstudio

    writers = {"colmap": colmap.write, "nerfstudio": nerfstudio.write, "las": las.write,
               "geojson": geo.write_geojson, "kml": geo.write_kml}
    fmt = ExportFormat(fmt).value  # ValueError names the bad one
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return writers[fmt](src, out)


def zip_dir(root: Path, zip_path: Path, arc_root: str) -> Path:
    """``root``'s tree under the folder ``arc_root`` in the zip; images are stored (already compressed)."""
    with zipfile.ZipFile(zip_path, "w") as z:
        for p in sorted(Path(root).rglob("*")):
            if p.is_file():
                packed = p.suffix.lower() in (".png", ".jpg", ".jpeg", ".glb")
                z.write(p, f"{arc_root}/{p.relative_to(root).as_posix()}",
                        compress_type=zipfile.ZIP_STORED if packed else zipfile.ZIP_DEFLATED)
    return zip_path
