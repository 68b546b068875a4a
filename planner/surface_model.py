"""The in-flight surface model a model-based planner keeps of its target, built from the mission's own depth.

A dense voxel grid over the target box (grown by a margin) holds, all updated incrementally from every frame's
depth and pose:

- **surface**: voxels a depth return fell in, each with its mean point and an accumulated normal (from the
  depth image's neighbouring returns, turned to face the camera that saw it);
- **free / unknown / examined space**: a voxel whose centre a frame saw in front of the return at its pixel
  is free (carving by projection: every unknown voxel in the view is tested, not only those a sampled ray
  crosses); one at or just behind a return (the inside of a wall), or where the pixel had no return, is
  *examined* — looked at, and it will stay unknown; the rest are unknown;
- **coverage**: a surface voxel is *covered* once some frame saw it in detail — its return within the
  mission's ground-sampling-distance range and at most the incidence limit off its normal — the same criterion
  the inspection benchmark scores with (``planner.inspection.CoverageCriterion``).

Line of sight from a candidate camera is tested against the model's own surface voxels by marching the grid
(cheaper than rebuilding a ray-casting structure after every frame). The *frontier* is unknown, unexamined
space next to both observed surface and free space: where a wall the mission has seen continues into space
nothing has looked at.

The grid is dense (a few hundred thousand voxels): updates and queries are numpy reductions over it, and its
state persists compactly (packed bit masks + the surface voxels' sums).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from planner.surface_kernels import carve_block, march_blocked

FREE, SURFACE = 1, 2  # voxel states; 0 is unknown
GROUND_Z = 0.15  # returns below this (ENU, target ground at 0) are the ground, not the target


@functools.cache
def _warm_kernels() -> None:
    """Loads (or compiles, the first time on a machine) the compiled loops when a model is made, not inside a
    mission's first frame or decision; once a process."""
    march_blocked(np.zeros(1, bool), 1, 1, np.zeros(3, np.int32), np.zeros((1, 3), np.float32),
                  np.zeros((1, 3), np.float32), np.zeros(1, np.float32), np.ones(1, np.int64), np.float32(1.0), 1)
    for depth in (np.ones((1, 1), np.float32), np.ones((1, 1), np.float64)):  # both depths a frame may bring
        carve_block(np.zeros(1, np.uint8), np.zeros(1, bool), 1, 1, np.zeros(3, np.int64), np.ones(3, np.int64),
                    np.zeros(3), 1.0, np.eye(3, dtype=np.float32), np.zeros(3, np.float32), 1.0, 1.0, 0.0, 0.0,
                    depth, np.float32(0.1), np.float32(80.0))


