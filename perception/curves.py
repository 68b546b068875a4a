"""Training curves of `uavscan train perception` runs, drawn from their ``metrics.jsonl`` (one PNG)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np


def read_metrics(path: str | Path) -> tuple[list[dict], list[dict]]:
    """(per-step rows, per-epoch rows) of one run's metrics.jsonl; a resumed run's repeated steps (logged
    before a checkpoint was taken, then again after the resume) keep their last value."""
    steps: dict[int, dict] = {}
    epochs: dict[int, dict] = {}
    for line in Path(path).read_text().splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a line cut by a killed run
            continue
        if row.get("epoch_end"):
            epochs[int(row["epoch"])] = row
        elif "step" in row and "final" not in row:
            steps[int(row["step"])] = row
    return [steps[k] for k in sorted(steps)], [epochs[k] for k in sorted(epochs)]


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    if len(y) < k:
        return y
    return np.convolve(y, np.ones(k) / k, mode="valid")


def plot_training(runs: Sequence[tuple[str, str | Path]], out: str | Path, smooth: int = 9) -> Path:
    """One figure: depth RMSE of the training batches (running mean of ``smooth`` logged values, per-epoch
    means as dots) for every (label, metrics.jsonl) run, and the detection loss where a run has one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parsed = [(label, *read_metrics(p)) for label, p in runs]
    has_det = any("detection" in s for _, steps, _ in parsed for s in steps[:1])
    fig, axes = plt.subplots(1, 2 if has_det else 1, figsize=(11 if has_det else 6, 4), squeeze=False)
    ax_d = axes[0][0]
    for label, steps, epochs in parsed:
        if not steps:
            continue
        x = np.array([s["step"] for s in steps], float)
        y = np.array([s["depth_rmse"] for s in steps], float)
        ys = _smooth(y, smooth)
        (line,) = ax_d.plot(x[len(x) - len(ys):], ys, lw=1.2, label=f"{label} (running mean)")
        if epochs:
            ax_d.plot([e["step"] for e in epochs], [e["mean_depth_rmse"] for e in epochs], "o", ms=3,
                      color=line.get_color(), label=f"{label}, epoch mean")
        if has_det and "detection" in steps[0]:
            yd = _smooth(np.array([s.get("detection", np.nan) for s in steps], float), smooth)
            axes[0][1].plot(x[len(x) - len(yd):], yd, lw=1.2, color=line.get_color(), label=label)
    ax_d.set(xlabel="step", ylabel="depth RMSE of the batch (m)", title="depth completion (training frames)")
    ax_d.grid(alpha=0.3)
    ax_d.legend(fontsize=8)
    if has_det:
        axes[0][1].set(xlabel="step", ylabel="detection loss", title="detection (training frames)", yscale="log")
        axes[0][1].grid(alpha=0.3)
        axes[0][1].legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
