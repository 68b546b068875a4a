"""Evaluation metrics: depth RMSE/MAE over pixels with ground truth (optionally only annotated-object pixels)
and VOC-style average precision at IoU 0.5 (all-point interpolation, as in VOC 2010+), written here because
torchmetrics is not a dependency."""

from __future__ import annotations

import math

import numpy as np
import torch
from torchvision.ops import box_iou


class DepthAccumulator:
    def __init__(self) -> None:
        self.sq = 0.0
        self.ab = 0.0
        self.n = 0

    def add(self, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None) -> None:
        valid = gt > 0
        if mask is not None:
            valid &= mask
        e = (np.asarray(pred, np.float64) - gt)[valid]
        self.sq += float((e * e).sum())
        self.ab += float(np.abs(e).sum())
        self.n += int(valid.sum())

    @property
    def rmse(self) -> float:
        return math.sqrt(self.sq / self.n) if self.n else float("nan")

    @property
    def mae(self) -> float:
        return self.ab / self.n if self.n else float("nan")


class DetectionAccumulator:
    """Collects per-image detections and ground truth; ``map`` computes AP per class at an IoU threshold."""

    def __init__(self) -> None:
        self.dets: list[tuple[int, int, float, np.ndarray]] = []  # (image, class, score, box)
        self.gts: list[tuple[np.ndarray, np.ndarray]] = []  # per image: (boxes N×4, labels N)

    def add(self, boxes: np.ndarray, labels: np.ndarray, scores: np.ndarray,
            gt_boxes: np.ndarray, gt_labels: np.ndarray) -> None:
        img = len(self.gts)
        self.gts.append((np.asarray(gt_boxes, np.float64).reshape(-1, 4), np.asarray(gt_labels, np.int64)))
        for b, c, s in zip(np.asarray(boxes).reshape(-1, 4), labels, scores, strict=True):
            self.dets.append((img, int(c), float(s), np.asarray(b, np.float64)))

    def ap(self, cls: int, iou_thr: float = 0.5) -> float | None:
        n_gt = sum(int((lab == cls).sum()) for _, lab in self.gts)
        if n_gt == 0:
            return None
        dets = sorted((d for d in self.dets if d[1] == cls), key=lambda d: -d[2])
        matched = [np.zeros(int((lab == cls).sum()), bool) for _, lab in self.gts]
        tp = np.zeros(len(dets))
        for k, (img, _, _, box) in enumerate(dets):
            gb = self.gts[img][0][self.gts[img][1] == cls]
            if len(gb) == 0:
                continue
            ious = box_iou(torch.as_tensor(box[None]), torch.as_tensor(gb))[0].numpy()
            j = int(ious.argmax())
            if ious[j] >= iou_thr and not matched[img][j]:
                matched[img][j] = True
                tp[k] = 1
        if len(dets) == 0:
            return 0.0
        ctp = np.cumsum(tp)
        recall = ctp / n_gt
        precision = ctp / np.arange(1, len(dets) + 1)
        # all-point interpolation: area under the monotone (right-to-left max) precision envelope
        mrec = np.concatenate([[0.0], recall, [1.0]])
        mpre = np.concatenate([[0.0], precision, [0.0]])
        mpre = np.maximum.accumulate(mpre[::-1])[::-1]
        idx = np.nonzero(mrec[1:] != mrec[:-1])[0]
        return float(((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]).sum())

    def map(self, iou_thr: float = 0.5) -> tuple[float, dict[int, float]]:
        classes = sorted({int(c) for _, lab in self.gts for c in lab})
        per = {c: self.ap(c, iou_thr) for c in classes}
        vals = [v for v in per.values() if v is not None]
        return (float(np.mean(vals)) if vals else float("nan")), per


def evaluate(perceptor, frames, sparse_fn=None, object_variance: bool = False) -> dict:
    """Runs ``perceptor`` (a perception.infer.Perceptor) over frames with ground truth and returns depth RMSE/MAE
    on all pixels with ground truth and on annotated-object pixels, mAP@0.5 (when the model detects), mean
    ms per frame, and — with ``object_variance`` and an MC-sampling perceptor — mean variance on object vs
    other pixels. ``sparse_fn(frame) → sparse`` corrupts the input (robustness study)."""
    from perception.data import frame_targets, object_mask

    allpx, obj = DepthAccumulator(), DepthAccumulator()
    det = DetectionAccumulator()
    ms, var_obj, var_bg, n = [], [0.0, 0], [0.0, 0], 0
    for f in frames:
        sparse = f.sparse_depth if sparse_fn is None else sparse_fn(f)
        p = perceptor.predict(f.rgb, sparse, f.intrinsics)
        ms.append(p.ms)
        m = object_mask(f)
        allpx.add(p.depth, f.depth)
        obj.add(p.depth, f.depth, m)
        gb, gl = frame_targets(f)
        det.add(p.boxes, p.labels, p.scores, gb, gl)
        if object_variance and p.variance is not None:
            valid = f.depth > 0
            var_obj[0] += float(p.variance[m & valid].sum())
            var_obj[1] += int((m & valid).sum())
            var_bg[0] += float(p.variance[~m & valid].sum())
            var_bg[1] += int((~m & valid).sum())
        n += 1
    out = {"frames": n, "rmse_m": allpx.rmse, "mae_m": allpx.mae, "rmse_object_m": obj.rmse,
           "ms_per_frame": float(np.median(ms)) if ms else float("nan")}
    if perceptor.model.detection:
        out["map50"], per = det.map(0.5)
        out["ap50_per_class"] = {int(k): v for k, v in per.items()}
    if object_variance:
        out["var_object_m2"] = var_obj[0] / var_obj[1] if var_obj[1] else float("nan")
        out["var_other_m2"] = var_bg[0] / var_bg[1] if var_bg[1] else float("nan")
    return out
