"""One meaning for every reconstruction metric (docs/design.md §Metrics): the benchmarks, the
demo's full scan and `uavscan reconstruct` report `coverage` / `chamfer_m` against the surface the 288-view
hemisphere scan of the target's shell can see (perception.metrics.target_metrics), and the whole reference
as `coverage_all` / `chamfer_all_m`."""

import json

import numpy as np
import open3d as o3d
import pytest
from typer.testing import CliRunner

from conventions.camera import viewpoint_pose
from conventions.frames import Dataset
from conventions.hemisphere import reference_scan_poses
from flightsim.render import Renderer
from flightsim.scenes import load_scene
from flightsim.sensors import SparseDepthSensor
from flightsim.survey import hemisphere_viewpoints, orbit_viewpoints, run_survey
from perception.metrics import reconstruction_metrics, target_metrics
from perception.tsdf import TSDFFusion, target_bbox_of


@pytest.fixture(scope="module")
def tower():
    return load_scene("tower", seed=2)


def test_the_reference_scan_is_the_benchmarks_full_hemisphere(tower):
    # the fusion and planner benchmarks' full scan: flightsim's 288-view hemisphere at the default radius
    flown = [viewpoint_pose(tower.target_center, vp) for vp in hemisphere_viewpoints(tower, 288)]
    defined = reference_scan_poses(tower.target_bbox)
    assert len(defined) == 288
    np.testing.assert_allclose(np.stack(defined), np.stack(flown), atol=1e-9)


@pytest.fixture
def meshes(monkeypatch):
    """Every mesh TSDFFusion.mesh() returns in this test: the figures are checked on the very mesh they
    were computed from (two fusions of the same frames differ in Open3D's extraction order)."""
    seen = []
    real = TSDFFusion.mesh

    def spy(self, crop=True):
        m = real(self, crop)
        seen.append((m, self.voxel_size))
        return m

    monkeypatch.setattr(TSDFFusion, "mesh", spy)
    return seen


KEYS = ("coverage", "chamfer_m", "coverage_all", "chamfer_all_m", "n_reference_points")


def test_reconstruct_reports_the_scan_definition_and_all_of_it(tower, tmp_path, meshes):
    from service.cli import app

    vps = orbit_viewpoints(tower, 12)[:2]  # two neighbouring views: one side of the tower
    ds = Dataset(run_survey(tower, vps, tmp_path / "ds", progress=False))
    r = CliRunner().invoke(app, ["reconstruct", str(ds.root), "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    got = json.loads((tmp_path / "out" / "metrics.json").read_text())["metrics"]
    (mesh, voxel), = meshes
    bbox = target_bbox_of(ds)
    ref = o3d.io.read_triangle_mesh(str(ds.reference_path))
    want = target_metrics(mesh, ref, voxel, target_bbox=bbox)
    for k in KEYS:
        assert got[k] == pytest.approx(want[k], rel=1e-9), k
    # the old definition (what the dataset's own views see) flattered a one-sided dataset
    own = reconstruction_metrics(mesh, ref, voxel, visible_only_poses=[ds.pose(i) for i in range(len(ds))],
                                 target_bbox=bbox)
    assert own["coverage"] > got["coverage"] + 0.1


def test_demo_full_scan_uses_the_same_definition(tower, meshes):
    from service.demo import DemoOptions, _full_scan

    got = _full_scan(tower, Renderer(tower), SparseDepthSensor(seed=0), DemoOptions(quick=True), np.zeros(3))
    (mesh, voxel), = meshes
    want = target_metrics(mesh, tower.reference_mesh(), voxel)
    assert got["reference_set"] == "hemisphere288"
    for k in KEYS:
        assert got[k] == pytest.approx(want[k], rel=1e-9), k


def test_scan_set_excludes_what_no_shell_view_sees():
    # a box with a second box sealed inside: the scan never sees the inner one, "all" counts it
    outer = o3d.geometry.TriangleMesh.create_box(8, 8, 6).translate((-4, -4, 0))
    inner = o3d.geometry.TriangleMesh.create_box(2, 2, 2).translate((-1, -1, 2))
    ref = outer + inner
    m = target_metrics(outer, ref, 0.5, n_points=4000)
    assert m["coverage"] > 0.97  # the outer surface reconstructed exactly
    assert m["coverage_all"] < m["coverage"] - 0.04  # the sealed box's surface counts only in _all
