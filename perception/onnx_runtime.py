"""The perception network on ONNX Runtime: export of the shipped (or any loaded) network to ONNX graphs, a cache
of them keyed by the weights' hash, and their execution behind ``perception.infer.Perceptor(runtime="onnx")``.

What runs where. The convolutional work — the encoder, the depth decoder (deterministic, or the T MC-dropout
passes batched in one call), the FPN and the RPN's conv head — is one ONNX graph per use (depth only, depth +
detector, MC dropout, MC dropout + detector). The detector's data-dependent tail (anchor decoding, proposal
NMS, RoI-align, the box head and its NMS: ≈ 2 % of the FLOPs) stays in torchvision on the graph's outputs, so
boxes and scores come from the very code the torch runtime runs. The input normalisation, the prefill residual
and the crop back to the image size stay outside the graph too (cheap, and they keep the graph free of
image-size arithmetic).

MC dropout in a graph: ``Dropout2d`` zeroes whole channels, so a pass is its per-channel masks; they are inputs
(T×B×C×1×1, drawn by the caller with the module's keep probability and 1/(1 − p) scale) and the graph returns
the passes' mean and unbiased variance. As in ``Decoder.skip_terms`` each transposed conv's share over its
encoder skip is computed once and broadcast over the T passes, so only the decoder's own channels are batched.

The graphs are built from the weights at first use (a few seconds each; ≈ 30 MB each for the shipped fp32
network) into ``cache_dir()``, outside the repository, under the weights' SHA-256 and ``EXPORT_VERSION``;
``python -m perception.infer`` builds the shipped weights' ahead of time. Nothing is downloaded.

What it gains here (AMD EPYC, AVX2, no VNNI; 2 cores shared with other work): the outputs are torch's to
≈ 1e-5 m and 1e-4 px, and it is 10–20 % faster than torch at one thread per part (encoder 56 vs 65 ms, T = 4
decoder 35 vs 45 ms) — far less than the 2–4× ORT gains on wider CPUs: torch already runs oneDNN on
channels-last with BatchNorm folded. Its lead grows under load at two threads, where torch's OpenMP team
collapses (encoder 580 vs 149 ms median). Tried once each under that load and dropped: the transposed
convs as Conv + DepthToSpace (≈ 20 % slower), int8 static QDQ quantisation of the convs (5 % faster median,
4 % relative depth error: AVX2 has no VNNI), OpenVINO 2026.5 on the same graphs (ORT's speed, ±1 %).
"""

from __future__ import annotations

import copy
import hashlib
import io
import json
import os
import threading
import warnings
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torchvision.models.detection.image_list import ImageList
from torchvision.models.detection.rpn import concat_box_prediction_layers

EXPORT_VERSION = 1  # bump when the graphs' layout changes: old cache entries are then ignored
OPSET = 17
FPN_KEYS = ("0", "1", "2", "3", "pool")


