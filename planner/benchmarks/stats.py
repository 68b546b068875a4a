"""Coverage-curve figures and paired statistics of the planner benchmark.

``auc`` is the mean coverage over views 1..B (GenNBV's area under the coverage curve; a mission that stopped
early keeps its last coverage for the views it did not fly); ``views_to``/``path_to`` are the views and the
flight distance a planner needed to reach a share of the full scan's coverage (Scan-RL's steps and distance to
a coverage threshold), ``None`` when it never got there. ``paired`` compares sac with each planner on the same
scenes and seeds: the mean AUC difference and its 95 % bootstrap interval over the (scene, seed) pairs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

COVERAGE_AT = (5, 10, 15, 30)
THRESHOLDS = {"95": 0.95, "90": 0.90}


def padded(curve: Sequence[float], budget: int) -> np.ndarray:
    """The curve over views 1..budget; a shorter mission holds its last value, an empty one is 0."""
    c = np.asarray(curve, np.float64)[:budget]
    if len(c) == 0:
        return np.zeros(budget)
    return np.concatenate([c, np.full(budget - len(c), c[-1])])


def curve_figures(curve: Sequence[float], legs_m: Sequence[float], budget: int, full_coverage: float) -> dict:
    """auc, coverage_at, views_to_{95,90} and path_to_{95,90}_m of one mission. ``legs_m[i]`` is the flight
    distance to view i (0 for the first)."""
    c = padded(curve, budget)
    out: dict = {"auc": float(c.mean()),
                 "coverage_at": {str(k): float(c[k - 1]) for k in COVERAGE_AT if k <= budget}}
    flown = np.asarray(curve, np.float64)
    path = np.cumsum(np.asarray(legs_m, np.float64))
    for key, frac in THRESHOLDS.items():
        hit = np.flatnonzero(flown >= frac * full_coverage - 1e-12) if full_coverage > 0 else np.zeros(0, int)
        out[f"views_to_{key}"] = int(hit[0] + 1) if len(hit) else None
        out[f"path_to_{key}_m"] = float(path[hit[0]]) if len(hit) else None
    return out


def mean_figures(rows: Sequence[Mapping]) -> dict:
    """Means of curve figures over missions; a threshold figure is averaged over the missions that reached it,
    and ``reached_{95,90}`` says in how many that was (``None`` when none did)."""
    out: dict = {"auc": float(np.mean([r["auc"] for r in rows]))}
    keys = rows[0]["coverage_at"].keys() if rows else []
    out["coverage_at"] = {k: float(np.mean([r["coverage_at"][k] for r in rows])) for k in keys}
    for key in THRESHOLDS:
        for f in (f"views_to_{key}", f"path_to_{key}_m"):
            vals = [r[f] for r in rows if r[f] is not None]
            out[f] = float(np.mean(vals)) if vals else None
        out[f"reached_{key}"] = sum(r[f"views_to_{key}"] is not None for r in rows)
    return out


def paired_bootstrap(a: Sequence[float], b: Sequence[float], n_boot: int = 2000, seed: int = 0) -> dict:
    """Mean of a − b over paired missions and its 95 % percentile-bootstrap interval."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    if len(d) == 0:
        return {"auc_diff": None, "ci95": [None, None], "n": 0}
    rng = np.random.default_rng(seed)
    boots = d[rng.integers(0, len(d), size=(n_boot, len(d)))].mean(axis=1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return {"auc_diff": float(d.mean()), "ci95": [float(lo), float(hi)], "n": int(len(d))}


def paired_vs(per_mission: Mapping[str, Mapping[str, float]], ref: str = "sac") -> dict:
    """{planner: paired_bootstrap(ref's AUC, planner's AUC)} over the missions both flew."""
    out = {}
    if ref not in per_mission:
        return out
    for name, aucs in per_mission.items():
        if name == ref:
            continue
        keys = sorted(set(aucs) & set(per_mission[ref]))
        out[name] = paired_bootstrap([per_mission[ref][k] for k in keys], [aucs[k] for k in keys])
    return out
