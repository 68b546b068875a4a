"""perception.target against a rendered scene whose target box is known (Scene.target_bbox)."""

import math

import numpy as np
import pytest

from conventions.camera import look_at_pose
from flightsim.render import Renderer
from flightsim.scenes import load_scene
from flightsim.sensors import SparseDepthSensor
from perception.baselines import complete
from perception.target import crop_to_range, estimate_target

CENTRE_TOL = 0.15  # centre within 15 % of the bbox diagonal
EXTENT_FACTOR = 1.6  # each side within a factor 1.6 of the true one


@pytest.fixture(scope="module")
def world():
    scene = load_scene("tavern", seed=0)
    return scene, Renderer(scene)


def _view(world, az: float, r_frac: float, seed: int = 0):
    scene, renderer = world
    c = scene.target_center
    r = scene.shell()[1] * 1.1 * r_frac
    cam = c + np.array([math.cos(az) * r, math.sin(az) * r, 0.0])
    cam[2] = 10.0  # take-off height, as the demo's detection frame
    f = renderer.frame(look_at_pose(cam, c), SparseDepthSensor(seed=seed))
    ids = {o.instance_id for o in scene.annotated}
    b = next(b for b in f.boxes if b.instance_id in ids)
    return scene, f, [b.x0, b.y0, b.x1, b.y1]


def _check(scene, est):
    gt = scene.target_bbox
    diag = float(np.linalg.norm(gt[1] - gt[0]))
    assert np.linalg.norm(est.center - scene.target_center) < CENTRE_TOL * diag
    ratio = (est.bbox_enu[1] - est.bbox_enu[0]) / (gt[1] - gt[0])
    assert np.all(ratio > 1 / EXTENT_FACTOR) and np.all(ratio < EXTENT_FACTOR), ratio
    assert abs(est.ground_z - 0.0) < 0.3  # the scene's ground is z = 0


@pytest.mark.parametrize("az_deg,r_frac", [(180, 1.0), (225, 0.55)])
def test_estimate_from_true_and_completed_depth(world, az_deg, r_frac):
    scene, f, box = _view(world, math.radians(az_deg), r_frac)
    _check(scene, estimate_target(f.depth, f.pose, f.intrinsics, box))
    # IP-Basic completion of the 0.7 % LiDAR: ground bleed in front, noisy patches, sky filled behind
    est = estimate_target(complete(f.sparse_depth, "ipbasic"), f.pose, f.intrinsics, box)
    _check(scene, est)
    # along the line of sight the box must not come out twice as deep as the target (the old estimate did)
    gt = scene.target_bbox
    los = np.abs(est.line_of_sight)
    true_depth = float(np.abs((gt[1] - gt[0])[:2]) @ los)
    assert est.depth_m < 1.5 * true_depth


def test_mask_and_given_ground(world):
    scene, f, box = _view(world, math.pi, 0.55)
    mask = np.isin(f.instance, [o.instance_id for o in scene.annotated])
    est = estimate_target(f.depth, f.pose, f.intrinsics, box, mask=mask, ground_z=0.0)
    _check(scene, est)
    assert est.ground_z == 0.0 and est.bbox_enu[0, 2] == 0.0


def test_ground_only_box_is_refused(world):
    scene, f, box = _view(world, math.pi, 1.0)
    h = f.depth.shape[0]
    with pytest.raises(ValueError, match="box"):
        estimate_target(f.depth, f.pose, f.intrinsics, [0, h - 12, 60, h])  # bottom-left corner: ground


def test_crop_to_range_drops_what_lies_beyond_the_target(world):
    scene, f, _ = _view(world, math.pi, 1.0)
    cropped = crop_to_range(f.depth, f.pose, scene.target_center, scene.target_radius)
    far = np.linalg.norm(f.pose[:3, 3] - scene.target_center) + scene.target_radius
    assert cropped.max() <= far and (cropped > 0).sum() < (f.depth > 0).sum()
    assert np.array_equal(cropped[f.depth <= far], f.depth[f.depth <= far])
