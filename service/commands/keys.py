"""`uavscan keys create|list|revoke`: API keys of the mission service (stored hashed)."""

from __future__ import annotations

from pathlib import Path

import typer


def _db(data_dir: Path | None, database_url: str | None):
    from service.config import Settings
    from service.db import Database

    over = {k: v for k, v in {"data_dir": data_dir, "database_url": database_url}.items() if v is not None}
    s = Settings(**over)
    s.data_dir.mkdir(parents=True, exist_ok=True)
    return Database(s.resolved_database_url())


_DATA = typer.Option(None, "--data-dir", help="Service data directory (UAVSCAN_DATA_DIR).")
_URL = typer.Option(None, "--database-url", help="SQLAlchemy URL (UAVSCAN_DATABASE_URL).")


def create(name: str = typer.Option("", "--name", help="A label for the key."),
           data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """Create a key; it is printed once and stored only as a hash."""
    from service.apikeys import create_key

    key_id, secret = create_key(_db(data_dir, database_url), name)
    typer.echo(f"key id: {key_id}", err=True)
    typer.echo(secret)


def list_(data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """List keys (ids and names; secrets are never stored)."""
    from service.apikeys import list_keys

    for k in list_keys(_db(data_dir, database_url)):
        typer.echo(f"{k['id']}\t{'revoked' if k['revoked'] else 'active'}\t{k['name']}")


def revoke(key_id: str, data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """Revoke a key by id."""
    from service.apikeys import revoke as do_revoke

    if not do_revoke(_db(data_dir, database_url), key_id):
        typer.echo(f"no key {key_id}", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    g = groups["keys"]
    g.command("create")(create)
    g.command("list")(list_)
    g.command("revoke")(revoke)
