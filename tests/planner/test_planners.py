"""Planner interface: shell limits, budgets, persistence, the registry (baselines; sac has test_policy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import box_depth

from conventions.camera import Intrinsics, Viewpoint, viewpoint_pose
from planner.base import (
    PLANNER_NAMES,
    Observation,
    PlanContext,
    make_planner,
    path_length_m,
    travel_m,
)
from planner.planners.ig import OccupancyGrid

BBOX = np.array([[-5.0, -4.0, 0.0], [5.0, 4.0, 8.0]])
BASELINES = ["orbit", "structure_scan", "random", "ig", "full"]


def _ctx(**kw) -> PlanContext:
    return PlanContext.from_bbox(BBOX, Intrinsics.from_hfov(96, 72, 70), **kw)


def _box_depth(ctx: PlanContext, pose: np.ndarray) -> np.ndarray:
    return box_depth(BBOX, pose, ctx.intrinsics)


def _fly(p, ctx: PlanContext, with_depth: bool = False) -> list:
    views = p.initial_views()
    for v in views:
        pose = viewpoint_pose(ctx.center, v)
        p.observe(Observation(np.zeros((8, 8, 3), np.uint8), _box_depth(ctx, pose) if with_depth else None,
                              pose, v))
    while (v := p.next_view()) is not None:
        views.append(v)
        pose = viewpoint_pose(ctx.center, v)
        p.observe(Observation(np.zeros((8, 8, 3), np.uint8), _box_depth(ctx, pose) if with_depth else None,
                              pose, v))
    return views


@pytest.mark.parametrize("name", BASELINES)
def test_views_on_shell_and_budget(name: str) -> None:
    ctx = _ctx(budget_views=12)
    p = make_planner(name, ctx, seed=3, **({"views": 40} if name == "full" else {}))
    views = _fly(p, ctx, with_depth=(name == "ig"))
    assert all(ctx.contains(v) for v in views), name
    assert all(0 <= v.azimuth < 2 * math.pi for v in views)
    if name == "full":
        assert len(views) == 40  # the reference ignores the mission budget
    else:
        assert len(views) == 12
    assert p.next_view() is None and p.done
    assert p.path_m == pytest.approx(path_length_m(ctx, views), rel=1e-9)


def test_full_is_288_hemisphere() -> None:
    ctx = _ctx()
    views = _fly(make_planner("full", ctx), ctx)
    assert len(views) == 288
    assert len({(round(v.azimuth, 6), round(v.elevation, 6)) for v in views}) == 288
    els = sorted({round(v.elevation, 6) for v in views})
    assert els[0] == pytest.approx(ctx.el_min, abs=1e-5) and els[-1] == pytest.approx(ctx.el_max, abs=1e-5)


def test_orbit_is_one_even_circle() -> None:
    ctx = _ctx(budget_views=15)
    views = _fly(make_planner("orbit", ctx), ctx)
    az = np.unwrap([v.azimuth for v in views])
    assert np.allclose(np.diff(az), 2 * math.pi / 15)
    assert len({round(v.r, 9) for v in views}) == 1 and len({round(v.elevation, 9) for v in views}) == 1


def test_structure_scan_layers_cover_all_sides() -> None:
    ctx = _ctx(budget_views=15)
    p = make_planner("structure_scan", ctx)
    views = _fly(p, ctx)
    assert p.info["layers"] * p.info["per_layer"] <= 15
    sectors = {int(v.azimuth // (math.pi / 2)) for v in views}
    assert sectors == {0, 1, 2, 3}
    # a tall thin tower gets more than one layer once the budget allows it
    tall = PlanContext.from_bbox(np.array([[-1, -1, 0], [1, 1, 40.0]]), budget_views=60)
    assert make_planner("structure_scan", tall, front_overlap=0.9).info["layers"] > 1


def test_max_path_respected() -> None:
    ctx = _ctx(budget_views=50, max_path_m=60.0)
    p = make_planner("random", ctx, seed=1)
    views = _fly(p, ctx)
    assert 1 <= len(views) < 50
    assert path_length_m(ctx, views) <= 60.0 + 1e-9


def test_the_context_referees_the_budget() -> None:
    """PlanContext is the one referee of a budget (the service's pipeline and safety gate ask it too): the
    path metric is the planner's own, and it names which limit is spent."""
    start = np.array([0.0, -30.0, 0.0])
    ctx = _ctx(budget_views=3, max_path_m=100.0, start_position=start)
    a, b = Viewpoint(20.0, 0.5, 0.3), Viewpoint(22.0, 2.0, 0.4)
    assert ctx.leg_m(a, b) == travel_m(ctx.center, a, b)
    assert ctx.leg_m(None, a) == pytest.approx(float(np.linalg.norm(ctx.position(a) - start)))
    assert _ctx().leg_m(None, a) == 0.0  # no start: the first view costs nothing
    assert path_length_m(ctx, [a, b]) == ctx.leg_m(None, a) + ctx.leg_m(a, b)
    assert ctx.leg_fits(90.0, 10.0) and not ctx.leg_fits(90.0, 10.5)
    assert ctx.budget_spent(2, 99.0) is None
    assert ctx.budget_spent(3, 0.0) == "budget: max_views reached"
    assert ctx.budget_spent(1, 100.0) == "budget: max_path_m reached"


@pytest.mark.parametrize("name", BASELINES)
def test_state_bytes_round_trip(name: str) -> None:
    ctx = _ctx(budget_views=10)
    a = make_planner(name, ctx, seed=5)
    views = a.initial_views()
    for _ in range(3):
        v = a.next_view()
        pose = viewpoint_pose(ctx.center, v)
        a.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(ctx, pose), pose, v))
        views.append(v)
    blob = a.state_bytes()
    b = type(a).from_state(blob)
    assert b.issued == a.issued and b.path_m == a.path_m
    # both continue identically (same RNG state, same map)
    for _ in range(4):
        va, vb = a.next_view(), b.next_view()
        assert va == vb
    assert b.state_bytes() != blob


