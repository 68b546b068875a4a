"""Depth calibration of a trained network: the median of (prediction − truth) as a function of the predicted
depth, fitted on the training frames and subtracted from every prediction.

Why: the 20-epoch net predicts too far by a depth-dependent offset on its own training frames — on all pixels
+0.2 m below 15 m, +0.09 m at 20–40 m, +0.03 m at 50–60 m; on the annotated structures' pixels +0.13 to +0.25 m
at every depth (deterministic and MC-dropout passes alike, docs/perception.md) — most likely the gap between
training-mode BatchNorm on batches of two and its running statistics at inference. An offset that size is half
the TSDF's coverage tolerance (2 voxels) on the planner's views, and the same on every view, so fusing more
views does not average it away. The median keeps the silhouette pixels (errors of metres either way) from
deciding the offset of the surfaces.

Two fits are kept with the weights: ``structure`` (annotated-object pixels: what a mission reconstructs, the
default everywhere) and ``scene`` (every supervised pixel); ``Perceptor(calibration=…)`` picks one or ``none``.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

BIN_M = 5.0  # width of the predicted-depth bins
MAX_M = 65.0  # the sensor's range; beyond, the last bin's offset holds
GT_MARGIN_M = 10.0  # truths this far beyond MAX_M still count: cutting at MAX_M would bias the last bins low
MIN_PIXELS = 2000  # a bin with fewer supervised pixels is left out (its neighbours' offsets are interpolated)
MIN_STRUCTURE_PIXELS = 500  # structures fill ~12 % of a frame
KINDS = ("structure", "scene")


@dataclass(frozen=True)
class DepthCalibration:
    knots_m: tuple[float, ...]  # predicted depths (bin centres)
    offsets_m: tuple[float, ...]  # median prediction − truth at each knot
    pixels: int = 0  # supervised pixels the fit saw
    frames: int = 0

    def apply(self, depth: np.ndarray) -> np.ndarray:
        """``depth`` − offset(depth), linear between knots, constant beyond; 0 (no return) stays 0 and nothing
        is pushed to or behind the camera."""
        d = np.asarray(depth, np.float32)
        if not self.knots_m:
            return d
        corr = np.interp(d, self.knots_m, self.offsets_m).astype(np.float32)
        return np.where(d > 0, np.maximum(d - corr, np.float32(0.05) * d), d).astype(np.float32)

    def to_dict(self) -> dict:
        return {"knots_m": list(self.knots_m), "offsets_m": list(self.offsets_m), "pixels": self.pixels,
                "frames": self.frames, "statistic": "median(prediction - truth) per predicted-depth bin"}

    @classmethod
    def from_dict(cls, d: dict | None) -> DepthCalibration | None:
        if not d:
            return None
        knots, offs = tuple(float(x) for x in d["knots_m"]), tuple(float(x) for x in d["offsets_m"])
        if len(knots) != len(offs) or any(b <= a for a, b in zip(knots, knots[1:], strict=False)):
            raise ValueError("a depth calibration needs as many offsets as knots, knots strictly increasing")
        return cls(knots, offs, int(d.get("pixels", 0)), int(d.get("frames", 0)))


class CalibrationFit:
    """Accumulates (prediction − truth) per predicted-depth bin; ``result()`` is the fitted calibration."""

    def __init__(self, bin_m: float = BIN_M, max_m: float = MAX_M, min_pixels: int = MIN_PIXELS):
        self.edges = np.append(np.arange(0.0, max_m, bin_m), max_m)
        self.max_m, self.min_pixels = float(max_m), int(min_pixels)
        self.parts: list[list[np.ndarray]] = [[] for _ in range(len(self.edges) - 1)]
        self.frames = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Pixels with a prediction in (0, max_m], a truth (≤ max_m + GT_MARGIN_M) and, given a ``mask``, in it."""
        p, g = np.asarray(pred, np.float32), np.asarray(gt, np.float32)
        if p.shape != g.shape or (mask is not None and np.shape(mask) != p.shape):
            raise ValueError(f"prediction {p.shape}, truth {g.shape} and mask must have one shape")
        v = (g > 0) & (g <= self.max_m + GT_MARGIN_M) & (p > 0) & (p <= self.max_m)
        if mask is not None:
            v &= np.asarray(mask, bool)
        pv, ev = p[v], p[v] - g[v]
        idx = np.minimum(np.digitize(pv, self.edges) - 1, len(self.parts) - 1)
        for k in np.unique(idx):
            self.parts[k].append(ev[idx == k])
        self.frames += 1

    def result(self) -> DepthCalibration:
        """Raises ValueError when no bin has ``min_pixels``."""
        knots, offs, n = [], [], 0
        for k, chunks in enumerate(self.parts):
            e = np.concatenate(chunks) if chunks else np.zeros(0, np.float32)
            if len(e) >= self.min_pixels:
                knots.append(float(0.5 * (self.edges[k] + self.edges[k + 1])))
                offs.append(float(np.median(e)))
                n += len(e)
        if not knots:
            raise ValueError(f"no predicted-depth bin has {self.min_pixels} supervised pixels: too few frames "
                             "to calibrate")
        return DepthCalibration(tuple(knots), tuple(offs), n, self.frames)


def fit_calibration(pairs: Iterable[tuple[np.ndarray, np.ndarray]], bin_m: float = BIN_M, max_m: float = MAX_M,
                    min_pixels: int = MIN_PIXELS) -> DepthCalibration:
    """Fits the offsets on (predicted depth, ground-truth depth) pairs (see :meth:`CalibrationFit.add`)."""
    fit = CalibrationFit(bin_m, max_m, min_pixels)
    for pred, gt in pairs:
        fit.add(pred, gt)
    return fit.result()


def calibrate_frames(perceptor, frames: Iterable) -> dict[str, DepthCalibration]:
    """Both fits (``structure``, ``scene``) of ``perceptor``'s deterministic depth on ``frames`` (conventions
    Frames with dense depth and a class map). ``perceptor`` must be uncalibrated (``calibration="none"``). A kind
    whose pixels fill no bin (toy data) is left out of the result."""
    from perception.data import object_mask

    if getattr(perceptor, "calibration", None) is not None:
        raise ValueError("calibrate an uncalibrated Perceptor (calibration='none'): offsets fitted on top of "
                         "another calibration would not be those of the network")
    fits = {"structure": CalibrationFit(min_pixels=MIN_STRUCTURE_PIXELS), "scene": CalibrationFit()}
    for f in frames:
        if f.depth is None or f.sparse_depth is None:
            raise ValueError("calibration frames need sparse and dense depth")
        p = perceptor.predict(f.rgb, f.sparse_depth, f.intrinsics, detect=False)
        # the network's own depth: what a calibration is applied to (before the edge refinement)
        pred = p.depth if p.raw_depth is None else p.raw_depth
        fits["scene"].add(pred, f.depth)
        fits["structure"].add(pred, f.depth, object_mask(f))
    out = {}
    for k, fit in fits.items():
        try:
            out[k] = fit.result()
        except ValueError:
            continue
    return out
