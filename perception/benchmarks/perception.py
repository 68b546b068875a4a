"""`uavscan bench perception`: the shipped multi-task network vs its single-task twin, IP-Basic and nearest fill
on frames of unseen scene variants (test split), detection mAP@0.5, CPU speed, and the thesis §3.4.4
robustness study (distance-dependent noise, boxes of missing depth) with MC-dropout uncertainty on object vs
other pixels.

Options (--set K=V): data=DIR (variant cache, default data/perception), variants=N per scene,
frames_per_variant=N, robustness=0|1 (default 1 for the full run, 0 for --quick), robust_frames=N, mc=T
(MC-dropout passes of the uncertainty study, default 8), multi=PATH / single=PATH (weights), threads=N
(default 2), runtimes=torch,onnx (what runs the networks, perception.infer.RUNTIMES; default all of them).

Speed: ``ms_per_frame`` is the median deterministic multi-task pass (detector included) and
``ms_per_frame_mc4`` the median of what the service runs on every mission frame — MC dropout with T = 4 (its
``perception_mc_samples`` default), depth and variance, no detector; the speed bar is held to both. They are
timed in one pass after the accuracy loop over about 100 frames spread through the split, the two on each
frame in turn, with only the served network running — as in the service, which gives perception its own
process — so a CPU whose speed drifts weighs on both alike. ``ms_per_frame_in_loop`` is the same pass timed
inside the accuracy loop, between the single-task twin and the classical fills (each call there finds the
caches full of the other models; on this CPU it came out 22 % slower in one run and 16 % faster in another,
so the two differ by the machine's drift more than by the method).

Runtimes: every figure above is PyTorch's (``runtime="torch"``, the reference). ``runtimes`` holds, for each
runtime side by side, the same figures from the same frames in the same run — ``ms_per_frame`` and
``ms_per_frame_mc4`` from one timing pass that runs every runtime on each frame in turn (so drift weighs on
all alike), ``rmse_m``, ``map50``, ``ap50``, the single-task twin's ``rmse_single_task_m`` — and
``rmse_mc4_m`` of the T = 4 mean over the timed frames, ``setup_s`` (loading, and exporting where the graph
cache lacks them, the graphs), and against torch on every frame the median / max absolute depth difference
and the largest box-corner and score difference where both give the same boxes. ``runtime_default`` is
what the service runs (perception.infer.DEFAULT_RUNTIME), held to the issue-32 bars in ``bars``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from perception.baselines import ip_basic, nearest_fill
from perception.models.metrics import DepthAccumulator, DetectionAccumulator

NOISE_LEVELS = (0.1, 0.2, 0.4)


def add_distance_noise(sparse: np.ndarray, rel: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise with σ = rel·d on every sample (thesis §3.4.4); samples pushed ≤ 0 are dropped."""
    out = sparse.copy()
    m = out > 0
    out[m] = out[m] + rng.standard_normal(int(m.sum())).astype(np.float32) * rel * out[m]
    out[out < 0] = 0.0
    return out


def drop_boxes(sparse: np.ndarray, rng: np.random.Generator, n: int = 3, frac: tuple[float, float] = (0.15, 0.35)
               ) -> tuple[np.ndarray, np.ndarray]:
    """Zeroes ``n`` random rectangles (side = frac × image side) of the sparse map; returns (map, hole mask)."""
    h, w = sparse.shape
    out, hole = sparse.copy(), np.zeros((h, w), bool)
    for _ in range(n):
        bh, bw = int(h * rng.uniform(*frac)), int(w * rng.uniform(*frac))
        y, x = int(rng.integers(0, h - bh + 1)), int(rng.integers(0, w - bw + 1))
        hole[y:y + bh, x:x + bw] = True
    out[hole] = 0.0
    return out, hole


SERVICE_MC_SAMPLES = 4  # service.config's perception_mc_samples default


