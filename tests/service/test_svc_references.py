"""Reference meshes are names, never server paths: checked at mission creation and at reconstruction, uploaded
per key (PUT /v1/reference-meshes/{name}), listed per key, size-limited."""

import json
import time

import numpy as np
import open3d as o3d
import pytest
import trimesh
from fastapi.testclient import TestClient
from svc_helpers import INTR, mission_body, post_frame, textured

from conventions.camera import look_at_pose
from conventions.frames import Frame
from conventions.wire import encode_frame
from service import apikeys
from service.app import create_app
from service.db import Database


def _box_bytes(ext: str = "ply") -> bytes:
    """The test target's volume (radius 4 m, height 6 m about the origin), as a mesh file."""
    m = trimesh.creation.box(extents=(8.0, 8.0, 6.0))
    m.apply_translation((0.0, 0.0, 3.0))
    data = m.export(file_type=ext)
    return data.encode() if isinstance(data, str) else data


@pytest.fixture
def keyed(settings):
    """A started app with two API keys: (client, headers of key A, headers of key B)."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    db = Database(settings.resolved_database_url())
    ka, kb = apikeys.create_key(db, "a")[1], apikeys.create_key(db, "b")[1]
    db.dispose()
    with TestClient(create_app(settings)) as c:
        yield c, {"X-API-Key": ka}, {"X-API-Key": kb}


def _box_scene() -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    m = trimesh.creation.box(extents=(8.0, 8.0, 6.0))
    m.apply_translation((0.0, 0.0, 3.0))
    scene.add_triangles(np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32))
    return scene


def _fly_box(c, mid: str, n: int, h: dict) -> None:
    """The ground-station loop with frames of the real box: ray-cast depth at the proposed view, looking at
    the target's centre, 5 % of it as the sparse sensor samples."""
    scene = _box_scene()
    center = np.asarray(c.get(f"/v1/missions/{mid}", headers=h).json()["target"]["center_enu"], float)
    for i in range(n):
        view = c.get(f"/v1/missions/{mid}/next-view", headers=h).json()["view"]
        pose = look_at_pose(np.asarray(view["enu"], float), center)
        rays = scene.create_rays_pinhole(o3d.core.Tensor(INTR.K), o3d.core.Tensor(np.linalg.inv(pose)),
                                         INTR.width, INTR.height)
        depth = scene.cast_rays(rays)["t_hit"].numpy()
        depth[~np.isfinite(depth)] = 0.0
        keep = np.random.default_rng(i).random(depth.shape) < 0.05
        f = Frame(rgb=textured(i), depth=None, pose=pose, intrinsics=INTR,
                  sparse_depth=np.where(keep, depth, 0.0).astype(np.float32), timestamp=float(i))
        r = post_frame(c, mid, f, {"mission_seq": i}, h)
        assert r.status_code == 200, r.text


def _put(c, name: str, data: bytes, h: dict):
    return c.put(f"/v1/reference-meshes/{name}", content=data, headers={**h, "content-type":
                                                                     "application/octet-stream"})


def _loc_msg(r) -> tuple[list, str]:
    d = r.json()["detail"][0]
    return d["loc"], d["msg"]


@pytest.mark.parametrize("name, why, status", [
    ("../../etc/passwd.ply", "is a path", 422), ("/etc/hostname", "is a path", 422), ("sub/dir.ply", "is a path", 422),
    ("a..ply", "is a path", 422), ("notes.txt", "no mesh suffix", 422),
    ("never-uploaded.ply", "PUT /v1/reference-meshes", 404),  # well formed, but no such mesh: not found
])
def test_bad_name_is_422_unknown_name_404_naming_the_field(client, name, why, status):
    r = client.post("/v1/missions", json=mission_body(reference_mesh=name))
    assert r.status_code == status, r.text
    loc, msg = _loc_msg(r)
    assert loc[-1] == "reference_mesh" and why in msg, (loc, msg)
    # from a detection: refused before perception runs, with the option's place in the form named
    files, data = encode_frame(Frame(rgb=textured(0), depth=None, pose=np.eye(4), intrinsics=INTR), {})
    data["mission"] = json.dumps({"planner": "orbit", "reference_mesh": name})
    r = client.post("/v1/missions/from-detection", files=files, data=data)
    assert r.status_code == status, r.text
    loc, msg = _loc_msg(r)
    assert loc[:2] == ["body", "mission"] and loc[-1] == "reference_mesh" and why in msg, (loc, msg)
    assert client.get("/v1/missions").json()["missions"] == []  # nothing half-created


