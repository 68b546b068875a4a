"""structure_scan in the inspection envelope inspects a tall target: annex_tower#1003 scored 0.00
coverage because, with no gap-free pattern inside the 30-view budget, every view was flown at the range where
only the centre pixel reaches 5 cm/px — so nothing in any frame counted as inspected."""

from __future__ import annotations

import math
from pathlib import Path

import open3d as o3d

from conventions.camera import Intrinsics
from conventions.envelope import envelope
from flightsim.scenes import load_scene
from planner.benchmarks.coverage import (
    GSD_MAX_M,
    MISSION_CAMERA,
    CoverageCriterion,
    SceneCoverage,
    candidate_views,
    coverage_curve,
)
from planner.env import scene_shell
from planner.planners.structure_scan import gsd_distance, structure_scan_pattern


def _tower_on_annex(path: Path) -> Path:
    """A 6 m-square, 32 m tower at one end of an 18 × 9 × 5 m annex (flightsim's annex_tower family's shape),
    turned 40° as the scene families place their targets, so its axis-aligned box is ~21 × 19 m."""
    mesh = o3d.geometry.TriangleMesh.create_box(18, 9, 5).translate((-9, -4.5, 0))
    mesh += o3d.geometry.TriangleMesh.create_box(6, 6, 32).translate((8.5, -3, 0))
    mesh.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0, 0, math.radians(40))), center=(0, 0, 0))
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(path), mesh)
    return path


def test_the_whole_frame_is_at_the_gsd_at_the_scan_distance() -> None:
    tan_h = math.tan(0.5 * MISSION_CAMERA.hfov)
    tan_v = math.tan(0.5 * MISSION_CAMERA.vfov)
    d = gsd_distance(tan_h, tan_v)
    corner = d * math.sqrt(1 + tan_h ** 2 + tan_v ** 2)  # the longest ray to a wall d ahead
    assert corner <= GSD_MAX_M * MISSION_CAMERA.fx + 1e-9
    assert 8.0 < d < 9.0


def test_structure_scan_inspects_a_tower_on_an_annex(tmp_path: Path) -> None:
    scene = load_scene(_tower_on_annex(tmp_path / "tower.ply"), 0)
    intr = Intrinsics.from_hfov()
    ctx = scene_shell(scene, intr, 30, envelope=envelope("inspection"))
    views, info = structure_scan_pattern(ctx)
    assert len(views) == 30
    cov = SceneCoverage(scene, 1500, CoverageCriterion("inspection"), seed=0)
    cands = candidate_views(ctx)
    cov.restrict_to(cov.covered([ctx.pose(v) for v in cands], CoverageCriterion("thesis")).any(axis=0))
    per_view = cov.covered([ctx.pose(v) for v in views])
    curve = coverage_curve(per_view, cov.n_reference)
    # before the fix every row was empty (coverage 0.000), as on annex_tower#1003
    assert curve[-1] > 0.1, info
    # the views on the tower's side; the annex end is far below every layer (elevations count from the centre)
    assert per_view.any(axis=1).sum() >= 4
    # 30 views cannot cover this box without gaps: the scan sits at the farthest distance at the GSD
    assert info["side_overlap"] < 0
    assert info["scan_distance_m"] <= gsd_distance(math.tan(0.5 * intr.hfov), math.tan(0.5 * intr.vfov)) + 1e-9