def cache_dir() -> Path:
    """Where built graphs live: ``$UAVSCAN_ONNX_CACHE``, else ``$XDG_CACHE_HOME/uavscan/onnx`` (default
    ``~/.cache/uavscan/onnx``): outside the repository, so nothing there is ever committed."""
    env = os.environ.get("UAVSCAN_ONNX_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "uavscan" / "onnx"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def model_sha256(model: nn.Module) -> str:
    """A key for a network held in memory (no weights file): its config and every tensor of its state."""
    h = hashlib.sha256(json.dumps(model.cfg.to_dict(), sort_keys=True, default=str).encode())
    h.update(str(model.detection).encode())
    for k, v in model.state_dict().items():
        h.update(k.encode())
        h.update(v.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def variant_name(mc_samples: int, detect: bool) -> str:
    return (f"mc{mc_samples}" if mc_samples > 1 else "depth") + ("-det" if detect else "")


class ConvTPart(nn.Module):
    """A decoder ``ConvTranspose2d`` that can run over part of its input channels: ``forward(x, part)`` uses
    the weight's input rows ``part`` only (a slice: the decoder's own channels or its encoder skip, for MC
    dropout's split), with or without the bias. (Rewritten as Conv2d + DepthToSpace — the same sums — it ran
    ≈ 20 % slower on ONNX Runtime's CPU kernels here: its DepthToSpace is a slow 6-D transpose.)"""

    def __init__(self, conv: nn.ConvTranspose2d):
        super().__init__()
        self.conv = conv

    @property
    def channels(self) -> int:
        return self.conv.weight.shape[0]

    def forward(self, x: Tensor, part: slice | None = None, bias: bool = True) -> Tensor:
        c = self.conv
        w = c.weight if part is None else c.weight[part]  # Python ints: a constant in the traced graph
        return torch.nn.functional.conv_transpose2d(x, w, c.bias if bias else None, c.stride, c.padding,
                                                    c.output_padding, c.groups, c.dilation)


class ExportGraph(nn.Module):
    """What one ONNX graph computes (also runnable eagerly: the reference the export is checked against).
    Inputs: ``x`` the normalised, padded RGB-D tensor (``DepthDetectNet.prepare``), then with MC dropout one
    keep-mask per decoder stage. Outputs, all at the padded size: ``depth`` (B×1×h×w, in metres, before the
    prefill residual) or ``mean`` and ``var``; with the detector also the five FPN levels, then the RPN's
    five objectness and five box-delta maps."""

    def __init__(self, net: nn.Module, mc_samples: int = 0, detect: bool = False):
        super().__init__()
        if detect and net.detector is None:
            raise ValueError("a single-task network has no detector to export")
        self.net = net
        self.samples = mc_samples if mc_samples > 1 else 0
        self.detect = detect
        self.scale = float(net.cfg.depth_scale_m)
        dec = net.decoder
        self.ups = nn.ModuleList(ConvTPart(up[0]) for up in dec.ups)
        self.acts = nn.ModuleList(up[1:-1] for up in dec.ups)  # (folded) BatchNorm and ReLU, not the dropout
        self.final = ConvTPart(dec.final)

    def output_names(self) -> list[str]:
        names = ["mean", "var"] if self.samples else ["depth"]
        if self.detect:
            names += [f"fpn_{k}" for k in FPN_KEYS] + [f"obj_{i}" for i in range(5)] + [f"delta_{i}" for i in range(5)]
        return names

    def forward(self, x: Tensor, *masks: Tensor) -> tuple[Tensor, ...]:
        feats = self.net.encoder(x)
        outs = list(self._mc(feats, masks)) if self.samples else [self._decode(feats)]
        if self.detect:
            det = self.net.detector
            pyramid = det.fpn(OrderedDict((str(i), feats[i + 1]) for i in range(4)))
            levels = [pyramid[k] for k in FPN_KEYS]
            obj, deltas = det.rpn.head(levels)
            outs += [*levels, *obj, *deltas]
        return tuple(outs)

    def _decode(self, feats: list[Tensor]) -> Tensor:
        # Decoder.forward without its crops: at a padded size (multiple of 64) every stage already matches
        h = feats[5]
        for k, (up, act) in enumerate(zip(self.ups, self.acts, strict=True)):
            h = torch.cat([act(up(h)), feats[4 - k]], dim=1)
        return self.final(h) * self.scale

    def _mc(self, feats: list[Tensor], masks: tuple[Tensor, ...]) -> tuple[Tensor, Tensor]:
        """As ``Decoder.skip_terms`` / ``forward_from``: each stage's share over its encoder skip (bias
        included) once, its own channels once per pass, the T passes batched as T·B frames."""
        t, convs = self.samples, [*self.ups[1:], self.final]
        skip_channels = self.net.encoder.channels
        # stage 0 sees only the bottleneck: its activation is shared, its mask is not
        h = (self.acts[0](self.ups[0](feats[5])).unsqueeze(0) * masks[0]).flatten(0, 1)
        for k, conv in enumerate(convs, start=1):
            own = conv.channels - skip_channels[5 - k]
            z = conv(h, slice(0, own), bias=False)
            # + the pass-invariant share over the encoder skip, bias included
            z = z.view(t, -1, *z.shape[1:]) + conv(feats[5 - k], slice(own, None))
            if k == len(convs):
                break
            z = self.acts[k](z.flatten(0, 1))
            h = (z.view(t, -1, *z.shape[1:]) * masks[k]).flatten(0, 1)  # the mask replaces Dropout2d
        d = z * self.scale
        mean = d.mean(dim=0)
        var = ((d - mean) ** 2).sum(dim=0) / (t - 1)
        return mean, var


def dropout_keep(net: nn.Module) -> list[float]:
    """The keep probability of each decoder stage's Dropout2d (the masks' scale is its inverse)."""
    return [1.0 - float(up[-1].p) for up in net.decoder.ups]


def draw_masks(net: nn.Module, samples: int, batch: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One Dropout2d draw per pass, frame and channel: T×B×C×1×1, 0 or 1/keep."""
    out = []
    for keep, up in zip(dropout_keep(net), net.decoder.ups, strict=True):
        c = up[0].weight.shape[1]
        m = (rng.random((samples, batch, c, 1, 1)) < keep).astype(np.float32)
        out.append(m / np.float32(keep) if keep > 0 else m)
    return out


def export_graph(net: nn.Module, path: Path, mc_samples: int = 0, detect: bool = False,
                 hw: tuple[int, int] = (256, 320)) -> Path:
    """Writes the ONNX graph of ``net`` (eval mode, BatchNorm folded or not) for one use to ``path``; batch and
    padded image size stay dynamic (``hw`` only shapes the trace)."""
    net = copy.deepcopy(net).to("cpu", memory_format=torch.contiguous_format).eval()
    g = ExportGraph(net, mc_samples, detect).eval()
    x = torch.zeros(1, net.encoder.rgb_stem[0].in_channels + net.encoder.depth_stem[0].in_channels, *hw)
    masks = [torch.from_numpy(m) for m in draw_masks(net, g.samples, 1, np.random.default_rng(0))] \
        if g.samples else []
    names = ["x"] + [f"mask_{k}" for k in range(len(masks))]
    dyn = {"x": {0: "batch", 2: "height", 3: "width"}}
    dyn.update({f"mask_{k}": {1: "batch"} for k in range(len(masks))})
    for n in g.output_names():
        dyn[n] = {0: "batch", 2: f"{n}_h", 3: f"{n}_w"} if n not in ("mean", "var") else \
            {0: "batch", 2: "height", 3: "width"}
    buf = io.BytesIO()
    # the TorchScript exporter: torch.export's (the default since torch 2.9) would need onnxscript, and this
    # straight-line graph has nothing it handles better; its deprecation notice is silenced
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(g, (x, *masks), buf, input_names=names, output_names=g.output_names(),
                          dynamic_axes=dyn, opset_version=OPSET, dynamo=False, do_constant_folding=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.{threading.get_ident()}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)  # concurrent builders: the last complete file wins, no reader sees a partial one
    return path


def session_options(threads: int = 1):
    """``threads`` intra-op threads (the Perceptor's, as torch gets them) and no inter-op pool: inter-op
    parallelism only pays for parallel branches, which this chain of convs barely has. The pool's threads do
    not spin between ops: on the 2 shared cores a spinning thread takes the core the frame pipeline's other
    work needs (docs: FACTS.md, where torch's second thread collapses under load; ORT's degrades less)."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = max(1, int(threads))
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3
    return so


class OnnxNet:
    """The graphs of one network on ONNX Runtime, built and loaded per use at first need. ``model`` is the
    eval-mode torch network (its detector's tail runs the boxes); ``key`` names its cache entry."""

    def __init__(self, model: nn.Module, key: str, threads: int = 1, directory: Path | None = None):
        self.model = model
        self.key = key
        self.threads = threads
        self.directory = (directory or cache_dir()) / f"{key[:24]}-v{EXPORT_VERSION}"
        self._sessions: dict[str, object] = {}
        self._lock = threading.Lock()

    def graph_path(self, mc_samples: int, detect: bool) -> Path:
        return self.directory / f"{variant_name(mc_samples, detect)}.onnx"

    def ensure(self, mc_samples: int, detect: bool) -> Path:
        """The graph for this use, exported from the torch network unless the cache already holds it."""
        p = self.graph_path(mc_samples, detect)
        if not p.is_file():
            export_graph(self.model, p, mc_samples, detect)
        return p

    def session(self, mc_samples: int, detect: bool):
        import onnxruntime as ort

        name = variant_name(mc_samples, detect)
        with self._lock:
            if name not in self._sessions:
                path = self.ensure(mc_samples, detect)
                try:
                    sess = ort.InferenceSession(str(path), session_options(self.threads),
                                                providers=["CPUExecutionProvider"])
                except Exception:  # an unreadable cache entry (a disk that filled up): built again, once
                    export_graph(self.model, path, mc_samples, detect)
                    sess = ort.InferenceSession(str(path), session_options(self.threads),
                                                providers=["CPUExecutionProvider"])
                self._sessions[name] = sess
            return self._sessions[name]

    def run(self, x: Tensor, hw: tuple[int, int], mc_samples: int, detect: bool,
            rng: np.random.Generator) -> tuple[Tensor, Tensor | None, list[dict]]:
        """``x`` the prepared input (B×C×h×w) → (depth B×1×H×W before the prefill residual, its MC variance or
        None, detections per frame or [])."""
        mc = mc_samples if mc_samples > 1 else 0
        sess = self.session(mc, detect)
        xn = x.contiguous().numpy()
        feeds = {"x": xn}
        if mc:
            for k, m in enumerate(draw_masks(self.model, mc, xn.shape[0], rng)):
                feeds[f"mask_{k}"] = m
        outs = [torch.from_numpy(o) for o in sess.run(None, feeds)]
        h, w = hw
        if mc:
            depth, var = outs[0][..., :h, :w], outs[1][..., :h, :w]
            rest = outs[2:]
        else:
            depth, var = outs[0][..., :h, :w], None
            rest = outs[1:]
        dets = self._detections(x, hw, rest) if detect else []
        return depth, var, dets

    def _detections(self, x: Tensor, hw: tuple[int, int], outs: list[Tensor]) -> list[dict]:
        det = self.model.detector
        levels, obj, deltas = outs[:5], outs[5:10], outs[10:15]
        images = ImageList(x, [hw] * x.shape[0])
        rpn = det.rpn
        anchors = rpn.anchor_generator(images, levels)
        per_level = [int(o[0].numel()) for o in obj]
        objectness, bbox = concat_box_prediction_layers(obj, deltas)
        proposals = rpn.box_coder.decode(bbox, anchors).view(len(anchors), -1, 4)
        boxes, _ = rpn.filter_proposals(proposals, objectness, images.image_sizes, per_level)
        pyramid = OrderedDict(zip(FPN_KEYS, levels, strict=True))
        detections, _ = det.roi_heads(pyramid, boxes, images.image_sizes, None)
        return detections
