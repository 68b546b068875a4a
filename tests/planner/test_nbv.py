"""The model-based next-best-view planner and its surface model, on an exactly known box (slab-test depth)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import box_depth

from conventions.camera import Intrinsics, Viewpoint
from conventions.envelope import envelope
from planner.base import Observation, PlanContext, make_planner
from planner.surface_model import FREE, SURFACE, SurfaceModel

BBOX = np.array([[-5.0, -4.0, 0.0], [5.0, 4.0, 8.0]])
INTR = Intrinsics.from_hfov(96, 72, 70)
RANGE_M = 12.0


def _ctx(**kw) -> PlanContext:
    return PlanContext.from_bbox(BBOX, INTR, envelope=envelope("inspection"), **kw)


def _box_depth(pose: np.ndarray) -> np.ndarray:
    return box_depth(BBOX, pose, INTR)


def _look(ctx: PlanContext, position: np.ndarray) -> tuple[Viewpoint, np.ndarray]:
    vp = ctx.viewpoint_of(np.asarray(position, float))
    return vp, ctx.pose(vp)


def _model(max_range_m: float = RANGE_M, incidence_deg: float = 60.0) -> SurfaceModel:
    return SurfaceModel(BBOX, 0.25, 1.0, max_range_m, math.cos(math.radians(incidence_deg)))


def test_a_frame_maps_the_wall_it_sees_with_normals_and_free_space() -> None:
    ctx = _ctx()
    _, pose = _look(ctx, [12.0, 0.0, 4.0])  # 7 m in front of the +x face, facing it
    m = _model()
    m.integrate(_box_depth(pose), pose, INTR.K, stride=1)
    idx, pts, nrm, has = m.surface()
    assert len(idx) > 100
    on_face = np.abs(pts[:, 0] - BBOX[1, 0]) < 0.3
    assert on_face.mean() > 0.95  # returns land on the face it looked at, nowhere else
    assert np.median(nrm[has, 0]) > 0.95  # normals face the camera (+x)
    assert m.covered[idx].mean() > 0.8  # 7 m, head on: inside the criterion
    st = m.state.reshape(m.shape)
    j, k = int((0 - m.lo[1]) / m.voxel), int((4 - m.lo[2]) / m.voxel)
    assert st[-1, j, k] == FREE  # between camera and wall
    assert st[int((0 - m.lo[0]) / m.voxel), j, k] == 0  # inside the box: never seen
    assert (st == SURFACE).sum() == len(idx)


def test_coverage_follows_the_range_and_incidence_limits() -> None:
    ctx = _ctx()
    _, far = _look(ctx, [17.0, 0.0, 4.0])  # 12 m from the face
    m = _model(max_range_m=10.0)
    m.integrate(_box_depth(far), far, INTR.K, stride=1)
    assert len(m.surface()[0]) > 50 and not m.covered.any()  # seen, but too far for the GSD
    # 60° off the face's normal at its centre: across the face the incidence runs from ~45° to ~70°, and
    # exactly the returns within the limit count
    cam = np.array([5.0 + 6.0 * math.cos(math.radians(60)), 6.0 * math.sin(math.radians(60)), 4.0])
    _, oblique = _look(ctx, cam)
    g = _model()
    g.integrate(_box_depth(oblique), oblique, INTR.K, stride=1)
    idx, pts, _, _ = g.surface()
    x_face = np.abs(pts[:, 0] - BBOX[1, 0]) < 0.3
    ray = cam - pts[x_face]
    incidence = np.degrees(np.arccos(ray[:, 0] / np.linalg.norm(ray, axis=1)))
    inside, outside = incidence < 57.0, incidence > 63.0  # a voxel averages returns: leave a margin
    assert inside.sum() > 20 and outside.sum() > 20
    cov = g.covered[idx[x_face]]
    assert cov[inside].mean() > 0.9 and cov[outside].mean() < 0.1


def test_the_model_round_trips_through_its_arrays() -> None:
    ctx = _ctx()
    _, pose = _look(ctx, [12.0, 3.0, 5.0])
    a = _model()
    a.integrate(_box_depth(pose), pose, INTR.K, stride=2)
    b = _model()
    b.load_arrays(a.to_arrays())
    assert np.array_equal(a.state, b.state) and np.array_equal(a.covered, b.covered)
    assert np.array_equal(a.frontier(), b.frontier())
    with pytest.raises(ValueError, match="does not match"):
        SurfaceModel(BBOX, 0.5, 1.0, RANGE_M, 0.5).load_arrays(a.to_arrays())


def _fly(p, ctx: PlanContext, limit: int = 40) -> list[Viewpoint]:
    views = p.initial_views()
    for v in views:
        pose = ctx.pose(v)
        p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, v))
    while len(views) < limit and (v := p.next_view()) is not None:
        views.append(v)
        pose = ctx.pose(v)
        p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, v))
    return views


def test_nbv_looks_at_the_side_it_has_not_seen() -> None:
    ctx = _ctx(budget_views=6)
    p = make_planner("nbv", ctx, seed=0, range_m=RANGE_M, travel_weight=0.0)
    p.initial_views()
    first, pose = _look(ctx, [11.0, 0.0, 4.0])  # the +x face, covered head on
    p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, first))
    assert p.model.covered.any()
    nxt = p.next_view()
    d_az = abs(math.atan2(math.sin(nxt.azimuth - first.azimuth), math.cos(nxt.azimuth - first.azimuth)))
    assert d_az > math.radians(45)
    assert ctx.contains(nxt)


def _truth(ctx: PlanContext, views: list[Viewpoint], spacing: float = 0.25) -> tuple[float, float]:
    """Ground truth on the box's sides and roof: the share of face samples some view covers under the
    criterion (in its frame, ≤ RANGE_M, ≤ 60° incidence, on the face's outer side: a box hides nothing else),
    and the share some candidate view could."""
    from planner.inspection import candidate_views
    from planner.planners.nbv import box_faces

    pts, nrm, _ = box_faces(BBOX, spacing, spacing)

    def covered(vs: list[Viewpoint]) -> np.ndarray:
        out = np.zeros(len(pts), bool)
        for v in vs:
            pose = ctx.pose(v)
            cam = (pts - pose[:3, 3]) @ pose[:3, :3]
            z = cam[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                u, w = INTR.fx * cam[:, 0] / z + INTR.cx, INTR.fy * cam[:, 1] / z + INTR.cy
            ray = pose[:3, 3] - pts
            dist = np.linalg.norm(ray, axis=1)
            cos = (ray * nrm).sum(1) / dist
            out |= ((z > 0.1) & (u >= 0) & (u < INTR.width) & (w >= 0) & (w < INTR.height) & (dist <= RANGE_M)
                    & (cos >= math.cos(math.radians(60))))
        return out

    reachable = covered(candidate_views(ctx))
    return float(covered(views)[reachable].mean()), float(reachable.mean())


def test_nbv_covers_the_box_and_stops_on_its_own() -> None:
    ctx = _ctx(budget_views=40)
    p = make_planner("nbv", ctx, seed=1, range_m=RANGE_M, depth_stride=1)
    views = _fly(p, ctx)
    assert all(ctx.contains(v) for v in views)
    assert len(set(views)) == len(views)  # never the same view twice
    assert len(views) < 40 and p.done  # stopped before the budget: the model says it is done
    truth, reachable = _truth(ctx, views)
    assert reachable > 0.9
    assert truth > 0.9  # of what the envelope can cover at all
    assert abs(p.coverage_estimate - truth) < 0.1  # and the model's own figure says so


def test_nbv_state_round_trip_continues_identically() -> None:
    ctx = _ctx(budget_views=12)
    a = make_planner("nbv", ctx, seed=5, range_m=RANGE_M, depth_stride=2)
    _fly(a, ctx, limit=4)
    blob = a.state_bytes()
    b = type(a).from_state(blob)
    assert b.issued == a.issued and b.path_m == a.path_m
    for _ in range(3):
        va, vb = a.next_view(), b.next_view()
        assert va == vb
        pose = ctx.pose(va)
        for p in (a, b):
            p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, va))
    assert np.array_equal(a.model.covered, b.model.covered)


def test_line_of_sight_agrees_with_a_fine_march_through_the_grid() -> None:
    """The planner's marching (padded grid, 0.7-voxel steps) against a brute-force check at 0.05-voxel steps on
    a random model (1 % of voxels surface), rays from outside the grid and from inside it: what the march calls
    blocked is blocked; what it calls visible may have clipped a voxel's corner (a few per cent of rays in this
    scattered model; a wall is not clipped)."""
    rng = np.random.default_rng(3)
    m = _model()
    m.state[rng.random(len(m.state)) < 0.01] = SURFACE
    m.frames += 1  # the model changed: its cached sight grid must follow
    o = np.column_stack([rng.uniform(-14, 14, 3000), rng.uniform(-12, 12, 3000), rng.uniform(0.2, 14, 3000)])
    o[:500] = rng.uniform(BBOX[0], BBOX[1], (500, 3))  # inside the grid
    t = rng.uniform(BBOX[0], BBOX[1], (3000, 3))
    got = m.line_of_sight(o, t, slack=0.4)
    surf = (m.state == SURFACE).reshape(m.shape)
    want = np.ones(len(t), bool)
    for i in range(len(t)):
        d = t[i] - o[i]
        dist = np.linalg.norm(d)
        s = np.arange(0.0, max(dist - 0.4, 0.0), 0.05 * m.voxel)
        q = o[i] + np.outer(s, d / dist)
        ijk = np.floor((q - m.lo) / m.voxel).astype(int)
        ok = np.all((ijk >= 0) & (ijk < np.array(m.shape)), axis=1)
        want[i] = not surf[tuple(ijk[ok].T)].any()
    assert 0.2 < want.mean() < 0.9  # the test has both kinds of ray
    assert (~got & want).mean() < 0.005
    assert (got & ~want).mean() < 0.08
    # and a wall in the way blocks, the same wall behind the target does not
    w = _model()
    w.state.reshape(w.shape)[int((2.0 - w.lo[0]) / w.voxel)] = SURFACE  # the plane x = 2 m
    w.frames += 1
    assert not w.line_of_sight(np.array([[5.5, 0.0, 4.0]]), np.array([[0.0, 0.0, 4.0]]))[0]
    assert w.line_of_sight(np.array([[1.5, 0.0, 4.0]]), np.array([[0.0, 0.0, 4.0]]))[0]


def test_nbv_aims_views_at_the_uncovered_wall_it_has_seen() -> None:
    """Seen from beyond the GSD range, the +x face is known but not covered: the views aimed from the model face
    patches of it along its normal, within range, inside the envelope; none with aiming off."""
    ctx = _ctx(budget_views=6)
    far, pose = _look(ctx, [BBOX[1, 0] + RANGE_M + 4.0, 0.0, 4.0])
    planners = {}
    for aimed in (48, 0):
        p = make_planner("nbv", ctx, seed=0, range_m=RANGE_M, depth_stride=1, aimed_views=aimed)
        p.initial_views()
        p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, far))
        planners[aimed] = p
    p = planners[48]
    idx, pts, nrm, has = p.model.surface()
    assert has.sum() > 50 and not p.model.covered.any()
    views = p._aimed_views(pts[has], nrm[has])
    assert not planners[0]._aimed_views(pts[has], nrm[has])
    assert 3 <= len(views) <= 48
    for vp in views:
        assert vp.look is not None and ctx.contains(vp)
        look, cam = np.asarray(vp.look), ctx.position(vp)
        assert abs(look[0] - BBOX[1, 0]) < 0.5 and BBOX[0, 2] < look[2] < BBOX[1, 2]  # a patch of the +x face
        ray = cam - look
        dist = np.linalg.norm(ray)
        assert dist <= RANGE_M and ray[0] / dist > math.cos(math.radians(35))  # along its normal, tilted ≤ 30°
        assert np.dot(ctx.pose(vp)[:3, 2], -ray / dist) > 0.9999  # the camera faces the patch
    # a restart keeps where an issued aimed view looks
    p._issue(views[0])
    assert type(p).from_state(p.state_bytes()).issued[-1] == views[0]


def test_aim_from_keeps_the_position_and_faces_uncovered_surface_in_range() -> None:
    """What ``sac`` uses to choose where to look: from a given position, the look that covers the most — here
    the +x face, known and uncovered, seen from off to one side; from a side that face turns away from, the
    envelope's own look stays."""
    ctx = _ctx(budget_views=6)
    far, pose = _look(ctx, [BBOX[1, 0] + RANGE_M + 4.0, 0.0, 4.0])
    p = make_planner("nbv", ctx, seed=0, range_m=RANGE_M, depth_stride=1)
    p.initial_views()
    p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(pose), pose, far))
    oblique = ctx.viewpoint_of(np.array([10.0, 9.0, 6.0]))
    got = p.aim_from(oblique)
    assert np.allclose(ctx.position(got), ctx.position(oblique))
    assert got.look is not None and abs(got.look[0] - BBOX[1, 0]) < 0.5
    beside = ctx.viewpoint_of(np.array([0.0, 10.0, 4.0]))  # the +x face is edge-on from here
    assert p.aim_from(beside) == beside
    # ``nudge_m`` also weighs the model's own views that close: none within 12 m of here faces the +x face,
    # one within 30 m does
    assert p.aim_from(beside, nudge_m=12.0) == beside
    moved = p.aim_from(beside, nudge_m=30.0)
    shift = np.linalg.norm(ctx.position(moved) - ctx.position(beside))
    assert 12.0 < shift <= 30.0 and ctx.contains(moved)
    assert moved.look is not None and abs(moved.look[0] - BBOX[1, 0]) < 0.5
    # ``avoid``: a look that repeats a flown view is not taken again while another is left
    again = p.aim_from(beside, nudge_m=30.0, avoid=[moved])
    assert not (np.allclose(ctx.position(again), ctx.position(moved)) and again.look == moved.look)
    assert p.aim_from(oblique, avoid=[beside]) == got  # a flown view elsewhere changes nothing
    assert p.aim_from(beside, avoid=[beside]) == beside  # nothing else to take: the only look stays


