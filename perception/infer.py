"""The perception entry point the service uses: load weights once, then
``(rgb, sparse_depth, intrinsics) → completed depth, MC-dropout variance, boxes, labels, scores``.

A Perceptor is thread-safe (one lock around the network) so the service may call it from a thread pool; it
reads its weights once in the constructor and does no I/O afterwards. An all-empty sparse map is defined,
not an error: the depth comes back all 0 (= "no return", the dataset convention; variance 0 where asked for),
and detection still runs on the RGB.
"""

from __future__ import annotations

import copy
import importlib.util
import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from conventions.camera import Intrinsics
from perception.baselines import complete
from perception.calibration import KINDS, DepthCalibration
from perception.edge_refine import DEFAULT_EDGE_REFINE, EdgeRefine, refine_edges
from perception.models import DepthDetectNet, NetConfig, build_model
from perception.uncertainty import mc_depth

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
SHIPPED = {("default", True): WEIGHTS_DIR / "multitask_default.pt",
           ("default", False): WEIGHTS_DIR / "singletask_default.pt"}
MIN_SIDE = 16
log = logging.getLogger(__name__)
# What runs the network: torch (eager PyTorch, the reference) or onnx (its graphs on ONNX Runtime,
# perception.onnx_runtime). DEFAULT_RUNTIME is what ``runtime=None`` gets — the service's setting
# UAVSCAN_PERCEPTION_RUNTIME when unset: the fastest that holds the accuracy bars (`uavscan bench perception`).
RUNTIMES = ("torch", "onnx")
DEFAULT_RUNTIME = "onnx"


@dataclass
class Prediction:
    depth: np.ndarray  # H×W float32 metres
    variance: np.ndarray | None  # H×W float32 m², MC-dropout variance (None without MC sampling)
    boxes: np.ndarray  # N×4 float32, x0 y0 x1 y1 pixels
    labels: np.ndarray  # N int64, CLASS_NAMES index
    scores: np.ndarray  # N float32
    ms: float = 0.0  # wall time of this prediction
    # the network's own depth, before the weights' calibration and the edge refinement (perception.edge_refine)
    raw_depth: np.ndarray | None = None


def validate_inputs(rgb: np.ndarray, sparse: np.ndarray, intrinsics: Intrinsics | None) -> np.ndarray:
    """Checks shapes, dtypes and values; returns the sparse map as float32. Raises ValueError naming the problem."""
    if not isinstance(rgb, np.ndarray):
        raise ValueError(f"rgb must be a numpy array, got {type(rgb).__name__}")
    if not isinstance(sparse, np.ndarray):
        raise ValueError(f"sparse_depth must be a numpy array, got {type(sparse).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be H×W×3, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8, got {rgb.dtype}")
    if sparse.ndim != 2:
        raise ValueError(f"sparse_depth must be H×W, got shape {sparse.shape}")
    if not np.issubdtype(sparse.dtype, np.floating):
        raise ValueError(f"sparse_depth must be float metres, got {sparse.dtype} "
                         "(16-bit millimetre PNGs go through conventions.frames.png16_to_depth first)")
    if sparse.shape != rgb.shape[:2]:
        raise ValueError(f"rgb is {rgb.shape[1]}×{rgb.shape[0]} but sparse_depth is "
                         f"{sparse.shape[1]}×{sparse.shape[0]}: they must be the same size")
    if min(sparse.shape) < MIN_SIDE:
        raise ValueError(f"images must be at least {MIN_SIDE}×{MIN_SIDE}, got {sparse.shape[1]}×{sparse.shape[0]}")
    if intrinsics is not None and (intrinsics.width, intrinsics.height) != (sparse.shape[1], sparse.shape[0]):
        raise ValueError(f"intrinsics are for {intrinsics.width}×{intrinsics.height} but the images are "
                         f"{sparse.shape[1]}×{sparse.shape[0]}")
    if np.isnan(sparse).any():
        raise ValueError("sparse_depth contains NaN; mark missing samples with 0")
    if np.isinf(sparse).any():
        raise ValueError("sparse_depth contains inf; mark missing samples with 0")
    if (sparse < 0).any():
        raise ValueError("sparse_depth contains negative depths")
    return sparse.astype(np.float32, copy=False)


