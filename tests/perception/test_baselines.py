import numpy as np
import pytest

from perception.baselines import DIAMOND_5, complete, ip_basic, nearest_fill


def _surface(h=120, w=160):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return (20 + 3 * np.sin(xx / 25) + 2 * np.cos(yy / 20)).astype(np.float32)


def _sample(gt, frac, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    m = rng.random(gt.shape) < frac
    return np.where(m, gt * (1 + noise * rng.standard_normal(gt.shape)), 0).astype(np.float32)


def _rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).mean()))


def test_ipbasic_fills_and_beats_nearest_at_paper_density():
    gt = _surface()
    sp = _sample(gt, 0.05, noise=0.02)  # KITTI-like density, the regime IP-Basic was designed for
    d = ip_basic(sp)
    assert (d > 0).mean() >= 0.99
    assert _rmse(d, gt) < _rmse(nearest_fill(sp), gt)


def test_ipbasic_fills_sparse_0p7_percent():
    gt = _surface()
    d = ip_basic(_sample(gt, 0.007))
    assert (d > 0).mean() >= 0.99
    assert _rmse(d, gt) < 1.5  # biased towards near values by the max-dilations, but close


def test_nearest_is_exact_on_samples_and_plane():
    gt = np.full((40, 50), 12.5, np.float32)
    sp = _sample(gt, 0.01, seed=3)
    d = nearest_fill(sp)
    assert np.allclose(d, 12.5)
    assert np.array_equal(d[sp > 0], sp[sp > 0])


def test_ipbasic_keeps_a_depth_edge():
    # a near object (5 m) in front of a far wall (30 m): each side keeps its depth, the step stays local
    gt = np.full((60, 60), 30.0, np.float32)
    gt[:, :30] = 5.0
    sp = np.zeros_like(gt)
    sp[::4, 27] = 5.0
    sp[::4, 33] = 30.0
    row = ip_basic(sp)[30]
    assert np.allclose(row[9:28], 5.0, atol=0.1) and np.allclose(row[32:37], 30.0, atol=0.1)
    assert np.all(np.diff(row[26:34]) >= -1e-4)


def test_empty_and_invalid_inputs():
    z = np.zeros((30, 40), np.float32)
    assert not ip_basic(z).any() and not nearest_fill(z).any()
    sp = z.copy()
    sp[5, 5] = np.nan
    sp[10, 10] = 7.0
    assert np.isfinite(ip_basic(sp)).all()
    with pytest.raises(ValueError):
        ip_basic(np.zeros((3, 4, 5)))
    with pytest.raises(ValueError):
        complete(z, "magic")
    assert DIAMOND_5.sum() == 13
