"""Training objectives of thesis §3.3.4: depth consistency (eq. 3.1, RMSE over pixels with ground truth),
smoothness (eq. 3.2, L1 of second derivatives of the prediction), and detection (eq. 3.3-3.7: torchvision's
RPN objectness BCE + box smooth-L1 and Fast R-CNN softmax CE + box smooth-L1, summed with weight λ)."""

from __future__ import annotations

import torch
from torch import Tensor

from perception.train_spec import LossWeights

RPN_KEYS = ("loss_objectness", "loss_rpn_box_reg")
ROI_KEYS = ("loss_classifier", "loss_box_reg")


def depth_consistency(pred: Tensor, gt: Tensor) -> Tensor:
    """eq. 3.1: RMSE over pixels with a ground-truth return (gt > 0); pixels without one are not supervised."""
    valid = gt > 0
    if not bool(valid.any()):
        return pred.sum() * 0.0
    return torch.sqrt(((pred - gt)[valid] ** 2).mean() + 1e-8)


def smoothness(pred: Tensor, scale: float = 1.0) -> Tensor:
    """eq. 3.2: mean |∂²x| + |∂²y| of the predicted depth (in units of ``scale`` metres)."""
    p = pred / scale
    dxx = p[..., :, 2:] - 2 * p[..., :, 1:-1] + p[..., :, :-2]
    dyy = p[..., 2:, :] - 2 * p[..., 1:-1, :] + p[..., :-2, :]
    return dxx.abs().mean() + dyy.abs().mean()


def detection_loss(det_losses: dict[str, Tensor], lam: float = 1.0) -> Tensor:
    """eq. 3.3: l_proposal + λ l_final, each the sum of its classification and regression terms."""
    if not det_losses:
        raise ValueError("no detection losses: the detector ran without targets or in eval mode")
    proposal = sum(det_losses[k] for k in RPN_KEYS)
    final = sum(det_losses[k] for k in ROI_KEYS)
    return proposal + lam * final


def total_loss(out: dict, gt_depth: Tensor, depth_scale_m: float,
               w: LossWeights = LossWeights()) -> tuple[Tensor, dict[str, float]]:
    """Weighted sum of the terms; returns the loss and its parts (floats, for the metrics log)."""
    pred = out["depth"]
    l_depth = depth_consistency(pred, gt_depth)
    l_smooth = smoothness(pred, depth_scale_m)
    loss = l_depth + w.smooth * l_smooth
    parts = {"depth_rmse": float(l_depth.detach()), "smooth": float(l_smooth.detach())}
    if out.get("det_losses"):
        l_det = detection_loss(out["det_losses"], w.lam)
        loss = loss + w.detection * l_det
        parts["detection"] = float(l_det.detach())
        parts.update({k: float(v.detach()) for k, v in out["det_losses"].items()})
    parts["total"] = float(loss.detach())
    return loss, parts
