"""`bench planner`: the inspection benchmark separates planners (the oracle is the ceiling, an orbit falls far
short of it, the thesis setting saturates), its curve figures and paired statistics mean what they say."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from conventions.camera import Viewpoint
from planner.base import PlanContext, make_planner
from planner.benchmarks.planner import KEYS, run
from planner.benchmarks.stats import curve_figures, paired_bootstrap


def _u_building(path: Path) -> Path:
    """A U of three 4 m-wide wings round a 10 m courtyard, 7 m tall: its inner walls need close, high views."""
    wings = [((-9, 5, 0), (18, 4, 7)), ((-9, -9, 0), (18, 4, 7)), ((-9, -5, 0), (4, 10, 7))]
    mesh = o3d.geometry.TriangleMesh()
    for (x, y, z), (w, d, h) in wings:
        mesh += o3d.geometry.TriangleMesh.create_box(w, d, h).translate((x, y, z))
    mesh.compute_vertex_normals()
    o3d.io.write_triangle_mesh(str(path), mesh)
    return path


@pytest.fixture(scope="module")
def inspection(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("bench")
    return run(quick=True, meshes=[_u_building(tmp / "u.ply")], out_dir=tmp / "out",
               options={"budget": "10", "points": "1500", "samples": "1200",
                        "planners": "nbv,sac,orbit,structure_scan,random,oracle"})


def test_inspection_contract_and_curves(inspection: dict) -> None:
    res = inspection
    assert res["mode"] == "inspection" and res["budget"] == 10 and res["scenes"] == ["u"]
    scene = res["per_scene"]["u"]
    for name, m in res["planners"].items():
        assert set(KEYS) <= set(m), name
        assert {"auc", "coverage_at", "views_to_95", "path_to_95_m", "views_to_90", "path_to_90_m"} <= set(m)
        curve = np.array(scene[name]["curve"])
        assert len(curve) == min(10, scene[name]["views"]), name
        assert np.all(np.diff(curve) >= 0), f"{name}: coverage fell between views"
        # auc is the mean of the curve over the budget; coverage is its last point
        assert m["auc"] == pytest.approx(float(np.mean(curve)), abs=1e-4)
        assert m["coverage"] == pytest.approx(float(curve[-1]), abs=1e-4)
        assert m["coverage_at"]["5"] == pytest.approx(float(curve[4]), abs=1e-4)
    assert Path(res["pngs"]["coverage_vs_views"]).stat().st_size > 1000


def test_oracle_is_the_ceiling_and_the_orbit_falls_short(inspection: dict) -> None:
    p = inspection["planners"]
    for name in ("nbv", "sac", "orbit", "structure_scan", "random"):
        assert p["oracle"]["auc"] >= p[name]["auc"], name
    # an orbit at one radius and elevation cannot see a courtyard's inner walls in detail
    assert p["orbit"]["coverage"] < 0.8 * p["oracle"]["coverage"]
    # the oracle picks from the full scan's views, so it can never cover more than all of them
    oracle = inspection["per_scene"]["u"]["oracle"]
    assert 0 < p["oracle"]["coverage"] <= oracle["full_coverage"] + 1e-9


def test_paired_difference_is_sac_minus_planner(inspection: dict) -> None:
    p, paired = inspection["planners"], inspection["paired"]
    assert set(paired) == {"nbv", "orbit", "structure_scan", "random", "oracle"}
    for name, d in paired.items():
        assert d["auc_diff"] == pytest.approx(p["sac"]["auc"] - p[name]["auc"])
        lo, hi = d["ci95"]
        assert lo <= d["auc_diff"] <= hi
    assert paired["oracle"]["auc_diff"] < 0  # nothing beats the ceiling
    assert inspection["headroom_auc_to_oracle"]["orbit"] > 0
    v = inspection["bars"]["vs_nbv"]  # the learned planner's bars against the model-based one
    assert v["paired_auc"] == paired["nbv"] and v["auc_ok"] == (paired["nbv"]["ci95"][0] >= -0.01)
    assert v["decision_ok"] == (p["sac"]["decision_ms"] <= 50.0)


def test_nbv_plans_from_its_own_depth_past_the_fixed_patterns(inspection: dict) -> None:
    p = inspection["planners"]
    # the model-based planner finds the courtyard's inner walls that a fixed ring or layer pattern misses
    for name in ("orbit", "structure_scan", "random"):
        assert p["nbv"]["auc"] > p[name]["auc"], name
    paired = inspection["paired_nbv"]["structure_scan"]
    assert paired["auc_diff"] == pytest.approx(p["nbv"]["auc"] - p["structure_scan"]["auc"])
    # its live estimate is scored against the ground truth after the same views
    assert 0.0 <= p["nbv"]["estimate_mae"] < 0.35
    bars = inspection["bars"]["nbv"]
    assert bars["all"]["scenes"] == 1 and bars["all"]["oracle_auc"] == pytest.approx(p["oracle"]["auc"])
    assert bars["all"]["auc_ratio_vs_oracle"] == pytest.approx(p["nbv"]["auc"] / p["oracle"]["auc"])
    assert bars["decision_ok"] == (p["nbv"]["decision_ms"] <= 200.0)


def test_thesis_mode_saturates_where_inspection_separates(tmp_path: Path) -> None:
    res = run(quick=True, meshes=[_u_building(tmp_path / "u.ply")], out_dir=tmp_path / "out",
              options={"mode": "thesis", "budget": "6", "points": "1500", "samples": "1200", "full_views": "24",
                       "planners": "orbit,oracle,full"})
    assert res["mode"] == "thesis" and "chamfer_wins_vs_orbit_and_random" in res["bars"]
    orbit = res["per_scene"]["u"]["orbit"]
    # from the full-frame shell six orbit views already see nearly all the full scan sees: nothing to plan
    assert orbit["curve"][-1] >= 0.85 * orbit["full_coverage"]


def test_curve_figures_thresholds_and_paths() -> None:
    f = curve_figures([0.2, 0.5, 0.86, 0.95, 0.96], [0.0, 10.0, 5.0, 7.0, 1.0], budget=6, full_coverage=1.0)
    assert f["auc"] == pytest.approx((0.2 + 0.5 + 0.86 + 0.95 + 0.96 + 0.96) / 6)  # held after the last view
    assert f["views_to_90"] == 4 and f["path_to_90_m"] == pytest.approx(22.0)
    assert f["views_to_95"] == 4 and f["coverage_at"] == {"5": pytest.approx(0.96)}
    never = curve_figures([0.1, 0.2], [0.0, 3.0], budget=2, full_coverage=0.5)
    assert never["views_to_95"] is None and never["path_to_95_m"] is None
    b = paired_bootstrap([0.5, 0.6, 0.7, 0.55], [0.4, 0.45, 0.5, 0.5])
    assert b["auc_diff"] == pytest.approx(0.125) and 0 < b["ci95"][0] <= 0.125 <= b["ci95"][1]


def test_oracle_greedy_set_cover_and_refuses_without_ground_truth() -> None:
    ctx = PlanContext(center=np.zeros(3), target_bbox=np.array([[-1, -1, 0], [1, 1, 2.0]]), r_min=10, r_max=20,
                      budget_views=2)
    cands = [Viewpoint(15, a, math.radians(30)) for a in (2.8, 1.0, 1.5, 3.0)]
    covers = np.array([[1, 1, 0, 0, 0, 0], [0, 0, 1, 1, 1, 0], [1, 1, 1, 0, 0, 0], [0, 0, 0, 0, 1, 1]], bool)
    p = make_planner("oracle", ctx, candidates=cands, covers=covers)
    assert p.initial_views() == []
    assert p.next_view().azimuth == pytest.approx(1.0)  # 3 new samples
    assert p.next_view().azimuth == pytest.approx(1.5)  # 2 new samples each for 2.8 and 1.5: the shorter leg
    assert p.next_view() is None
    with pytest.raises(ValueError, match="ground truth"):
        make_planner("oracle", ctx)


def test_the_full_scan_alone_runs_to_its_figures(tmp_path: Path) -> None:
    """`--set planners=full` plans no views to draw and no curve: it reports the full scan instead of crashing
    after the scan (it did, in the trajectory figure, after ~10 minutes of a six-family run)."""
    res = run(quick=True, meshes=[_u_building(tmp_path / "u.ply")], out_dir=tmp_path / "out",
              options={"budget": "5", "points": "800", "samples": "600", "planners": "full", "mode": "thesis"})
    assert list(res["planners"]) == ["full"] and res["planners"]["full"]["coverage"] > 0.5
    assert res["pngs"]["coverage_vs_views"] is None and res["pngs"]["trajectories"] == []


def test_scene_list_flies_validation_worlds_from_another_seed_base() -> None:
    from planner.benchmarks.planner import scene_list

    bench = scene_list({"scenes": "tavern,grove", "seeds": "2"}, False, "inspection", [])
    assert bench == [("tavern", 1000), ("grove", 1001), ("tavern", 1100), ("grove", 1101)]
    val = scene_list({"scenes": "tavern,grove", "seeds": "2", "seed_base": "3000"}, False, "inspection", [])
    assert val == [("tavern", 3000), ("grove", 3001), ("tavern", 3100), ("grove", 3101)]


def test_planner_variants_parse_and_refuse_a_malformed_option() -> None:
    from planner.benchmarks.options import PlannerOptions
    from planner.benchmarks.planner_scene import planner_variant

    assert planner_variant("nbv") == ("nbv", {})
    assert planner_variant("nbv:travel_weight=0.4:initial=1") == ("nbv", {"travel_weight": "0.4", "initial": "1"})
    with pytest.raises(ValueError, match="KEY=VALUE"):
        planner_variant("nbv:travel_weight")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        PlannerOptions.parse({"planners": "nbv,nbv:=3"})
    # a validation base must stay clear of the training worlds (5000+)
    with pytest.raises(ValueError, match="training worlds"):
        PlannerOptions.parse({"seed_base": "4900"})
    assert PlannerOptions.parse({"seed_base": "3000"}).seed_base == 3000


def test_a_planner_variant_flies_with_its_options_beside_the_plain_one(tmp_path: Path) -> None:
    res = run(quick=True, meshes=[_u_building(tmp_path / "u.ply")], out_dir=tmp_path / "out",
              options={"budget": "6", "points": "1000", "samples": "800", "planners": "nbv,nbv:travel_weight=3"})
    scene = res["per_scene"]["u"]
    assert set(res["planners"]) == {"nbv", "nbv:travel_weight=3"}
    # a heavy travel cost keeps each leg short: the variant flies its own choices, not the plain planner's
    assert scene["nbv:travel_weight=3"]["path_m"] < scene["nbv"]["path_m"]
    d, p = res["paired_nbv"]["nbv:travel_weight=3"], res["planners"]
    assert d["auc_diff"] == pytest.approx(p["nbv"]["auc"] - p["nbv:travel_weight=3"]["auc"])  # nbv − the variant