class SurfaceModel:
    def __init__(self, bbox: np.ndarray, voxel: float, margin: float, max_range_m: float,
                 min_cos: float, normal_span: int = 1) -> None:
        bbox = np.asarray(bbox, np.float64).reshape(2, 3)
        self.voxel = float(voxel)
        self.lo = bbox[0] - margin
        self.lo[2] = max(self.lo[2], 0.0)
        hi = bbox[1] + margin
        self.shape = tuple(int(n) for n in np.maximum(1, np.ceil((hi - self.lo) / self.voxel)))
        self.hi = self.lo + np.array(self.shape) * self.voxel
        n = int(np.prod(self.shape))
        self.state = np.zeros(n, np.uint8)
        self.hits = np.zeros(n, np.float32)
        self.point_sum = np.zeros((n, 3), np.float32)
        self.normal_sum = np.zeros((n, 3), np.float32)
        self.covered = np.zeros(n, bool)
        self.examined = np.zeros(n, bool)  # unknown voxels some frame had in view: unobservable, not frontier
        self.max_range_m, self.min_cos = float(max_range_m), float(min_cos)
        self.normal_span = max(1, int(normal_span))
        self.frames = 0
        self._frontier: np.ndarray | None = None  # flat indices, cached until the next frame
        self._pad: tuple | None = None  # (frames, padded surface mask, its shape): line of sight's grid
        self._surf: tuple | None = None  # (frames, surface()'s arrays): a decision asks for them more than once
        _warm_kernels()

    # ---- update ------------------------------------------------------------------------------------------
    def integrate(self, depth: np.ndarray, pose: np.ndarray, K: np.ndarray, stride: int = 4,
                  depth_max: float = 80.0) -> None:
        """Adds one frame: its returns become surface (and coverage where seen in detail), the space its rays
        crossed becomes free. ``K`` is the depth image's 3×3 intrinsic matrix; ``stride`` thins the pixels."""
        pose = np.asarray(pose, np.float64)
        h, w = depth.shape
        vv, uu = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
        d = depth[vv, uu].astype(np.float64)
        cam = np.stack([(uu - K[0, 2]) / K[0, 0] * d, (vv - K[1, 2]) / K[1, 1] * d, d], axis=-1)
        pts = cam @ pose[:3, :3].T + pose[:3, 3]  # (gh, gw, 3) world points
        valid = np.isfinite(d) & (d > 0) & (d < depth_max)
        # normals from the neighbouring returns (forward differences ``normal_span`` steps apart on the thinned
        # grid: completed depth is off by about a percent of the range, which over one step of 4 px tilts a
        # normal by tens of degrees, over two by half as much); a depth jump is an occlusion edge, not a surface,
        # so neighbours more than 5 % per step apart in depth give no normal
        nrm = np.zeros_like(pts)
        k = self.normal_span
        du = pts[:, k:] - pts[:, :-k]
        dv = pts[k:] - pts[:-k]
        cr = np.cross(du[:-k], dv[:, :-k])
        tol = 0.05 * k
        ok = (valid[:-k, :-k] & valid[:-k, k:] & valid[k:, :-k]
              & (np.abs(d[:-k, k:] - d[:-k, :-k]) < tol * d[:-k, :-k])
              & (np.abs(d[k:, :-k] - d[:-k, :-k]) < tol * d[:-k, :-k]))
        ln = np.linalg.norm(cr, axis=-1)
        ok &= ln > 1e-12
        nrm[:-k, :-k][ok] = cr[ok] / ln[ok, None]
        has_n = np.zeros(valid.shape, bool)
        has_n[:-k, :-k] = ok
        origin = pose[:3, 3]
        view = origin - pts
        dist = np.linalg.norm(view, axis=-1)
        flip = np.einsum("ijk,ijk->ij", nrm, view) < 0
        nrm[flip] *= -1.0

        p, n_, hn, dd = pts[valid], nrm[valid], has_n[valid], dist[valid]
        self._carve(depth, pose, K, depth_max)
        inside = np.all((p >= self.lo) & (p < self.hi), axis=1) & (p[:, 2] > GROUND_Z)
        p, n_, hn, dd = p[inside], n_[inside], hn[inside], dd[inside]
        idx = self._flat(p)
        uq, inv = np.unique(idx, return_inverse=True)
        self.hits[uq] += np.bincount(inv, minlength=len(uq)).astype(np.float32)
        for a in range(3):
            self.point_sum[uq, a] += np.bincount(inv, weights=p[:, a], minlength=len(uq)).astype(np.float32)
            self.normal_sum[uq, a] += np.bincount(inv[hn], weights=n_[hn, a], minlength=len(uq)).astype(np.float32)
        self.state[uq] = SURFACE
        # seen in detail: within the GSD range, and at most the incidence limit off its (per-pixel) normal
        cos = np.abs(np.einsum("ij,ij->i", n_, (origin - p) / np.maximum(dd[:, None], 1e-9)))
        detail = hn & (dd <= self.max_range_m) & (cos >= self.min_cos)
        self.covered[idx[detail]] = True
        self.frames += 1
        self._frontier = None

    def _carve(self, depth: np.ndarray, pose: np.ndarray, K: np.ndarray, depth_max: float) -> None:
        """Space carving by projection: every unknown voxel whose centre lies in this frame's view in front of
        the return at its pixel (by more than a voxel) is free; one at the return or just behind it (the
        inside of the wall it hit), or where the pixel has no return, is *examined* — looked at, and it will
        not resolve: not frontier any more."""
        # only the grid block around the view frustum (to the frame's farthest return) can change
        d_ok = depth[np.isfinite(depth) & (depth > 0)]
        far = min(float(d_ok.max()) if len(d_ok) else depth_max, depth_max) + self.voxel
        h, w = depth.shape
        corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], np.float64)
        rays = np.stack([(corners[:, 0] - K[0, 2]) / K[0, 0], (corners[:, 1] - K[1, 2]) / K[1, 1],
                         np.ones(4)], axis=1) * far
        ends = np.vstack([rays @ pose[:3, :3].T + pose[:3, 3], pose[:3, 3]])
        i0 = np.clip(np.floor((ends.min(0) - self.lo) / self.voxel).astype(int), 0, self.shape)
        i1 = np.clip(np.ceil((ends.max(0) - self.lo) / self.voxel).astype(int) + 1, 0, self.shape)
        # a voxel examined before stays unknown whatever a later frame shows of it: the kernel skips it
        carve_block(self.state, self.examined, self.shape[1], self.shape[2], i0, i1, self.lo, self.voxel,
                    pose[:3, :3].astype(np.float32), pose[:3, 3].astype(np.float32), float(K[0, 0]),
                    float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), depth, np.float32(0.1), np.float32(depth_max))

    def _flat(self, p: np.ndarray) -> np.ndarray:
        ijk = np.floor((p - self.lo) / self.voxel).astype(np.int64)
        for a, s in enumerate(self.shape):
            np.clip(ijk[:, a], 0, s - 1, out=ijk[:, a])
        return np.ravel_multi_index(ijk.T, self.shape)

    # ---- queries -----------------------------------------------------------------------------------------
    def surface(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(flat indices, mean points, unit normals, has-a-normal) of the surface voxels; read-only arrays,
        the same ones until the next frame."""
        if self._surf is None or self._surf[0] != self.frames:
            idx = np.flatnonzero(self.state == SURFACE)
            pts = self.point_sum[idx] / np.maximum(self.hits[idx, None], 1.0)
            ns = self.normal_sum[idx]
            ln = np.linalg.norm(ns, axis=1)
            has = ln > 1e-6
            ns = np.where(has[:, None], ns / np.maximum(ln[:, None], 1e-9), 0.0)
            arrays = (idx, pts.astype(np.float64), ns.astype(np.float64), has)
            for a in arrays:
                a.setflags(write=False)
            self._surf = (self.frames, arrays)
        return self._surf[1]

    def frontier(self) -> np.ndarray:
        """Centres of the frontier voxels: unknown, with a free face-neighbour and a surface voxel among its
        26 neighbours (a seen wall continuing into unseen space), above the ground, and not yet in view of a
        frame that left them unknown."""
        return self._centres(self._frontier_idx())

    def _frontier_idx(self) -> np.ndarray:
        if self._frontier is None:
            st = self.state.reshape(self.shape)
            cand = (st == 0) & ~self.examined.reshape(self.shape)
            cand[:, :, : int(math.ceil(GROUND_Z / self.voxel))] = False  # the ground layer is never surface
            cand &= _dilate(st == FREE, faces_only=True)
            cand &= _dilate(st == SURFACE, faces_only=False)
            self._frontier = np.flatnonzero(cand.ravel())
        return self._frontier

    def _centres(self, flat: np.ndarray) -> np.ndarray:
        ijk = np.stack(np.unravel_index(flat, self.shape), axis=1)
        return self.lo + (ijk + 0.5) * self.voxel

    def line_of_sight(self, origins: np.ndarray, targets: np.ndarray, slack: float | None = None) -> np.ndarray:
        """For each (origin, target) pair: True when no surface voxel of the model lies between them (the
        target's own voxel, within ``slack`` of it, does not count). Marched through the grid at 0.7-voxel
        steps, each ray to its first surface voxel (``planner.surface_kernels``): cheaper than building a
        ray-casting structure over a changing model after every frame."""
        n = len(targets)
        if not n:
            return np.ones(0, bool)
        slack = 1.5 * self.voxel if slack is None else slack
        step = 0.7 * self.voxel
        o = np.asarray(origins, np.float32).reshape(-1, 3)
        if len(o) == 1:
            o = np.repeat(o, n, axis=0)
        d = np.asarray(targets, np.float32) - o
        dist = np.linalg.norm(d, axis=1)
        d /= np.maximum(dist[:, None], 1e-9)
        # only the part of each ray inside the grid can meet the model
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (self.lo - o) / d, (self.hi - o) / d
        t_in = np.nanmax(np.minimum(t0, t1), axis=1).clip(min=0.0)
        t_out = np.minimum(np.nanmin(np.maximum(t0, t1), axis=1), dist - slack)
        steps = np.where(t_out > t_in, np.ceil((t_out - t_in) / step), 0).astype(np.int64)
        # march in padded grid coordinates: a sample just outside the grid lands in the (empty) padding, so no
        # bounds test per sample, and the flat index is two multiply-adds
        pad, pshape = self._padded_surface()
        s1, s2 = pshape[1], pshape[2]
        top = np.array(pshape, np.int32) - 1
        g0 = ((o - self.lo.astype(np.float32)) / np.float32(self.voxel) + 1.0).astype(np.float32)
        start = (t_in / self.voxel).astype(np.float32)
        gstep = np.float32(step / self.voxel)
        # the samples are numbered in blocks of rays, as the numpy march this replaced numbered them
        chunk = max(1, 4_000_000 // max(int(steps.max(initial=1)), 1))
        return ~march_blocked(pad, s1, s2, top, g0, d, start, steps, gstep, chunk)

    def _padded_surface(self) -> tuple[np.ndarray, tuple[int, int, int]]:
        """The surface mask with one empty voxel of padding on every side (flat, and its shape); cached until
        the model changes."""
        if self._pad is None or self._pad[0] != self.frames:
            pad = np.zeros(tuple(s + 2 for s in self.shape), bool)
            pad[1:-1, 1:-1, 1:-1] = (self.state == SURFACE).reshape(self.shape)
            self._pad = (self.frames, pad.ravel(), pad.shape)
        return self._pad[1], self._pad[2]

    # ---- persistence -------------------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        idx = np.flatnonzero(self.state == SURFACE)
        return {"free_bits": np.packbits(self.state == FREE), "covered_bits": np.packbits(self.covered),
                "surf_idx": idx.astype(np.int64), "surf_hits": self.hits[idx], "surf_points": self.point_sum[idx],
                "surf_normals": self.normal_sum[idx], "examined_bits": np.packbits(self.examined),
                "frames": np.array([self.frames], np.int64)}

    def load_arrays(self, a: dict[str, np.ndarray]) -> None:
        n = len(self.state)
        if len(a["free_bits"]) != (n + 7) // 8:
            raise ValueError("saved surface model does not match this context's grid")
        self.state[:] = 0
        self.state[np.unpackbits(a["free_bits"])[:n].astype(bool)] = FREE
        self.covered = np.unpackbits(a["covered_bits"])[:n].astype(bool)
        self.examined = (np.unpackbits(a["examined_bits"])[:n].astype(bool) if "examined_bits" in a
                         else np.zeros(n, bool))
        idx = a["surf_idx"].astype(np.int64)
        self.state[idx] = SURFACE
        self.hits[:] = 0
        self.point_sum[:] = 0
        self.normal_sum[:] = 0
        self.hits[idx], self.point_sum[idx], self.normal_sum[idx] = a["surf_hits"], a["surf_points"], a["surf_normals"]
        self.frames = int(a["frames"][0])
        self._frontier = self._pad = self._surf = None


def _dilate(mask: np.ndarray, faces_only: bool) -> np.ndarray:
    """Voxels with a True neighbour (6 face neighbours, or all 26). Written with shifted slices: scipy's
    binary_dilation would do, but the project does not otherwise depend on scipy.ndimage."""
    out = np.zeros_like(mask)
    offs = ([(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)] if faces_only else
            [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)])
    for o in offs:
        src = tuple(slice(max(0, -k), s - max(0, k)) for k, s in zip(o, mask.shape, strict=True))
        dst = tuple(slice(max(0, k), s - max(0, -k)) for k, s in zip(o, mask.shape, strict=True))
        out[dst] |= mask[src]
    return out


def default_voxel(bbox: np.ndarray) -> float:
    """The model's voxel: fine enough to resolve a facade at inspection range, coarse enough to keep a
    decision and an update inside the planner's time (≈ 100 voxels along the target's largest side, at least
    25 cm: a grid of a few hundred thousand voxels)."""
    lo, hi = np.asarray(bbox, np.float64).reshape(2, 3)
    return max(0.25, float(np.max(hi - lo)) / 100.0, math.cbrt(float(np.prod(hi - lo + 2.0))) / 100.0)
