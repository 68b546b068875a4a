"""Exports re-read by each format's own reader: pycolmap (COLMAP text model), nerfstudio's parsed fields and
ray model, laspy + pyproj (LAS 1.4 with its CRS), a GeoJSON structure check (RFC 7946) and xml.etree (KML).
A tiny dataset is written here with conventions.frames.DatasetWriter; the route runs on a real mission."""

from __future__ import annotations

import io
import json
import math
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest
from svc_helpers import fly, mission_body, textured, wait_reconstruction

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from conventions.frames import DatasetWriter, Frame, read_png
from conventions.geo import GeoPoint, enu_to_geodetic, geodetic_to_enu
from service.exports import export
from service.exports.sources import dataset_source

ORIGIN = GeoPoint(47.397742, 8.545594, 488.0)
INTR = Intrinsics.from_hfov(160, 120, 70)
CENTER = np.array([0.0, 0.0, 3.0])


def _dataset(root, n: int = 4, bare: bool = False):
    """n views about CENTER with flat depth; ``bare``: no depth and no target box (nothing to fuse)."""
    w = DatasetWriter(root, INTR, scene={"name": "synthetic"},
                      target={} if bare else {"center": CENTER.tolist(), "bbox": [[-4, -4, 0], [4, 4, 6]]})
    for k in range(n):
        pose = viewpoint_pose(CENTER, Viewpoint(12.0, 2 * math.pi * k / n, math.radians(25 + 5 * k)))
        depth = None if bare else np.full((INTR.height, INTR.width), 10.0 + 0.25 * k, np.float32)
        w.add(Frame(rgb=textured(k), depth=depth, pose=pose, intrinsics=INTR, timestamp=float(k)))
    return root


@pytest.fixture
def cloud_ply(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(0)
    pts = rng.uniform([-4, -4, 0], [4, 4, 6], (200, 3))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (200, 3)))
    path = tmp_path / "cloud.ply"
    o3d.io.write_point_cloud(str(path), pc)
    return path


@pytest.fixture
def src(tmp_path, cloud_ply):
    return dataset_source(_dataset(tmp_path / "ds"), ORIGIN, cloud_ply)


def _project_opencv(pose: np.ndarray, p: np.ndarray) -> np.ndarray:
    pc = np.linalg.inv(pose) @ np.append(p, 1.0)
    return np.array([INTR.fx * pc[0] / pc[2] + INTR.cx, INTR.fy * pc[1] / pc[2] + INTR.cy])


def test_colmap_model_reads_back_in_pycolmap(src, tmp_path):
    import pycolmap

    out = export(src, "colmap", tmp_path / "colmap")
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert len(rec.images) == 4 and len(rec.cameras) == 1
    cam = rec.cameras[1]
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (160, 120)
    cloud = src.cloud()
    assert len(rec.points3D) == len(cloud.points)
    for img in rec.images.values():
        f = next(f for f in src.frames if f.name == img.name)
        assert (out / "images" / img.name).read_bytes() == f.rgb.read_bytes()
        world_from_cam = img.cam_from_world().inverse().matrix()
        assert np.abs(world_from_cam[:3, 3] - f.pose[:3, 3]).max() < 1e-3  # camera centre to 1 mm
        assert np.abs(world_from_cam[:3, :3] - f.pose[:3, :3]).max() < 1e-6
        # COLMAP's own projection of a cloud point lands where ours does, half-pixel convention included
        p = cloud.points[7]
        uv = cam.img_from_cam(img.cam_from_world() * p)
        assert np.abs(np.asarray(uv) - (_project_opencv(f.pose, p) + 0.5)).max() < 1e-6
    pt = rec.points3D[8]
    assert np.abs(pt.xyz - cloud.points[7]).max() < 1e-3  # point ids start at 1
    assert tuple(pt.color) == tuple(int(c) for c in cloud.colors[7])


