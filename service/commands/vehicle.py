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
    home_enu: str = typer.Option("0,0,0", "--home-enu", help="Where home is in the scene frame (E,N,U m)."),
    wind: str = typer.Option("0,0,0", "--wind", help="Steady wind E,N,U in m/s."),
    turbulence: float = typer.Option(0.0, "--turbulence", min=0.0, help="MIL-spec turbulence, wind at 20 ft (m/s)."),
    takeoff_alt: float = typer.Option(10.0, "--takeoff-alt", min=1.0, max=300.0),
    seed: int = typer.Option(0, "--seed"),
) -> None:
    """Run the simulated vehicle until Ctrl-C; logs arming, modes, missions (and rejections) and frames."""
    import asyncio
    import contextlib
    import logging
    import signal

    from conventions.geo import GeoPoint
    from flightsim.autopilot import Autopilot, scene_render_fn

    log = logging.getLogger("uavscan.vehicle")
    try:
        render_fn = scene_render_fn(scene, seed=seed)
    except (ValueError, FileNotFoundError) as e:
        raise typer.BadParameter(str(e), param_hint="--scene") from e
    ap = Autopilot(connect, extra_connections=tuple(also), render_fn=render_fn, sink=frames_to, api_key=api_key,
                   speedup=speedup, home=GeoPoint(home_lat, home_lon, home_alt),
                   home_enu=_triple(home_enu, "--home-enu"), wind_enu=_triple(wind, "--wind"),
                   turbulence=turbulence, takeoff_alt_m=takeoff_alt, seed=seed)

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError):
                loop.add_signal_handler(sig, stop.set)
        async with ap:
            log.info("scene %s, frames to %s; fly it from a ground station on %s (Ctrl-C stops)", scene,
                     frames_to or "nowhere", connect)
            await stop.wait()
        log.info("stopped: %d frames sent, %d missions rejected", ap.frames_sent, len(ap.rejections))

    asyncio.run(main())


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    groups["sim"].command("vehicle", help="Standalone simulated drone that any MAVLink ground station can fly.")(vehicle)
