"""The multi-task network of thesis §3.3: RGB (48 ch) and sparse-depth (16 ch) stems, a shared ResNet encoder,
a transposed-conv decoder with skip connections to dense depth at input size, and a torchvision Faster R-CNN +
FPN fed from the encoder's four ResNet stages (the same parameters serve both tasks: hard sharing).
``detection=False`` builds the single-task twin: the identical network without the detection head.

Inputs are normalised here rather than by torchvision's GeneralizedRCNNTransform: at native size its resize is
an identity, and the encoder has to see the normalised RGB-D tensor itself so both heads share one pass.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork, RPNHead
from torchvision.models.resnet import BasicBlock
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork, LastLevelMaxPool

from perception.models.config import NetConfig, get_config

RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
PAD_MULTIPLE = 64  # deepest encoder/FPN level is at most stride 64: padding keeps every stride exact


def _conv_bn_relu(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _res_stage(cin: int, cout: int, blocks: int, stride: int) -> nn.Sequential:
    down = None
    if stride != 1 or cin != cout:
        down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
    layers = [BasicBlock(cin, cout, stride, down)] + [BasicBlock(cout, cout) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class Encoder(nn.Module):
    """Two stems → concat → (max-pool) → four ResNet stages → a stride-2 bottleneck conv.
    Returns the six feature maps e0..e5 (e0 = concatenated stems, e1..e4 = ResNet stages, e5 = bottleneck)."""

    def __init__(self, cfg: NetConfig, depth_inputs: int):
        super().__init__()
        self.rgb_stem = _conv_bn_relu(3, cfg.rgb_channels, cfg.stem_stride)
        self.depth_stem = _conv_bn_relu(depth_inputs, cfg.depth_channels, cfg.stem_stride)
        c0 = cfg.rgb_channels + cfg.depth_channels
        self.pool = nn.MaxPool2d(3, 2, 1) if cfg.stem_pool else nn.Identity()
        stages, cin = [], c0
        for i, (w, b) in enumerate(zip(cfg.widths, cfg.blocks, strict=True)):
            stages.append(_res_stage(cin, w, b, 1 if i == 0 else 2))
            cin = w
        self.stages = nn.ModuleList(stages)
        self.bottleneck = _conv_bn_relu(cin, cfg.bottleneck, 2)
        self.channels = [c0, *cfg.widths, cfg.bottleneck]
        s0 = cfg.stem_stride
        s1 = s0 * (2 if cfg.stem_pool else 1)
        self.strides = [s0, s1, s1 * 2, s1 * 4, s1 * 8, s1 * 16]

    def forward(self, x: Tensor) -> list[Tensor]:
        e0 = torch.cat([self.rgb_stem(x[:, :3]), self.depth_stem(x[:, 3:])], dim=1)
        feats = [e0]
        h = self.pool(e0)
        for st in self.stages:
            h = st(h)
            feats.append(h)
        feats.append(self.bottleneck(h))
        return feats


class Decoder(nn.Module):
    """Five transposed convs, each followed by concatenation with the encoder level of matching stride, then a
    last transposed conv to one channel at input resolution."""

    def __init__(self, cfg: NetConfig, enc_channels: list[int], enc_strides: list[int]):
        super().__init__()
        if len(cfg.decoder) != 5:
            raise ValueError(f"decoder needs five widths, got {cfg.decoder}")
        ups, cin = [], enc_channels[5]
        for k, cout in enumerate(cfg.decoder):
            lvl, skip = 5 - k, 4 - k
            s = enc_strides[lvl] // enc_strides[skip]
            ups.append(nn.Sequential(
                nn.ConvTranspose2d(cin, cout, 3, s, 1, output_padding=s - 1, bias=False),
                nn.BatchNorm2d(cout), nn.ReLU(inplace=True), nn.Dropout2d(cfg.dropout),
            ))
            cin = cout + enc_channels[skip]
        self.ups = nn.ModuleList(ups)
        s0 = enc_strides[0]
        self.final = nn.ConvTranspose2d(cin, 1, 3, s0, 1, output_padding=s0 - 1)
        if cfg.prefill != "none":  # start as the identity over the classical fill, not as noise
            nn.init.zeros_(self.final.weight)
            nn.init.zeros_(self.final.bias)

    def forward(self, feats: list[Tensor], hw: tuple[int, int]) -> Tensor:
        x = feats[5]
        for k, up in enumerate(self.ups):
            skip = feats[4 - k]
            x = up(x)[..., : skip.shape[-2], : skip.shape[-1]]
            x = torch.cat([x, skip], dim=1)
        return self.final(x)[..., : hw[0], : hw[1]]

    # Repeated passes over one set of encoder features (MC dropout) differ only behind the dropout masks, and
    # each transposed conv is linear in its input: its share over the concatenated encoder skip (two thirds of
    # the decoder's multiply-adds) is the same in every pass. torch has no such split, so it is written here.
    def skip_terms(self, feats: list[Tensor]) -> list[Tensor]:
        """The pass-invariant parts: [stage 0's activation before its dropout, then for each later stage and
        the final conv the transposed conv of its encoder skip, bias included]."""
        first = self.ups[0][:-1](feats[5])[..., : feats[4].shape[-2], : feats[4].shape[-1]]
        terms = [first]
        for k, conv in [(k, self.ups[k][0]) for k in range(1, len(self.ups))] + [(len(self.ups), self.final)]:
            terms.append(_conv_t_part(conv, feats[5 - k], conv.weight.shape[0] - feats[5 - k].shape[1], None))
        return terms

    def forward_from(self, feats: list[Tensor], terms: list[Tensor], hw: tuple[int, int]) -> Tensor:
        """The same output as ``forward(feats, hw)`` (to float rounding), reusing ``skip_terms(feats)``: only
        the dropout and the decoder's own channels are computed again."""
        x = self.ups[0][-1](terms[0])
        for k in range(1, len(self.ups)):
            up, skip = self.ups[k], feats[4 - k]
            z = _conv_t_part(up[0], x, 0, terms[k])
            x = up[1:](z)[..., : skip.shape[-2], : skip.shape[-1]]
        return _conv_t_part(self.final, x, 0, terms[-1])[..., : hw[0], : hw[1]]


