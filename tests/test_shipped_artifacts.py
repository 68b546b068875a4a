"""Every committed weights file loads and still does its job: a corrupt, truncated, retrained-by-accident or
swapped file fails here, not in a user's mission (the service's `auto` perception would fall back to classical
completion with only a log line; tests/service/test_svc_perception_net.py checks that path too).

The figures are seeded: frames of unseen scene variants (flightsim's test split), fixed policy observations,
unseen voxel objects. A retrained file moves them: re-measure and update ``FIGURES`` in the same commit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
PERCEPTION = sorted((ROOT / "perception" / "weights").glob("*.pt"))
POLICIES = sorted((ROOT / "planner" / "weights").glob("*/policy.pt"))
VOXEL = sorted((ROOT / "planner" / "voxel" / "weights").glob("*.pt"))

# seeded figures of the shipped files (4 frames: tavern + tower, test seed 100000, 2 frames each), as the
# Perceptor serves them (calibrated, edges refined: 0.839 / 0.834 m before perception.edge_refine)
FIGURES = {
    "multitask_default.pt": {"rmse_m": 0.690, "map50": 1.0},  # IP-Basic on the same frames: 3.711 m
    "singletask_default.pt": {"rmse_m": 0.690},
}
# the actor's deterministic action on three seeded observations (see _observations)
POLICY_ACTIONS = {
    "mixed": [[-0.8972, 0.8507, 0.9627], [0.9747, -0.9551, -0.9712], [0.9747, -0.9551, -0.9712]],
    "tavern": [[0.6783, -0.9558, 0.9820], [0.9500, -0.9041, -0.9176], [0.9313, -0.8598, -0.9335]],
    "inspection": [[-0.5210, 0.1043, -0.5254], [-0.7541, -0.0140, -0.6267], [-0.6662, 0.1217, -0.7881]],
}
VOXEL_IOU = {"tower": 0.776, "chair": 0.303}  # VAE from 10 ordinary views of the first unseen variant


def test_every_shipped_file_is_covered():
    assert len(PERCEPTION) == 2 and len(POLICIES) == 3 and {p.name for p in VOXEL} == {"sae.pt", "vae.pt"}
    assert {p.name for p in PERCEPTION} == set(FIGURES)
    assert {p.parent.name for p in POLICIES} == set(POLICY_ACTIONS)


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    from conventions.frames import Dataset
    from flightsim.datasets import generate_variant, variant_seeds

    root = tmp_path_factory.mktemp("variants")
    seed = variant_seeds("test", 1)[0]
    return [f for s in ("tavern", "tower") for f in Dataset(generate_variant(root / s, s, seed, 2))]


@pytest.mark.parametrize("path", PERCEPTION, ids=lambda p: p.name)
def test_perception_weights_hold_their_figures(path, frames):
    from perception.baselines import ip_basic
    from perception.data import frame_targets
    from perception.infer import Perceptor, load_weights
    from perception.models.metrics import DepthAccumulator, DetectionAccumulator

    model = load_weights(path)
    # shipped with both depth calibrations (perception.calibration), fitted on its training split
    assert set(model.calibration) == {"structure", "scene"}
    p = Perceptor.from_model(model, threads=1)
    net, ipb, det = DepthAccumulator(), DepthAccumulator(), DetectionAccumulator()
    for f in frames:
        pr = p.predict(f.rgb, f.sparse_depth, f.intrinsics)
        net.add(pr.depth, f.depth)
        ipb.add(ip_basic(f.sparse_depth), f.depth)
        det.add(pr.boxes, pr.labels, pr.scores, *frame_targets(f))
    fig = FIGURES[path.name]
    assert net.rmse <= 0.5 * ipb.rmse  # the bench's bar is 0.7×; these frames give ≈ 0.19×
    assert net.rmse == pytest.approx(fig["rmse_m"], rel=0.1), net.rmse
    if "map50" in fig:
        map50, per_class = det.map(0.5)
        assert map50 == pytest.approx(fig["map50"], abs=0.1) and map50 >= 0.8
    else:  # the single-task twin has no detector: it reports no boxes
        assert det.dets == []


def _observations(frame_size: int) -> list[dict]:
    """Blocky grey frames and viewpoints in [-1, 1], seeded: the actor's input, independent of any env."""
    rng = np.random.default_rng(0)
    out = []
    for _ in range(3):
        small = rng.integers(0, 256, (5, frame_size // 8, frame_size // 8), dtype=np.uint8)
        frames = np.kron(small, np.ones((1, 8, 8), np.uint8))
        out.append({"frames": frames, "locations": rng.uniform(-1, 1, (5, 3)).astype(np.float32)})
    return out


def _setcover_observations() -> list[dict]:
    """Gain and prior maps, views flown and a state vector, seeded: the set-cover actor's input as a flight
    builds it (planner.setcover_env.FlightGrid.observation), the critic's keys zero."""
    from planner import setcover_env as sc

    rng = np.random.default_rng(0)
    out = []
    for _ in range(3):
        maps = rng.uniform(0, 1, (sc.N_MAP_CHANNELS, sc.GRID_E, sc.GRID_A)).astype(np.float16)
        out.append({"maps": maps, "state": rng.uniform(-1, 1, sc.STATE_DIM).astype(np.float32),
                    "truth": np.zeros((sc.N_TRUTH_CHANNELS, sc.GRID_E, sc.GRID_A), np.float16),
                    "truth_state": np.zeros(sc.TRUTH_STATE_DIM, np.float32)})
    return out


@pytest.mark.parametrize("path", POLICIES, ids=lambda p: p.parent.name)
def test_policy_decisions_reproduced(path):
    from planner.planners.sac import load_policy

    torch.set_num_threads(1)
    load_policy.cache_clear()
    policy, meta = load_policy(str(path.parent))
    if meta["env"].get("kind") == "setcover":
        obs = _setcover_observations()
    else:
        obs = _observations(int(meta["env"]["frame_size"]))
    got = [policy.predict(o, deterministic=True)[0].tolist() for o in obs]
    np.testing.assert_allclose(got, POLICY_ACTIONS[path.parent.name], atol=2e-3)


def test_the_inspection_policy_flies_with_its_snap():
    """policy.json's ``flight`` options are the flown defaults: the inspection policy snaps by one row and takes
    the nearest of the cells there within 10 % of the best, flies to aimed views up to 11 m from its cell, and
    starts from the model-based rule's first pick."""
    import json

    meta = json.loads((ROOT / "planner" / "weights" / "inspection" / "policy.json").read_text())
    assert meta["flight"] == {"snap": 1, "snap_travel": 0.1, "nudge_m": 11.0, "initial": 0}
    assert meta["env"]["nudge_m"] == 8.0  # the maps' radius; the flight weighs aimed views a little further
    assert meta["env"].get("snap", 0) == 0  # trained without, flown with


def test_voxel_weights_reconstruct_unseen_objects():
    from planner.voxel.data import downsample, make_item, variant_seeds
    from planner.voxel.models import iou
    from planner.voxel.train import WEIGHTS_DIR, data_config, load_weights, predict

    torch.set_num_threads(1)
    sae, sae_meta = load_weights(WEIGHTS_DIR / "sae.pt")
    vae, vae_meta = load_weights(WEIGHTS_DIR / "vae.pt")
    assert sae_meta["model"] == "sae" and vae_meta["model"] == "vae"
    cfg = data_config(vae_meta["data"])
    for cls, want in VOXEL_IOU.items():
        item = make_item(cls, variant_seeds(cfg, cls)[1][0], cfg)
        grid = downsample(item["grid"][None], vae.grid)[0]
        ordinary = np.flatnonzero(~item["outlier"])[:10]
        got = iou(predict(vae, item["views"][ordinary][None])[0], grid, vae_meta["theta"])
        assert got == pytest.approx(want, abs=0.03), cls
        # one view through the SAE reconstructs too (its utility ranks the views selective sampling picks)
        assert iou(predict(sae, item["views"][ordinary[:1]])[0], grid, sae_meta["theta"]) > 0.5 * want