def complete_classical(rgb: np.ndarray, sparse: np.ndarray, intrinsics: Intrinsics | None = None,
                       method: str = "ipbasic") -> np.ndarray:
    """Classical completion for callers without weights (IP-Basic or nearest fill); same input checks."""
    return complete(validate_inputs(rgb, sparse, intrinsics), method)


def fold_batchnorm(module: torch.nn.Module) -> torch.nn.Module:
    """Folds every BatchNorm2d that directly follows a (transposed) conv in a container into that conv, in place
    (inference only: the running statistics become the conv's weights and bias). torch has the per-pair fusion
    (torch.nn.utils.fusion) but no walk over a model; outputs agree to ~1e-5 m, the T = 4 frame ≈ 7 % faster (A/B)."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for child in module.children():
        fold_batchnorm(child)
    kids = list(module.named_children())
    for (n1, a), (n2, b) in zip(kids, kids[1:], strict=False):
        if isinstance(a, torch.nn.Conv2d | torch.nn.ConvTranspose2d) and isinstance(b, torch.nn.BatchNorm2d) \
                and not (a.training or b.training):
            setattr(module, n1, fuse_conv_bn_eval(a, b, transpose=isinstance(a, torch.nn.ConvTranspose2d)))
            setattr(module, n2, torch.nn.Identity())
    return module


def resolve_runtime(runtime: str | None) -> str:
    """``runtime`` checked, or for None DEFAULT_RUNTIME — torch where that needs a package not installed."""
    if runtime is None:
        runtime = DEFAULT_RUNTIME
        if runtime == "onnx" and importlib.util.find_spec("onnxruntime") is None:
            log.warning("onnxruntime is not installed: perception runs in torch")
            runtime = "torch"
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime must be one of {', '.join(RUNTIMES)}, got {runtime!r}")
    return runtime


def load_weights(path: Path, device: str = "cpu") -> DepthDetectNet:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"perception weights not found: {path}")
    ckpt = torch.load(path, map_location=device, weights_only=True)
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "config" not in ckpt:
        raise ValueError(f"{path} is not a uavscan perception weights file")
    model = build_model(NetConfig.from_dict(ckpt["config"]), detection=bool(ckpt.get("detection", True)))
    model.load_state_dict(ckpt["state_dict"])  # copy_ casts the fp16 file back to fp32
    model.calibration = {k: DepthCalibration.from_dict(v) for k, v in (ckpt.get("calibration") or {}).items()}
    return model.to(device).eval()


class Perceptor:
    def __init__(self, weights: str | Path | None = None, config: str = "default", threads: int = 2,
                 mc_samples: int = 0, device: str = "cpu", detection: bool = True,
                 model: DepthDetectNet | None = None, calibration: str = "structure",
                 edge_refine: EdgeRefine | None = DEFAULT_EDGE_REFINE, runtime: str | None = "torch",
                 seed: int | None = None):
        """``calibration``: which of the weights' depth calibrations (perception.calibration) every prediction
        gets — ``structure`` (default), ``scene`` or ``none``; weights without one predict uncalibrated.
        ``edge_refine``: the RGB-guided refinement of the depth at its discontinuities (None: off).
        ``runtime``: what runs the network, one of RUNTIMES or None for DEFAULT_RUNTIME (what the service
        runs; torch where onnxruntime is not installed). ``torch``, the default here, runs ``self.model`` as it
        is at each call; ``onnx`` loads (at first use: exports) its graphs for this ``mc_samples`` in the
        constructor, from the network as it is then (perception.onnx_runtime; cached under the weights file's
        SHA-256). ``seed``: of the onnx runtime's MC-dropout masks (None: fresh entropy, as torch's unseeded
        masks)."""
        runtime = resolve_runtime(runtime)
        if runtime == "onnx" and device != "cpu":
            raise ValueError(f"the onnx runtime runs on the CPU only, not on {device!r}: use runtime='torch'")
        if calibration not in (*KINDS, "none"):
            raise ValueError(f"calibration must be one of {', '.join((*KINDS, 'none'))}, got {calibration!r}")
        if mc_samples < 0:
            raise ValueError(f"mc_samples must be ≥ 0, got {mc_samples}")
        if threads < 1:
            raise ValueError(f"threads must be ≥ 1, got {threads}")
        torch.set_num_threads(threads)  # process-wide in torch; the service gives perception its own process
        self.device = device
        self.mc_samples = mc_samples
        if model is None:
            if weights is None:
                if (config, detection) not in SHIPPED:
                    raise ValueError(f"no shipped weights for config {config!r}; pass weights=PATH "
                                     "(train one with `uavscan train perception`)")
                weights = SHIPPED[(config, detection)]
            model = load_weights(Path(weights), device)
            if model.cfg.name != config:
                raise ValueError(f"{weights} holds config {model.cfg.name!r}, not {config!r}")
        # channels-last: oneDNN's convolutions run 25–30 % faster on it here, with the same outputs (to 1e-5);
        # BatchNorm folded into a copy (the caller's model — a training run's — keeps its own layers)
        cals = getattr(model, "calibration", None) or {}
        model = fold_batchnorm(copy.deepcopy(model).to(device).eval())
        self.model = model.to(memory_format=torch.channels_last)
        self.weights = weights
        self.calibration: DepthCalibration | None = None if calibration == "none" else cals.get(calibration)
        self.edge_refine = edge_refine
        self._lock = threading.Lock()
        self.runtime = runtime
        self._onnx = None
        self._rng = np.random.default_rng(seed)
        if runtime == "onnx":
            from perception.onnx_runtime import OnnxNet, file_sha256, model_sha256

            # a weights file is keyed by its bytes (the graphs are made from the weights as loaded, so the
            # calibration= and edge_refine= choices, applied outside them, share one entry); a network handed
            # over in memory by its tensors
            key = file_sha256(Path(weights)) if weights is not None and Path(weights).is_file() else \
                model_sha256(self.model)
            self._onnx = OnnxNet(self.model, key, threads=threads)
            for detect in (True, False) if self.model.detection else (False,):
                self._onnx.session(mc_samples, detect)  # every graph this Perceptor runs, now: no I/O later

    @classmethod
    def from_model(cls, model: DepthDetectNet, threads: int = 2, mc_samples: int = 0,
                   calibration: str = "structure", edge_refine: EdgeRefine | None = DEFAULT_EDGE_REFINE,
                   runtime: str | None = "torch", seed: int | None = None) -> Perceptor:
        """A network held in memory (a training run's): its onnx graphs are cached under a hash of its tensors."""
        return cls(config=model.cfg.name, threads=threads, mc_samples=mc_samples, model=model,
                   calibration=calibration, edge_refine=edge_refine, runtime=runtime, seed=seed)

    @property
    def config(self) -> NetConfig:
        return self.model.cfg

    def predict(self, rgb: np.ndarray, sparse_depth: np.ndarray, intrinsics: Intrinsics | None = None,
                detect: bool = True) -> Prediction:
        return self.predict_batch([(rgb, sparse_depth, intrinsics)], detect=detect)[0]

    def predict_batch(self, items: list[tuple[np.ndarray, np.ndarray, Intrinsics | None]],
                      detect: bool = True) -> list[Prediction]:
        """``detect=False`` skips the detector (empty boxes): depth and its uncertainty only."""
        if not items:
            return []
        sparses = [validate_inputs(r, s, k) for r, s, k in items]
        shapes = {s.shape for s in sparses}
        if len(shapes) > 1:
            raise ValueError(f"a batch must share one image size, got {sorted(shapes)}")
        t0 = time.perf_counter()
        cfg = self.model.cfg
        prefill = [complete(s, cfg.prefill) if cfg.prefill != "none" else None for s in sparses]
        dev = self.device
        rgb_t = torch.from_numpy(np.stack([r for r, _, _ in items])).to(dev).permute(0, 3, 1, 2).float() / 255.0
        sp_t = torch.from_numpy(np.stack(sparses))[:, None].to(dev)
        pf_t = torch.from_numpy(np.stack(prefill))[:, None].to(dev) if prefill[0] is not None else None
        hw = sparses[0].shape
        with self._lock, torch.inference_mode():
            if self._onnx is not None:
                out = self._run_onnx(rgb_t, sp_t, pf_t, detect)
                depth, var = out["depth"], out["var"]
            else:
                mc = self.mc_samples > 1
                # under MC dropout the depth is the samples' mean: the deterministic decoder pass is not needed
                out = self.model(rgb_t, sp_t, pf_t, with_depth=not mc, with_detections=detect)
                depth, var = out["depth"], None
                if mc:
                    depth, var = mc_depth(self.model, out["feats"], hw, pf_t, self.mc_samples)
        raw = depth.clamp_min(0.0)[:, 0].cpu().numpy()
        depth = raw if self.calibration is None else self.calibration.apply(raw)  # 0 (no return) stays 0
        if self.edge_refine is not None:
            depth = np.stack([refine_edges(d, r, self.edge_refine) for d, (r, _, _) in zip(depth, items, strict=True)])
        var = var[:, 0].cpu().numpy() if var is not None else None
        ms = (time.perf_counter() - t0) * 1000.0 / len(items)
        preds = []
        for i, s in enumerate(sparses):
            det = out["detections"][i] if out["detections"] else None
            empty = not (s > 0).any()
            d = np.zeros_like(s) if empty else depth[i].astype(np.float32)
            v = None if var is None else (np.zeros_like(s) if empty else var[i].astype(np.float32))
            preds.append(Prediction(
                depth=d, variance=v,
                boxes=det["boxes"].cpu().numpy().astype(np.float32) if det else np.zeros((0, 4), np.float32),
                labels=det["labels"].cpu().numpy().astype(np.int64) if det else np.zeros(0, np.int64),
                scores=det["scores"].cpu().numpy().astype(np.float32) if det else np.zeros(0, np.float32),
                ms=ms, raw_depth=d if empty else raw[i].astype(np.float32),
            ))
        return preds

    def _run_onnx(self, rgb_t: torch.Tensor, sp_t: torch.Tensor, pf_t: torch.Tensor | None, detect: bool) -> dict:
        hw = (rgb_t.shape[-2], rgb_t.shape[-1])
        x, _ = self.model.prepare(rgb_t, sp_t, pf_t)
        depth, var, dets = self._onnx.run(x, hw, self.mc_samples, detect and self.model.detection, self._rng)
        if pf_t is not None:
            depth = depth + pf_t  # the residual over the classical fill, as DepthDetectNet.depth_from
        return {"depth": depth, "var": var, "detections": dets}


def build_onnx_graphs(mc_samples: tuple[int, ...] = (4,), directory: Path | None = None) -> list[Path]:
    """Builds the onnx runtime's graphs of the shipped weights (deterministic and MC dropout with each T, with
    and without the detector) into its cache ahead of the first ``Perceptor(runtime="onnx")``; their paths."""
    from perception.onnx_runtime import OnnxNet, file_sha256

    paths = []
    for pt in SHIPPED.values():
        model = fold_batchnorm(load_weights(pt))
        net = OnnxNet(model, file_sha256(pt), directory=directory)
        for mc in (0, *mc_samples):
            for detect in (False, True) if model.detection else (False,):
                paths.append(net.ensure(mc, detect))
    return paths


def main(argv: list[str] | None = None) -> None:  # pragma: no cover - thin command
    import argparse

    ap = argparse.ArgumentParser(description="Build the ONNX Runtime graphs of the shipped perception weights.")
    ap.add_argument("--mc", type=int, nargs="*", default=[4], help="MC-dropout sample counts (default 4)")
    ap.add_argument("--dir", type=Path, default=None, help="cache directory (default: perception.onnx_runtime."
                    "cache_dir(): $UAVSCAN_ONNX_CACHE or ~/.cache/uavscan/onnx)")
    a = ap.parse_args(argv)
    for p in build_onnx_graphs(tuple(a.mc), a.dir):
        print(f"{p}  {p.stat().st_size / 1e6:.1f} MB")


if __name__ == "__main__":  # pragma: no cover
    main()