def _time_model(perceptor, frame, n: int, warmup: bool = True, detect: bool = True) -> float:
    if warmup:  # allocator, oneDNN kernel selection
        perceptor.predict(frame.rgb, frame.sparse_depth, frame.intrinsics, detect=detect)
    ts = [perceptor.predict(frame.rgb, frame.sparse_depth, frame.intrinsics, detect=detect).ms for _ in range(n)]
    return float(np.median(ts))


def service_perceptor(model, threads: int):
    """The network as the service runs it on mission frames: MC dropout with its T (time it with detect=False)."""
    from perception.infer import Perceptor

    return Perceptor.from_model(model, threads=threads, mc_samples=SERVICE_MC_SAMPLES)


def service_frame_ms(model, frame, threads: int, n: int, detect: bool = False) -> float:
    """Median ms per frame of what the service runs on a mission frame: MC dropout with its T, no detector
    (``detect=True``: the detection frame a mission is created from)."""
    return _time_model(service_perceptor(model, threads), frame, n, detect=detect)


def _timing_pass(multi, frames: list, threads: int, n: int = 100, others: dict | None = None) -> dict:
    """The deterministic pass and the service's T = 4 pass in turn on ≈ ``n`` frames spread through the split.
    ``others``: runtime → (deterministic, T = 4) Perceptors, run after torch's two on each frame; their figures
    (and every runtime's ``rmse_mc4_m`` over the timed frames) come back under ``"runtimes"``."""
    pairs = {"torch": (multi, service_perceptor(multi.model, threads)), **(others or {})}
    sub = frames[:: max(1, len(frames) // n)]
    f0 = sub[0]  # warm-up: the allocator and oneDNN's kernel choice
    for det_p, mc_p in pairs.values():
        det_p.predict(f0.rgb, f0.sparse_depth, f0.intrinsics)
        mc_p.predict(f0.rgb, f0.sparse_depth, f0.intrinsics, detect=False)
    det = {r: [] for r in pairs}
    mc = {r: [] for r in pairs}
    acc = {r: DepthAccumulator() for r in pairs}
    for f in sub:
        for r, (det_p, mc_p) in pairs.items():
            det[r].append(det_p.predict(f.rgb, f.sparse_depth, f.intrinsics).ms)
            p = mc_p.predict(f.rgb, f.sparse_depth, f.intrinsics, detect=False)
            mc[r].append(p.ms)
            acc[r].add(p.depth, f.depth)
    runtimes = {r: {"ms_per_frame": float(np.median(det[r])), "ms_per_frame_mc4": float(np.median(mc[r])),
                    "rmse_mc4_m": acc[r].rmse} for r in pairs}
    return {**{k: runtimes["torch"][k] for k in ("ms_per_frame", "ms_per_frame_mc4")}, "timed_frames": len(sub),
            "runtimes": runtimes}


def _runtime_list(options: dict[str, str]) -> list[str]:
    from perception.infer import RUNTIMES

    names = [r.strip() for r in options.get("runtimes", ",".join(RUNTIMES)).split(",") if r.strip()]
    bad = [r for r in names if r not in RUNTIMES]
    if bad:
        raise ValueError(f"runtimes: unknown {', '.join(bad)} (known: {', '.join(RUNTIMES)})")
    return ["torch", *dict.fromkeys(r for r in names if r != "torch")]  # torch: the reference, always


def _runtime_accuracy(frames: list, ref: list, multi, single) -> dict:
    """One runtime's accuracy figures on ``frames``, and how far its outputs lie from torch's (``ref``: per
    frame torch's multi-task (depth, boxes, labels, scores))."""
    from conventions.frames import CLASS_NAMES
    from perception.data import frame_targets, object_mask

    a, a_single, a_obj, det = DepthAccumulator(), DepthAccumulator(), DepthAccumulator(), DetectionAccumulator()
    dmed, dmax, box_px, score = [], 0.0, 0.0, 0.0
    same_boxes = 0
    for f, (d0, b0, l0, s0) in zip(frames, ref, strict=True):
        pm = multi.predict(f.rgb, f.sparse_depth, f.intrinsics)
        ps = single.predict(f.rgb, f.sparse_depth, f.intrinsics)
        a.add(pm.depth, f.depth)
        a_obj.add(pm.depth, f.depth, object_mask(f))
        a_single.add(ps.depth, f.depth)
        gb, gl = frame_targets(f)
        det.add(pm.boxes, pm.labels, pm.scores, gb, gl)
        diff = np.abs(pm.depth - d0)
        dmed.append(float(np.median(diff)))
        dmax = max(dmax, float(diff.max()))
        if len(pm.boxes) == len(b0) and (pm.labels == l0).all():
            same_boxes += 1
            if len(b0):
                box_px = max(box_px, float(np.abs(pm.boxes - b0).max()))
                score = max(score, float(np.abs(pm.scores - s0).max()))
    map50, per_class = det.map(0.5)
    return {"rmse_m": a.rmse, "mae_m": a.mae, "rmse_object_multi_m": a_obj.rmse, "rmse_single_task_m": a_single.rmse,
            "map50": map50, "ap50": {CLASS_NAMES[c]: v for c, v in per_class.items()},
            "vs_torch": {"depth_median_abs_diff_m": float(np.median(dmed)), "depth_max_abs_diff_m": dmax,
                         "frames_same_boxes": same_boxes, "box_max_diff_px": box_px, "score_max_diff": score}}


def _runtime_bars(res: dict) -> dict:
    """The bars for the runtime the service runs, against torch in the same run."""
    from perception.infer import DEFAULT_RUNTIME

    res["runtime_default"] = DEFAULT_RUNTIME
    t, d = res["runtimes"]["torch"], res["runtimes"].get(DEFAULT_RUNTIME)
    if d is None:  # not run (runtimes=...): no figure to hold it to
        return {}
    return {
        "default_runtime_mc4_le_30ms_or_0.35_torch": d["ms_per_frame_mc4"] <= 30.0
        or d["ms_per_frame_mc4"] <= 0.35 * t["ms_per_frame_mc4"],
        "default_runtime_map50_within_0.005": abs(d["map50"] - t["map50"]) <= 0.005,
        "default_runtime_rmse_within_1pct": d["rmse_m"] <= 1.01 * t["rmse_m"],
    }


def _calibrated(perceptor, raw: np.ndarray) -> np.ndarray:
    return raw if perceptor.calibration is None else perceptor.calibration.apply(raw)


def _robust_table(res: dict) -> str:
    lines = ["| input | RMSE multi (m) | RMSE single (m) | object RMSE multi (m) | object RMSE single (m) |"
             " IP-Basic RMSE (m) |", "| --- | --- | --- | --- | --- | --- |"]
    for name, r in res["robustness"].items():
        lines.append(f"| {name} | {r['multi']:.3f} | {r['single']:.3f} | {r['object_multi']:.3f} | "
                     f"{r['object_single']:.3f} | {r['ipbasic']:.3f} |")
    u = res.get("uncertainty")
    if u:
        lines += ["", f"MC-dropout (T = {u['T']}) mean variance (m²), clean input:", "",
                  "| network | annotated-object pixels | other pixels | ratio object/other |",
                  "| --- | --- | --- | --- |"]
        for k in ("multi", "single"):
            o, b = u[f"{k}_object"], u[f"{k}_other"]
            lines.append(f"| {k}-task | {o:.4f} | {b:.4f} | {o / b:.2f} |")
    return "\n".join(lines) + "\n"


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str],
        test_split: Callable[[Path, int, int], list[Path]]) -> dict:
    """``test_split(root, variants_per_scene, frames_per_variant)`` returns the unseen test variants' dataset
    directories (the simulator makes them: service.benchmarks.simulated passes flightsim's)."""
    from rich.progress import Progress

    from conventions.frames import Dataset
    from perception.data import frame_targets, object_mask
    from perception.infer import Perceptor
    from perception.models import build_model
    from perception.show import render_panel

    if meshes:
        raise ValueError("the perception benchmark runs on the built-in scenes' test variants; --mesh is not used")
    root = Path(options.get("data", "data/perception"))
    variants = int(options.get("variants", 1 if quick else 2))
    fpv = int(options.get("frames_per_variant", 3 if quick else 20))
    robustness = options.get("robustness", "0" if quick else "1") not in ("0", "false", "no")
    robust_frames = int(options.get("robust_frames", 12 if quick else 48))
    mc = int(options.get("mc", 4 if quick else 8))
    threads = int(options.get("threads", 2))
    runtimes = _runtime_list(options)

    t0 = time.perf_counter()
    stage_s: dict[str, float] = {}
    dirs = test_split(root, variants, fpv)
    frames = [f for d in dirs for f in Dataset(d)]
    multi = Perceptor(options.get("multi"), threads=threads, runtime="torch")
    single = Perceptor(options.get("single"), threads=threads, detection=False, runtime="torch")

    acc = {k: DepthAccumulator() for k in ("multi", "single", "ipbasic", "nearest", "multi_raw", "single_raw",
                                           "multi_unrefined", "single_unrefined")}
    obj = {k: DepthAccumulator() for k in acc}
    det = DetectionAccumulator()
    bias: dict[str, list[np.ndarray]] = {"multi": [], "multi_raw": []}  # signed errors on object pixels
    ms = []
    ref = []  # torch's multi-task outputs, for the other runtimes' comparison
    with Progress(transient=True) as bar:
        task = bar.add_task("perception: unseen variants", total=len(frames))
        for f in frames:
            pm = multi.predict(f.rgb, f.sparse_depth, f.intrinsics)
            ps = single.predict(f.rgb, f.sparse_depth, f.intrinsics)
            ms.append(pm.ms)
            m = object_mask(f)
            for k, d in (("multi", pm.depth), ("single", ps.depth), ("ipbasic", ip_basic(f.sparse_depth)),
                         ("nearest", nearest_fill(f.sparse_depth)), ("multi_raw", pm.raw_depth),
                         ("single_raw", ps.raw_depth), ("multi_unrefined", _calibrated(multi, pm.raw_depth)),
                         ("single_unrefined", _calibrated(single, ps.raw_depth))):
                acc[k].add(d, f.depth)
                obj[k].add(d, f.depth, m)
            v = m & (f.depth > 0)
            bias["multi"].append((pm.depth - f.depth)[v][::7])
            bias["multi_raw"].append((pm.raw_depth - f.depth)[v][::7])
            gb, gl = frame_targets(f)
            det.add(pm.boxes, pm.labels, pm.scores, gb, gl)
            if len(runtimes) > 1:
                ref.append((pm.depth, pm.boxes, pm.labels, pm.scores))
            bar.advance(task)
    stage_s["main"] = time.perf_counter() - t0
    others, per_runtime = {}, {}
    for r in runtimes[1:]:
        t1 = time.perf_counter()
        rm = Perceptor(options.get("multi"), threads=threads, runtime=r, seed=0)
        rs = Perceptor(options.get("single"), threads=threads, detection=False, runtime=r, seed=0)
        rmc = Perceptor(options.get("multi"), threads=threads, mc_samples=SERVICE_MC_SAMPLES, runtime=r, seed=0)
        per_runtime[r] = {"setup_s": time.perf_counter() - t1}
        with Progress(transient=True) as bar:
            bar.add_task(f"perception: {r} runtime", total=None)
            per_runtime[r].update(_runtime_accuracy(frames, ref, rm, rs))
        others[r] = (rm, rmc)
        del rs
    stage_s["runtimes"] = time.perf_counter() - t0 - stage_s["main"]
    map50, per_class = det.map(0.5)
    from conventions.frames import CLASS_NAMES

    res: dict = {
        "frames": len(frames), "variants": len(dirs),
        "rmse_m": acc["multi"].rmse, "mae_m": acc["multi"].mae,
        "rmse_ipbasic_m": acc["ipbasic"].rmse, "rmse_nearest_m": acc["nearest"].rmse,
        "rmse_single_task_m": acc["single"].rmse, "mae_single_task_m": acc["single"].mae,
        "mae_ipbasic_m": acc["ipbasic"].mae, "mae_nearest_m": acc["nearest"].mae,
        "rmse_object_multi_m": obj["multi"].rmse, "rmse_object_single_m": obj["single"].rmse,
        "rmse_object_ipbasic_m": obj["ipbasic"].rmse, "rmse_object_nearest_m": obj["nearest"].rmse,
        # the networks before their depth calibration (perception.calibration; the figures above are after it)
        "uncalibrated": {"rmse_m": acc["multi_raw"].rmse, "rmse_object_m": obj["multi_raw"].rmse,
                         "rmse_single_task_m": acc["single_raw"].rmse,
                         "rmse_object_single_m": obj["single_raw"].rmse,
                         "object_median_error_m": float(np.median(np.concatenate(bias["multi_raw"])))},
        # calibrated but without the edge refinement (perception.edge_refine; the figures above have it)
        "unrefined": {"rmse_m": acc["multi_unrefined"].rmse, "rmse_object_m": obj["multi_unrefined"].rmse,
                      "rmse_single_task_m": acc["single_unrefined"].rmse,
                      "rmse_object_single_m": obj["single_unrefined"].rmse},
        "edge_refine": multi.edge_refine.to_dict() if multi.edge_refine else None,
        "object_median_error_m": float(np.median(np.concatenate(bias["multi"]))),
        "calibration": {"multi": multi.calibration is not None, "single": single.calibration is not None},
        "map50": map50, "ap50": {CLASS_NAMES[c]: v for c, v in per_class.items()},
        "ms_per_frame_in_loop": float(np.median(ms)), "threads": threads,
    }
    res.update(_timing_pass(multi, frames, threads, others=others))
    res["runtimes"]["torch"].update(
        rmse_m=res["rmse_m"], mae_m=res["mae_m"], rmse_object_multi_m=res["rmse_object_multi_m"],
        rmse_single_task_m=res["rmse_single_task_m"], map50=res["map50"], ap50=res["ap50"], setup_s=0.0)
    for r, v in per_runtime.items():
        res["runtimes"][r].update(v)
    del others
    r34 = Perceptor.from_model(build_model("resnet34").eval(), threads=threads)  # untrained: speed only
    res["ms_per_frame_resnet34"] = _time_model(r34, frames[0], 1 if quick else 3, warmup=not quick)
    res["ms_per_frame_default_timed"] = _time_model(multi, frames[0], 5 if quick else 20)
    res["ms_per_frame_mc4_burst"] = service_frame_ms(multi.model, frames[0], threads, 5 if quick else 20)
    res["ms_per_frame_mc4_detect"] = service_frame_ms(multi.model, frames[0], threads, 3 if quick else 10,
                                                      detect=True)
    del r34
    stage_s["timing"] = time.perf_counter() - t0 - stage_s["main"] - stage_s["runtimes"]

    if robustness:
        sub = frames[:: max(1, len(frames) // robust_frames)][:robust_frames]
        conds: dict[str, callable] = {"clean": lambda f, rng: f.sparse_depth}
        for lvl in NOISE_LEVELS:
            conds[f"noise {int(lvl * 100)}%"] = lambda f, rng, lvl=lvl: add_distance_noise(f.sparse_depth, lvl, rng)
        conds["missing boxes"] = lambda f, rng: drop_boxes(f.sparse_depth, rng)[0]
        res["robustness"] = {}
        with Progress(transient=True) as bar:
            task = bar.add_task("perception: robustness", total=len(conds) * len(sub))
            for ci, (name, fn) in enumerate(conds.items()):
                a = {k: DepthAccumulator() for k in ("multi", "single", "ipbasic")}
                o = {k: DepthAccumulator() for k in a}
                for i, f in enumerate(sub):
                    sp = fn(f, np.random.default_rng([ci, i]))
                    m = object_mask(f)
                    for k, d in (("multi", multi.predict(f.rgb, sp, f.intrinsics).depth),
                                 ("single", single.predict(f.rgb, sp, f.intrinsics).depth), ("ipbasic", ip_basic(sp))):
                        a[k].add(d, f.depth)
                        o[k].add(d, f.depth, m)
                    bar.advance(task)
                res["robustness"][name] = {"multi": a["multi"].rmse, "single": a["single"].rmse,
                                           "object_multi": o["multi"].rmse, "object_single": o["single"].rmse,
                                           "ipbasic": a["ipbasic"].rmse}
        unc = {"T": mc}
        for k, p in (("multi", multi), ("single", single)):
            mcp = Perceptor.from_model(p.model, threads=threads, mc_samples=mc)
            so = sb = 0.0
            no = nb = 0
            for f in sub:
                v = mcp.predict(f.rgb, f.sparse_depth, f.intrinsics).variance
                m, valid = object_mask(f), f.depth > 0
                so, no = so + float(v[m & valid].sum()), no + int((m & valid).sum())
                sb, nb = sb + float(v[~m & valid].sum()), nb + int((~m & valid).sum())
            unc[f"{k}_object"], unc[f"{k}_other"] = so / max(no, 1), sb / max(nb, 1)
        res["uncertainty"] = unc
        res["robust_frames"] = len(sub)
        (out_dir / "robustness.md").write_text(_robust_table(res))
        res["robustness_table"] = str(out_dir / "robustness.md")

        stage_s["robustness"] = time.perf_counter() - t0 - sum(stage_s.values())
    res["stage_s"] = stage_s
    mcp = Perceptor.from_model(multi.model, threads=threads, mc_samples=mc)
    f0 = frames[0]
    panel = render_panel(f0, mcp.predict(f0.rgb, f0.sparse_depth, f0.intrinsics), out_dir / "panel.png",
                         title="multi-task default, unseen variant", ipbasic=ip_basic(f0.sparse_depth))
    res["panel"] = str(panel)
    res["bars"] = {
        "rmse_le_0.7_ipbasic": res["rmse_m"] <= 0.7 * res["rmse_ipbasic_m"],
        # the bars for the networks trained on the frames missions fly
        "rmse_le_0.25_ipbasic": res["rmse_m"] <= 0.25 * res["rmse_ipbasic_m"],
        "map50_ge_0.9": res["map50"] >= 0.9,
        "every_ap50_ge_0.8": bool(res["ap50"]) and min(res["ap50"].values()) >= 0.8,
        "rmse_lt_nearest": res["rmse_m"] < res["rmse_nearest_m"],
        "object_multi_lt_single": res["rmse_object_multi_m"] < res["rmse_object_single_m"],
        "map50_ge_0.8": res["map50"] >= 0.8,
        "ms_le_150": res["ms_per_frame"] <= 150.0,
        "ms_mc4_le_150": res["ms_per_frame_mc4"] <= 150.0,
    }
    res["bars"].update(_runtime_bars(res))
    (out_dir / "result.json").write_text(json.dumps(res, indent=2, default=float))
    return res


if __name__ == "__main__":  # pragma: no cover - convenience
    t = time.perf_counter()
    print(json.dumps(run(True, [], Path("out/bench/perception"), {}), default=float))
    print(time.perf_counter() - t)
