"""`bench planner --quick` on a mesh file: every planner flies, is fused and measured; figures are written."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.benchmarks.planner import KEYS


def test_bench_planner_quick_on_mesh(tmp_path: Path) -> None:
    o3d = pytest.importorskip("open3d")
    from planner.benchmarks.planner import run

    mesh = o3d.geometry.TriangleMesh.create_box(8.0, 6.0, 6.0).translate((-4.0, -3.0, 0.0))
    roof = o3d.geometry.TriangleMesh.create_cone(4.0, 3.0).translate((0.0, 0.0, 6.0))
    mesh = mesh + roof
    mesh.compute_vertex_normals()
    path = tmp_path / "house.ply"
    o3d.io.write_triangle_mesh(str(path), mesh)
    res = run(quick=True, meshes=[path], out_dir=tmp_path / "out",
              options={"full_views": "16", "points": "1000", "budget": "6"})
    assert res["budget"] == 6 and res["scenes"] == ["house"]
    for name in ("sac", "orbit", "structure_scan", "random", "ig", "full", "sac_mixed"):
        m = res["planners"][name]
        assert set(KEYS) <= set(m), name
        assert 0.0 <= m["coverage"] <= 1.0
        scene = res["per_scene"]["house"][name]
        assert scene["views"] == (16 if name == "full" else scene["views"])
        if name not in ("full", "sac", "sac_mixed"):
            assert scene["views"] == 6 and scene["path_m"] > 0
    assert res["planners"]["full"]["coverage"] > 0.5  # 16 views around a box see most of it
    assert res["planners"]["ig"]["decision_ms"] > res["planners"]["orbit"]["decision_ms"]
    pngs = res["pngs"]
    assert Path(pngs["coverage_vs_views"]).stat().st_size > 1000
    assert all(Path(p).exists() for p in pngs["trajectories"]) and Path(pngs["bov_dissimilarity"]).exists()
    assert {"coverage_ok", "chamfer_ok", "decision_ok"} <= set(res["bars"])