def _conv_t_part(conv: nn.ConvTranspose2d, x: Tensor, start: int, add: Tensor | None) -> Tensor:
    """``conv`` applied to input channels start … start + C of its weight only (C = x's channels): with
    ``add`` given, no bias and ``add`` summed in (it carries the other channels' share and the bias)."""
    w = conv.weight[start:start + x.shape[1]]
    y = F.conv_transpose2d(x, w, conv.bias if add is None else None, conv.stride, conv.padding,
                           conv.output_padding, conv.groups, conv.dilation)
    return y if add is None else y.add_(add)


class DetectionHead(nn.Module):
    """FPN over e1..e4 (+ max-pool level) → RPN → RoI heads; all torchvision modules."""

    def __init__(self, cfg: NetConfig, in_channels: list[int]):
        super().__init__()
        if len(cfg.anchor_sizes) != 5:
            raise ValueError("anchor_sizes needs one tuple per FPN level (5)")
        c = cfg.fpn_channels
        self.fpn = FeaturePyramidNetwork(in_channels, c, extra_blocks=LastLevelMaxPool())
        anchors = AnchorGenerator(cfg.anchor_sizes, (cfg.aspect_ratios,) * len(cfg.anchor_sizes))
        self.rpn = RegionProposalNetwork(
            anchors, RPNHead(c, anchors.num_anchors_per_location()[0]),
            fg_iou_thresh=0.7, bg_iou_thresh=0.3, batch_size_per_image=cfg.rpn_batch, positive_fraction=0.5,
            pre_nms_top_n={"training": cfg.rpn_pre_nms_train, "testing": cfg.rpn_pre_nms_test},
            post_nms_top_n={"training": cfg.rpn_post_nms_train, "testing": cfg.rpn_post_nms_test},
            nms_thresh=0.7,
        )
        self.roi_heads = RoIHeads(
            MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2), TwoMLPHead(c * 49, cfg.box_head),
            FastRCNNPredictor(cfg.box_head, cfg.num_classes),
            fg_iou_thresh=0.5, bg_iou_thresh=0.5, batch_size_per_image=cfg.roi_batch, positive_fraction=0.25,
            bbox_reg_weights=None, score_thresh=cfg.box_score_thresh, nms_thresh=0.5,
            detections_per_img=cfg.detections_per_img,
        )

    def forward(self, feats: list[Tensor], images: ImageList, targets: list[dict] | None):
        pyramid = self.fpn(OrderedDict((str(i), feats[i + 1]) for i in range(4)))
        proposals, rpn_losses = self.rpn(images, pyramid, targets)
        detections, roi_losses = self.roi_heads(pyramid, proposals, images.image_sizes, targets)
        return detections, rpn_losses, roi_losses


