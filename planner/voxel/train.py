"""Training of the single-view SAE and the multi-view VAE, with epoch checkpoints, resume and a metrics log.

Reproducible from a seed: the data are a pure function of the DataConfig, and epoch e draws its samples and
noise from a generator seeded with (seed, model, e), so a resumed run repeats exactly the epochs an unbroken
run would have done. The VAE sees random 10-view subsets (random order, outliers included, as in §2.4.2 they
make the network robust to irrelevant views); the SAE sees single random views.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from planner.voxel.data import DataConfig, VoxelSet
from planner.voxel.models import N_VIEWS, MultiViewVAE, SingleViewSAE, iou, sae_loss, vae_loss

WEIGHTS_DIR = Path(__file__).parent / "weights"
THETAS = (0.2, 0.3, 0.4, 0.5)


@dataclass
class TrainConfig:
    model: str = "vae"  # "sae" | "vae"
    epochs: int = 12
    batch: int = 16
    lr: float = 2e-3
    seed: int = 0
    samples_per_object: int = 1  # per epoch (SAE: views per object; VAE: 10-view sets per object)
    kl_weight: float = 1e-4
    sparsity_weight: float = 1e-3
    pos_weight: float = 3.0  # occupancy is ~8%: weigh occupied voxels up so IoU at θ≈0.5 is not empty
    grid: int = 32  # model/scoring resolution; the data are 64³ and max-pooled to it (docs/voxel.md)
    data: dict = field(default_factory=dict)


def make_model(name: str, grid: int = 32) -> torch.nn.Module:
    if name == "sae":
        return SingleViewSAE(grid=grid)
    if name == "vae":
        return MultiViewVAE(grid=grid)
    raise ValueError(f"model must be 'sae' or 'vae', got {name!r}")


def _views_tensor(v: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(v.astype(np.float32) / 255.0)


def _epoch_batches(cfg: TrainConfig, data: VoxelSet, rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    """(object index, view indices) for every sample of one epoch, batched."""
    n_obj, n_views = data.views.shape[:2]
    obj = np.repeat(np.arange(n_obj), cfg.samples_per_object)
    rng.shuffle(obj)
    k = 1 if cfg.model == "sae" else N_VIEWS
    views = np.stack([rng.choice(n_views, k, replace=False) for _ in obj])
    return [(obj[i:i + cfg.batch], views[i:i + cfg.batch]) for i in range(0, len(obj), cfg.batch)]


def step_loss(model: torch.nn.Module, cfg: TrainConfig, data: VoxelSet, obj: np.ndarray,
              vidx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict]:
    target = torch.from_numpy(data.grids[obj].astype(np.float32))
    views = _views_tensor(data.views[obj[:, None], vidx])
    if cfg.model == "sae":
        logits, code = model(views[:, 0])
        loss, parts = sae_loss(logits, target, code, sparsity_weight=cfg.sparsity_weight,
                               pos_weight=cfg.pos_weight)
    else:
        logits, mu, logvar = model(views)
        loss, parts = vae_loss(logits, target, mu, logvar, kl_weight=cfg.kl_weight, pos_weight=cfg.pos_weight)
    return loss, logits, target, parts


def checkpoint_path(out: Path, model: str) -> Path:
    return out / f"{model}_checkpoint.pt"


def train(cfg: TrainConfig, data: VoxelSet, out: Path, resume: bool = False,
          on_epoch: Callable[[dict], None] | None = None, progress: bool = True) -> dict:
    """Train ``cfg.model`` on ``data``; checkpoint after every epoch into ``out``; return the final metrics.
    With ``resume`` the run continues after the last completed epoch of the checkpoint in ``out``."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    model = make_model(cfg.model, cfg.grid)
    if data.grids.shape[-1] != cfg.grid:
        data = data.at_resolution(cfg.grid)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start = 0
    ck = checkpoint_path(out, cfg.model)
    if resume and ck.exists():
        state = torch.load(ck, weights_only=False)
        if state["config"] != asdict(cfg) | {"epochs": state["config"]["epochs"]}:
            raise ValueError(f"checkpoint {ck} was made with a different configuration: {state['config']}")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start = state["epoch"]
    log = out / f"{cfg.model}_metrics.jsonl"
    if start == 0 and log.exists():
        log.unlink()
    metrics: dict = {}
    cols = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"))
    with Progress(*cols, disable=not progress) as bar:
        task = bar.add_task(f"train {cfg.model}", total=cfg.epochs, completed=start, info="")
        for epoch in range(start, cfg.epochs):
            t0 = time.perf_counter()
            rng = np.random.default_rng([cfg.seed, ord(cfg.model[0]), epoch])
            torch.manual_seed(int(rng.integers(2 ** 31)))
            model.train()
            sums = {"loss": 0.0, "iou": 0.0, "n": 0}
            batches = _epoch_batches(cfg, data, rng)
            inner = bar.add_task(f"  epoch {epoch + 1}", total=len(batches), info="")
            for obj, vidx in batches:
                loss, logits, target, parts = step_loss(model, cfg, data, obj, vidx)
                opt.zero_grad()
                loss.backward()
                opt.step()
                with torch.no_grad():
                    b = len(obj)
                    sums["loss"] += float(loss) * b
                    sums["iou"] += float(np.sum(iou(torch.sigmoid(logits).numpy(), target.numpy(), 0.5)))
                    sums["n"] += b
                bar.update(inner, advance=1, info=f"loss {sums['loss'] / sums['n']:.4f}")
            bar.remove_task(inner)
            metrics = {"model": cfg.model, "epoch": epoch + 1, "loss": sums["loss"] / sums["n"],
                       "train_iou": sums["iou"] / sums["n"], "seconds": round(time.perf_counter() - t0, 1)}
            with log.open("a") as f:
                f.write(json.dumps(metrics) + "\n")
            tmp = ck.with_suffix(".tmp")
            torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": epoch + 1,
                        "config": asdict(cfg), "metrics": metrics}, tmp)
            tmp.replace(ck)
            bar.update(task, advance=1, info=f"loss {metrics['loss']:.4f} IoU {metrics['train_iou']:.3f}")
            if on_epoch is not None:
                on_epoch(metrics)
    if not metrics and ck.exists():
        metrics = torch.load(ck, weights_only=False)["metrics"]
    return metrics