def test_nerfstudio_layout_matches_its_parser(src, tmp_path):
    """nerfstudio is too heavy to install: the fields its `nerfstudio-data` parser reads are checked here,
    and a ray built with its camera model (pixel centres at +0.5, OpenGL axes) must pass through the point."""
    import open3d as o3d

    out = export(src, "nerfstudio", tmp_path / "ns")
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["camera_model"] in ("PINHOLE", "OPENCV") and {"fl_x", "fl_y", "cx", "cy", "w", "h"} <= set(meta)
    assert (meta["w"], meta["h"]) == (160, 120) and len(meta["frames"]) == 4
    p = src.cloud().points[3]
    for fr, f in zip(meta["frames"], src.frames, strict=True):
        assert (out / fr["file_path"]).is_file() and (out / fr["depth_file_path"]).is_file()
        depth_m = read_png(out / fr["depth_file_path"]).astype(np.float64) * 1e-3  # depth_unit_scale_factor
        assert abs(depth_m[60, 80] - (10.0 + 0.25 * f.properties["index"])) < 1e-3
        c2w = np.asarray(fr["transform_matrix"])
        assert np.abs(c2w @ np.diag([1.0, -1.0, -1.0, 1.0]) - f.pose).max() < 1e-9  # OpenGL → OpenCV axes
        u, v = _project_opencv(f.pose, p)  # pixel (u, v) in our convention
        x, y = u + 0.5 - meta["cx"], v + 0.5 - meta["cy"]  # nerfstudio's coordinates of that pixel
        d_cam = np.array([x / meta["fl_x"], -y / meta["fl_y"], -1.0])
        origin, d = c2w[:3, 3], c2w[:3, :3] @ d_cam
        t = np.dot(p - origin, d) / np.dot(d, d)
        assert np.linalg.norm(origin + t * d - p) < 1e-6 and t > 0
    pc = o3d.io.read_point_cloud(str(out / meta["ply_file_path"]))
    assert np.abs(np.asarray(pc.points) - src.cloud().points).max() < 1e-3


def test_las_is_georeferenced_and_round_trips(src, tmp_path):
    import laspy
    import pyproj

    out = export(src, "las", tmp_path / "las")
    las = laspy.read(str(out / "cloud.las"))
    assert str(las.header.version) == "1.4" and las.header.point_format.id == 7
    crs = las.header.parse_crs()
    assert crs is not None and crs.to_epsg() == 32632  # Zürich: WGS 84 / UTM zone 32N
    cloud = src.cloud()
    assert len(las.points) == len(cloud.points)
    to_geo = pyproj.Transformer.from_crs(crs, "EPSG:4979", always_xy=True)
    for i in (0, 57, 199):
        lon, lat, h = to_geo.transform(float(las.x[i]), float(las.y[i]), float(las.z[i]))
        back = geodetic_to_enu(lat, lon, h, ORIGIN)  # pymap3d: independent of the PROJ pipeline
        assert np.abs(back - cloud.points[i]).max() < 1e-3
    assert int(las.red[57]) == int(cloud.colors[57, 0]) * 257
    info = json.loads((out / "georeference.json").read_text())
    assert info["crs"] == "EPSG:32632" and (out / info["enu_files"][0]).is_file()


def _lon_lat_ok(coords, enu) -> None:
    lat, lon, alt = enu_to_geodetic(enu, ORIGIN)
    assert abs(coords[0] - lon) < 1e-6 and abs(coords[1] - lat) < 1e-6 and abs(coords[2] - alt) < 1e-3


def test_geojson_and_kml(src, tmp_path):
    path = export(src, "geojson", tmp_path / "geo")
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc  # RFC 7946 dropped crs: WGS 84 only
    for ft in doc["features"]:
        assert ft["type"] == "Feature" and isinstance(ft["properties"], dict)
        g = ft["geometry"]
        pos = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
        assert g["type"] in ("Point", "LineString") and (g["type"] == "Point" or len(pos) >= 2)
        assert all(len(p) == 3 and -180 <= p[0] <= 180 and -90 <= p[1] <= 90 for p in pos)
    photos = [f for f in doc["features"] if f["properties"]["kind"] == "photo"]
    assert [p["properties"]["name"] for p in photos] == [f.name for f in src.frames]
    for ft, f in zip(photos, src.frames, strict=True):
        _lon_lat_ok(ft["geometry"]["coordinates"], f.position)
    flown = next(f for f in doc["features"] if f["properties"]["kind"] == "flown_path")
    assert len(flown["geometry"]["coordinates"]) == 4
    # order is [lon, lat]: a point 100 m east of the origin has the larger longitude, the same latitude
    src.target_center = np.array([100.0, 0.0, 0.0])
    east = json.loads(export(src, "geojson", tmp_path / "geo2").read_text())["features"][0]["geometry"]
    assert east["coordinates"][0] > ORIGIN.lon_deg + 1e-3 and abs(east["coordinates"][1] - ORIGIN.lat_deg) < 1e-5

    kml = ET.parse(export(src, "kml", tmp_path / "kml"))
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    marks = kml.getroot().findall(".//k:Placemark", ns)
    pts = [m for m in marks if m.find("k:Point", ns) is not None and m.find("k:name", ns).text.endswith(".png")]
    assert len(pts) == 4
    for m, f in zip(pts, src.frames, strict=True):
        coords = [float(x) for x in m.find("k:Point/k:coordinates", ns).text.split(",")]
        assert m.find("k:Point/k:altitudeMode", ns).text == "absolute"
        _lon_lat_ok(coords, f.position)
    line = next(m for m in marks if m.find("k:LineString", ns) is not None)
    assert len(line.find("k:LineString/k:coordinates", ns).text.split()) == 4


