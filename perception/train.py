"""Training of the multi-task network (and its single-task twin) on rendered data: seeded, checkpointed
every epoch, resumable, with a JSONL metrics log and a final evaluation on the unseen test variants.

Thesis schedule: Adam 1e-4, ×0.5 every 5 epochs, 20 epochs, batch 1. On a shared 2-core CPU we keep Adam and
the step halving but run fewer epochs from a higher start (see TrainSpec defaults and docs/perception.md).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from perception.data import FrameSet, collate
from perception.losses import total_loss
from perception.models import DepthDetectNet, build_model, get_config
from perception.models.metrics import evaluate
from perception.train_spec import TrainSpec

CALIBRATION_EVERY = 4  # every 4th training frame fits the depth calibration (275 of 1100: ~1 min on 2 cores)
CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"
FINAL = "final.json"


def _atomic_save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def export_weights(model: DepthDetectNet, path: Path, meta: dict | None = None) -> Path:
    """Shipped-weights file: config + fp16 state dict (halves the size; fp32 inference after loading)."""
    sd = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    cal = {k: c.to_dict() for k, c in (getattr(model, "calibration", None) or {}).items() if c is not None}
    _atomic_save({"config": model.cfg.to_dict(), "detection": model.detection, "state_dict": sd,
                  "meta": meta or {}, "calibration": cal}, path)
    return path


def _splits(spec: TrainSpec) -> tuple[list[Path], list[Path]]:
    if spec.train_dirs is None or spec.test_dirs is None:
        raise ValueError("TrainSpec needs train_dirs and test_dirs: dataset directories made by the simulator "
                         "(flightsim.datasets.training_splits; `uavscan train perception` makes them)")
    return list(spec.train_dirs), list(spec.test_dirs)


def _trim_log(path: Path, step: int) -> None:
    """Drop what an interrupted run logged past the checkpoint it resumes from (those steps are re-run)."""
    if not path.is_file():
        return
    keep = [ln for ln in path.read_text().splitlines(keepends=True)
            if ln.strip() and json.loads(ln).get("step", 0) <= step and not json.loads(ln).get("final")]
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(keep))
    os.replace(tmp, path)


def data_fingerprint(dirs: list[Path]) -> str:
    """What the training frames were made of: each variant's generator record (the simulator's cache key) or,
    without one, its metadata and frame list. A resumed run on other data would mix two training sets."""
    import hashlib

    h = hashlib.sha256()
    for d in dirs:
        d = Path(d)
        names = ["generator.json"] if (d / "generator.json").is_file() else ["meta.json", "frames.jsonl"]
        for n in names:
            h.update(n.encode() + ((d / n).read_bytes() if (d / n).is_file() else b"-"))
    return h.hexdigest()[:16]


def fit_depth_calibration(model: DepthDetectNet, train_dirs: list[Path], threads: int = 1,
                          every: int = CALIBRATION_EVERY) -> dict:
    """perception.calibration's fits of ``model`` (eval mode) on every ``every``-th frame of the training split."""
    from conventions.frames import Dataset
    from perception.calibration import calibrate_frames
    from perception.infer import Perceptor

    frames = (f for d in train_dirs for i, f in enumerate(Dataset(Path(d))) if i % every == 0)
    return calibrate_frames(Perceptor.from_model(model, threads=threads, calibration="none"), frames)


