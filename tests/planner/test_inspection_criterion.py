"""The inspection criterion, pinned on a wall at a known distance and angle: exactly the samples in the frame whose
ground sampling distance is at most 5 cm at the mission camera (range ≤ 0.05 m × fx) and whose incidence is at most
60° count as covered. The limits are written out here, not read from planner.inspection, so a change to either
(the headline metric of every planner benchmark) fails this test."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from planner.benchmarks.coverage import (
    GSD_MAX_M,
    INCIDENCE_MAX_DEG,
    MISSION_CAMERA,
    CoverageCriterion,
    SceneCoverage,
)

GSD_M, INCIDENCE_DEG = 0.05, 60.0  # the product's definition (docs: planner benchmark, inspection mode)
FX = 160.0 / math.tan(math.radians(35.0))  # the mission camera: 320×240, 70° horizontal field of view
CAM = np.array([0.0, 0.0, 3.0])
# looking along +x (world), level: camera x right = −y, y down = −z, z forward = +x (OpenCV axes)
R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
# two placements, each making one limit bind inside the frame: the wall crosses the optical axis D m ahead, turned
# THETA from facing the camera. Far and little turned, the range (GSD) cuts; near and turned, the incidence does.
WALLS = {"range binds": (9.0, 30.0), "incidence binds": (5.0, 50.0)}


class Wall:
    """A scene holding one vertical wall (60 m × 12 m, both windings): the coverage's reference and occluder."""

    def __init__(self, d: float, theta_deg: float) -> None:
        t = math.radians(theta_deg)
        self.normal = np.array([-math.cos(t), math.sin(t), 0.0])  # towards the camera
        self.along = np.array([math.sin(t), math.cos(t), 0.0])
        self.p0 = np.array([d, 0.0, 0.0])
        corners = [self.p0 + s * self.along + np.array([0.0, 0.0, z]) for s in (-30.0, 30.0) for z in (0.0, 12.0)]
        self.vertices = np.array(corners)
        self.triangles = np.array([[0, 1, 3], [0, 3, 2], [0, 3, 1], [0, 2, 3]], np.int32)
        self.arrays = {"vertices": self.vertices, "triangles": self.triangles}

    def reference_mesh(self):
        import open3d as o3d

        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.triangles[:2]))


@functools.cache
def _wall(name: str):
    """(coverage with a known grid of samples on the wall, the camera pose, the wall, which limit binds)."""
    w = Wall(*WALLS[name])
    cov = SceneCoverage(w, n_samples=100)
    s, z = np.meshgrid(np.linspace(-14.0, 14.0, 281), np.linspace(0.3, 11.5, 57))
    cov.points = w.p0 + s.reshape(-1, 1) * w.along + np.c_[np.zeros((s.size, 2)), z.reshape(-1)]
    cov.normals = np.tile(w.normal, (len(cov.points), 1))
    cov.reference = np.ones(len(cov.points), bool)
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = R, CAM
    return cov, pose, w, name


@pytest.fixture(params=list(WALLS))
def wall(request):
    return _wall(request.param)


def _geometry(points: np.ndarray, normal: np.ndarray):
    d = points - CAM
    pc = d @ R
    u = FX * pc[:, 0] / pc[:, 2] + 160.0
    v = FX * pc[:, 1] / pc[:, 2] + 120.0
    dist = np.linalg.norm(d, axis=1)
    incidence = np.degrees(np.arccos(np.clip(np.abs(d @ normal) / dist, 0.0, 1.0)))
    return u, v, dist, incidence


def test_the_limits_are_the_documented_ones():
    assert (GSD_MAX_M, INCIDENCE_MAX_DEG) == (GSD_M, INCIDENCE_DEG)
    assert MISSION_CAMERA.fx == pytest.approx(FX)
    crit = CoverageCriterion()
    assert crit.max_range_m == pytest.approx(GSD_M * FX)  # ≈ 11.4 m
    assert crit.min_cos == pytest.approx(0.5)


def test_exactly_the_samples_under_both_limits_count(wall):
    cov, pose, w, binds = wall
    got = cov.covered([pose])[0]
    u, v, dist, inc = _geometry(cov.points, w.normal)
    in_frame = (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
    want = in_frame & (dist <= GSD_M * FX) & (inc <= INCIDENCE_DEG)
    # samples on a limit (float32 rays, pixel borders) are left out of the comparison; everything else must match
    clear = ((np.abs(dist - GSD_M * FX) > 0.02) & (np.abs(inc - INCIDENCE_DEG) > 0.1)
             & (np.minimum(np.abs(u), np.abs(u - 320)) > 0.5) & (np.minimum(np.abs(v), np.abs(v - 240)) > 0.5))
    assert clear.mean() > 0.95
    bad = np.flatnonzero(clear & (got != want))
    assert not len(bad), [(round(float(dist[i]), 2), round(float(inc[i]), 1), bool(got[i])) for i in bad[:10]]
    # the placement makes its limit alone exclude samples in the frame, and the rest are covered
    by_range = clear & in_frame & (inc <= INCIDENCE_DEG) & (dist > GSD_M * FX)
    by_angle = clear & in_frame & (dist <= GSD_M * FX) & (inc > INCIDENCE_DEG)
    assert (by_range if binds == "range binds" else by_angle).sum() > 50
    assert (clear & want).sum() > 500
    assert not got[by_range].any() and not got[by_angle].any()


@pytest.mark.parametrize("name, incidence_max_deg, gsd_max_m", [("incidence binds", 85.0, GSD_M),
                                                                  ("range binds", INCIDENCE_DEG, 0.08)])
def test_a_looser_limit_would_count_more(name, incidence_max_deg, gsd_max_m):
    """What the mutants (60° → 85°, 5 cm → 8 cm) change, each on the wall where its limit binds."""
    cov, pose, _, _ = _wall(name)
    base = cov.covered([pose])[0]
    loose = cov.covered([pose], CoverageCriterion(incidence_max_deg=incidence_max_deg, gsd_max_m=gsd_max_m))[0]
    assert (loose & ~base).sum() > 50 and not (base & ~loose).any()


def test_thesis_mode_counts_every_sample_in_the_frame(wall):
    cov, pose, w, _ = wall
    got = cov.covered([pose], CoverageCriterion(mode="thesis"))[0]
    u, v, _, _ = _geometry(cov.points, w.normal)
    in_frame = (u >= 0.5) & (u < 319.5) & (v >= 0.5) & (v < 239.5)
    assert got[in_frame].all()
