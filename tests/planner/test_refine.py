import json
import math

import numpy as np
import open3d as o3d
import pytest
from typer.testing import CliRunner

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from conventions.frames import Dataset, DatasetWriter, Frame
from planner.refine import refine_dataset, viewpoint_of, write_refined

INTR = Intrinsics.from_hfov(160, 120, 70)
CENTRE = np.array([0.0, 0.0, 1.5])
BBOX = np.array([[-2.0, -1.5, 0.0], [2.0, 1.5, 3.0]])


def textured_box_dataset(root, n=24, with_viewpoints=True):
    """A box with a random colour per 25 cm cell (multi-view consistent texture), viewed on a ring."""
    box = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 3.0)
    box.translate((-2.0, -1.5, 0.0))
    box = box.subdivide_midpoint(3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    palette = np.random.default_rng(0).integers(0, 255, (4096, 3)).astype(np.uint8)
    w = DatasetWriter(root, INTR, scene={"name": "box"}, target={"center": CENTRE.tolist(), "bbox": BBOX.tolist()})
    for i in range(n):
        vp = Viewpoint(8.0, 2 * math.pi * i / n, 0.3 + 0.4 * (i % 2))
        T = viewpoint_pose(CENTRE, vp)
        rays = scene.create_rays_pinhole(o3d.core.Tensor(INTR.K), o3d.core.Tensor(np.linalg.inv(T)),
                                         INTR.width, INTR.height)
        hit = scene.cast_rays(rays)
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t)
        pts = rays.numpy()[..., :3] + rays.numpy()[..., 3:] * np.where(ok, t, 0)[..., None]
        cell = np.floor(pts * 4).astype(np.int64)
        key = (cell[..., 0] * 73856093 ^ cell[..., 1] * 19349663 ^ cell[..., 2] * 83492791) % 4096
        rgb = np.where(ok[..., None], palette[key], 40).astype(np.uint8)
        w.add(Frame(rgb=rgb, depth=np.where(ok, t, 0).astype(np.float32), pose=T, intrinsics=INTR,
                    viewpoint=(vp.r, vp.azimuth, vp.elevation) if with_viewpoints else None))
    (root / "reference.ply").parent.mkdir(parents=True, exist_ok=True)
    o3d.io.write_triangle_mesh(str(root / "reference.ply"), box)
    return Dataset(root)


def test_refine_keeps_a_subset_and_writes_same_format(tmp_path):
    ds = textured_box_dataset(tmp_path / "ds")
    res = refine_dataset(ds, n_ranges=4, words=10)
    assert res.views_full == 24
    assert 4 <= res.views_kept < 24  # every range keeps its first view; duplicates-ish views are dropped
    assert len(set(res.range_ids)) == 4
    for rid in range(4):  # the first view seen in each range is kept
        first = res.range_ids.index(rid)
        assert first in res.kept
    out = write_refined(ds, res, tmp_path / "refined")
    sub = Dataset(out)
    assert len(sub) == res.views_kept
    np.testing.assert_allclose(sub.pose(0), ds.pose(res.kept[0]))
    assert sub.reference_path is not None
    summary = json.loads((out / "refine_summary.json").read_text())
    assert summary["views_kept"] == res.views_kept and summary["kept"] == res.kept
    # deterministic for a seed
    assert refine_dataset(ds, n_ranges=4, words=10).kept == res.kept


def test_more_ranges_keep_at_least_as_many_first_views(tmp_path):
    ds = textured_box_dataset(tmp_path / "ds", n=16)
    few = refine_dataset(ds, n_ranges=1, words=10)
    many = refine_dataset(ds, n_ranges=16, words=10)
    assert many.views_kept == 16  # one view per range: each meets an empty vocabulary
    assert few.views_kept < many.views_kept


def test_viewpoint_from_pose_when_not_recorded(tmp_path):
    ds = textured_box_dataset(tmp_path / "ds", n=4, with_viewpoints=False)
    vp = viewpoint_of(ds, 1)
    assert math.isclose(vp.r, 8.0, rel_tol=1e-6) and math.isclose(vp.azimuth, math.pi / 2, abs_tol=1e-6)