def test_cli_exports_a_dataset_fusing_its_depth(tmp_path):
    import laspy
    from typer.testing import CliRunner

    from service.cli import app

    ds = _dataset(tmp_path / "ds")
    r = CliRunner().invoke(app, ["export", str(ds), "--format", "all", "--out", str(tmp_path / "x"),
                                 "--origin", "-33.86,151.21,10"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "x" / "colmap" / "sparse" / "0" / "points3D.txt").is_file()
    las = laspy.read(str(tmp_path / "x" / "las" / "cloud.las"))
    assert las.header.parse_crs().to_epsg() == 32756 and len(las.points) > 100  # Sydney: UTM 56S, fused cloud
    assert (tmp_path / "x" / "las" / "mesh_enu.glb").is_file() and not (tmp_path / "x" / ".fused").exists()
    bad = CliRunner().invoke(app, ["export", str(ds), "--format", "obj", "--out", str(tmp_path / "y")])
    assert bad.exit_code != 0 and "colmap" in bad.output
    bare = _dataset(tmp_path / "bare", bare=True)
    r = CliRunner().invoke(app, ["export", str(bare), "--format", "las", "--out", str(tmp_path / "z")])
    assert r.exit_code != 0 and "--cloud" in r.output
    r = CliRunner().invoke(app, ["export", str(bare), "--format", "colmap", "--out", str(tmp_path / "z")])
    assert r.exit_code == 0, r.output  # poses without points: what point_triangulator takes
    assert "Number of points: 0" in (tmp_path / "z" / "sparse" / "0" / "points3D.txt").read_text()


def test_export_route(client, tmp_path):
    import laspy
    import pycolmap

    from service.demo_report import _exports
    from service.exports.fetch import fetch_all

    assert client.get("/v1/missions/nope/export", params={"format": "kml"}).status_code == 404
    mid = client.post("/v1/missions", json=mission_body(budget={"max_views": 3, "max_path_m": 2000})).json()["id"]
    r = client.get(f"/v1/missions/{mid}/export", params={"format": "colmap"})
    assert r.status_code == 409 and "frames" in r.json()["detail"]
    r = client.get(f"/v1/missions/{mid}/export", params={"format": "obj"})
    assert r.status_code == 422 and all(f in r.text for f in ("colmap", "nerfstudio", "las", "geojson", "kml"))
    client.post(f"/v1/missions/{mid}/start")
    fly(client, mid, 3)
    r = client.get(f"/v1/missions/{mid}/export", params={"format": "las"})
    assert r.status_code == 409 and "reconstruction" in r.json()["detail"]
    z = zipfile.ZipFile(io.BytesIO(client.get(f"/v1/missions/{mid}/export", params={"format": "colmap"}).content))
    assert "Number of points: 0" in z.read(f"{mid}-colmap/sparse/0/points3D.txt").decode()  # not fused yet
    r = client.get(f"/v1/missions/{mid}/export", params={"format": "nerfstudio"})
    assert r.status_code == 200 and r.headers["content-type"] == "application/zip"
    z = zipfile.ZipFile(io.BytesIO(r.content))
    meta = json.loads(z.read(f"{mid}-nerfstudio/transforms.json"))
    assert len(meta["frames"]) == 3 and meta["uavscan"]["origin"]["lat_deg"] == pytest.approx(47.3977, abs=1e-3)
    geo = client.get(f"/v1/missions/{mid}/export", params={"format": "geojson"})
    assert geo.headers["content-type"].startswith("application/geo+json")
    kinds = [f["properties"]["kind"] for f in geo.json()["features"]]
    assert kinds.count("photo") == 3 and "planned_path" in kinds and "flown_path" in kinds
    assert client.post(f"/v1/missions/{mid}/reconstruction", json={"voxel_size_m": 0.25}).status_code == 202
    assert wait_reconstruction(client, mid)["state"] == "completed"
    r = client.get(f"/v1/missions/{mid}/export", params={"format": "las"})
    assert r.status_code == 200, r.text
    z = zipfile.ZipFile(io.BytesIO(r.content))
    assert {f"{mid}-las/cloud.las", f"{mid}-las/mesh_enu.ply", f"{mid}-las/mesh_enu.glb"} <= set(z.namelist())
    las = laspy.read(io.BytesIO(z.read(f"{mid}-las/cloud.las")))
    assert las.header.parse_crs().to_epsg() == 32632 and len(las.points) > 0
    colmap = zipfile.ZipFile(io.BytesIO(client.get(f"/v1/missions/{mid}/export",
                                                   params={"format": "colmap"}).content))
    pts = colmap.read(f"{mid}-colmap/sparse/0/points3D.txt").decode().splitlines()
    assert len([p for p in pts if not p.startswith("#")]) == len(las.points)  # the same fused surface
    # what `uavscan demo` writes beside report.html, through the same route, and the report's links to it
    written = fetch_all(client, mid, tmp_path / "demo")
    assert written == {"colmap": "colmap/", "nerfstudio": "nerfstudio/", "las": "las/",
                       "geojson": "mission.geojson", "kml": "mission.kml"}
    assert len(pycolmap.Reconstruction(str(tmp_path / "demo" / "colmap" / "sparse" / "0")).images) == 3
    assert (tmp_path / "demo" / "nerfstudio" / "transforms.json").is_file()
    assert laspy.read(str(tmp_path / "demo" / "las" / "cloud.las")).header.parse_crs().to_epsg() == 32632
    ET.parse(tmp_path / "demo" / "mission.kml")
    page = _exports({"exports": written})
    assert all(f'href="{v}"' in page for v in written.values())


def _ground_views(root, n: int = 4):
    """Views of a textured ground plane (z = 0), each image the exact projection of the texture: real
    geometry for COLMAP's features without a renderer."""
    import cv2

    intr = Intrinsics.from_hfov(320, 240, 70)
    rng = np.random.default_rng(0)
    tex = cv2.resize(rng.integers(0, 256, (96, 96, 3), dtype=np.uint8), (1536, 1536),
                     interpolation=cv2.INTER_CUBIC)
    tex = cv2.add(tex, rng.integers(0, 40, tex.shape, dtype=np.uint8))
    half = 12.0  # the texture covers [-12, 12]² m
    w = DatasetWriter(root, intr)
    u, v = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    for k in range(n):
        pose = viewpoint_pose(np.zeros(3), Viewpoint(10.0, math.radians(30 * k), math.radians(70)))
        d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], -1) @ pose[:3, :3].T
        t = -pose[2, 3] / d[..., 2]
        x, y = pose[0, 3] + t * d[..., 0], pose[1, 3] + t * d[..., 1]
        mx = ((x + half) / (2 * half) * tex.shape[1] - 0.5).astype(np.float32)
        my = ((half - y) / (2 * half) * tex.shape[0] - 0.5).astype(np.float32)
        rgb = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        w.add(Frame(rgb=rgb, depth=None, pose=pose, intrinsics=intr))
    return root