@torch.no_grad()
def predict(model: torch.nn.Module, views: np.ndarray, batch: int = 32) -> np.ndarray:
    """Occupancy probabilities (N, G, G, G) float32 for SAE inputs (N, 32, 32) or VAE inputs (N, 10, 32, 32)."""
    model.eval()
    outs = []
    for i in range(0, len(views), batch):
        outs.append(torch.sigmoid(model(_views_tensor(views[i:i + batch]))[0]).numpy())
    return np.concatenate(outs) if outs else np.zeros((0,), np.float32)


def pick_theta(model: torch.nn.Module, name: str, data: VoxelSet, n: int = 48, seed: int = 0) -> float:
    """θ of eq. 2.7 chosen on training objects (never on test): the one with the best mean IoU."""
    rng = np.random.default_rng(seed)
    obj = rng.choice(len(data), min(n, len(data)), replace=False)
    k = 1 if name == "sae" else N_VIEWS
    vidx = np.stack([rng.choice(data.views.shape[1], k, replace=False) for _ in obj])
    views = data.views[obj[:, None], vidx]
    prob = predict(model, views[:, 0] if name == "sae" else views)
    scores = [float(np.mean(iou(prob, data.grids[obj], t))) for t in THETAS]
    return float(THETAS[int(np.argmax(scores))])