def native_bf16() -> bool:
    """Whether this CPU computes bf16 natively (torch's mkldnn check also says yes where it only emulates it)."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def train(spec: TrainSpec, progress: bool = True, say: Callable[[str], None] = print) -> dict:
    torch.set_num_threads(spec.threads)
    out = Path(spec.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = get_config(spec.config)
    torch.manual_seed(spec.seed)
    np.random.seed(spec.seed)
    model = build_model(cfg, detection=not spec.single_task).to(memory_format=torch.channels_last)
    amp = native_bf16() if spec.amp is None else spec.amp
    opt = torch.optim.Adam(model.parameters(), lr=spec.lr)
    step_epochs = spec.lr_step_epochs or max(1, spec.epochs // 4)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step_epochs, gamma=0.5)
    start_epoch, step = 0, 0
    ck = out / CHECKPOINT
    train_dirs, test_dirs = _splits(spec)
    data_key = data_fingerprint(train_dirs)
    if spec.resume and ck.is_file():
        state = torch.load(ck, map_location="cpu", weights_only=False)
        if state["spec"]["config"] != spec.config or state["spec"]["single_task"] != spec.single_task:
            raise ValueError(f"{ck} was made for config {state['spec']['config']!r} "
                             f"single_task={state['spec']['single_task']}; refusing to resume with different ones")
        if state.get("data") not in (None, data_key):
            raise ValueError(f"the training data changed since {ck} was written (data key {state['data']} then, "
                             f"{data_key} now: the simulator's code or the split's settings changed and the frames "
                             "were re-rendered); resuming would mix two training sets — start a new run with "
                             "another --out")
        if state.get("data") is None:
            say(f"{ck} records no data key (written before keys were kept); resuming on data {data_key}")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        start_epoch, step = state["epoch"] + 1, state["step"]
        _trim_log(out / METRICS, step)
        say(f"resumed from {ck} after epoch {state['epoch']} (step {step})")
    elif not spec.resume:
        (out / METRICS).write_text("")
    trainset = FrameSet(train_dirs, prefill=cfg.prefill, flip=True, seed=spec.seed)
    steps_per_epoch = math.ceil(len(trainset) / spec.batch)
    (out / "spec.json").write_text(json.dumps({**spec.to_dict(), "amp_used": amp, "data_key": data_key}, indent=2))
    say(f"bf16 autocast {'on' if amp else 'off'} (native bf16 on this CPU: {native_bf16()})")

    def log(rec: dict) -> None:
        with open(out / METRICS, "a") as f:
            f.write(json.dumps(rec) + "\n")

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                   TextColumn("{task.fields[info]}"), disable=not progress)
    stopped = False
    t_start = time.perf_counter()
    with bar:
        task = bar.add_task("train", total=spec.epochs * steps_per_epoch,
                            completed=start_epoch * steps_per_epoch, info="")
        for epoch in range(start_epoch, spec.epochs):
            model.train()
            trainset.epoch = epoch
            order = np.random.default_rng([spec.seed, epoch]).permutation(len(trainset))
            run: dict[str, float] = {}
            for b in range(steps_per_epoch):
                batch = collate([trainset[int(j)] for j in order[b * spec.batch:(b + 1) * spec.batch]])
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
                    res = model(batch["rgb"], batch["sparse"], batch["prefill"],
                                targets=batch["targets"] if model.detection else None)
                    loss, parts = total_loss(res, batch["depth"], cfg.depth_scale_m, spec.weights)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                step += 1
                for k, v in parts.items():
                    run[k] = run.get(k, 0.0) + v
                if step % spec.log_every == 0:
                    log({"epoch": epoch, "step": step, "lr": opt.param_groups[0]["lr"], **parts})
                bar.update(task, advance=1, description=f"epoch {epoch + 1}/{spec.epochs}",
                           info=f"depth {parts['depth_rmse']:.2f} m" + (
                               f" det {parts['detection']:.3f}" if "detection" in parts else ""))
                if spec.max_steps and step >= spec.max_steps:
                    stopped = True
                    break
            n = b + 1
            log({"epoch": epoch, "step": step, "epoch_end": True, "lr": opt.param_groups[0]["lr"],
                 **{f"mean_{k}": v / n for k, v in run.items()}, "elapsed_s": time.perf_counter() - t_start})
            sched.step()
            _atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(),
                          "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state(), "epoch": epoch,
                          "step": step, "spec": spec.to_dict(), "config": cfg.to_dict(), "data": data_key}, ck)
            if stopped:
                break
    say(f"training done: {step} steps in {time.perf_counter() - t_start:.0f} s; evaluating on unseen variants")
    from conventions.frames import Dataset
    from perception.infer import Perceptor

    model.eval()
    model.calibration = fit_depth_calibration(model, train_dirs, spec.threads)
    say(f"depth calibration fitted on every {CALIBRATION_EVERY}th training frame: "
        + ", ".join(f"{k} {c.offsets_m[0]:+.2f} … {c.offsets_m[-1]:+.2f} m" for k, c in model.calibration.items()))
    frames = [f for d in test_dirs for f in Dataset(d)]
    result = evaluate(Perceptor.from_model(model, threads=spec.threads), frames)
    result["calibration"] = {k: c.to_dict() for k, c in model.calibration.items()}
    result.update({"steps": step, "epochs_done": epoch + 1 if spec.epochs > start_epoch else start_epoch,
                   "train_frames": len(trainset), "test_variants": len(test_dirs),
                   "single_task": spec.single_task, "config": spec.config, "seed": spec.seed})
    weights = export_weights(model, out / "model.pt", meta={k: result[k] for k in result if k not in ("ap50_per_class", "calibration")})
    result["weights"] = str(weights)
    from perception.curves import plot_training

    result["curves"] = str(plot_training([("multi-task" if model.detection else "single-task", out / METRICS)],
                                         out / "curves.png"))
    (out / FINAL).write_text(json.dumps(result, indent=2, default=float))
    log({"final": True, **{k: v for k, v in result.items() if k not in ("ap50_per_class", "calibration")}})
    return result


def calibrate_weights(weights: Path, train_dirs: list[Path], out: Path | None = None, threads: int = 1,
                      every: int = CALIBRATION_EVERY) -> dict:
    """Fits the depth calibration of a weights file on ``train_dirs`` and writes the file again (to ``out``, or
    in place) with everything else byte-for-byte as it was; returns {kind: DepthCalibration}."""
    from perception.infer import load_weights

    weights = Path(weights)
    cal = fit_depth_calibration(load_weights(weights), train_dirs, threads, every)
    if not cal:
        raise ValueError(f"no depth calibration could be fitted on {len(train_dirs)} training variants")
    ckpt = torch.load(weights, map_location="cpu", weights_only=True)
    ckpt["calibration"] = {k: c.to_dict() for k, c in cal.items()}
    ckpt.setdefault("meta", {})["calibration_data"] = data_fingerprint(train_dirs)
    target = Path(out) if out else weights
    target.parent.mkdir(parents=True, exist_ok=True)
    _atomic_save(ckpt, target)
    return cal
