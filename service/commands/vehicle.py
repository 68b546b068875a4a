"""`uavscan sim vehicle`: a standalone simulated drone (JSBSim F450 + MAVSDK autopilot) any MAVLink GCS can fly."""

from __future__ import annotations

import typer


def _triple(s: str, name: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(v) for v in s.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise typer.BadParameter(f"expected three comma-separated numbers E,N,U, got {s!r}", param_hint=name)
    return parts  # type: ignore[return-value]


def vehicle(
    connect: str = typer.Option("udpout://127.0.0.1:14540", "--connect", help="MAVLink link to the ground station "
                                "(udpout://HOST:PORT for a GCS listening there; repeatable via --also)."),
    also: list[str] = typer.Option([], "--also", help="Extra MAVLink link(s), e.g. udpout://127.0.0.1:14550."),
    scene: str = typer.Option("tavern", "--scene", help="Built-in scene name or mesh file to render."),
    frames_to: str | None = typer.Option(None, "--frames-to", help="Dataset directory or http(s) URL for frames."),
    api_key: str | None = typer.Option(None, "--api-key", envvar="UAVSCAN_API_KEY", help="X-API-Key for a URL sink."),
    speedup: float = typer.Option(5.0, "--speedup", min=0.1, max=200.0, help="Sim time per wall time."),
    home_lat: float = typer.Option(47.397742, "--home-lat", min=-90.0, max=90.0),
    home_lon: float = typer.Option(8.545594, "--home-lon", min=-180.0, max=180.0),
    home_alt: float = typer.Option(488.0, "--home-alt", help="Home altitude, m AMSL (the ground)."),
    home_enu: str | None = typer.Option(None, "--home-enu", help="Where home (the take-off pad) is in the scene "
                                        "frame, E,N,U m. Default: 30 m south of the target's bounding box, on its "
                                        "centre line (home at the target's centre would take off inside it)."),
    wind: str = typer.Option("0,0,0", "--wind", help="Steady wind E,N,U in m/s."),
    turbulence: float = typer.Option(0.0, "--turbulence", min=0.0, help="MIL-spec turbulence, wind at 20 ft (m/s)."),
    takeoff_alt: float = typer.Option(10.0, "--takeoff-alt", min=1.0, max=300.0),
    link_loss: float = typer.Option(20.0, "--link-loss-s", min=1.0, max=300.0, help="Return to launch after this "
                                    "many seconds without a ground station heartbeat (COM_DL_LOSS_T)."),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Run the simulated vehicle until Ctrl-C; logs arming, modes, missions (and rejections) and frames."""
    import asyncio
    import contextlib
    import logging
    import signal

    from conventions.geo import GeoPoint
    from flightsim.autopilot import Autopilot, scene_render_fn, standoff_home_enu

    log = logging.getLogger("uavscan.vehicle")
    try:
        render_fn = scene_render_fn(scene, seed=seed)
    except (ValueError, FileNotFoundError) as e:
        raise typer.BadParameter(str(e), param_hint="--scene") from e
    pad = _triple(home_enu, "--home-enu") if home_enu is not None else standoff_home_enu(render_fn.scene.target_bbox)
    ap = Autopilot(connect, extra_connections=tuple(also), render_fn=render_fn, sink=frames_to, api_key=api_key,
                   speedup=speedup, home=GeoPoint(home_lat, home_lon, home_alt),
                   home_enu=pad, wind_enu=_triple(wind, "--wind"),
                   turbulence=turbulence, takeoff_alt_m=takeoff_alt, link_loss_s=link_loss, seed=seed)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError):
                loop.add_signal_handler(sig, stop.set)
        async with ap:
            log.info("scene %s, home at E %.1f N %.1f m in the scene frame, frames to %s; fly it from a ground "
                     "station on %s (Ctrl-C stops)", scene, pad[0], pad[1], frames_to or "nowhere", connect)
            await stop.wait()
        log.info("stopped: %d frames sent, %d missions rejected", ap.frames_sent, len(ap.rejections))

    asyncio.run(main())


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["sim"].command("vehicle", help="Standalone simulated drone that any MAVLink ground station can fly.")(vehicle)
