"""`nbv`: model-based next-best-view — greedy coverage on the surface model the mission's own depth builds.

Every frame's depth and pose update a :class:`planner.surface_model.SurfaceModel` of the target (surface
voxels with normals, free, unknown and examined space, and which surface some frame has already seen in
detail). Each decision scores two kinds of candidate view by what a view there would add, in surface voxels:
the envelope's spherical set (``planner.inspection.candidate_views``: the set the benchmark's oracle and full
scan use, each looking level at the target's axis), and views *aimed* from the model — each facing one patch
of uncovered surface along its normal at a share of the GSD range, kept only where the envelope allows the
camera (outside the target box grown by the standoff, in its elevation band). The terms:

- **gain**: model surface on the target not yet covered that the candidate would cover under the mission's
  criterion (within the ground-sampling-distance range, ≤ the incidence limit, line of sight through the
  model);
- **frontier**: unknown space next to observed surface that the candidate would see within range (where a
  wall the mission has seen continues), ``frontier_weight`` each;
- **prior**: the target box's sides and roof where no frame has looked yet, as if they were surface,
  ``prior_weight`` per voxel of area — what draws the first views, and later the views to the sides the
  depth has not shown;
- **path**: minus ``travel_weight`` × (leg / half an orbit) × the best score, so of two similar views the
  nearer wins.

and flies the best: greedy set cover is within 1 − 1/e of the best coverage for a view budget, on what the
model knows. Line of sight is what costs, so candidates are scored lazily: every count without it first (an
upper bound), then exactly in order of that bound until the best exact score beats every bound left — the
same choice as casting every pair. Where the model and the world disagree (a voxel a flown view should have
covered and did not; a box face hidden behind something that is not the target) the planner stops counting it
after two tries. It stops on its own when no candidate would add ``stop_gain`` of the target surface it knows,
or at the budget.

``coverage_estimate`` is the model's own figure, live: covered target surface over covered + what some
candidate could still cover (uncovered model surface, and the unseen box faces). The benchmark prints its
mean absolute error against the ground truth after the same views (``estimate_mae``).

Options: ``gsd_m`` (0.05: covered means ≤ this many metres per pixel at the context's camera; ``range_m``
gives the range itself instead), ``incidence_deg`` (60), ``voxel`` (m; ``surface_model.default_voxel``),
``frontier_weight`` (1.0), ``prior_weight`` (0.3), ``travel_weight`` (0.2), ``stop_gain`` (0.003),
``initial`` (0 views before the first decision), ``initial_elevation_deg`` (their elevation; the band's lowest
by default), ``max_samples`` (uncovered surface voxels scored per
decision, 1500; more are subsampled with weights), ``max_frontier`` (800, the same for frontier and prior
samples), ``depth_stride`` (4: every 4th pixel of a 320×240 depth image updates the model), ``aimed_views``
(48 views aimed from the model per decision at most; 0: the envelope's set only; none in the thesis envelope,
whose views all face the centre), ``normal_span`` (2: a return's normal spans two thinned pixels each way,
``planner.surface_model``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from conventions.camera import Viewpoint
from planner.base import Observation, PlanContext, Planner, bov_initial_views
from planner.inspection import GSD_MAX_M, INCIDENCE_MAX_DEG, candidate_views
from planner.surface_model import SurfaceModel, default_voxel

AIM_CELL_M = 2.0  # uncovered surface is grouped into patches on a grid this coarse; one aimed view per patch
AIM_RANGES = (0.5, 0.8)  # an aimed view's distance from its patch, as a share of the GSD range
AIM_TILTS_DEG = (0.0, 30.0)  # and its direction: along the patch's normal, and tilted up (above a low wall)
AIM_ROOF_TILT_DEG = 10.0  # a roof patch is looked at from 10° off its normal: a gimbal straight down has no yaw
LAZY_CHUNK = 24  # candidates whose line of sight is cast at a time, best bound first
MAX_MISSES = 2  # views that should have covered a surface voxel and did not, before it stops counting


class NBVPlanner(Planner):
    name = "nbv"

    def __init__(self, ctx: PlanContext, seed: int = 0, **options: Any) -> None:
        super().__init__(ctx, seed, **options)
        intr = ctx.intrinsics
        self.gsd_m = float(options.get("gsd_m", GSD_MAX_M))
        if ctx.envelope.mode == "thesis":  # the full-frame shell: seen is covered, from anywhere on it
            self.max_range_m, self.min_cos = 2.0 * ctx.r_max + float(np.ptp(ctx.target_bbox, axis=0).max()), -1.0
        else:
            # ``range_m`` states the criterion at another camera than the context's (the benchmark renders
            # 160×120 in --quick and scores at the mission camera)
            self.max_range_m = float(options.get("range_m") or self.gsd_m * intr.fx)
            self.min_cos = math.cos(math.radians(float(options.get("incidence_deg", INCIDENCE_MAX_DEG))))
        self.frontier_weight = float(options.get("frontier_weight", 1.0))
        self.travel_weight = float(options.get("travel_weight", 0.2))
        self.prior_weight = float(options.get("prior_weight", 0.3))
        self.stop_gain = float(options.get("stop_gain", 0.003))
        self.max_samples = int(options.get("max_samples", 1500))
        self.max_frontier = int(options.get("max_frontier", 800))
        self.depth_stride = int(options.get("depth_stride", 4))
        self.aimed_views = int(options.get("aimed_views", 48)) if ctx.envelope.mode == "inspection" else 0
        self.initial_el = math.radians(float(options.get("initial_elevation_deg", math.degrees(ctx.el_min))))
        if not ctx.el_min - 1e-9 <= self.initial_el <= ctx.el_max + 1e-9:
            raise ValueError(f"initial_elevation_deg must lie in the envelope's band {math.degrees(ctx.el_min):.1f}.."
                             f"{math.degrees(ctx.el_max):.1f}°, got {math.degrees(self.initial_el):.1f}")
        bbox = ctx.target_bbox
        voxel = float(options.get("voxel") or default_voxel(bbox))
        # the model spans the target box and the standoff about it: walls of the target, not the landscape
        margin = max(2.0 * voxel, min(ctx.envelope.standoff_m, 3.0) if ctx.envelope.standoff_m else 1.0)
        self.model = SurfaceModel(bbox, voxel, margin, self.max_range_m, self.min_cos,
                                  int(options.get("normal_span", 2)))
        self._prior_pts, self._prior_nrm, self._prior_area = box_faces(bbox, 2.0 * voxel, voxel)
        self._prior_live = np.ones(len(self._prior_pts), bool)
        self._prior_hidden = np.zeros(len(self._prior_pts), np.uint8)
        self._misses = np.zeros(len(self.model.state), np.uint8)
        self._target_surface = self._target_covered = 0  # of the model surface on the target, as of _terms
        self._uncovered: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 3)), np.zeros((0, 3)))  # as of _terms
        # the uncovered surface's patches and the views aimed at them, per model state (_patches_and_aimed)
        self._aimed_cache: tuple[tuple[int, int] | None, list, list[Viewpoint], np.ndarray] = (
            None, [], [], np.zeros((0, 3)))
        self._decision_cache: tuple[int | None, list] = (None, [])  # one decision's terms (_decision_terms)
        self.candidates = candidate_views(ctx)
        self._pos = np.array([ctx.position(v) for v in self.candidates])
        self._rot = np.array([ctx.pose(v)[:3, :3] for v in self.candidates])
        az = np.array([v.azimuth for v in self.candidates])
        el = np.array([v.elevation for v in self.candidates])
        self._dirs = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
        self._radii = np.array([v.r for v in self.candidates])
        self._p32, self._r32 = self._pos.astype(np.float32), self._rot.astype(np.float32)
        self._off = np.einsum("ck,ckj->cj", self._p32, self._r32)  # each camera's position in its own frame
        self.estimate = 0.0
        self.estimate_views = 0  # frames the estimate had seen
        self.last_scores: np.ndarray | None = None

    def _initial_views(self) -> list[Viewpoint]:
        """None by default: the first view is already the greedy choice on the box-face prior (the target box's
        sides nothing has looked at), so it counts. ``initial`` = n flies n views first, evenly spread in
        azimuth (the first facing the start position when the mission gives one) from the envelope's far
        radius, where the camera sees a whole side but covers nothing in detail: at the lowest elevation by
        default, or at ``initial_elevation_deg``, from where the level look falls on the roof and over low
        walls and trees into what they hide. The thesis envelope keeps its BoV initialisation."""
        ctx = self.ctx
        if ctx.envelope.mode == "thesis":
            return bov_initial_views(ctx, self.rng)
        az0 = float(self.rng.uniform(0, 2 * math.pi))
        if ctx.start_position is not None:
            az0 = ctx.viewpoint_of(ctx.start_position + np.array([0, 0, 1e-3])).azimuth
        n = max(0, int(self.options.get("initial", 0)))
        return [ctx.clamp(Viewpoint(ctx.r_max, az0 + 2 * math.pi * k / n, self.initial_el)) for k in range(n)]

    def _observe(self, obs: Observation) -> None:
        if obs.depth is None:
            return
        h, w = obs.depth.shape
        intr = self.ctx.intrinsics
        sx, sy = w / intr.width, h / intr.height  # a depth image at another resolution than the context's
        K = np.array([[intr.fx * sx, 0, intr.cx * sx], [0, intr.fy * sy, intr.cy * sy], [0, 0, 1.0]])
        stride = max(1, round(self.depth_stride * min(sx, sy)))
        expected = self._expected_cover(obs.pose)
        self.model.integrate(obs.depth, obs.pose, K, stride=stride)
        self._retire_prior(obs.depth, obs.pose, K)
        # surface the model said this view would cover and it did not (an edge voxel whose mean normal no
        # single return has, something in the way the model lacks): after two such views it counts no more
        missed = expected[~self.model.covered[expected]]
        self._misses[missed] = np.minimum(self._misses[missed] + 1, 255)

    def _expected_cover(self, pose: np.ndarray) -> np.ndarray:
        """Flat indices of the uncovered model surface a camera at ``pose`` would cover."""
        idx, pts, nrm, has = self.model.surface()
        u = np.flatnonzero(has & ~self.model.covered[idx])
        if not len(u):
            return np.zeros(0, np.int64)
        P = np.asarray(pose, np.float32)[None, :3, 3]
        R = np.asarray(pose, np.float32)[None, :3, :3]
        c, _ = self._pairs(pts[u], nrm[u], P, R, np.einsum("ck,ckj->cj", P, R))
        vis = self._sight(P[np.zeros(len(c), np.int64)], pts[u[c]], None)
        return idx[u[c[vis]]]

    def _retire_prior(self, depth: np.ndarray, pose: np.ndarray, K: np.ndarray) -> None:
        """A box-face sample this frame looked at is known now: the frame's returns put what is there (or in
        front of it) into the model. One hidden behind something closer stays."""
        j = np.flatnonzero(self._prior_live)
        if not len(j):
            return
        cam = (self._prior_pts[j] - pose[:3, 3]) @ pose[:3, :3]
        z = cam[:, 2]
        h, w = depth.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(K[0, 0] * cam[:, 0] / z + K[0, 2])
            v = np.floor(K[1, 1] * cam[:, 1] / z + K[1, 2])
        inside = (z > 0.1) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        d = np.zeros(len(j))
        d[inside] = depth[v[inside].astype(np.int64), u[inside].astype(np.int64)]
        reached = inside & ((d <= 0) | ~np.isfinite(d) | (z <= d + 2.0 * self.model.voxel))
        self._prior_live[j[reached]] = False
        # hidden behind something closer than the target, from a second direction too: an occluder the model
        # may not hold (a tree outside its grid) — the face is given up rather than flown at again and again
        # (the target hiding part of itself is not that: a view from elsewhere, above a courtyard, sees it)
        occ = inside & ~reached
        hit = (cam[occ] * (d[occ] / z[occ])[:, None]) @ pose[:3, :3].T + pose[:3, 3]  # the occluding returns
        lo, hi = self.ctx.target_bbox[0] - self.model.voxel, self.ctx.target_bbox[1] + self.model.voxel
        by_target = np.all((hit >= lo) & (hit <= hi), axis=1)
        hidden = j[occ][~by_target]
        self._prior_hidden[hidden] += 1
        self._prior_live[hidden[self._prior_hidden[hidden] >= MAX_MISSES]] = False

    # ---- scoring -----------------------------------------------------------------------------------------
    def _pairs(self, pts: np.ndarray, nrm: np.ndarray | None, P: np.ndarray, R: np.ndarray,
               off: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point, camera) index pairs where camera k (position P[k], rotation R[k], ``off`` = P[k] in its own
        frame) has the point in its frame within the GSD range (and ≤ the incidence limit when normals are
        given). Line of sight is not tested here: it is the expensive part (``_sight``)."""
        intr = self.ctx.intrinsics
        # every test as a (points × cameras) matrix: a few BLAS products and elementwise masks cost less than
        # gathering the in-range pairs first (2× at 400 points × 648 cameras)
        p32 = pts.astype(np.float32)
        d2 = (p32 * p32).sum(1)[:, None] + (P * P).sum(1)[None, :] - 2.0 * (p32 @ P.T)
        z = p32 @ R[:, :, 2].T - off[:, 2]
        ok = (d2 <= self.max_range_m ** 2) & (z > 0.1)
        zi = np.divide(1.0, z, out=np.zeros_like(z), where=ok)
        x = (p32 @ R[:, :, 0].T - off[:, 0]) * zi  # in the image as x/z: inside when 0 ≤ fx·x/z + cx < width
        ok &= (x >= -intr.cx / intr.fx) & (x < (intr.width - intr.cx) / intr.fx)
        y = (p32 @ R[:, :, 1].T - off[:, 1]) * zi
        ok &= (y >= -intr.cy / intr.fy) & (y < (intr.height - intr.cy) / intr.fy)
        if nrm is not None and self.min_cos > 0:  # (≤ 0: no incidence limit, the thesis envelope)
            n32 = nrm.astype(np.float32)
            ndot = (n32 * p32).sum(1)[:, None] - n32 @ P.T  # n · (point − camera), |·| ≥ cos · distance
            ok &= ndot * ndot >= (self.min_cos ** 2) * np.maximum(d2, 1e-12)
        return np.nonzero(ok)

    def _sight(self, origins: np.ndarray, pts: np.ndarray, slack: float | None) -> np.ndarray:
        return self.model.line_of_sight(origins.astype(np.float64), pts, slack)

    def _subsample(self, n: int, most: int | None = None) -> tuple[np.ndarray, float]:
        most = self.max_samples if most is None else most
        if n <= most:
            return np.arange(n), 1.0
        return np.sort(self.rng.choice(n, most, replace=False)), n / most

    def _terms(self, frontier: bool = True) -> list[tuple[np.ndarray, np.ndarray | None, float, float | None]]:
        """What a view can gain, as (points, normals or None, weight per point in surface voxels, line-of-sight
        slack): uncovered model surface; the frontier (none when ``frontier`` is False); the box-face prior
        nothing has looked at."""
        idx, pts, nrm, has = self.model.surface()
        # the target's surface is what a view gains; trees and neighbours in the margin only block the view
        lo, hi = self.ctx.target_bbox[0] - self.model.voxel, self.ctx.target_bbox[1] + self.model.voxel
        on_target = np.all((pts >= lo) & (pts <= hi), axis=1)
        unc = np.flatnonzero(has & on_target & ~self.model.covered[idx] & (self._misses[idx] < MAX_MISSES))
        self._target_surface = int((has & on_target).sum())
        self._target_covered = int((self.model.covered[idx] & on_target).sum())
        # all of it: patches drawn from a subsample (sac's 200 points) are too few to aim views at
        self._uncovered = (pts[unc], nrm[unc])
        pick, w = self._subsample(len(unc))
        terms = [(pts[unc[pick]], nrm[unc[pick]], w, None)]
        front = self.model.frontier() if frontier else np.zeros((0, 3))
        fpick, fw = self._subsample(len(front), self.max_frontier)
        terms.append((front[fpick], None, self.frontier_weight * fw, 0.9 * self.model.voxel))
        live = np.flatnonzero(self._prior_live)
        if self.prior_weight > 0 and len(live):
            ppick, pw = self._subsample(len(live), self.max_frontier)
            j = live[ppick]
            terms.append((self._prior_pts[j], self._prior_nrm[j], self.prior_weight * pw * self._prior_area,
                          0.9 * self.model.voxel))
        return terms

    def _aimed_views(self, pts: np.ndarray, nrm: np.ndarray, patches: list | None = None) -> list[Viewpoint]:
        """Views generated from the model: each faces one patch of uncovered surface (``aimed_views_of``),
        largest patches first, at most ``aimed_views``."""
        if self.aimed_views <= 0:
            return []
        patches = surface_patches(pts, nrm) if patches is None else patches
        return aimed_views_of(self.ctx, patches, self.max_range_m, self.aimed_views)

    def _decision_terms(self) -> list[tuple]:
        """``_terms(frontier=False)``, drawn once per model state: the set-cover policy's maps
        (``gain_terms``) and the look at its pick (``aim_from``) count the same subsample."""
        if self._decision_cache[0] != len(self.observed):
            self._decision_cache = (len(self.observed), self._terms(frontier=False))
        return self._decision_cache[1]

    def _patches_and_aimed(self) -> tuple[list, list[Viewpoint], np.ndarray]:
        """The patches of all the uncovered model surface as of the last ``_terms``, the ``_aimed_views`` of
        them and their positions; the model only changes with a frame, so one decision's observation and look
        share them."""
        key = (len(self.observed), len(self._uncovered[0]))
        if self._aimed_cache[0] != key:
            patches = surface_patches(*self._uncovered)
            aimed = self._aimed_views(*self._uncovered, patches=patches)
            where = np.array([self.ctx.position(v) for v in aimed]).reshape(-1, 3)
            self._aimed_cache = (key, patches, aimed, where)
        return self._aimed_cache[1:]

    def aim_from(self, vp: Viewpoint, nudge_m: float = 0.0, avoid: Sequence[Viewpoint] = ()) -> Viewpoint:
        """``vp``'s position with the look that covers the most: the envelope's own, or facing one of the
        uncovered patches in range of it within the incidence limit — what a planner that chooses only where to
        fly (``sac``) uses to choose where to look. ``nudge_m`` > 0 also weighs the views generated from the
        model (``_aimed_views``) within that distance of ``vp``'s position. Line of sight is cast for every
        look. A look that repeats one of ``avoid`` (the views flown: within 0.5 m, facing within 2°) is never
        taken while another is left: the model still credits a view it has flown with what its depth missed."""
        terms = self._decision_terms()
        patches, aimed, aimed_at = self._patches_and_aimed()
        q = self.ctx.position(vp)
        looks, where = [vp], [q]
        if patches:
            pp = np.array([p for p, _ in patches])
            ray = q - pp
            dist = np.linalg.norm(ray, axis=1)
            facing = np.einsum("ij,ij->i", np.array([n for _, n in patches]), ray)
            for k in np.flatnonzero((dist > 1.0) & (dist <= self.max_range_m) & (facing >= self.min_cos * dist)):
                p = pp[k]
                looks.append(Viewpoint(vp.r, vp.azimuth, vp.elevation, (float(p[0]), float(p[1]), float(p[2]))))
                where.append(q)
        if nudge_m > 0 and aimed:
            for k in np.flatnonzero(np.linalg.norm(aimed_at - q, axis=1) <= nudge_m):
                looks.append(aimed[k])
                where.append(aimed_at[k])
        if len(looks) == 1:
            return vp
        P = np.array(where, np.float32)
        R = np.array([self.ctx.pose(v)[:3, :3] for v in looks], np.float32)
        off = np.einsum("ck,ckj->cj", P, R)
        got = np.zeros(len(looks))
        for pts, nrm, w, slack in terms:
            if len(pts):
                c, r = self._pairs(pts, nrm, P, R, off)
                vis = self._sight(P[r].astype(np.float64), pts[c], slack)
                got += w * np.bincount(r[vis], minlength=len(looks))
        if len(avoid):
            fp = np.array([self.ctx.position(v) for v in avoid])
            fz = np.array([self.ctx.pose(v)[:3, 2] for v in avoid])
            near = np.linalg.norm(P.astype(np.float64)[:, None] - fp[None], axis=2) < 0.5
            facing = np.einsum("ci,fi->cf", R[:, :, 2].astype(np.float64), fz) > math.cos(math.radians(2.0))
            flown = (near & facing).any(axis=1)
            if not flown.all():
                got[flown] = -np.inf
        return looks[int(np.argmax(got))]

    def _legs(self, extra: list[Viewpoint] = ()) -> np.ndarray:
        """The flight from the last view to every candidate, then to each of ``extra`` (planner.base.travel_m,
        vectorised)."""
        dirs, radii = self._dirs, self._radii
        if extra:
            az = np.array([v.azimuth for v in extra])
            el = np.array([v.elevation for v in extra])
            dirs = np.vstack([dirs, np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)])
            radii = np.concatenate([radii, [v.r for v in extra]])
        if not self.issued:
            return np.zeros(len(radii))
        last = self.issued[-1]
        d = np.array([math.cos(last.elevation) * math.cos(last.azimuth),
                      math.cos(last.elevation) * math.sin(last.azimuth), math.sin(last.elevation)])
        ang = np.arccos(np.clip(dirs @ d, -1.0, 1.0))
        return np.hypot(0.5 * (last.r + radii) * ang, last.r - radii)

    def _propose(self) -> Viewpoint | None:
        terms = self._terms()
        aimed = self._aimed_views(terms[0][0], terms[0][1])
        cands, P, R, off = self.candidates, self._p32, self._r32, self._off
        if aimed:
            cands = [*cands, *aimed]
            ap = np.array([self.ctx.position(v) for v in aimed])
            ar = look_rotations(ap, np.array([v.look for v in aimed]))
            P, R = np.vstack([P, ap.astype(np.float32)]), np.concatenate([R, ar.astype(np.float32)])
            off = np.einsum("ck,ckj->cj", P, R)
        pos, n_c, n_env = P.astype(np.float64), len(cands), len(self.candidates)
        pairs = [self._pairs(p, n, P, R, off) if len(p) else
                 (np.zeros(0, np.int64), np.zeros(0, np.int64)) for p, n, _, _ in terms]
        # without line of sight every count is an upper bound of the true one
        upper = sum(w * np.bincount(r, minlength=n_c) for (_, _, w, _), (_, r) in zip(terms, pairs, strict=True))
        # what is reachable is judged from the envelope's fixed set, so the estimate does not move with the
        # views generated this decision
        self._estimate(terms, [(c[r < n_env], r[r < n_env]) for c, r in pairs])
        n_surface = max(self._target_surface, 1)
        if float(upper.max()) < self.stop_gain * n_surface:
            return None  # the model says what is reachable is covered
        half_orbit = math.pi * 0.5 * (self.ctx.r_min + self.ctx.r_max)
        penalty = self.travel_weight * float(upper.max()) * self._legs(aimed) / half_orbit
        flown = set(self.issued)  # a view flown before adds nothing the model has not integrated already
        banned = np.array([v in flown for v in cands])
        bound = np.where(banned, -np.inf, upper - penalty)
        # lazy greedy: exact scores (line of sight cast) for the candidates in order of their bound, until the
        # best exact score beats every bound left — the same argmax as casting every pair, at a fraction
        order = np.argsort(-bound, kind="stable")
        exact = np.full(n_c, -np.inf)
        for k in range(0, n_c, LAZY_CHUNK):
            chunk = order[k:k + LAZY_CHUNK]
            sel = np.zeros(n_c, bool)
            sel[chunk] = True
            got = np.zeros(n_c)
            for (pts, _, w, slack), (c, r) in zip(terms, pairs, strict=True):
                m = sel[r]
                if m.any():
                    vis = self._sight(pos[r[m]], pts[c[m]], slack)
                    got += w * np.bincount(r[m][vis], minlength=n_c)
            exact[chunk] = got[chunk] - penalty[chunk]
            exact[banned] = -np.inf
            nxt = bound[order[k + LAZY_CHUNK]] if k + LAZY_CHUNK < n_c else -np.inf
            if exact.max() >= nxt:
                break
        if float(exact.max() + penalty[int(np.argmax(exact))]) < self.stop_gain * n_surface:
            return None
        self.last_scores = exact[:n_env]
        return cands[int(np.argmax(exact))]

    def _estimate(self, terms: list[tuple], pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """The live coverage estimate: covered surface over covered + what is left that some candidate could
        cover — the uncovered model surface (line of sight cast on two in-range candidates per voxel) and the
        box faces no frame has looked at yet (what the target may still hold)."""
        pts, _, w, _ = terms[0]
        c, r = pairs[0]
        reach = 0.0
        if len(c):
            first = np.unique(c, return_index=True)[1]
            last = len(c) - 1 - np.unique(c[::-1], return_index=True)[1]
            k = np.unique(np.concatenate([first, last]))
            vis = self._sight(self._pos[r[k]], pts[c[k]], None)
            reach = w * len(np.unique(c[k][vis]))
        if len(terms) > 2 and self.prior_weight > 0:  # the prior's weight per sample, without its bonus factor
            reach += terms[2][2] / self.prior_weight * len(np.unique(pairs[2][0]))
        covered = self._target_covered
        total = covered + reach
        self.estimate = covered / total if total > 0 else 0.0
        self.estimate_views = len(self.observed)

    def score_terms(self, frontier: bool = True, terms: list[tuple] | None = None) -> list[np.ndarray]:
        """Each term of a candidate's score (gain, frontier — zeros unless ``frontier`` —, and the box prior
        while some face is unseen), per candidate, line of sight cast on every pair; ``terms``: those of a
        ``_terms`` call already made (its subsample) instead of a new draw."""
        n_c = len(self.candidates)
        out = []
        for pts, nrm, w, slack in (self._terms(frontier) if terms is None else terms):
            got = np.zeros(n_c)
            if len(pts):
                c, r = self._pairs(pts, nrm, self._p32, self._r32, self._off)
                vis = self._sight(self._pos[r], pts[c], slack)
                got = w * np.bincount(r[vis], minlength=n_c)
            out.append(got)
        return out

    def gain_terms(self) -> tuple[np.ndarray, np.ndarray, list[Viewpoint], np.ndarray]:
        """(gain, box prior) per envelope candidate as ``score_terms(frontier=False)`` gives them, the views
        aimed from the model (``_aimed_views``) and the gain of each — from one draw of the terms, so the two
        gains count the same subsample: the set-cover policy's eyes when it was trained with nudged views."""
        terms = self._decision_terms()
        got = self.score_terms(terms=terms)
        gain, prior = got[0], (got[2] if len(got) > 2 else np.zeros(len(self.candidates)))
        _, aimed, aimed_at = self._patches_and_aimed()
        ag = np.zeros(len(aimed))
        if aimed and len(terms[0][0]):
            pts, nrm, w, _ = terms[0]
            ap = aimed_at.astype(np.float32)
            ar = look_rotations(ap.astype(np.float64), np.array([v.look for v in aimed])).astype(np.float32)
            c, r = self._pairs(pts, nrm, ap, ar, np.einsum("ck,ckj->cj", ap, ar))
            vis = self._sight(ap[r].astype(np.float64), pts[c], None)
            ag = w * np.bincount(r[vis], minlength=len(aimed))
        return gain, prior, aimed, ag

    def scores(self) -> tuple[np.ndarray, np.ndarray]:
        """(new model surface covered, frontier + prior bonus) per candidate, line of sight cast on every pair
        (for inspection and tests: ``_propose`` finds the same best view lazily)."""
        out = self.score_terms()
        return out[0], sum(out[1:], np.zeros(len(self.candidates)))

    @property
    def coverage_estimate(self) -> float:
        """The model's estimate of the reachable surface covered so far (0..1), as of the last decision."""
        return self.estimate

    # ---- persistence -------------------------------------------------------------------------------------
    def _extra_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        missed = np.flatnonzero(self._misses)
        arrays = {**self.model.to_arrays(), "prior_live": np.packbits(self._prior_live),
                  "prior_hidden": self._prior_hidden, "missed_idx": missed, "missed_n": self._misses[missed]}
        return {"estimate": self.estimate, "estimate_views": self.estimate_views}, arrays

    def _load_extra_state(self, meta: dict, arrays: dict[str, np.ndarray]) -> None:
        self.estimate = float(meta.get("estimate", 0.0))
        self.estimate_views = int(meta.get("estimate_views", 0))
        self.model.load_arrays(arrays)
        self._prior_live = np.unpackbits(arrays["prior_live"])[:len(self._prior_pts)].astype(bool)
        self._prior_hidden = arrays["prior_hidden"].astype(np.uint8)
        self._misses[:] = 0
        self._misses[arrays["missed_idx"].astype(np.int64)] = arrays["missed_n"]
        self._decision_cache = (None, [])  # a restored model: nothing drawn from it yet
        self._aimed_cache = (None, [], [], np.zeros((0, 3)))


def look_rotations(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations of ``look_at_pose`` for N cameras at once (its per-view loop cost more than the
    line of sight of a decision's aimed views)."""
    z = np.asarray(targets, np.float64) - positions
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    flat = np.linalg.norm(x, axis=1) < 1e-6  # looking straight up/down: any horizontal x will do
    x[flat] = np.cross(z[flat], np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    return np.stack([x, np.cross(z, x), z], axis=2)


def surface_patches(pts: np.ndarray, nrm: np.ndarray, min_count: int = 3) -> list[tuple[np.ndarray, np.ndarray]]:
    """Surface points as patches — on a grid AIM_CELL_M coarse, largest first — each with its mean point and
    unit normal; a patch of fewer than ``min_count`` points, or whose normals disagree (an edge, a corner:
    it faces no one view), is left out."""
    if len(pts) < max(min_count, 1):
        return []
    cell = np.floor(pts / AIM_CELL_M).astype(np.int64)
    cell -= cell.min(0)
    span = cell.max(0) + 1
    # one integer per cell, in the cells' lexicographic order: np.unique over rows is ~10x slower
    _, inv, cnt = np.unique((cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2], return_inverse=True,
                            return_counts=True)
    g_n = np.stack([np.bincount(inv, nrm[:, k], len(cnt)) for k in range(3)], 1)
    g_p = np.stack([np.bincount(inv, pts[:, k], len(cnt)) for k in range(3)], 1) / cnt[:, None]
    norm = np.linalg.norm(g_n, axis=1)
    order = np.argsort(-cnt, kind="stable")
    keep = order[(cnt[order] >= min_count) & (norm[order] >= 0.6 * cnt[order])]
    return [(g_p[g], g_n[g] / norm[g]) for g in keep]


def aimed_views_of(ctx: PlanContext, patches: Sequence[tuple[np.ndarray, np.ndarray]], range_m: float,
                   most: int) -> list[Viewpoint]:
    """Views facing each patch (mean point, unit normal) from along its normal and tilted up, at fractions of
    the GSD range ``range_m`` — the envelope's spherical set looks level at the target's axis and sees a patch
    off that line only obliquely, at the edge of its frame or not at all. Only those the envelope allows are
    kept (outside the target box grown by the standoff, in the elevation band, within the far radius), in the
    patches' order, at most ``most``. The set-cover env generates its aimed positions with this too."""
    if not patches or most <= 0:
        return []
    # vectorised over patches × tilts × ranges, in that order: the loop over them cost ~13 ms a decision
    c = np.asarray(ctx.center, np.float64)
    pts = np.array([p for p, _ in patches], np.float64)
    nrm = np.array([n for _, n in patches], np.float64)
    h = np.hypot(nrm[:, 0], nrm[:, 1])
    roof = h < 0.3  # a roof: from just off its normal, leaning away from the target's axis
    tilts = np.radians(np.asarray(AIM_TILTS_DEG, np.float64))
    el = np.arctan2(nrm[:, 2], h)[:, None] + tilts[None, :]
    az = np.repeat(np.arctan2(nrm[:, 1], nrm[:, 0])[:, None], len(tilts), 1)
    el[roof, 0] = math.radians(90.0 - AIM_ROOF_TILT_DEG)
    az[roof, 0] = np.arctan2(pts[roof, 1] - c[1], pts[roof, 0] - c[0])
    usable = el < math.pi / 2
    usable[roof, 1:] = False
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)  # (P, T, 3)
    f = np.asarray(AIM_RANGES, np.float64) * range_m
    pos = pts[:, None, None, :] + f[None, None, :, None] * d[:, :, None, :]  # (P, T, F, 3)
    usable = np.repeat(usable[:, :, None], len(f), 2).reshape(-1)
    pos = pos.reshape(-1, 3)
    rel = pos - c
    r = np.linalg.norm(rel, axis=1)
    v_az = np.arctan2(rel[:, 1], rel[:, 0]) % (2.0 * math.pi)
    v_el = np.arcsin(np.clip(rel[:, 2] / np.maximum(r, 1e-12), -1.0, 1.0))
    ok = usable & ctx.contains_many(r, v_az, v_el)
    patch = np.repeat(np.arange(len(pts)), len(tilts) * len(f))
    return [Viewpoint(float(r[k]), float(v_az[k]), float(v_el[k]), tuple(float(x) for x in pts[patch[k]]))
            for k in np.flatnonzero(ok)[:most]]


def box_faces(bbox: np.ndarray, spacing: float, voxel: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Samples of the target box's four sides and top with their outward normals, ``spacing`` apart, and the
    surface voxels one sample stands for: the prior of where surface is before any frame has looked."""
    lo, hi = np.asarray(bbox, np.float64).reshape(2, 3)
    pts, nrm = [], []
    for axis in range(3):
        for side, (face, n) in enumerate(((lo[axis], -1.0), (hi[axis], 1.0))):
            if axis == 2 and side == 0:
                continue  # the ground
            a, b = [k for k in range(3) if k != axis]
            ga = np.arange(lo[a] + spacing / 2, hi[a], spacing)
            gb = np.arange(lo[b] + spacing / 2, hi[b], spacing)
            A, B = np.meshgrid(ga, gb, indexing="ij")
            p = np.zeros((A.size, 3))
            p[:, a], p[:, b], p[:, axis] = A.ravel(), B.ravel(), face
            nv = np.zeros(3)
            nv[axis] = n
            pts.append(p)
            nrm.append(np.tile(nv, (len(p), 1)))
    return np.concatenate(pts), np.concatenate(nrm), (spacing / voxel) ** 2