def test_make_planner_errors() -> None:
    with pytest.raises(ValueError, match="known planners: nbv, sac, orbit"):
        make_planner("nope", _ctx())
    assert set(PLANNER_NAMES) == {"nbv", "sac", "orbit", "structure_scan", "random", "ig", "full"}
    with pytest.raises(ValueError):
        PlanContext(center=np.zeros(3), target_bbox=BBOX, r_min=5.0, r_max=1.0)
    a = make_planner("orbit", _ctx())
    with pytest.raises(ValueError, match="belongs to planner"):
        make_planner("random", _ctx()).load_state(a.state_bytes())


def test_travel_goes_around_not_through() -> None:
    ctx = _ctx()
    a, b = Viewpoint(20.0, 0.0, 0.2), Viewpoint(20.0, math.pi, 0.2)
    assert travel_m(ctx.center, a, b) == pytest.approx((math.pi - 0.4) * 20, rel=1e-6)
    chord = np.linalg.norm(ctx.position(a) - ctx.position(b))
    assert travel_m(ctx.center, a, b) > chord
    assert travel_m(ctx.center, a, Viewpoint(25.0, 0.0, 0.2)) == pytest.approx(5.0)


def test_occupancy_grid_marks_surface_and_free_space() -> None:
    ctx = _ctx()
    g = OccupancyGrid(BBOX[0] - 1, BBOX[1] + 1, 0.5)
    vp = ctx.clamp(ctx.viewpoint_of(ctx.center + [25, 0, 3]))
    pose = viewpoint_pose(ctx.center, vp)
    g.integrate(_box_depth(ctx, pose), pose, ctx.intrinsics.K, stride=1)
    occ = g.occupancy()
    i_face = int((BBOX[1, 0] - g.lo[0]) / g.voxel)  # the +x face of the box
    j, k = int((0 - g.lo[1]) / g.voxel), int((4 - g.lo[2]) / g.voxel)
    assert occ[i_face, j, k] > 0.6 or occ[i_face - 1, j, k] > 0.6
    assert occ[-1, j, k] < 0.45         # in front of the face: free (one observation)
    assert occ[2, j, k] == pytest.approx(0.5)  # behind the box: never seen


def test_ig_prefers_the_unseen_side() -> None:
    ctx = _ctx(budget_views=6)
    p = make_planner("ig", ctx, seed=0, travel_weight=0.0, candidates=64)
    first = p.initial_views()[0]
    pose = viewpoint_pose(ctx.center, first)
    p.observe(Observation(np.zeros((4, 4, 3), np.uint8), _box_depth(ctx, pose), pose, first))
    nxt = p.next_view()
    d_az = abs(math.atan2(math.sin(nxt.azimuth - first.azimuth), math.cos(nxt.azimuth - first.azimuth)))
    assert d_az > math.radians(60)