def test_cli_refine_and_reconstruct(tmp_path):
    from service.cli import app

    ds = textured_box_dataset(tmp_path / "ds", n=12)
    runner = CliRunner()
    r = runner.invoke(app, ["refine", str(ds.root), "--ranges", "4", "--words", "10", "--out",
                            str(tmp_path / "ref")])
    assert r.exit_code == 0, r.output
    line = json.loads(r.output.strip().splitlines()[-1])
    assert line["views_full"] == 12 and 4 <= line["views_kept"] <= 12
    assert len(Dataset(tmp_path / "ref")) == line["views_kept"]
    r = runner.invoke(app, ["reconstruct", str(ds.root), "--voxel", "0.06", "--out", str(tmp_path / "rec")])
    assert r.exit_code == 0, r.output
    for name in ("mesh.ply", "mesh.glb", "metrics.json", "mesh_distance.png", "pointcloud.ply"):
        assert (tmp_path / "rec" / name).is_file(), name
    m = json.loads((tmp_path / "rec" / "metrics.json").read_text())["metrics"]
    assert m["coverage"] > 0.85 and m["chamfer_m"] < 0.06
    r = runner.invoke(app, ["refine", str(tmp_path / "nope"), "--out", str(tmp_path / "x")])
    assert r.exit_code != 0


def test_fusion_and_refine_benches_smoke(tmp_path):
    from planner.benchmarks.refine import run as run_refine
    from service.benchmarks.simulated import fusion as run_fusion

    f = run_fusion(quick=True, meshes=[], out_dir=tmp_path, options={"views": "8"})
    assert f["frames"] == 8 and f["fps"] > 0
    assert 0 < f["coverage"] <= 1 and f["chamfer_m"] > 0 and f["hausdorff_m"] >= f["chamfer_m"]
    assert (tmp_path / "tavern_full_distance.png").is_file()
    survey = next((tmp_path / "datasets").iterdir())
    stamp = (survey / "frames.jsonl").stat().st_mtime_ns
    # two ranges over 8 views: Algorithm 1 has to choose (with 8 ranges every view opens its own and is kept)
    r = run_refine(quick=True, meshes=[], out_dir=tmp_path,
                   options={"views": "8", "random_seeds": "1", "ranges": "2"})
    assert (survey / "frames.jsonl").stat().st_mtime_ns == stamp  # the survey was reused, not re-rendered
    assert r["views_full"] == 8 and 2 <= r["views_kept"] < 8
    assert r["chamfer_full_m"] < 0.15 and r["coverage_full"] > 0.95  # ground-truth depth, 8 views
    # what refinement is for: the kept views reconstruct the target better than a random subset of the same
    # size (seeded: Chamfer 0.10 vs 0.50 m, coverage 0.95 vs 0.59)
    assert r["chamfer_kept_m"] < r["chamfer_random_m"] and r["coverage_kept"] > r["coverage_random"]
    assert r["coverage_kept"] > 0.85 and r["bov_update_ms"] > 0
    # same survey, same fusion settings: the full set's metrics agree between the two benches
    assert abs(r["chamfer_full_m"] - f["chamfer_m"]) < 0.1 * f["chamfer_m"]
    assert set(r["per_scene"]) == {"tavern"}
    assert (tmp_path / "tavern_kept_distance.png").is_file()


def test_fusion_bench_fuses_completed_depth_through_the_gate_asked_for(tmp_path):
    from service.benchmarks.simulated import fusion as run_fusion

    opts = {"views": "6", "use": "completed", "subset": "3", "mc": "2"}
    from perception.gate import DEFAULT_GATE

    f = run_fusion(quick=True, meshes=[], out_dir=tmp_path, options={**opts, "gate.edge_mode": "range"})
    assert f["gate"]["edge_mode"] == "range" and f["gate"]["support_px"] == DEFAULT_GATE.support_px
    assert f["frames"] == 6 and f["per_scene"]["tavern"]["subset"]["views"] == 3
    with pytest.raises(ValueError, match="no field"):
        run_fusion(quick=True, meshes=[], out_dir=tmp_path, options={**opts, "gate.edges": "near"})
