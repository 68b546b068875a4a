"""`uavscan serve`: the mission service under uvicorn."""

from __future__ import annotations

from pathlib import Path

import typer


def serve(
    host: str | None = typer.Option(None, "--host", help="Bind address (UAVSCAN_HOST; default 127.0.0.1)."),
    port: int | None = typer.Option(None, "--port", help="Port (UAVSCAN_PORT; default 8000; 0 = any free)."),
    data_dir: Path | None = typer.Option(None, "--data-dir", help="Data directory (UAVSCAN_DATA_DIR)."),
    database_url: str | None = typer.Option(None, "--database-url", help="SQLAlchemy URL (UAVSCAN_DATABASE_URL)."),
    perception: str | None = typer.Option(None, "--perception", help="auto, network, classical, or ray://HOST:PORT "
                                           "/ ray:ADDRESS (perception actors on a Ray cluster)."),
    log_level: str = typer.Option("info", "--log-level", help="critical, error, warning, info (the default: one "
                                  "line per mission event), debug (third-party libraries too), trace (ASGI "
                                  "messages). Other libraries log at WARNING unless debug or trace."),
    log_format: str = typer.Option("text", "--log-format", help="text (one timestamped line per record) or json "
                                   "(one JSON object per line, for log shippers)."),
) -> None:
    """Run the REST API. Refuses a non-loopback address while no API key exists, and (on SQLite) a data directory
    another service is using; on PostgreSQL several may share one database and data directory (replicas)."""
    import uvicorn

    from service import apikeys, logging_setup
    from service.app import DataDirInUse, create_app, lock_data_dir, unlock_data_dir
    from service.config import Settings, is_loopback
    from service.db import Database

    try:
        logging_setup.configure(log_level, log_format)
    except ValueError as e:
        typer.echo(f"refusing to start: {e}", err=True)
        raise typer.Exit(2) from None
    over = {k: v for k, v in {"host": host, "port": port, "data_dir": data_dir, "database_url": database_url,
                              "perception": perception}.items() if v is not None}
    settings = Settings(**over)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    try:  # a readable refusal before uvicorn starts; the app's lifespan takes the lock for the process's life
        if not settings.replicated():  # on a database server, replicas share the data directory
            unlock_data_dir(lock_data_dir(settings.data_dir))
    except DataDirInUse as e:
        typer.echo(f"refusing to start: {e}", err=True)
        raise typer.Exit(2) from None
    if not is_loopback(settings.host):
        db = Database(settings.resolved_database_url())
        try:
            if not apikeys.any_keys(db):
                typer.echo(f"refusing to listen on {settings.host}: no API keys exist, so anyone could reach it. "
                           "Create one with `uavscan keys create` (same --data-dir/--database-url) or bind "
                           "127.0.0.1.", err=True)
                raise typer.Exit(2)
        finally:
            db.dispose()
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, **logging_setup.uvicorn_options())


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    app.command("serve", help="Run the mission service (REST API under /v1).")(serve)
