"""Planner figures: 3D trajectories over the target, coverage-vs-views curves, per-view BoV dissimilarity (Fig.
4.5 style: each keypoint of a view drawn at its place, coloured by its dissimilarity to the vocabulary)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def trajectories_png(path: Path, surface_points: np.ndarray, center: np.ndarray,
                     runs: Mapping[str, np.ndarray], title: str = "") -> Path:
    """One 3D panel per planner: the target's surface points and the camera positions in flight order."""
    n = len(runs)
    if n == 0:
        raise ValueError("trajectories_png needs at least one run to draw")
    plt = _plt()
    cols = min(4, n)
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(4.2 * cols, 4.0 * rows))
    pts = surface_points[np.random.default_rng(0).choice(len(surface_points), min(3000, len(surface_points)),
                                                         replace=False)] if len(surface_points) else surface_points
    stacks = [p for p in runs.values() if len(p)] + ([pts] if len(pts) else [])
    all_pos = np.concatenate(stacks) if stacks else np.zeros((1, 3))
    lim_lo, lim_hi = all_pos.min(axis=0), all_pos.max(axis=0)
    half = 0.5 * float(np.max(lim_hi - lim_lo))
    mid = 0.5 * (lim_lo + lim_hi)
    for i, (name, pos) in enumerate(runs.items()):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        if len(pts):
            ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=0.3, c="0.45", alpha=0.5)
        if len(pos):
            dense = len(pos) > 60
            ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], "-", lw=0.6 if dense else 1.2, c="tab:blue")
            ax.scatter(pos[:, 0], pos[:, 1], pos[:, 2], s=4 if dense else 14, c=np.arange(len(pos)),
                       cmap="viridis")
            ax.scatter(*pos[0], s=40, c="tab:red", marker="^")
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_zlim(max(0.0, mid[2] - half), mid[2] + half)
        ax.set_title(f"{name} ({len(pos)} views)", fontsize=9)
        ax.tick_params(labelsize=6)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def coverage_curves_png(path: Path, curves: Mapping[str, Sequence[tuple[int, float]]], title: str = "") -> Path:
    """Coverage against the number of views flown, one line per planner (x log-scaled when full is present)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for name, pts in curves.items():
        if not pts:
            continue
        xs, ys = zip(*sorted(pts), strict=True)
        ax.plot(xs, ys, "o-" if name != "full" else "s--", label=name, ms=4)
    if any(max((x for x, _ in p), default=0) > 60 for p in curves.values()):
        ax.set_xscale("log")
    ax.set_xlabel("views flown")
    ax.set_ylabel("coverage (fraction of visible reference surface)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def dissimilarity_png(path: Path, views: Sequence[dict], title: str = "") -> Path:
    """Per view (dicts with ``rgb``, ``keypoints`` N×2, ``dissimilarity`` N, ``label``): the image with its
    keypoints coloured by 1 − max cos to the vocabulary of its range (brighter red = less familiar)."""
    plt = _plt()
    n = len(views)
    cols = min(5, max(1, n))
    rows = int(np.ceil(n / cols)) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.1 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, v in zip(axes.ravel(), views, strict=False):
        ax.imshow(v["rgb"])
        kp, d = np.asarray(v["keypoints"]), np.asarray(v["dissimilarity"])
        if len(kp) and len(kp) == len(d):
            ax.scatter(kp[:, 0], kp[:, 1], c=d, cmap="Reds", vmin=0.0, vmax=max(0.5, float(d.max())), s=6)
        ax.set_title(v.get("label", ""), fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def training_curve_png(path: Path, curve_csv: Path, title: str = "", baseline_csv: Path | None = None,
                       baseline_label: str = "") -> Path:
    """A set-cover training run's curve.csv: the training episodes' coverage after the budget and the
    deterministic policy's on the held-out worlds; ``baseline_csv`` adds another run's held-out curve."""
    import csv

    def read(p: Path) -> tuple[list[tuple[int, float]], list[tuple[int, float]]]:
        ep, ev = [], []
        with Path(p).open() as f:
            for row in csv.DictReader(f):
                ep.append((int(row["steps"]), float(row["ep_coverage"])))
                if row.get("eval_coverage"):
                    ev.append((int(row["steps"]), float(row["eval_coverage"])))
        return ep, ev

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.4))
    ep, ev = read(curve_csv)
    ax.plot(*zip(*ep, strict=True), "-", label="training episodes (coverage after the budget)")
    ax.plot(*zip(*ev, strict=True), "o-", label="held-out worlds (the benchmark's seeds)")
    if baseline_csv is not None:
        _, bev = read(baseline_csv)
        ax.plot(*zip(*bev, strict=True), "s--", ms=4, alpha=0.7, label=baseline_label or "baseline, held-out")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("coverage at the GSD")
    ax.set_ylim(0, 0.8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
