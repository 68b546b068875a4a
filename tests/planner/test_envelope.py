"""One mission envelope (conventions.envelope): the service plans in the frame the policy was trained in."""

from __future__ import annotations

import inspect
import logging
import math

import numpy as np
import pytest

from conventions.camera import Intrinsics, Viewpoint, viewpoint_position
from conventions.envelope import DEFAULT, INSPECTION, THESIS, Envelope, envelope, safe_radii, safe_radius
from planner.base import PlanContext
from planner.env import ObservationBuilder, ViewPlanningEnv, box_world_factory


def _service_ctx(world, budget: int = 15) -> PlanContext:
    from service import engines
    from service.records import Budget, Target

    target = Target(origin={}, center=world.target_center, bbox=world.target_bbox)
    return engines.make_context(target, Intrinsics.from_hfov(), Budget(budget, 3000.0), None)


def test_service_context_equals_training_env_context_and_actions_agree() -> None:
    env = ViewPlanningEnv(scenes=["box:12,9,7"], world_factory=box_world_factory, render_size=(96, 72),
                          frame_size=16)
    env.reset(seed=4)
    train_ctx, svc_ctx = env.ctx, _service_ctx(env.world, env.budget_views)
    for k in ("center", "target_bbox"):
        assert np.allclose(getattr(train_ctx, k), getattr(svc_ctx, k))
    for k in ("r_min", "r_max", "el_min", "el_max"):
        assert getattr(train_ctx, k) == pytest.approx(getattr(svc_ctx, k), rel=1e-9), k
    assert train_ctx.envelope == svc_ctx.envelope == DEFAULT
    assert train_ctx.budget_views == svc_ctx.budget_views
    here = Viewpoint(0.5 * (svc_ctx.r_min + svc_ctx.r_max), 1.0, math.radians(30))
    action = np.array([0.3, -0.4, 0.7], np.float32)
    vps = []
    for ctx in (train_ctx, svc_ctx):
        b = ObservationBuilder(ctx, 16, "relative")
        b.push(np.zeros((72, 96, 3), np.uint8), here)
        vps.append(b.action_to_viewpoint(action))
    assert np.allclose(vps[0].as_array(), vps[1].as_array(), atol=1e-9)
    # the band the policy was trained in reaches the service: 5°…80°, not the old 8°…60°
    assert math.degrees(svc_ctx.el_min) == pytest.approx(THESIS.el_min_deg)
    assert math.degrees(svc_ctx.el_max) == pytest.approx(THESIS.el_max_deg)


def test_policy_json_carries_the_envelope_and_cli_reads_trainspec_defaults() -> None:
    from planner.train_policy import TrainSpec
    from service.commands.train_policy import train_policy

    cfg = TrainSpec(envelope="inspection").env_config()
    assert Envelope.from_dict(cfg["envelope"]) == INSPECTION and cfg["budget_views"] == INSPECTION.budget_views
    spec, params = TrainSpec(), inspect.signature(train_policy).parameters
    pairs = {"steps": spec.steps, "seed": spec.seed, "frame_size": spec.frame_size, "reward": spec.reward,
             "action_mode": spec.action_mode, "path_weight": spec.path_weight, "envelope": spec.envelope,
             "budget": spec.budget_views, "threads": spec.threads,
             "elevation_bins": spec.bov["elevation_bins"], "scenes": ",".join(spec.scenes)}
    for name, want in pairs.items():
        assert params[name].default.default == want, name
    # unset, each env takes its own spec's interval: the rendering env's 500, the set-cover env's 50 000 (its
    # checkpoint writes a ~1 GB replay buffer)
    assert params["checkpoint_every"].default.default is None


def test_envelope_round_trip_and_refuses_unknown_fields() -> None:
    assert Envelope.from_dict(INSPECTION.to_dict()) == INSPECTION
    assert Envelope.from_dict(None) == THESIS  # policies saved before envelopes existed
    with pytest.raises(ValueError, match="el_mn"):
        Envelope.from_dict({"el_mn": 3})
    with pytest.raises(ValueError, match="standoff"):
        Envelope(mode="inspection")
    with pytest.raises(ValueError, match="unknown envelope"):
        envelope("orbit")
    ctx = PlanContext.from_bbox(np.array([[-5, -4, 0], [5, 4, 8.0]]), envelope=INSPECTION)
    assert PlanContext.from_dict(ctx.to_dict()).envelope == INSPECTION


def test_inspection_reaches_the_standoff_and_stays_outside_it() -> None:
    bbox = np.array([[-10, -8, 0], [10, 8, 12.0]])
    ctx = PlanContext.from_bbox(bbox, envelope=INSPECTION)
    thesis = PlanContext.from_bbox(bbox)
    assert ctx.r_max == pytest.approx(thesis.r_min) and ctx.r_min < ctx.r_max
    b = ObservationBuilder(ctx, 16, "absolute")
    rng = np.random.default_rng(0)
    closest = []
    for _ in range(200):
        a = rng.uniform(-1, 1, 3)
        a[0] = -1.0  # as close as allowed
        vp = b.action_to_viewpoint(a)
        p = ctx.position(vp)
        gap = np.linalg.norm(np.maximum(0, np.maximum(bbox[0] - p, p - bbox[1])))
        assert gap >= INSPECTION.standoff_m - 1e-6  # never inside the standoff
        closest.append(gap)
    # …and close enough for detail: ≤ 5 cm/px at 320 px over 70° is within ~11 m
    assert np.median(closest) < 11.0
    # level look-at: a close low view faces the wall (the camera looks horizontally, not down at the centre)
    vp = ctx.clamp(Viewpoint(0.0, 0.0, math.radians(5)))
    fwd = ctx.pose(vp)[:3, 2]
    assert abs(fwd[2]) < 1e-6
    assert safe_radius(bbox, bbox.mean(0), 0.0, 0.0, 3.0) == pytest.approx(13.0)