def test_look_rotations_are_look_at_poses() -> None:
    from conventions.camera import look_at_pose
    from planner.planners.nbv import look_rotations

    rng = np.random.default_rng(0)
    pos, tgt = rng.normal(size=(40, 3)) * 10, rng.normal(size=(40, 3))
    tgt[0] = pos[0] + [0.0, 0.0, 5.0]  # straight up: the fallback axis
    want = np.array([look_at_pose(p, t)[:3, :3] for p, t in zip(pos, tgt, strict=True)])
    assert np.array_equal(look_rotations(pos, tgt), want)


def test_surface_patches_group_a_coarse_grid_largest_first_and_drop_edges() -> None:
    from planner.planners.nbv import AIM_CELL_M, surface_patches

    rng = np.random.default_rng(0)
    big = np.c_[np.full(40, 0.5), rng.uniform(0.1, 1.9, (40, 2))]  # a wall patch facing +x, one grid cell
    small = np.c_[rng.uniform(4.1, 5.9, (10, 2)), np.full(10, 9.0)]  # a roof patch, another cell
    edge = np.c_[np.full(20, 8.5), rng.uniform(8.1, 9.9, (20, 2))]  # half +x, half -x: a thin edge
    few = np.array([[20.5, 20.5, 0.5], [20.6, 20.5, 0.5]])  # under min_count
    pts = np.vstack([small, edge, big, few])
    nrm = np.vstack([np.tile([0, 0, 1.0], (10, 1)), np.tile([[1.0, 0, 0], [-1.0, 0, 0]], (10, 1)),
                     np.tile([1.0, 0, 0], (40, 1)), np.tile([1.0, 0, 0], (2, 1))])
    got = surface_patches(pts, nrm)
    assert AIM_CELL_M == 2.0 and len(got) == 2
    (p0, n0), (p1, n1) = got
    assert np.allclose(p0, big.mean(0)) and np.allclose(n0, [1, 0, 0])
    assert np.allclose(p1, small.mean(0)) and np.allclose(n1, [0, 0, 1])