def test_unknown_name_message_says_where_operator_meshes_go(client):
    _, msg = _loc_msg(client.post("/v1/missions", json=mission_body(reference_mesh="tavern.ply")))
    assert "UAVSCAN_REFERENCE_DIR" in msg and "GET /v1/reference-meshes" in msg


def _wait_recon(c, mid: str, h: dict) -> dict:
    for _ in range(300):
        j = c.get(f"/v1/missions/{mid}/reconstruction", headers=h).json()
        if j["state"] in ("completed", "failed"):
            return j
        time.sleep(0.1)
    raise AssertionError("reconstruction did not finish")


def test_upload_use_and_isolation(keyed):
    c, ha, hb = keyed
    assert _put(c, "box.ply", _box_bytes(), ha).status_code == 201
    r = _put(c, "box.ply", _box_bytes(), ha)  # replaced
    assert r.status_code == 200 and r.json()["vertices"] == 8 and r.json()["triangles"] == 12
    assert r.json()["source"] == "upload"
    assert [m["name"] for m in c.get("/v1/reference-meshes", headers=ha).json()["meshes"]] == ["box.ply"]
    # key B neither sees nor may use nor delete A's upload
    assert c.get("/v1/reference-meshes", headers=hb).json()["meshes"] == []
    r = c.post("/v1/missions", json=mission_body(reference_mesh="box.ply"), headers=hb)
    assert r.status_code == 404 and _loc_msg(r)[0][-1] == "reference_mesh"
    assert c.delete("/v1/reference-meshes/box.ply", headers=hb).status_code == 404
    assert c.get("/v1/reference-meshes", headers={"X-API-Key": "uvs_bogus"}).status_code == 401

    # A's mission names it; the reconstruction measures against it
    body = mission_body(budget={"max_views": 3, "max_path_m": 2000}, reference_mesh="box.ply")
    r = c.post("/v1/missions", json=body, headers=ha)
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    c.post(f"/v1/missions/{mid}/start", headers=ha)
    _fly_box(c, mid, 3, ha)
    r = c.post(f"/v1/missions/{mid}/reconstruction", json={"reference_mesh": "../box.ply"}, headers=ha)
    assert r.status_code == 422 and _loc_msg(r)[0] == ["body", "reference_mesh"]
    r = c.post(f"/v1/missions/{mid}/reconstruction", json={"reference_mesh": "other.ply"}, headers=ha)
    assert r.status_code == 404 and "no reference mesh named 'other.ply'" in _loc_msg(r)[1]
    r = c.post(f"/v1/missions/{mid}/reconstruction", json={"voxel_size_m": 0.25}, headers=ha)
    assert r.status_code == 202, r.text
    j = _wait_recon(c, mid, ha)
    assert j["state"] == "completed", j
    m = j["metrics"]
    # frames of the box fused and measured against the box: the error is a fraction of a voxel-ish, not the
    # metres a wrong reference, frame or offset gives (a measurement against the wrong mesh scores ≥ 1 m)
    # seeded, 0.25 m voxels: 0.34 m with the confidence gate on completed depth (0.22 m before it); the
    # reference shifted by 1 m scores 0.61 m
    assert m["chamfer_m"] < 0.45, m
    assert 0.5 < m["coverage"] <= 1.0, m  # seeded: 0.65 (three views see the box's near sides and roof)
    assert m["n_reference_points"] > 0

    # deleted: the mission's default no longer resolves, and reconstruction says so instead of failing later
    assert c.delete("/v1/reference-meshes/box.ply", headers=ha).status_code == 204
    r = c.post(f"/v1/missions/{mid}/reconstruction", headers=ha)
    assert r.status_code == 404 and "box.ply" in _loc_msg(r)[1]