def test_colmap_triangulates_its_own_features_on_the_exported_poses(tmp_path):
    """COLMAP's own pipeline (pycolmap: SIFT extraction, exhaustive matching, point_triangulator) on the
    export: with the poses right, the points it triangulates lie on the ground plane the images show."""
    import sqlite3

    import pycolmap

    out = export(dataset_source(_ground_views(tmp_path / "ds"), ORIGIN), "colmap", tmp_path / "colmap")
    model, images, db = out / "sparse" / "0", out / "images", tmp_path / "db.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"
    reader.camera_params = ",".join(repr(float(p)) for p in pycolmap.Reconstruction(str(model)).cameras[1].params)
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    # feature_extractor numbers images in its own (threaded) order: the README's renumbering step
    ids = dict(sqlite3.connect(db).execute("SELECT name, image_id FROM images").fetchall())
    lines = [" ".join([str(ids[ln.split()[9]]), *ln.split()[1:]]) if ln and not ln.startswith("#") else ln
             for ln in (model / "images.txt").read_text().splitlines()]
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "tri").mkdir()
    tri = pycolmap.triangulate_points(pycolmap.Reconstruction(str(model)), db, images, tmp_path / "tri")
    z = np.array([p.xyz[2] for p in tri.points3D.values()])
    assert len(z) > 200 and tri.compute_mean_reprojection_error() < 0.5
    assert np.median(np.abs(z)) < 0.03  # metres off the true plane (10 m away)
