"""The planner benchmark's summary: per-planner means, paired differences to sac and to nbv, headroom to the
oracle, the coverage figure, and the bars evaluated (never tuned)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from planner.benchmarks.stats import mean_figures, padded, paired_vs

# the families an orbit cannot inspect (flightsim.scenes.PLANNER_SCENES; imported lazily by callers)
ORBIT_BREAKING = ("courtyard", "cluster", "arcade", "annex_tower", "grove")
BASELINES = ("orbit", "structure_scan", "random", "ig")


def summarise(per_scene: dict, planners: Sequence[str], curves: dict, budget: int, mode: str, depth_mode: str,
              out_dir: Path, keys: Sequence[str]) -> dict:
    from planner.plots import coverage_curves_png

    means: dict[str, dict] = {}
    aucs: dict[str, dict[str, float]] = {}
    for name in planners:
        rows = [per_scene[s][name] for s in per_scene if name in per_scene[s]]
        m = {k: (float(np.mean([r[k] for r in rows if r.get(k) is not None]))
                 if any(r.get(k) is not None for r in rows) else None) for k in keys}
        extra = "fused_coverage" if mode == "inspection" else "visible_coverage"
        vals = [r[extra] for r in rows if r.get(extra) is not None]
        m[extra] = float(np.mean(vals)) if vals else None
        m.update(mean_figures(rows))
        est = [r["estimate_mae"] for r in rows if r.get("estimate_mae") is not None]
        if est:  # a model-based planner's live coverage estimate against the ground truth, per view
            m["estimate_mae"] = float(np.mean(est))
        means[name] = m
        aucs[name] = {s: per_scene[s][name]["auc"] for s in per_scene if name in per_scene[s]}
    headroom = {n: means["oracle"]["auc"] - m["auc"] for n, m in means.items()
                if "oracle" in means and n not in ("oracle", "full")}
    mean_curves = {n: [(k + 1, float(v)) for k, v in enumerate(np.mean([padded(c, budget) for c in cs], axis=0))]
                   for n, cs in curves.items()}
    png = coverage_curves_png(out_dir / "coverage_vs_views.png", mean_curves,
                              title=f"{mode} coverage, mean over {len(per_scene)} scene(s), {depth_mode} depth"
                              ) if any(mean_curves.values()) else None  # `planners=full` alone has no curve
    families = sorted({s.split("#")[0] for s in per_scene})
    return {"budget": budget, "mode": mode, "scenes": list(per_scene), "families": families, "depth": depth_mode,
            "planners": means, "paired": paired_vs(aucs), "paired_nbv": paired_vs(aucs, ref="nbv"),
            "headroom_auc_to_oracle": headroom,
            "per_scene": per_scene, "pngs": {"coverage_vs_views": str(png) if png else None}}


def nbv_bars(result: dict, per_scene: dict) -> dict:
    """The model-based planner's bars, over every scene and over the orbit-breaking families alone: AUC ≥ 0.8×
    the oracle's, the paired AUC difference to structure_scan above 0 at the low end of its 95 % interval,
    0.95× the full scan reached on at least half the scenes, its path there no longer than the oracle's, and a
    decision within 200 ms."""
    from planner.benchmarks.stats import mean_figures, paired_vs

    def on(labels: list[str]) -> dict:
        rows = {n: [per_scene[s][n] for s in labels if n in per_scene[s]] for n in ("nbv", "oracle", "structure_scan")}
        if not rows["nbv"] or not rows["oracle"]:
            return {}
        nbv, oracle = mean_figures(rows["nbv"]), mean_figures(rows["oracle"])
        out: dict[str, Any] = {"scenes": len(rows["nbv"]), "auc": nbv["auc"], "oracle_auc": oracle["auc"],
                               "auc_ratio_vs_oracle": nbv["auc"] / oracle["auc"] if oracle["auc"] else None}
        out["auc_ok"] = out["auc_ratio_vs_oracle"] is not None and out["auc_ratio_vs_oracle"] >= 0.8
        if rows["structure_scan"]:
            p = paired_vs({n: {s: per_scene[s][n]["auc"] for s in labels if n in per_scene[s]}
                           for n in ("nbv", "structure_scan")}, ref="nbv")["structure_scan"]
            out["paired_vs_structure_scan"] = p
            out["paired_ok"] = p["ci95"][0] is not None and p["ci95"][0] > 0
        out["reached_95"] = f"{nbv['reached_95']}/{len(rows['nbv'])}"
        out["reached_ok"] = 2 * nbv["reached_95"] >= len(rows["nbv"])
        out["path_to_95_m"] = {"nbv": nbv["path_to_95_m"], "oracle": oracle["path_to_95_m"]}
        out["path_ok"] = nbv["path_to_95_m"] is not None and (
            oracle["path_to_95_m"] is None or nbv["path_to_95_m"] <= oracle["path_to_95_m"])
        return out

    labels = list(per_scene)
    out = {"all": on(labels), "orbit_breaking": on([s for s in labels if s.split("#")[0] in ORBIT_BREAKING])}
    d = result["planners"].get("nbv", {}).get("decision_ms")
    out["decision_ms"] = d
    out["decision_ok"] = d is not None and d <= 200.0
    out["estimate_mae"] = result["planners"].get("nbv", {}).get("estimate_mae")
    return out


def bars(result: dict, per_scene: dict, mode: str) -> dict:
    means = result["planners"]
    s = means.get("sac")
    out: dict[str, Any] = {}
    if mode == "inspection" and "nbv" in means:
        out["nbv"] = nbv_bars(result, per_scene)
    if mode == "inspection":
        paired = result.get("paired", {})
        lows = {b: paired[b]["ci95"][0] for b in BASELINES if b in paired and paired[b]["ci95"][0] is not None}
        out["auc_ci95_low_vs"] = lows
        out["auc_beats_baselines"] = bool(lows) and all(v > 0 for v in lows.values())
        o = means.get("orbit")
        if s and o:
            sp, op = s.get("path_to_95_m"), o.get("path_to_95_m")
            out["path_to_95_m"] = {"sac": sp, "orbit": op}
            out["path_ok"] = sp is not None and (op is None or sp <= op)
            wins = total = 0
            for label, res in per_scene.items():
                if label.split("#")[0] in ORBIT_BREAKING and "sac" in res and "orbit" in res:
                    total += 1
                    sv, ov = res["sac"]["views_to_95"], res["orbit"]["views_to_95"]
                    wins += sv is not None and (ov is None or sv < ov)
            out["fewer_views_to_95_than_orbit"] = f"{wins}/{total}"
            out["views_ok"] = total > 0 and wins == total
    else:
        f = means.get("full")
        if s and f and s["coverage"] is not None and f["coverage"]:
            out["coverage_ratio_vs_full"] = s["coverage"] / f["coverage"]
            out["coverage_ok"] = out["coverage_ratio_vs_full"] >= 0.95
        wins = 0
        for res in per_scene.values():
            sc = res.get("sac", {}).get("chamfer_m")
            others = [res.get(b, {}).get("chamfer_m") for b in ("orbit", "random")]
            if sc is not None and all(o is not None and sc < o for o in others):
                wins += 1
        out["chamfer_wins_vs_orbit_and_random"] = wins
        out["chamfer_ok"] = wins >= min(4, len(per_scene))
    pn = result.get("paired", {}).get("nbv")  # sac − nbv: the learned planner against the one whose eyes it uses
    if mode == "inspection" and s and pn and pn["ci95"][0] is not None:
        sp, bp = s.get("path_to_95_m"), means["nbv"].get("path_to_95_m")
        out["vs_nbv"] = {"paired_auc": pn, "auc_ok": pn["ci95"][0] >= -0.01, "path_to_95_m": {"sac": sp, "nbv": bp},
                         "path_ok": sp is not None and bp is not None and sp <= 0.85 * bp,
                         "decision_ms": s["decision_ms"], "decision_ok": s["decision_ms"] <= 50.0}
    if s and means.get("ig") and means["ig"]["decision_ms"]:
        out["decision_ratio_vs_ig"] = s["decision_ms"] / means["ig"]["decision_ms"]
        out["decision_ok"] = out["decision_ratio_vs_ig"] <= 0.1
    return out


def dissimilarity_views(run: dict, max_views: int = 10) -> list[dict]:
    """Fig. 4.5-style data: a thesis-default BoV fed the mission's frames in order; for each view after the
    initialisation, its keypoints with 1 − max cos to the vocabulary it falls in, before the update."""
    import cv2

    from planner.bov import BagOfViews

    bov = BagOfViews()
    sift = cv2.SIFT_create(nfeatures=bov.max_features)
    out = []
    for i, (vp, frame) in enumerate(zip(run["views"], run["frames"], strict=True)):
        rgb = frame[2]
        if i >= 5 and len(out) < max_views:
            gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
            kps, _ = sift.detectAndCompute(gray, None)
            d = bov.dissimilarity(rgb, vp)
            kp = np.array([k.pt for k in kps]) if kps else np.zeros((0, 2))
            upd = bov.update(rgb, vp)
            out.append({"rgb": rgb, "keypoints": kp, "dissimilarity": d,
                        "label": f"view {i + 1}: az {math.degrees(vp.azimuth):.0f}° el "
                                 f"{math.degrees(vp.elevation):.0f}°\nmean dissim {float(np.mean(d)) if len(d) else 0:.2f}"
                                 f" reward {upd.reward:.1f}"})
        else:
            bov.update(rgb, vp, force=i < 5)
    return out