class DepthDetectNet(nn.Module):
    def __init__(self, cfg: NetConfig, detection: bool = True):
        super().__init__()
        self.cfg = cfg
        self.has_prefill = cfg.prefill != "none"
        self.encoder = Encoder(cfg, 2 if self.has_prefill else 1)
        self.decoder = Decoder(cfg, self.encoder.channels, self.encoder.strides)
        self.detector = DetectionHead(cfg, self.encoder.channels[1:5]) if detection else None
        nd = 2 if self.has_prefill else 1
        self.register_buffer("mean", torch.tensor([*RGB_MEAN] + [0.0] * nd).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([*RGB_STD] + [cfg.depth_scale_m] * nd).view(1, -1, 1, 1),
                             persistent=False)

    @property
    def detection(self) -> bool:
        return self.detector is not None

    def prepare(self, rgb: Tensor, sparse: Tensor, prefill: Tensor | None = None) -> tuple[Tensor, ImageList]:
        """rgb B×3×H×W in [0, 1], sparse/prefill B×1×H×W metres → normalised, padded RGB-D tensor."""
        chans = [rgb, sparse]
        if self.has_prefill:
            if prefill is None:
                raise ValueError(f"config {self.cfg.name!r} expects a {self.cfg.prefill!r} prefill channel")
            chans.append(prefill)
        x = (torch.cat(chans, dim=1) - self.mean) / self.std
        h, w = x.shape[-2:]
        ph, pw = (-h) % PAD_MULTIPLE, (-w) % PAD_MULTIPLE
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))  # zero = mean colour / no depth sample
        return x, ImageList(x, [(h, w)] * x.shape[0])

    def depth_from(self, feats: list[Tensor], hw: tuple[int, int], prefill: Tensor | None,
                   skip_terms: list[Tensor] | None = None) -> Tensor:
        """``skip_terms``: the decoder's ``skip_terms(feats)``, for repeated passes over the same features."""
        d = self.decoder(feats, hw) if skip_terms is None else self.decoder.forward_from(feats, skip_terms, hw)
        d = d * self.cfg.depth_scale_m
        if self.has_prefill:
            d = d + prefill  # residual over the classical fill: the network learns the correction
        return d

    def forward(self, rgb: Tensor, sparse: Tensor, prefill: Tensor | None = None,
                targets: list[dict] | None = None, with_depth: bool = True, with_detections: bool = True) -> dict:
        """Returns {"depth": B×1×H×W metres, "detections": list of {boxes, labels, scores} (eval) or [],
        "det_losses": {rpn/roi loss terms} (training with targets)}. ``with_depth=False`` leaves "depth" None
        for callers that decode the features themselves (MC dropout); ``with_detections=False`` skips the
        detector at inference (a caller that needs only depth)."""
        hw = (rgb.shape[-2], rgb.shape[-1])
        x, images = self.prepare(rgb, sparse, prefill)
        feats = self.encoder(x)
        depth = self.depth_from(feats, hw, prefill) if with_depth else None
        out = {"depth": depth, "detections": [], "det_losses": {}, "feats": feats}
        if self.detector is not None and (targets is not None or (with_detections and not self.detector.training)):
            det, rpn_l, roi_l = self.detector(feats, images, targets if self.detector.training else None)
            out["detections"] = det
            out["det_losses"] = {**rpn_l, **roi_l}
        return out


def build_model(config: str | NetConfig = "default", detection: bool = True) -> DepthDetectNet:
    cfg = get_config(config) if isinstance(config, str) else config
    return DepthDetectNet(cfg, detection=detection)
