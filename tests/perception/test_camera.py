import math

import numpy as np
import pytest

from conventions.camera import (
    Intrinsics,
    Viewpoint,
    backproject,
    look_at_pose,
    position_to_viewpoint,
    project,
    viewpoint_pose,
    viewpoint_position,
)


def test_default_intrinsics_match_design():
    intr = Intrinsics.from_hfov()
    assert (intr.width, intr.height) == (320, 240)
    assert math.isclose(math.degrees(intr.hfov), 70.0, rel_tol=1e-9)


def test_viewpoint_roundtrip_and_convention():
    c = np.array([1.0, 2.0, 3.0])
    p = viewpoint_position(c, Viewpoint(10.0, math.pi / 2, 0.0))
    np.testing.assert_allclose(p, [1.0, 12.0, 3.0], atol=1e-12)  # azimuth 90° is north (+y)
    vp = position_to_viewpoint(c, viewpoint_position(c, Viewpoint(7.0, 5.0, 0.3)))
    assert math.isclose(vp.r, 7.0) and math.isclose(vp.azimuth, 5.0) and math.isclose(vp.elevation, 0.3)
    with pytest.raises(ValueError, match="centre"):
        position_to_viewpoint(c, c)


def test_look_at_axes_are_opencv():
    T = look_at_pose(np.array([10.0, 0, 0]), np.zeros(3))
    np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-12)  # z forward, towards the target
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # y down
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_project_backproject_roundtrip():
    intr = Intrinsics.from_hfov()
    pose = viewpoint_pose(np.zeros(3), Viewpoint(20.0, 1.0, 0.4))
    depth = np.zeros((intr.height, intr.width), np.float32)
    depth[100, 200] = 12.5
    pts = backproject(depth, intr, pose)
    uv, z = project(pts, intr, pose)
    np.testing.assert_allclose(uv[0], [200, 100], atol=1e-6)
    assert math.isclose(z[0], 12.5, rel_tol=1e-6)


def test_gimbal_pose_matches_look_at_for_viewpoints():
    from conventions.camera import gimbal_camera_pose, yaw_towards

    c = np.array([0.0, 0.0, 5.0])
    vp = Viewpoint(25.0, 2.0, 0.5)
    p = viewpoint_position(c, vp)
    np.testing.assert_allclose(gimbal_camera_pose(p, yaw_towards(p, c), -vp.elevation), viewpoint_pose(c, vp),
                               atol=1e-9)


def test_shell_radius_range_grows_with_target():
    from conventions.camera import shell_radius_range

    small = shell_radius_range(np.array([[-1, -1, 0], [1, 1, 2.0]]))
    big = shell_radius_range(np.array([[-10, -10, 0], [10, 10, 20.0]]))
    assert small[0] < small[1] and math.isclose(big[0], 10 * small[0])
    with pytest.raises(ValueError):
        shell_radius_range(np.zeros((2, 3)))
