"""The planner bench's ground-truth cache: a rerun of the same scene reads what the first run cast (and measures
the same figures); a change to what made it — here the number of surface samples — misses."""

from __future__ import annotations

from pathlib import Path

import open3d as o3d
import pytest

from planner.benchmarks.planner import run


def _box_building(path: Path) -> Path:
    mesh = o3d.geometry.TriangleMesh.create_box(10, 6, 7).translate((-5, -3, 0))
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(path), mesh)
    return path


def test_rerun_hits_the_cache_and_a_changed_input_misses(tmp_path: Path) -> None:
    mesh = _box_building(tmp_path / "box.ply")
    opts = {"budget": "4", "planners": "orbit,oracle", "samples": "500", "points": "800",
            "cache_dir": str(tmp_path / "cache")}
    first = run(quick=True, meshes=[mesh], out_dir=tmp_path / "a", options=opts)
    again = run(quick=True, meshes=[mesh], out_dir=tmp_path / "b", options=opts)
    assert first["ground_truth_cached"] == "0/1" and again["ground_truth_cached"] == "1/1"
    for name in ("orbit", "oracle"):
        a, b = first["per_scene"]["box"][name], again["per_scene"]["box"][name]
        assert a["curve"] == b["curve"] and a["full_coverage"] == b["full_coverage"], name
        # the fused metrics vary by ~1 % from run to run even uncached (Open3D's TSDF hash map fills in
        # thread order): the cached reference points must keep them that close
        assert b["chamfer_m"] == pytest.approx(a["chamfer_m"], rel=0.03), name
    assert first["planners"]["oracle"]["auc"] > 0
    other = run(quick=True, meshes=[mesh], out_dir=tmp_path / "c", options={**opts, "samples": "520"})
    assert other["ground_truth_cached"] == "0/1"
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2