def test_operator_meshes_are_shared_and_shadowed_by_uploads(keyed, settings):
    c, ha, hb = keyed
    settings.reference_dir.mkdir(parents=True, exist_ok=True)
    (settings.reference_dir / "site.stl").write_bytes(_box_bytes("stl"))
    (settings.reference_dir / "readme.txt").write_text("not a mesh")
    for h in (ha, hb):
        meshes = c.get("/v1/reference-meshes", headers=h).json()["meshes"]
        assert [(m["name"], m["source"]) for m in meshes] == [("site.stl", "operator")]
        assert c.post("/v1/missions", json=mission_body(reference_mesh="site.stl"), headers=h).status_code == 201
    assert _put(c, "site.stl", _box_bytes("stl"), hb).status_code == 201
    assert [(m["name"], m["source"]) for m in c.get("/v1/reference-meshes", headers=hb).json()["meshes"]] == [
        ("site.stl", "upload")]
    assert c.delete("/v1/reference-meshes/site.stl", headers=ha).status_code == 404  # not A's to delete
    assert (settings.reference_dir / "site.stl").is_file()


@pytest.mark.parametrize("ext", ["obj", "glb", "off"])
def test_other_formats_upload(client, ext):
    r = _put(client, f"box.{ext}", _box_bytes(ext), {})
    assert r.status_code == 201, r.text
    assert r.json()["triangles"] == 12


def test_bad_uploads(client, settings):
    r = _put(client, "x.ply", b"", {})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["body"]
    r = _put(client, "x.ply", b"definitely not a ply" * 10, {})
    assert r.status_code == 422 and "not a readable .ply mesh" in _loc_msg(r)[1]
    r = _put(client, "x.stl", b"solid empty\nendsolid empty\n", {})
    assert r.status_code == 422 and "no faces" in _loc_msg(r)[1]
    r = _put(client, "x.txt", _box_bytes(), {})
    assert r.status_code == 422 and _loc_msg(r)[0] == ["path", "name"]
    r = _put(client, "big.ply", b"\0" * (settings.max_upload_bytes + 1), {})
    assert r.status_code == 413
    assert client.get("/v1/reference-meshes").json()["meshes"] == []  # nothing stored by a refusal
    uploads = settings.reference_dir / "uploads"
    assert not uploads.exists() or not any(p.is_file() for p in uploads.rglob("*"))


def test_gltf_cannot_pull_in_server_files(client, settings):
    """A .gltf whose buffer is an external file (here: a real mesh's buffer beside it) is refused: uploads are
    parsed without a resolver."""
    parts = trimesh.creation.box().export(file_type="gltf")
    gltf = json.loads(parts["model.gltf"])
    assert any("uri" in b and not b["uri"].startswith("data:") for b in gltf["buffers"])
    r = _put(client, "ext.gltf", parts["model.gltf"].encode() if isinstance(parts["model.gltf"], str)
             else parts["model.gltf"], {})
    assert r.status_code == 422, r.text
    embedded = trimesh.creation.box().export(file_type="gltf", embed_buffers=True)["model.gltf"]
    assert _put(client, "emb.gltf", embedded if isinstance(embedded, bytes) else embedded.encode(),
                {}).status_code == 201


def test_upload_quota_per_key(client, monkeypatch):
    from service import references

    monkeypatch.setattr(references, "MAX_UPLOADS_PER_KEY", 1)
    assert _put(client, "a.ply", _box_bytes(), {}).status_code == 201
    assert _put(client, "a.ply", _box_bytes(), {}).status_code == 200  # replacing is not a new one
    r = _put(client, "b.ply", _box_bytes(), {})
    assert r.status_code == 409 and "DELETE /v1/reference-meshes" in r.json()["detail"]