def export_weights(model: torch.nn.Module, path: Path, meta: dict) -> None:
    """Half-precision state dict + metadata (kept small enough to commit)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sd = {k: (v.half() if v.is_floating_point() else v) for k, v in model.state_dict().items()}
    torch.save({"state_dict": sd, "meta": meta | {"grid": model.grid}}, path)


def load_weights(path: Path) -> tuple[torch.nn.Module, dict]:
    blob = torch.load(path, weights_only=False)
    model = make_model(blob["meta"]["model"], blob["meta"]["grid"])
    model.load_state_dict({k: (v.float() if v.is_floating_point() else v) for k, v in blob["state_dict"].items()})
    model.eval()
    return model, blob["meta"]


def data_config(d: dict) -> DataConfig:
    d = dict(d)
    d["classes"] = tuple(d["classes"])
    return DataConfig(**d)


def default_data_config(seed: int, quick: bool) -> DataConfig:
    from planner.voxel.data import usable_classes
    from planner.voxel.shapes import OBJECT_CLASSES, STRUCTURE_CLASSES

    if quick:
        return DataConfig(classes=OBJECT_CLASSES[:3], train_variants=3, test_variants=1, views=16, seed=seed)
    return DataConfig(classes=usable_classes(OBJECT_CLASSES + STRUCTURE_CLASSES), seed=seed)


DEFAULTS = {  # model → (epochs, samples_per_object) of the committed weights
    "sae": (30, 3),
    "vae": (40, 1),
}


def run(models: list[str], seed: int, out: Path, epochs: int | None = None, resume: bool = False,
        quick: bool = False, cache_dir: Path | None = None, progress: bool = True,
        data_cfg: DataConfig | None = None, grid: int = 32) -> dict[str, dict]:
    """The whole `uavscan train voxel` job: data, training, θ and ORB-threshold calibration on training
    objects, export of ``<out>/<model>.pt``. Returns model → final metrics (+ theta, threshold)."""
    from planner.voxel.data import build
    from planner.voxel.selective import calibrate_threshold

    torch.set_num_threads(min(2, torch.get_num_threads()))
    dcfg = data_cfg or default_data_config(seed, quick)
    train_set = build(dcfg, cache_dir, progress=progress, splits=("train",))["train"]
    cal = np.random.default_rng(seed).choice(len(train_set), min(len(train_set), 60), replace=False)
    threshold = calibrate_threshold(list(train_set.views[cal]), list(train_set.viewpoints[cal][:, :, 1]),
                                    list(train_set.outlier[cal]), seed=seed)
    results = {}
    for name in models:
        ep, spo = DEFAULTS[name]
        if quick:
            ep, spo = 2, 1
        cfg = TrainConfig(model=name, epochs=epochs or ep, seed=seed, samples_per_object=spo, batch=8,
                          grid=grid, data=asdict(dcfg))
        metrics = train(cfg, train_set, out, resume=resume, progress=progress)
        model = make_model(name, cfg.grid)
        model.load_state_dict(torch.load(checkpoint_path(out, name), weights_only=False)["model"])
        theta = pick_theta(model, name, train_set.at_resolution(cfg.grid), seed=seed)
        meta = {"model": name, "train": asdict(cfg), "data": asdict(dcfg), "theta": theta,
                "orb_threshold": threshold, "metrics": metrics}
        export_weights(model, out / f"{name}.pt", meta)
        results[name] = metrics | {"theta": theta, "orb_threshold": threshold}
    plot_metrics(out, out / "training.png")
    return results


def plot_metrics(out: Path, png: Path) -> None:
    """Loss and training IoU per epoch of every ``<model>_metrics.jsonl`` in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.2))
    for log in sorted(out.glob("*_metrics.jsonl")):
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        ep = [r["epoch"] for r in rows]
        a.plot(ep, [r["loss"] for r in rows], label=rows[0]["model"] if rows else log.stem)
        b.plot(ep, [r["train_iou"] for r in rows], label=rows[0]["model"] if rows else log.stem)
    a.set(xlabel="epoch", ylabel="loss (BCE + regulariser)", title="training loss")
    b.set(xlabel="epoch", ylabel="IoU at θ = 0.5", title="training-batch IoU")
    a.legend()
    b.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=100)
    plt.close(fig)
