"""`uavscan bench flight`: the F450 under our controller — 10 s hover, 8-waypoint orbit, real-time factor."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np


def _cross_track(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance of p from the segment a→b (3D)."""
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-9), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _wind(options: dict[str, str]) -> tuple[float, float, float]:
    if "wind" not in options:
        return (0.0, 0.0, 0.0)
    parts = [float(v) for v in options["wind"].split(",")]
    if len(parts) != 3:
        raise ValueError(f"--set wind=E,N,U expects three numbers, got {options['wind']!r}")
    return (parts[0], parts[1], parts[2])


def run(quick: bool, meshes: list[Path], out_dir: Path, options: dict[str, str]) -> dict:
    from rich.progress import Progress

    from flightsim.vehicle import F450

    radius = float(options.get("radius", 20.0))
    alt = float(options.get("alt", 10.0))
    n_wp = int(options.get("waypoints", 8))
    speed = float(options.get("speed", 5.0))
    acceptance = float(options.get("acceptance", 1.0))
    turbulence = float(options.get("turbulence", 0.0))
    wind = _wind(options)
    t_wall0 = time.perf_counter()
    v = F450(dt=float(options.get("dt", 0.01)), wind_enu=wind, turbulence=turbulence, seed=int(options.get("seed", 0)))
    track: list[np.ndarray] = []

    def advance(seconds: float) -> None:
        for _ in range(int(round(seconds / 0.05))):
            track.append(v.step(0.05).position.copy())

    # take off from the ground, settle, then hold for 10 s
    v.arm()
    hover_pt = np.array([0.0, 0.0, alt])
    v.set_target(hover_pt, 0.0)
    advance(15.0)
    hover_err = []
    for _ in range(200):
        track.append(v.step(0.05).position.copy())
        hover_err.append(float(np.linalg.norm(track[-1] - hover_pt)))
    hover_track = len(track)

    # orbit: 8 waypoints on a circle, yaw towards the centre, straight legs between them
    wps = [np.array([radius * math.cos(2 * math.pi * k / n_wp), radius * math.sin(2 * math.pi * k / n_wp), alt])
           for k in range(n_wp)]
    reached, max_xt, prev = 0, 0.0, hover_pt
    with Progress(transient=True) as prog:
        task = prog.add_task("orbit waypoints", total=n_wp)
        for wp in wps:
            yaw = math.atan2(-wp[1], -wp[0])
            v.set_target(wp, yaw, speed)
            t_end = v.state.time_s + 60.0
            while v.state.time_s < t_end:
                p = v.step(0.05).position.copy()
                track.append(p)
                max_xt = max(max_xt, _cross_track(p, prev, wp))
                if np.linalg.norm(p - wp) <= acceptance:
                    reached += 1
                    break
            prev = wp
            prog.advance(task)
    sim_s = v.state.time_s
    wall_s = time.perf_counter() - t_wall0
    _plot(np.array(track), hover_track, wps, hover_pt, out_dir / "flight_trajectory.png")
    return {
        "hover_max_err_m": round(max(hover_err), 4),
        "waypoints": n_wp,
        "waypoints_reached": reached,
        "max_track_err_m": round(max_xt, 4),
        "realtime_factor": round(sim_s / wall_s, 1),
        "sim_s": round(sim_s, 2),
        "radius_m": radius,
        "acceptance_m": acceptance,
        "wind_enu": list(wind),
        "turbulence": turbulence,
        "plot": str(out_dir / "flight_trajectory.png"),
    }


def _plot(track: np.ndarray, hover_end: int, wps: list[np.ndarray], hover_pt: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (ax, az) = plt.subplots(1, 2, figsize=(11, 5))
    w = np.array(wps + [wps[0]])
    ax.plot(w[:, 0], w[:, 1], "k--", lw=0.8, label="planned legs")
    ax.plot(track[hover_end:, 0], track[hover_end:, 1], "b-", lw=1.2, label="flown")
    ax.scatter(w[:-1, 0], w[:-1, 1], c="r", zorder=3, label="waypoints")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("orbit (top view)")
    ax.legend(loc="upper right", fontsize=8)
    t = np.arange(len(track)) * 0.05
    err = np.linalg.norm(track[:hover_end] - hover_pt, axis=1)
    az.plot(t[:hover_end], track[:hover_end, 2], label="altitude (m)")
    az.plot(t[:hover_end], err, label="distance from hover point (m)")
    az.axvspan(t[hover_end - 200], t[hover_end - 1], color="g", alpha=0.1, label="10 s hover window")
    az.set_xlabel("sim time (s)")
    az.set_title("take-off and hover")
    az.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
