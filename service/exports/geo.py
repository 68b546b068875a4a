"""GeoJSON (RFC 7946) and KML 2.2: the planned path, the flown path and the photo positions on the map.

Positions are [longitude, latitude, altitude] (RFC 7946 §3.1.1 order; KML's ``lon,lat,alt`` tuples) from
the mission's ENU through conventions.geo; altitudes are the mission's ``alt_m`` (KML ``absolute``). The
flown path joins the photo positions in capture order (the frames are where the drone was; the service
keeps no denser track). Eight decimals of a degree are ~1 mm, below any GPS error.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from conventions.angles import yaw_to_heading_deg
from conventions.geo import enu_to_geodetic
from service.exports.base import ExportFrame, ExportSource

KML_NS = "http://www.opengis.net/kml/2.2"
DECIMALS = 8


def lon_lat_alt(enu, src: ExportSource) -> list[float]:
    lat, lon, alt = enu_to_geodetic(np.asarray(enu, dtype=np.float64), src.origin)
    return [round(lon, DECIMALS), round(lat, DECIMALS), round(alt, 3)]


def camera_angles(pose: np.ndarray) -> tuple[float, float]:
    """(compass heading, pitch) of the optical axis in degrees; pitch < 0 looks down."""
    fwd = np.asarray(pose, dtype=np.float64)[:3, 2]
    heading = yaw_to_heading_deg(math.atan2(fwd[1], fwd[0]))
    return round(heading, 3), round(math.degrees(math.asin(float(np.clip(fwd[2], -1, 1)))), 3)


def _photo_props(f: ExportFrame) -> dict:
    heading, pitch = camera_angles(f.pose)
    return {"kind": "photo", "name": f.name, "timestamp": f.timestamp, "heading_deg": heading,
            "camera_pitch_deg": pitch, **f.properties}


def features(src: ExportSource) -> list[dict]:
    """(kind, geometry, properties) of every feature, shared by both writers."""
    out = []
    if src.target_center is not None:
        out.append({"type": "Feature", "properties": {"kind": "target", "name": f"{src.name} target"},
                    "geometry": {"type": "Point", "coordinates": lon_lat_alt(src.target_center, src)}})
    for kind, pts in (("planned_path", src.planned), ("flown_path", [f.position for f in src.frames])):
        if len(pts) >= 2:  # RFC 7946 §3.1.4: a LineString has two or more positions
            out.append({"type": "Feature", "properties": {"kind": kind, "name": kind.replace("_", " "),
                                                          "vertices": len(pts)},
                        "geometry": {"type": "LineString", "coordinates": [lon_lat_alt(p, src) for p in pts]}})
    for f in src.frames:
        out.append({"type": "Feature", "properties": _photo_props(f),
                    "geometry": {"type": "Point", "coordinates": lon_lat_alt(f.position, src)}})
    return out


def geojson(src: ExportSource) -> dict:
    return {"type": "FeatureCollection", "name": src.name, "features": features(src)}


def write_geojson(src: ExportSource, out: Path) -> Path:
    path = out / f"{src.name}.geojson"
    path.write_text(json.dumps(geojson(src), indent=1, allow_nan=False))
    return path


STYLES = {"planned_path": "ff00a5ff", "flown_path": "ffff7f00", "photo": "ff00ffff", "target": "ff0000ff"}  # aabbggrr


def kml(src: ExportSource) -> str:
    ET.register_namespace("", KML_NS)

    def sub(parent, tag: str, text: str | None = None) -> ET.Element:
        e = ET.SubElement(parent, f"{{{KML_NS}}}{tag}")
        if text is not None:
            e.text = text
        return e

    root = ET.Element(f"{{{KML_NS}}}kml")
    doc = sub(root, "Document")
    sub(doc, "name", src.name)
    for kind, color in STYLES.items():
        st = sub(doc, "Style")
        st.set("id", kind)
        if kind.endswith("path"):
            ls = sub(st, "LineStyle")
            sub(ls, "color", color)
            sub(ls, "width", "3")
        else:
            sub(sub(st, "IconStyle"), "color", color)
    photos = None
    for ft in features(src):
        props, geom = ft["properties"], ft["geometry"]
        if props["kind"] == "photo":
            if photos is None:
                photos = sub(doc, "Folder")
                sub(photos, "name", "photos")
            parent = photos
        else:
            parent = doc
        pm = sub(parent, "Placemark")
        sub(pm, "name", str(props["name"]))
        sub(pm, "styleUrl", f"#{props['kind']}")
        ext = sub(pm, "ExtendedData")
        for k, v in props.items():
            d = sub(ext, "Data")
            d.set("name", k)
            sub(d, "value", str(v))
        g = sub(pm, geom["type"])
        if geom["type"] == "LineString":
            sub(g, "tessellate", "0")
        sub(g, "altitudeMode", "absolute")
        coords = geom["coordinates"] if geom["type"] == "LineString" else [geom["coordinates"]]
        sub(g, "coordinates", " ".join(",".join(repr(c) for c in p) for p in coords))
    return ET.tostring(root, encoding="unicode", xml_declaration=True)


def write_kml(src: ExportSource, out: Path) -> Path:
    path = out / f"{src.name}.kml"
    path.write_text(kml(src))
    return path
