"""The compiled line-of-sight march against the numpy expression it replaces (the same samples, the same
answers), and against a model whose walls are known."""

import numpy as np

from planner.surface_kernels import march_blocked
from planner.surface_model import SURFACE, SurfaceModel


def _numpy_blocked(pad, s1, s2, top, g0, d, start, steps, gstep, chunk):
    """The numpy march ``SurfaceModel.line_of_sight`` ran before the kernel: every sample of a block of rays
    at once."""
    n = len(steps)
    blocked = np.zeros(n, bool)
    for s0 in range(0, n, chunk):
        sl = slice(s0, s0 + chunk)
        k = steps[sl]
        total = int(k.sum())
        if not total:
            continue
        ray = np.repeat(np.arange(len(k)), k)
        t = np.repeat(start[sl] - gstep * (np.cumsum(k) - k - 0.5), k) + gstep * np.arange(total, dtype=np.float32)
        ijk = (g0[sl][ray] + d[sl][ray] * t[:, None]).astype(np.int32)
        np.clip(ijk, 0, top, out=ijk)
        hit = pad[(ijk[:, 0] * s1 + ijk[:, 1]) * s2 + ijk[:, 2]]
        b = np.zeros(len(k), bool)
        b[ray[hit]] = True
        blocked[sl] = b
    return blocked


def _rays(rng, n, shape):
    g0 = (rng.random((n, 3)) * (np.array(shape) + 4) - 2).astype(np.float32)  # some start outside the grid
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    start = (rng.random(n) * 3).astype(np.float32)
    steps = rng.integers(0, 90, n).astype(np.int64)
    steps[::17] = 0  # rays that never enter the grid
    return g0, d, start, steps


def test_march_matches_numpy_sample_for_sample():
    rng = np.random.default_rng(0)
    shape = (40, 30, 20)
    pad = rng.random(int(np.prod(shape))) < 0.01
    top = np.array(shape, np.int32) - 1
    g0, d, start, steps = _rays(rng, 3000, shape)
    gstep = np.float32(0.7)
    for chunk in (3000, 97, 1):  # the block numbering changes the float32 rounding: it must match in each
        got = march_blocked(pad, shape[1], shape[2], top, g0, d, start, steps, gstep, chunk)
        want = _numpy_blocked(pad, shape[1], shape[2], top, g0, d, start, steps, gstep, chunk)
        assert np.array_equal(got, want)
        assert 0 < got.sum() < len(got) and not got[steps == 0].any()


def test_line_of_sight_stops_at_a_wall():
    m = SurfaceModel(np.array([[0, 0, 0], [10, 10, 10]], float), voxel=0.5, margin=1.0, max_range_m=30.0,
                     min_cos=0.5)
    state = m.state.reshape(m.shape)
    wall = int((5.0 - m.lo[0]) / m.voxel)
    state[wall, :, :] = SURFACE  # a wall across the whole grid at x = 5 m
    m.frames += 1  # the model changed: line of sight rebuilds its padded grid
    origins = np.array([[-20.0, 5.0, 5.0]] * 3)
    targets = np.array([[2.0, 5.0, 5.0], [8.0, 5.0, 5.0], [5.1, 5.0, 5.0]])
    # in front of the wall: seen; behind it: blocked; on it (within the slack): seen
    assert m.line_of_sight(origins, targets).tolist() == [True, False, True]


def _numpy_carve(m, depth, pose, K, depth_max, i0, i1):
    """The numpy carving ``SurfaceModel._carve`` ran before the kernel, over the same block."""
    block = m.state.reshape(m.shape)[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]
    ijk = np.argwhere((block == 0) & ~m.examined.reshape(m.shape)[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]])
    if not len(ijk):
        return
    ijk += i0
    unknown = np.ravel_multi_index(ijk.T, m.shape)
    c = (m.lo + (ijk + 0.5) * m.voxel).astype(np.float32)
    cam = (c - pose[:3, 3].astype(np.float32)) @ pose[:3, :3].astype(np.float32)
    z = cam[:, 2]
    h, w = depth.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * cam[:, 0] / z + K[0, 2])
        v = np.floor(K[1, 1] * cam[:, 1] / z + K[1, 2])
    inside = (z > 0.1) & (z < depth_max) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    k = np.flatnonzero(inside)
    d = depth[v[k].astype(np.int64), u[k].astype(np.int64)].astype(np.float64)
    d = np.where(np.isfinite(d), d, 0.0)
    zk = z[k]
    free = (d > 0) & (zk < d - m.voxel)
    m.state[unknown[k[free]]] = 1
    m.examined[unknown[k[~free & ((d <= 0) | (zk <= d + 3.0 * m.voxel))]]] = True


def test_carving_matches_numpy_voxel_for_voxel():
    from conventions.camera import look_at_pose

    rng = np.random.default_rng(3)
    K = np.array([[160.0, 0, 80.0], [0, 160.0, 60.0], [0, 0, 1.0]])
    kw = dict(bbox=np.array([[-6, -6, 0], [6, 6, 8]], float), voxel=0.3, margin=2.0, max_range_m=30.0, min_cos=0.5)
    a, b = SurfaceModel(**kw), SurfaceModel(**kw)
    for k in range(6):
        az = 2 * np.pi * k / 6
        pose = look_at_pose(np.array([20 * np.cos(az), 20 * np.sin(az), 6.0]), np.array([0.0, 0.0, 4.0]))
        depth = rng.uniform(10, 30, (120, 160)).astype(np.float32)
        depth[rng.random(depth.shape) < 0.1] = np.nan  # pixels with no return
        depth[rng.random(depth.shape) < 0.05] = 0.0
        before = a.state.copy(), a.examined.copy()
        a._carve(depth, pose, K, 80.0)
        b.state[:], b.examined[:] = before
        _numpy_carve(b, depth, pose, K, 80.0, np.zeros(3, int), np.array(b.shape))  # the whole grid: a superset
        assert np.array_equal(a.state, b.state) and np.array_equal(a.examined, b.examined)
    assert (a.state == 1).sum() > 100 and a.examined.sum() > 100
