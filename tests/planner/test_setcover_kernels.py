"""The compiled set-cover loops against the numpy expressions they replace (exact integer counts)."""

import numpy as np

from planner.setcover_kernels import candidate_counts, nudged_best, pooled_counts


def _bits(rng: np.random.Generator, shape: tuple[int, ...], density: float) -> np.ndarray:
    b = rng.random(shape + (64,)) < density
    return np.packbits(b, axis=-1, bitorder="little").view(np.uint64).reshape(shape)


def test_candidate_counts_match_numpy():
    rng = np.random.default_rng(0)
    cover = _bits(rng, (5, 7, 33), 0.3)
    covered, known = _bits(rng, (5, 7), 0.4), _bits(rng, (5, 7), 0.6)
    covered[2] = ~np.uint64(0)  # a mission with nothing left: every count 0
    unc = ~covered
    gain, true = np.full((5, 33), -1, np.int32), np.full((5, 33), -1, np.int32)
    candidate_counts(cover, unc, known, gain, true)
    want_true = np.bitwise_count(cover & unc[:, :, None]).sum(axis=1)
    want_gain = np.bitwise_count(cover & (unc & known)[:, :, None]).sum(axis=1)
    assert np.array_equal(true, want_true) and np.array_equal(gain, want_gain)
    assert not true[2].any() and true.sum() > 0 and (gain <= true).all() and (gain < true).any()


def test_pooled_counts_index_the_pool():
    rng = np.random.default_rng(1)
    pool, world = _bits(rng, (3, 4, 20), 0.5), np.array([2, 0, 2, 1])
    mask = _bits(rng, (4, 4), 0.5)
    out = np.zeros((4, 20), np.int32)
    pooled_counts(pool, world, mask, out)
    assert np.array_equal(out, np.bitwise_count(pool[world] & mask[:, :, None]).sum(axis=1))


def test_nudged_best_prefers_level_then_nearer():
    n_grid = 4
    gain = np.array([[3, 0, 2, 9, 5, 5, 1, 0, 0]], np.int32)  # 4 grid cells, then 5 aimed rows (the last empty)
    true = gain * 10 + 1
    near = np.array([[[0, 1, 4], [1, 0, 4], [4, 4, 4], [0, 1, 2]]], np.int32)  # aimed rows near each cell
    g, t = np.zeros((1, n_grid), np.int32), np.zeros((1, n_grid), np.int32)
    nudged_best(gain, true, near, n_grid, g, t)
    # cell 0: aimed rows 0 and 1 tie at 5 > 3: the nearer (row 0); cell 1: 5 > 0; cell 2: only the empty row,
    # the level view stays; cell 3: 9 beats every aimed row
    assert g.tolist() == [[5, 5, 2, 9]]
    assert t.tolist() == [[51, 51, 21, 91]]
