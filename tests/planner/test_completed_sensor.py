"""`bench planner --set depth=completed` fuses what the service fuses: perception's completion of the sparse
sensor through the completion gate (perception.gate), with its confidence, not every filled pixel."""

import numpy as np

from conventions.camera import Intrinsics, look_at_pose
from flightsim.scenes import load_scene
from planner.benchmarks.missions import Sensor, fused_metrics


def test_completed_depth_is_gated_and_carries_its_confidence():
    scene = load_scene("tower", 0)
    intr = Intrinsics.from_hfov()
    sensor = Sensor(scene, intr, "completed", seed=0, coverage=None)
    c = np.asarray(scene.target_center, np.float64)
    pose = look_at_pose(c + np.array([0.0, -30.0, 12.0]), c)
    rgb, depth, fused, fused_pose, conf = sensor.capture(pose, need_rgb=True, need_depth=False)
    assert rgb is not None and depth is not None and conf is not None
    assert conf.shape == fused.shape == depth.shape
    filled, kept = float((depth > 0).mean()), float((fused > 0).mean())
    assert filled > 0.9  # completion fills nearly every pixel, sky included
    assert 0.0 < kept < 0.8 * filled  # the gate drops what the network extrapolates
    assert np.all(conf[fused == 0] == 0) and np.all((conf[fused > 0] > 0) & (conf[fused > 0] <= 1))
    bbox = np.asarray(scene.target_bbox, np.float64)
    ref = np.random.default_rng(0).uniform(bbox[0], bbox[1], (200, 3))
    m = fused_metrics([(fused, fused_pose, rgb, pose, conf)], bbox, ref, intr, 0.25)
    assert m["coverage"] is not None


def test_the_bench_fuses_through_the_gate_it_is_given():
    from perception.gate import NO_GATE, gate_from_options

    scene = load_scene("tower", 0)
    intr = Intrinsics.from_hfov()
    c = np.asarray(scene.target_center, np.float64)
    pose = look_at_pose(c + np.array([0.0, -30.0, 12.0]), c)
    kept = {}
    for name, gate in (("default", None), ("off", NO_GATE),
                       ("strict", gate_from_options({"gate.support_px": "3"}))):
        fused = Sensor(scene, intr, "completed", seed=0, coverage=None, gate=gate).capture(pose, True, False)[2]
        kept[name] = float((fused > 0).mean())
    assert kept["off"] > 0.9 > kept["default"] > kept["strict"] > 0.0


def test_completed_depth_is_the_same_on_a_rerun():
    """MC dropout draws fresh masks at every pass; the bench seeds them by the scene's seed and the pose, so a
    figure on completed depth reproduces (and a different seed is a different draw)."""
    scene = load_scene("tower", 0)
    intr = Intrinsics.from_hfov(160, 120, 70)
    c = np.asarray(scene.target_center, np.float64)
    pose = look_at_pose(c + np.array([0.0, -30.0, 12.0]), c)
    a, b = (Sensor(scene, intr, "completed", seed=3, coverage=None).capture(pose, True, False) for _ in range(2))
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2]) and np.array_equal(a[4], b[4])
    other = Sensor(scene, intr, "completed", seed=4, coverage=None).capture(pose, True, False)
    assert not np.array_equal(a[1], other[1])


def test_completed_depth_of_a_pose_does_not_depend_on_what_was_flown_before():
    """The sparse returns are drawn per pose too: a planner that flew other views first gets the same frame."""
    scene = load_scene("tower", 0)
    intr = Intrinsics.from_hfov(160, 120, 70)
    c = np.asarray(scene.target_center, np.float64)
    pose = look_at_pose(c + np.array([0.0, -30.0, 12.0]), c)
    fresh = Sensor(scene, intr, "completed", seed=3, coverage=None).capture(pose, True, False)
    used = Sensor(scene, intr, "completed", seed=3, coverage=None)
    used.capture(look_at_pose(c + np.array([25.0, 10.0, 8.0]), c), True, False)
    after = used.capture(pose, True, False)
    assert np.array_equal(fresh[1], after[1]) and np.array_equal(fresh[2], after[2])
