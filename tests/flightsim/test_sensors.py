import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flightsim.sensors import PoseNoise, SparseDepthSensor


def test_density_is_the_fraction_of_valid_pixels():
    depth = np.full((240, 320), 20.0, np.float32)
    depth[:60] = 0.0  # sky
    s = SparseDepthSensor(fraction=0.01, seed=0)
    out = s.sample(depth)
    valid = (depth > 0).sum()
    assert (out > 0).sum() == round(0.01 * valid)
    assert np.all(out[:60] == 0)
    dropped = SparseDepthSensor(fraction=0.05, dropout=0.4, seed=1).sample(depth)
    assert (dropped > 0).sum() == pytest.approx(0.05 * 0.6 * valid, rel=0.1)


def test_noise_grows_with_distance():
    s = SparseDepthSensor(fraction=1.0, noise_rel=0.02, noise_abs=0.05, seed=3)
    for d in (5.0, 40.0):
        depth = np.full((200, 200), d, np.float32)
        err = s.sample(depth)[depth > 0] - d
        assert abs(err.mean()) < 0.01 * (0.05 + 0.02 * d) * 10
        assert err.std() == pytest.approx(0.05 + 0.02 * d, rel=0.05)


def test_max_range_and_sampling_differs_per_call():
    depth = np.concatenate([np.full((100, 100), 10.0), np.full((100, 100), 80.0)]).astype(np.float32)
    s = SparseDepthSensor(fraction=0.1, max_range=65.0, seed=0)
    a, b = s.sample(depth), s.sample(depth)
    assert np.all(a[100:] == 0) and (a[:100] > 0).sum() == 1000
    assert not np.array_equal(a > 0, b > 0)


def test_bad_parameters_are_rejected():
    with pytest.raises(ValueError):
        SparseDepthSensor(fraction=0)
    with pytest.raises(ValueError):
        SparseDepthSensor(dropout=1.0)
    with pytest.raises(ValueError):
        PoseNoise(pos_sigma_m=-1)


def test_pose_noise_magnitude():
    pose = np.eye(4)
    pose[:3, 3] = [10, 20, 5]
    n = PoseNoise(pos_sigma_m=0.5, rot_sigma_deg=2.0, seed=4)
    dp, ang = [], []
    for _ in range(2000):
        q = n.apply(pose)
        dp.append(q[:3, 3] - pose[:3, 3])
        ang.append(np.degrees(np.linalg.norm(Rotation.from_matrix(q[:3, :3] @ pose[:3, :3].T).as_rotvec())))
        assert np.allclose(q[:3, :3] @ q[:3, :3].T, np.eye(3), atol=1e-9)
    dp = np.array(dp)
    assert dp.std(axis=0) == pytest.approx([0.5] * 3, rel=0.1)
    # |rotvec| of a 3-D Gaussian: RMS angle = sqrt(3)·σ
    assert np.sqrt(np.mean(np.square(ang))) == pytest.approx(np.sqrt(3) * 2.0, rel=0.1)
    assert np.array_equal(PoseNoise(0.0, 0.0).apply(pose), pose)
