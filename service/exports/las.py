"""The fused cloud as LAS 1.4 in WGS 84 / UTM (the zone of the mission's origin), plus the ENU meshes.

ENU → UTM is one PROJ pipeline (topocentric⁻¹ → ECEF → geodetic → UTM), exact for every point at once: the
pointwise pymap3d path of conventions.geo gives the same geodetic positions (the tests check both) but one
point at a time, too slow for a cloud of 10⁵ points. Z is the height of the mission's altitude reference
(the origin's ``alt_m`` plus ENU up, earth curvature included). The CRS travels as an OGC WKT VLR (LAS 1.4
with point format 7 requires WKT); WKT1 because LAS readers (PDAL/GDAL, LAStools, CloudCompare, QGIS) all
read it.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np

from conventions.geo import GeoPoint
from service.exports.base import ExportSource, ExportUnavailable

SCALE_M = 0.001  # LAS stores integers: millimetre steps


def utm_epsg(lat_deg: float, lon_deg: float) -> int:
    """EPSG code of WGS 84 / UTM for a position, with the Norway (32V) and Svalbard (31X–37X) exceptions."""
    zone = int((lon_deg + 180.0) // 6.0) + 1
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:
        zone = 32
    elif 72.0 <= lat_deg < 84.0 and 0.0 <= lon_deg < 42.0:
        zone = 31 if lon_deg < 9.0 else 33 if lon_deg < 21.0 else 35 if lon_deg < 33.0 else 37
    zone = min(max(zone, 1), 60)
    return (32600 if lat_deg >= 0.0 else 32700) + zone


def enu_to_utm(points: np.ndarray, origin: GeoPoint) -> tuple[np.ndarray, int]:
    """(N×3 easting, northing, height) in the origin's UTM zone, and that zone's EPSG code."""
    import pyproj

    epsg = utm_epsg(origin.lat_deg, origin.lon_deg)
    zone, south = epsg % 100, epsg >= 32700
    pipe = (f"+proj=pipeline +step +inv +proj=topocentric +ellps=WGS84 +lat_0={origin.lat_deg!r} "
            f"+lon_0={origin.lon_deg!r} +h_0={origin.alt_m!r} +step +inv +proj=cart +ellps=WGS84 "
            f"+step +proj=utm +zone={zone}{' +south' if south else ''} +ellps=WGS84")
    t = pyproj.Transformer.from_pipeline(pipe)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    e, n, h = t.transform(p[:, 0], p[:, 1], p[:, 2])
    out = np.column_stack([e, n, h])
    if not np.isfinite(out).all():
        raise ValueError("ENU → UTM produced non-finite coordinates")
    return out, epsg


def write(src: ExportSource, out: Path) -> Path:
    import laspy
    import pyproj
    from laspy.vlrs.known import WktCoordinateSystemVlr

    cloud = src.cloud()
    if cloud is None or len(cloud.points) == 0:
        raise ExportUnavailable(f"las needs a fused cloud: {src.name} has none ({src.cloud_missing})")
    utm, epsg = enu_to_utm(cloud.points, src.origin)
    crs = pyproj.CRS.from_epsg(epsg)
    header = laspy.LasHeader(point_format=7, version="1.4")  # 7: xyz + RGB, the 1.4 format with colour
    header.scales = np.full(3, SCALE_M)
    header.offsets = np.floor(utm.min(axis=0))
    header.vlrs.append(WktCoordinateSystemVlr(crs.to_wkt(pyproj.enums.WktVersion.WKT1_GDAL)))
    header.global_encoding.wkt = True
    header.generating_software = "uavscan"
    las = laspy.LasData(header)
    las.x, las.y, las.z = utm[:, 0], utm[:, 1], utm[:, 2]
    if cloud.colors is not None:
        c16 = cloud.colors.astype(np.uint16) * 257  # LAS colour is 16-bit: 255 → 65535
        las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    las.write(str(out / "cloud.las"))
    for m in src.meshes:
        shutil.copyfile(m, out / f"{m.stem}_enu{m.suffix}")
    o = src.origin
    info = {"las": "cloud.las", "crs": f"EPSG:{epsg}", "crs_name": crs.name, "points": int(len(utm)),
            "z": "height of the mission's altitude reference (origin alt_m + ENU up), metres",
            "enu_origin": o.to_dict(), "enu_files": [f"{m.stem}_enu{m.suffix}" for m in src.meshes],
            "enu": "x east, y north, z up, metres about enu_origin (the target's ground centre)",
            "grid_convergence_deg": _convergence(o, crs)}
    (out / "georeference.json").write_text(json.dumps(info, indent=2, allow_nan=False))
    return out


def _convergence(o: GeoPoint, crs) -> float:
    """Angle from UTM grid north to true north at the origin: how far the ENU meshes turn against the LAS."""
    import pyproj

    f = pyproj.Proj(crs).get_factors(o.lon_deg, o.lat_deg)
    v = float(f.meridian_convergence)
    return round(v, 6) if math.isfinite(v) else 0.0
