"""The set-cover env's hot loops, compiled (numba): every candidate's popcounts against a mission's sets, and
each grid cell's best nudged view.

numpy does ``popcount(cover & uncovered)`` as three passes over memory (the AND into a temporary, the per-word
counts into another, the sum over words) and the neighbour maximum as gathers into (missions × cells × K)
temporaries; one fused loop per mission reads each word once and keeps its sums in registers. The counts are
exact integers, so a rollout is bit-identical to the numpy expressions kept beside each kernel as its reference
(``tests/planner/test_setcover_kernels.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic


@intrinsic
def _ctpop(typingctx, x):  # LLVM's popcount instruction: numba has no public one
    sig = types.uint64(types.uint64)

    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])

    return sig, codegen


@njit(cache=True, nogil=True)
def candidate_counts(cover: np.ndarray, uncovered: np.ndarray, known: np.ndarray, gain: np.ndarray,
                     true: np.ndarray) -> None:
    """``cover`` (B, W, C) uint64, ``uncovered`` / ``known`` (B, W): into ``gain`` / ``true`` (B, C) int32
    ``popcount(cover & uncovered & known)`` and ``popcount(cover & uncovered)`` over the words."""
    b_n, w_n, c_n = cover.shape
    for b in range(b_n):
        g = gain[b]
        t = true[b]
        g[:] = 0
        t[:] = 0
        for w in range(w_n):
            u = uncovered[b, w]
            k = u & known[b, w]
            if u == 0:
                continue
            row = cover[b, w]
            for c in range(c_n):
                x = row[c]
                t[c] += np.int32(_ctpop(x & u))
                g[c] += np.int32(_ctpop(x & k))


@njit(cache=True, nogil=True)
def pooled_counts(bits: np.ndarray, world: np.ndarray, mask: np.ndarray, out: np.ndarray) -> None:
    """``bits`` (worlds, W, C) uint64, mission b on world ``world[b]``, ``mask`` (B, W): into ``out`` (B, C)
    int32 ``popcount(bits[world[b]] & mask[b])`` over the words (no per-mission copy of the world's bits)."""
    w_n, c_n = bits.shape[1], bits.shape[2]
    for b in range(len(world)):
        o = out[b]
        o[:] = 0
        for w in range(w_n):
            m = mask[b, w]
            if m == 0:
                continue
            row = bits[world[b], w]
            for c in range(c_n):
                o[c] += np.int32(_ctpop(row[c] & m))


@njit(cache=True, nogil=True)
def nudged_best(gain: np.ndarray, true: np.ndarray, near: np.ndarray, n_grid: int, out_gain: np.ndarray,
                out_true: np.ndarray) -> None:
    """Per mission b and grid cell c: the level view's gain ``gain[b, c]`` or, where more, the largest gain among
    the aimed positions ``near[b, c, :]`` (columns of ``gain`` past ``n_grid``; the first of equal ones, the
    nearer), with the chosen view's ``true`` count beside it."""
    b_n, c_n, k_n = near.shape
    for b in range(b_n):
        for c in range(c_n):
            best = gain[b, c]
            bt = true[b, c]
            row = near[b, c]
            for j in range(k_n):
                col = n_grid + row[j]
                v = gain[b, col]
                if v > best:
                    best = v
                    bt = true[b, col]
            out_gain[b, c] = best
            out_true[b, c] = bt
