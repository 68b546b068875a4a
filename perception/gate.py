"""Which pixels of a *completed* depth map are evidence about the target, and how much.

Completing a 0.7 % sparse sensor fills every pixel, and TSDF fusion of every filled pixel falls apart as views
are added: each view's errors (≈ 1 m RMSE) land at different places and pile up as floaters. A pixel is fused
only where the completion is believable, each test measured on its own in docs/reconstruction.md:

- **range**: its depth lies within the target's bounding sphere seen from the camera (camera → centre
  distance ± the box's half diagonal): what completion fills in front of or behind the target (far ground,
  sky extrapolated from the last returns) is not evidence about it;
- **support**: it is within ``support_px`` pixels of a sensor return — far from every return (sky, far
  background, big holes) the network extrapolates;
- **edges**: it is not at a depth discontinuity (local depth range over a ``edge_px`` window above
  ``edge_rel`` × depth): completion blends foreground and background there, the classic flying pixels.
  ``edge_mode="near"`` drops only what lies more than ``edge_rel`` × depth behind the nearest depth in its
  window (the blend and the far side), keeping the near side — the target's silhouette — that "range" drops too;
- **sigma**: its MC-dropout standard deviation is at most ``sigma_rel`` × depth;
- **support across views** (at extraction, not per pixel): a voxel is kept only if its fused weight is at least
  ``weight_per_view`` × the number of frames fused (never below the fusion's floor of 0.5). The floaters left by
  a long scan are surfaces one view put there at low confidence and no other view confirmed; a short mission's
  surfaces are often seen once, so the bar rises with the number of views (at 0.02 it starts to bite above 25).

The kept pixels carry a confidence in (0, 1] (1 − σ / (``sigma_rel`` · depth), floored at ``min_conf``; with
``support_weight`` also × (1 − distance to the nearest return / ``support_px``)), which
:class:`perception.tsdf.TSDFFusion` turns into integer TSDF weights.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import cv2
import numpy as np

from conventions.camera import Intrinsics


@dataclass(frozen=True)
class CompletionGate:
    range_margin_rel: float | None = 0.0  # None: off; else the sphere's radius grown by this fraction
    support_px: float | None = 8.0
    edge_rel: float | None = 0.1  # near mode; tuned on the shipped net (docs/reconstruction.md)
    edge_px: int = 5
    edge_mode: str = "near"  # range: drop both sides of a discontinuity; near: keep the pixels on its near side
    sigma_rel: float | None = 0.006  # σ/d on the tavern scan: median 0.0026, p90 0.0077 (T = 4)
    min_conf: float = 0.2
    weight_levels: int = 3  # confidence → TSDF weight 1 … levels; 1 = unweighted
    support_weight: bool = True  # confidence also falls with the distance to the nearest return (× 1 − dist/support_px)
    weight_per_view: float | None = 0.02  # extraction threshold = this × frames fused (None: the fusion's 0.5)

    def with_(self, **kw) -> CompletionGate:
        return replace(self, **kw)

    def to_dict(self) -> dict:
        return asdict(self)


def gate_from_options(options: dict[str, str], base: CompletionGate | None = None) -> CompletionGate | None:
    """The gate a benchmark's ``--set`` options ask for: ``gate=off`` → None (fuse the completion as it comes),
    else ``base`` (DEFAULT_GATE) with each ``gate.FIELD=VALUE`` applied (``none`` turns a test off), so a
    gate can be tried without editing code. Raises ValueError naming an unknown field or a bad value."""
    if str(options.get("gate", "on")).lower() in ("off", "0", "no", "false"):
        return None
    g = base or DEFAULT_GATE
    types = {f.name: f.type for f in fields(CompletionGate)}
    kw: dict = {}
    for key, raw in options.items():
        if not key.startswith("gate."):
            continue
        name, text = key[5:], str(raw).strip()
        if name not in types:
            raise ValueError(f"--set {key}: CompletionGate has no field {name!r} (fields: {', '.join(types)})")
        t = str(types[name])
        try:
            if text.lower() == "none" and "None" in t:
                kw[name] = None
            elif t.startswith("bool"):
                if text.lower() not in ("1", "0", "true", "false", "yes", "no", "on", "off"):
                    raise ValueError(text)
                kw[name] = text.lower() in ("1", "true", "yes", "on")
            elif t.startswith("int"):
                kw[name] = int(text)
            elif t.startswith("float"):
                kw[name] = float(text)
            else:
                kw[name] = text
        except ValueError:
            raise ValueError(f"--set {key}={raw}: expected {t}") from None
    out = g.with_(**kw)
    if out.edge_mode not in ("range", "near"):
        raise ValueError(f"--set gate.edge_mode={out.edge_mode}: expected range or near")
    return out


NO_GATE = CompletionGate(range_margin_rel=None, support_px=None, edge_rel=None, sigma_rel=None, weight_levels=1,
                         weight_per_view=None)
DEFAULT_GATE = CompletionGate()


def weight_per_frame(gate: CompletionGate | None) -> float:
    """What :class:`perception.tsdf.TSDFFusion` takes as ``weight_per_frame`` for completions fused through
    ``gate`` (0 = the fusion's fixed threshold)."""
    return 0.0 if gate is None or gate.weight_per_view is None else float(gate.weight_per_view)


def gate_completed(depth: np.ndarray, pose: np.ndarray, intrinsics: Intrinsics, bbox: np.ndarray,
                   sigma: np.ndarray | None = None, sparse: np.ndarray | None = None,
                   gate: CompletionGate = DEFAULT_GATE) -> tuple[np.ndarray, np.ndarray]:
    """(depth with the rejected pixels set to 0, confidence in [0, 1] per pixel; 0 where rejected).
    ``sigma`` (MC-dropout std, metres) and ``sparse`` (the sensor's returns) are needed only by their tests;
    a test whose input is missing is skipped."""
    d = np.nan_to_num(np.asarray(depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise ValueError(f"depth is {d.shape}, intrinsics say {(intrinsics.height, intrinsics.width)}")
    keep = d > 0
    support_conf = None
    if gate.range_margin_rel is not None:
        b = np.asarray(bbox, np.float64).reshape(2, 3)
        centre = b.mean(axis=0)
        dist = float(np.linalg.norm(np.asarray(pose, np.float64)[:3, 3] - centre))
        rad = 0.5 * float(np.linalg.norm(b[1] - b[0])) * (1.0 + gate.range_margin_rel)
        keep &= (d >= dist - rad) & (d <= dist + rad)
    if gate.support_px is not None and sparse is not None:
        no_return = (np.asarray(sparse) <= 0).astype(np.uint8)
        if no_return.all():
            keep[:] = False
        else:
            dist_px = cv2.distanceTransform(no_return, cv2.DIST_L2, 3)
            keep &= dist_px <= gate.support_px
            if gate.support_weight:
                support_conf = np.clip(1.0 - dist_px / max(gate.support_px, 1e-6), gate.min_conf, 1.0)
    if gate.edge_rel is not None:
        k = np.ones((gate.edge_px, gate.edge_px), np.uint8)
        lo = cv2.erode(np.where(d > 0, d, np.float32(1e6)).astype(np.float32), k)
        if gate.edge_mode == "near":
            keep &= (d - lo) <= gate.edge_rel * np.maximum(d, 1e-3)
        elif gate.edge_mode == "range":
            hi = cv2.dilate(np.where(d > 0, d, 0.0).astype(np.float32), k)
            keep &= (hi - lo) <= gate.edge_rel * np.maximum(d, 1e-3)
        else:
            raise ValueError(f"edge_mode must be range or near, got {gate.edge_mode!r}")
    conf = keep.astype(np.float32)
    if gate.sigma_rel is not None and sigma is not None:
        rel = np.asarray(sigma, np.float32) / np.maximum(d, 1e-3)
        keep &= rel <= gate.sigma_rel
        conf = np.where(keep, np.clip(1.0 - rel / gate.sigma_rel, gate.min_conf, 1.0), 0.0).astype(np.float32)
    if support_conf is not None:
        conf = np.where(keep, np.maximum(conf * support_conf, gate.min_conf), 0.0).astype(np.float32)
    return np.where(keep, d, 0.0).astype(np.float32), np.where(keep, conf, 0.0).astype(np.float32)
