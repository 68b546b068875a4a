"""Gating and confidence weighting of completed depth before fusion."""

import numpy as np
import pytest

from conventions.camera import Intrinsics, look_at_pose
from perception.gate import DEFAULT_GATE, NO_GATE, gate_completed, gate_from_options
from perception.tsdf import TSDFFusion

INTR = Intrinsics.from_hfov(80, 60, 70)
BBOX = np.array([[-2.0, -2.0, 0.0], [2.0, 2.0, 4.0]])
POSE = look_at_pose(np.array([0.0, -10.0, 2.0]), np.array([0.0, 0.0, 2.0]))  # 10 m from the box centre


def _sparse(depth, every=4):
    s = np.zeros_like(depth)
    s[::every, ::every] = depth[::every, ::every]
    return s


def test_no_gate_keeps_every_filled_pixel():
    d = np.full((60, 80), 10.0, np.float32)
    out, conf = gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE)
    assert (out == d).all() and (conf == 1).all()


def test_range_drops_what_lies_beyond_the_targets_sphere():
    d = np.full((60, 80), 10.0, np.float32)
    d[:, :20] = 40.0  # completion extrapolated onto far background
    d[:, 20:30] = 4.0  # in front of the target's sphere (radius 3.46 m about a centre 10 m away)
    out, _ = gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE.with_(range_margin_rel=0.0))
    assert (out[:, :30] == 0).all() and (out[:, 30:] == 10.0).all()


def test_support_drops_pixels_far_from_every_return():
    d = np.full((60, 80), 10.0, np.float32)
    sparse = _sparse(d)
    sparse[:, 40:] = 0.0  # no returns on the right half: sky
    out, _ = gate_completed(d, POSE, INTR, BBOX, sparse=sparse, gate=NO_GATE.with_(support_px=8.0))
    assert (out[:, :44] > 0).all() and (out[:, 50:] == 0).all()


def test_edges_drop_the_blend_across_a_depth_step():
    d = np.full((60, 80), 10.0, np.float32)
    d[:, 40:] = 12.0
    out, _ = gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE.with_(edge_rel=0.05, edge_px=5, edge_mode="range"))
    assert (out[:, 38:42] == 0).all()  # at the step
    assert (out[:, :35] == 10.0).all() and (out[:, 45:] == 12.0).all()  # flat surfaces keep every pixel


def test_near_edges_keep_the_near_side_and_drop_the_blend():
    """Completion smears a step over a few pixels; "near" keeps what lies on the step's near side (the
    target's silhouette) and drops the blend and the far side next to it, where "range" drops both sides."""
    d = np.full((60, 80), 10.0, np.float32)
    d[:, 40] = 11.0  # a flying pixel between the two surfaces
    d[:, 41:] = 12.0
    near, _ = gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE.with_(edge_rel=0.05, edge_px=5, edge_mode="near"))
    both, _ = gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE.with_(edge_rel=0.05, edge_px=5, edge_mode="range"))
    assert (near[:, :40] == 10.0).all()  # the near side up to the step
    assert (near[:, 40:43] == 0).all() and (near[:, 45:] == 12.0).all()
    assert (both[:, 38:40] == 0).all()  # range mode loses the near side's silhouette too
    with pytest.raises(ValueError, match="edge_mode"):
        gate_completed(d, POSE, INTR, BBOX, gate=NO_GATE.with_(edge_rel=0.05, edge_mode="far"))


def test_support_weight_trusts_pixels_near_a_return_more():
    d = np.full((60, 80), 10.0, np.float32)
    sparse = np.zeros_like(d)
    sparse[30, 10] = 10.0  # one return on the left
    g = NO_GATE.with_(support_px=20.0, support_weight=True, weight_levels=3)
    out, conf = gate_completed(d, POSE, INTR, BBOX, sparse=sparse, gate=g)
    assert conf[30, 10] == pytest.approx(1.0) and conf[30, 10] > conf[30, 20] > conf[30, 28] > 0
    assert (out[:, 40:] == 0).all() and (conf[:, 40:] == 0).all()  # beyond support_px: dropped
    _, flat = gate_completed(d, POSE, INTR, BBOX, sparse=sparse, gate=g.with_(support_weight=False))
    assert flat[30, 20] == flat[30, 10] == 1.0


def test_sigma_drops_unsure_pixels_and_grades_the_rest():
    d = np.full((60, 80), 10.0, np.float32)
    sigma = np.zeros_like(d)
    sigma[:, :20] = 1.0  # σ/d = 0.10 > 0.05
    sigma[:, 20:40] = 0.4  # 0.04: kept, less sure
    out, conf = gate_completed(d, POSE, INTR, BBOX, sigma=sigma, gate=NO_GATE.with_(sigma_rel=0.05))
    assert (out[:, :20] == 0).all() and (conf[:, :20] == 0).all()
    assert (out[:, 20:] == 10.0).all()
    assert 0 < conf[0, 30] < conf[0, 60] == pytest.approx(1.0)


def test_default_gate_uses_every_test():
    assert None not in (DEFAULT_GATE.range_margin_rel, DEFAULT_GATE.support_px, DEFAULT_GATE.edge_rel,
                        DEFAULT_GATE.sigma_rel)
    assert DEFAULT_GATE.weight_levels > 1


def test_confident_pixels_outweigh_unsure_ones_in_the_tsdf():
    """Two observations of one wall 0.3 m apart: with confidence weights the surface lands near the sure one."""
    wall = {}
    for conf_a in (1.0, 0.2):
        f = TSDFFusion(BBOX, voxel_size=0.05, trunc=0.5)
        sure = np.full((60, 80), 10.0, np.float32)  # the wall plane y = 0 seen head-on
        unsure = np.full((60, 80), 10.3, np.float32)
        f.integrate(sure, POSE, INTR, confidence=np.full((60, 80), conf_a, np.float32), levels=3)
        f.integrate(unsure, POSE, INTR, confidence=np.full((60, 80), 0.2, np.float32), levels=3)
        pts = np.asarray(f.point_cloud(crop=False).points)
        mid = pts[(np.abs(pts[:, 0]) < 1.0) & (np.abs(pts[:, 2] - 2.0) < 1.0)]
        wall[conf_a] = float(np.median(mid[:, 1]))
    # weights 3:1 put the zero crossing ~0.075 m behind the sure wall; equal weights ~0.15 m
    assert wall[1.0] < wall[0.2] - 0.04
    assert wall[1.0] == pytest.approx(0.075, abs=0.04) and wall[0.2] == pytest.approx(0.15, abs=0.04)


def test_benchmark_options_change_one_setting_or_turn_the_gate_off():
    g = gate_from_options({"gate.edge_mode": "near", "gate.sigma_rel": "none", "gate.weight_levels": "5",
                           "gate.support_weight": "true", "views": "15"})
    assert (g.edge_mode, g.sigma_rel, g.weight_levels, g.support_weight) == ("near", None, 5, True)
    assert g.support_px == DEFAULT_GATE.support_px  # the rest stays the service's
    assert gate_from_options({}) == DEFAULT_GATE and gate_from_options({"gate": "off"}) is None
    for bad, says in (({"gate.sigma": "1"}, "no field 'sigma'"), ({"gate.edge_rel": "wide"}, "expected float"),
                      ({"gate.edge_mode": "far"}, "range or near"), ({"gate.support_weight": "2"}, "bool")):
        with pytest.raises(ValueError, match=says):
            gate_from_options(bad)