def test_aimed_views_face_their_patch_from_inside_the_envelope() -> None:
    from planner.planners.nbv import AIM_RANGES, aimed_views_of

    bbox = np.array([[-6, -5, 0], [6, 5, 8.0]])
    ctx = PlanContext.from_bbox(bbox, envelope=envelope("inspection"))
    patches = [(np.array([6.0, 0.0, 4.0]), np.array([1.0, 0.0, 0.0])),  # a wall: two tilts × two ranges
               (np.array([0.0, 0.0, 8.0]), np.array([0.0, 0.0, 1.0])),  # a roof: one look × two ranges
               (np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0]))]  # faces the ground: none allowed
    views = aimed_views_of(ctx, patches, 11.0, 100)
    assert 1 <= len(views) <= 6
    assert all(ctx.contains(v) for v in views)
    for v in views:
        look = np.array(v.look)
        p = next(p for p, _ in patches if np.allclose(p, look))
        dist = np.linalg.norm(ctx.position(v) - p)
        assert any(dist == pytest.approx(f * 11.0) for f in AIM_RANGES)
    assert [tuple(v.look) for v in views] == sorted((tuple(v.look) for v in views), key=lambda t: -t[0])
    assert aimed_views_of(ctx, patches, 11.0, 2) == views[:2]


def test_the_initial_far_views_fly_at_the_elevation_asked_for_and_refuse_one_outside_the_band() -> None:
    ctx = _ctx(budget_views=12)
    low = make_planner("nbv", ctx, seed=2, initial=2).initial_views()
    high = make_planner("nbv", ctx, seed=2, initial=2, initial_elevation_deg=45).initial_views()
    assert [v.elevation for v in low] == pytest.approx([ctx.el_min] * 2)
    assert [v.elevation for v in high] == pytest.approx([math.radians(45)] * 2)
    assert [v.azimuth for v in high] == pytest.approx([v.azimuth for v in low])
    assert all(v.r == pytest.approx(ctx.r_max) for v in high)
    # from above the box the level look falls on the roof: the first frame sees it
    pose = ctx.pose(high[0])
    depth = _box_depth(pose)
    hit = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(hit)
    K = INTR.K
    d = depth[v, u]
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], 1)
    world = cam @ pose[:3, :3].T + pose[:3, 3]
    assert (np.abs(world[:, 2] - BBOX[1, 2]) < 0.05).mean() > 0.3
    with pytest.raises(ValueError, match="initial_elevation_deg"):
        make_planner("nbv", ctx, initial=1, initial_elevation_deg=89.0)