@pytest.mark.parametrize("env", [INSPECTION, THESIS], ids=["inspection", "thesis"])
def test_contains_many_and_safe_radii_agree_with_their_one_view_forms(env: Envelope) -> None:
    bbox = np.array([[-10, -8, 0], [10, 8, 12.0]])
    ctx = PlanContext.from_bbox(bbox, envelope=env)
    rng = np.random.default_rng(3)
    r = rng.uniform(0.5 * ctx.r_min, 1.2 * ctx.r_max, 2000)
    az = rng.uniform(0, 2 * math.pi, 2000)
    el = rng.uniform(-0.2, 1.6, 2000)
    el[:50] = [math.pi / 2] * 25 + [0.0] * 25  # axis-parallel directions: a zero component of the ray
    many = ctx.contains_many(r, az, el)
    one = np.array([ctx.contains(Viewpoint(*v)) for v in zip(r, az, el, strict=True)])
    assert np.array_equal(many, one) and 0 < many.sum() < len(many)
    radii = safe_radii(bbox, ctx.center, az, el, 3.0)
    assert np.allclose(radii, [safe_radius(bbox, ctx.center, a, e, 3.0) for a, e in zip(az, el, strict=True)])


def test_sac_planner_refuses_or_adapts_to_another_envelope(caplog: pytest.LogCaptureFixture) -> None:
    from planner.base import make_planner

    bbox = np.array([[-5, -4, 0], [5, 4, 8.0]])
    same = make_planner("sac", PlanContext.from_bbox(bbox))
    assert same.envelope_note is None
    narrow = PlanContext.from_bbox(bbox, envelope=THESIS.with_(el_min_deg=8.0, el_max_deg=60.0))
    with pytest.raises(ValueError, match="el_min_deg"):
        make_planner("sac", narrow, envelope_mismatch="refuse")
    with caplog.at_level(logging.WARNING, logger="planner.planners.sac"):
        p = make_planner("sac", narrow)
    assert "el_min_deg" in p.envelope_note and "adapting" in caplog.text
    for vp in p.initial_views():
        p.observe(_obs(vp))
    vp = p.next_view()
    assert narrow.contains(vp)  # the policy acts in its training band; the view flown is the mission's


def _obs(vp: Viewpoint):
    from planner.base import Observation

    rgb = np.random.default_rng(int(vp.azimuth * 1000)).integers(0, 255, (72, 96, 3), dtype=np.uint8)
    return Observation(rgb=rgb, depth=None, pose=np.eye(4), viewpoint=vp)


def test_sac_flies_the_shipped_policy_trained_in_the_missions_envelope(caplog: pytest.LogCaptureFixture) -> None:
    from planner.base import make_planner

    bbox = np.array([[-5, -4, 0], [5, 4, 8.0]])
    thesis = make_planner("sac", PlanContext.from_bbox(bbox))
    assert thesis.weights == "tavern" and thesis.envelope_note is None
    # the inspection policy (set-cover env) for inspection missions, without a note
    insp = make_planner("sac", PlanContext.from_bbox(bbox, envelope=INSPECTION))
    assert insp.weights == "inspection" and insp.envelope_note is None and insp.setcover is not None
    # a thesis policy asked for by name in the inspection envelope: adapted, and said
    with caplog.at_level(logging.WARNING, logger="planner.planners.sac"):
        adapted = make_planner("sac", PlanContext.from_bbox(bbox, envelope=INSPECTION), weights="tavern")
    assert adapted.weights == "tavern" and "mode 'inspection' vs 'thesis'" in adapted.envelope_note
    for vp in adapted.initial_views():
        adapted.observe(_obs(vp))
    assert adapted.ctx.contains(adapted.next_view())


def test_an_aimed_viewpoint_faces_its_own_point_and_round_trips() -> None:
    bbox = np.array([[-5.0, -4.0, 0.0], [5.0, 4.0, 8.0]])
    env = envelope("inspection")
    center = bbox.mean(axis=0)
    plain, aimed = Viewpoint(12.0, 0.3, 0.4), Viewpoint(12.0, 0.3, 0.4, (5.0, 1.0, 1.0))
    pos = viewpoint_position(center, aimed)
    axis = env.pose(bbox, center, aimed)[:3, 2]
    assert np.allclose(axis, (np.array([5.0, 1.0, 1.0]) - pos) / np.linalg.norm([5.0, 1.0, 1.0] - pos))
    assert np.allclose(env.pose(bbox, center, plain)[:3, 3], pos)  # same place, the envelope's own look
    assert not np.allclose(env.pose(bbox, center, plain)[:3, 2], axis)
    for vp in (plain, aimed):
        assert Viewpoint.from_list(vp.to_list()) == vp
        assert vp.normalised().look == vp.look
    assert len(aimed.to_list()) == 6 and len(aimed.as_array()) == 3
    with pytest.raises(ValueError, match="3 numbers"):
        Viewpoint.from_list([1.0, 2.0, 3.0, 4.0])
