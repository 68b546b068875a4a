"""`uavscan bench planner`: every planner flies every scene family at unseen seeds (or each ``--mesh``), and is
measured by ground-truth coverage after every view and by TSDF fusion at the end.

Modes (``--set mode=…``, the mission envelope of ``conventions.envelope``):
- ``inspection`` (default): 30 views; the camera may come down to the envelope's standoff from the target box
  and faces the wall; a surface sample counts as covered only when a view sees it in detail (≤ 5 cm/px at
  320×240, ≤ 60° incidence, line of sight by ray casting: planner/benchmarks/coverage.py). Scenes: the six
  classic families and the five that break an orbit (``flightsim.scenes.PLANNER_SCENES``), 3 seeds each
  (1000 + family index + 100·k: never trained on). ``coverage`` is that inspection coverage at the end;
  ``fused_coverage`` the TSDF one.
- ``thesis``: today's setting (the full-frame shell, 15 views, the six classic families at seed 1000 + index,
  ``coverage`` from TSDF fusion as before); curves count a sample once any view sees it.

Per planner: ``auc`` (mean coverage over views 1..B), ``coverage_at`` {5,10,15,30}, ``views_to_{95,90}`` and
``path_to_{95,90}_m`` (to 0.95× / 0.90× the full scan's coverage; null when never), and ``paired``: sac's AUC
minus each planner's, paired by scene and seed, with a 95 % bootstrap interval. ``oracle`` is greedy set cover
over the dense candidate set with ground-truth visibility (the ceiling); ``full`` flies that whole set in
inspection mode (the 288-view hemisphere in thesis mode).

Options (``--set K=V``): ``mode``; ``depth`` = dense | completed; ``pose_noise`` (m and deg σ on the fused
poses, default 0); ``budget``; ``planners`` (``NAME:KEY=VALUE:…`` flies a planner with options of its own,
``nbv:travel_weight=0.4``, paired with the others like any planner); ``scenes``; ``seeds``; ``seed_base`` (1000:
family i's k-th world is seed ``seed_base`` + i + 100·k; another base below the training worlds' 5000 flies
validation worlds, where a planner's options are chosen without selecting on the benchmark's own scenes);
``samples`` (surface samples, 3000);
``points`` (fusion metric points); ``workers`` (scene processes, 2 at most: this is a 2-core machine; 1 runs in
process); ``up`` (z | y, the up axis of ``--mesh`` files); ``cache`` = 0 and ``cache_dir`` (the scenes' ground truth,
out/cache/bench_planner by default, planner/benchmarks/scene_cache.py); with ``depth=completed``, ``gate=off`` (fuse
the completion as it comes) or ``gate.FIELD=V`` (perception.gate.CompletionGate, the service's gate otherwise), and
``photo=off`` (fuse the gated completion without the service's multi-view photometric refinement,
perception.photo_refine).
Decision time is the wall time per view in
``observe`` + ``next_view``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from planner.benchmarks.report import bars, summarise

KEYS = ("coverage", "chamfer_m", "hausdorff_m", "chamfer_rel", "hausdorff_rel", "path_m", "views", "decision_ms")
DEFAULT_PLANNERS = ("nbv", "sac", "orbit", "structure_scan", "random", "ig", "oracle", "full")
THESIS_PLANNERS = DEFAULT_PLANNERS + ("sac_mixed",)
# a 3D trajectory figure costs ~8 s of CPU; the inspection default draws the families an orbit cannot inspect and
# the thesis's tavern (``--set figures=all``: one per family)
DRAWN_FAMILIES = ("courtyard", "cluster", "arcade", "annex_tower", "grove", "tavern")
THESIS_TAVERN = {"chamfer_m": 0.0080, "hausdorff_m": 0.0278, "coverage": 0.946}


def scene_list(options: dict, quick: bool, mode: str, meshes: list[Path]) -> list[tuple[str, int]]:
    from flightsim.scenes import PLANNER_SCENES, SCENE_NAMES

    seeds = int(options.get("seeds", 1 if (quick or mode == "thesis") else 3))
    if meshes:
        # a mesh's seeds vary its clutter, ground and texture and the planners' own seeds; the geometry is the file's
        return [(str(m), k) for k in range(seeds) for m in meshes]
    # the orbit-breaking families first: a run cut short has measured what the inspection mode is for
    default = SCENE_NAMES if mode == "thesis" else PLANNER_SCENES + SCENE_NAMES
    names = options.get("scenes", ("tavern" if mode == "thesis" else "cluster") if quick else ",".join(default))
    base = int(options.get("seed_base", 1000))
    return [(n, base + i + 100 * k) for k in range(seeds) for i, n in enumerate(names.split(",")) if n]


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from planner.benchmarks.planner_scene import IG_BENCH, IG_QUICK, SceneSpec, measure_scene, pin_worker

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mode = options.get("mode", "inspection")
    if mode not in ("inspection", "thesis"):
        raise ValueError(f"mode must be inspection or thesis, got {mode!r}")
    up = options.get("up", "z")
    if up not in ("z", "y"):
        raise ValueError(f"up must be z or y, got {up!r}")
    budget = int(options.get("budget", (12 if quick else 30) if mode == "inspection" else (8 if quick else 15)))
    planners = [p for p in options.get("planners", ",".join(
        THESIS_PLANNERS if mode == "thesis" else DEFAULT_PLANNERS)).split(",") if p]
    scenes = scene_list(options, quick, mode, meshes)
    # scenes are independent: two worker processes on this 2-core machine (``--set workers=1``: in-process)
    workers = max(1, min(int(options.get("workers", 2)), 2, len(scenes)))
    # inspection mode fuses 160×120 depth: its headline is the ground-truth curve, and at the inspection
    # ranges a 160×120 pixel (≤ 9 cm at 11 m) is still finer than the TSDF voxel (bbox diagonal / 200)
    fuse_res = None if quick or mode == "thesis" or options.get("fuse_res") == "full" else (160, 120, 70.0)
    # the scenes' ground truth is cached under out/ (keyed by what made it); quick runs (unless given a
    # ``cache_dir``) and ``--set cache=0`` skip it
    cache_dir = options.get("cache_dir", None if quick else "out/cache/bench_planner")
    if options.get("cache", "1") == "0":
        cache_dir = None
    gate = None
    if options.get("depth", "dense") == "completed":
        from perception.gate import NO_GATE, gate_from_options

        # gate=off fuses the completion as it comes; gate.FIELD=V tries another gate than the service's
        gate = gate_from_options(options) or NO_GATE
    photo = options.get("photo", "on") not in ("off", "0")
    first_of_family: set[str] = set()
    specs = []
    for i, (scene_name, variant) in enumerate(scenes):
        label = f"{scene_name}#{variant}"
        if meshes:  # the file's name; with several seeds, #seed as the families have
            label = Path(scene_name).stem + (f"#{variant}" if len(scenes) > len(meshes) else "")
        family = label.split("#")[0]
        specs.append(SceneSpec(
            name=scene_name, variant=variant, label=label, mesh=bool(meshes), up=up, mode=mode,
            depth_mode=options.get("depth", "dense"), pose_noise=float(options.get("pose_noise", 0.0)),
            budget=budget, planners=planners, full_views=int(options.get("full_views", 48 if quick else 288)),
            n_points=int(options.get("points", 4000 if quick else 12000)),
            n_samples=int(options.get("samples", 1500 if quick else 3000)),
            intr=(160, 120, 70.0) if quick else (320, 240, 70.0), fuse_intr=fuse_res, quick=quick,
            out_dir=str(out_dir),
            ig_options=IG_QUICK if quick else IG_BENCH, draw_trajectories=family not in first_of_family and (
                bool(meshes) or quick or mode == "thesis" or family in DRAWN_FAMILIES or options.get("figures") == "all"),
            draw_dissimilarity=i == 0, cache_dir=cache_dir, gate=gate, photo=photo))
        first_of_family.add(family)
    if specs and specs[0].depth_mode not in ("dense", "completed"):
        raise ValueError(f"depth must be dense or completed, got {specs[0].depth_mode!r}")
    done: dict[str, dict] = {}
    t_start = time.perf_counter()
    with Progress(TextColumn("[bold]bench planner {task.fields[what]}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), transient=False) as progress:
        task = progress.add_task("scenes", total=len(specs), what="")

        def finished(out: dict) -> None:
            done[out["label"]] = out
            # a long run's finished scenes survive an interruption
            (out_dir / "per_scene.partial.json").write_text(json.dumps({k: v["res"] for k, v in done.items()}))
            progress.update(task, what=f"{out['label']} done")
            progress.advance(task)

        if workers == 1:
            for spec in specs:
                finished(measure_scene(spec, lambda s: progress.update(task, what=s)))
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            # spawn: a forked copy of a process that already holds torch/Open3D thread pools can deadlock
            cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else set()
            pin = len(cores) >= workers and options.get("pin", "1") != "0"
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=pin_worker,
                                     initargs=(cores if pin else set(),)) as pool:
                progress.update(task, what=f"{len(specs)} scenes on {workers} workers")
                for fut in as_completed([pool.submit(measure_scene, spec) for spec in specs]):
                    finished(fut.result())
    per_scene = {s.label: done[s.label]["res"] for s in specs}
    curves: dict[str, list[np.ndarray]] = {}
    for s in specs:
        for name, c in done[s.label]["curves"].items():
            curves.setdefault(name, []).append(np.asarray(c))
    pngs = [done[s.label]["pngs"] for s in specs]
    result = summarise(per_scene, planners, curves, budget, mode, specs[0].depth_mode, out_dir, KEYS)
    result["bars"] = bars(result, per_scene, mode)
    if gate is not None:
        from perception.photo_refine import DEFAULT_PHOTO_REFINE

        result["gate"] = gate.to_dict()
        result["photo_refine"] = DEFAULT_PHOTO_REFINE.to_dict() if photo else None
    result["pngs"].update(trajectories=[p["trajectories"] for p in pngs if "trajectories" in p],
                          bov_dissimilarity=next((p["bov_dissimilarity"] for p in pngs
                                                  if "bov_dissimilarity" in p), None))
    result["ground_truth_cached"] = f"{sum(bool(done[s.label].get('cached')) for s in specs)}/{len(specs)}"
    if meshes:
        result["meshes"] = {s.label: done[s.label]["target"] for s in specs}
    result.update(pose_noise=specs[0].pose_noise, thesis_tavern=THESIS_TAVERN, workers=workers,
                  seconds=round(time.perf_counter() - t_start, 1))
    return result
