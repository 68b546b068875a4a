"""`uavscan keys create|list|revoke`: API keys of the mission service (stored hashed).

The key database is the one `uavscan serve` uses: --data-dir, else UAVSCAN_DATA_DIR, else serve's default
(data/service under the working directory), or --database-url / UAVSCAN_DATABASE_URL."""

from __future__ import annotations

from pathlib import Path

import typer


def _settings(data_dir: Path | None, database_url: str | None):
    from service.config import Settings

    over = {k: v for k, v in {"data_dir": data_dir, "database_url": database_url}.items() if v is not None}
    return Settings(**over)


def _where(s) -> str:
    return s.database_url if s.database_url else str((s.data_dir / "uavscan.db").resolve())


def _db(data_dir: Path | None, database_url: str | None, create: bool = False):
    """The service's database. Only `create` may make a new one: listing or revoking in a directory that holds
    none would otherwise leave an empty database there and list nothing, silently."""
    from service.db import Database

    s = _settings(data_dir, database_url)
    if not s.database_url and not (s.data_dir / "uavscan.db").is_file():
        if not create:
            typer.echo(f"no key database at {_where(s)}: pass the --data-dir (or set UAVSCAN_DATA_DIR) that "
                       "`uavscan serve` uses, or create a key first with `uavscan keys create`", err=True)
            raise typer.Exit(2)
        s.data_dir.mkdir(parents=True, exist_ok=True)
    return Database(s.resolved_database_url()), _where(s)


_DATA = typer.Option(None, "--data-dir", help="Service data directory (UAVSCAN_DATA_DIR; default: serve's, "
                     "data/service).")
_URL = typer.Option(None, "--database-url", help="SQLAlchemy URL (UAVSCAN_DATABASE_URL).")


def create(name: str = typer.Option("", "--name", help="A label for the key."),
           data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """Create a key; it is printed once and stored only as a hash."""
    from service.apikeys import create_key

    db, where = _db(data_dir, database_url, create=True)
    key_id, secret = create_key(db, name)
    typer.echo(f"key id: {key_id} (stored in {where}; serve with the same data directory)", err=True)
    typer.echo(secret)


def list_(data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """List keys (ids and names; secrets are never stored)."""
    from service.apikeys import list_keys

    db, where = _db(data_dir, database_url)
    keys = list_keys(db)
    if not keys:
        typer.echo(f"no keys in {where}", err=True)
    for k in keys:
        typer.echo(f"{k['id']}\t{'revoked' if k['revoked'] else 'active'}\t{k['name']}")


def revoke(key_id: str, data_dir: Path | None = _DATA, database_url: str | None = _URL) -> None:
    """Revoke a key by id."""
    from service.apikeys import revoke as do_revoke

    db, where = _db(data_dir, database_url)
    if not do_revoke(db, key_id):
        typer.echo(f"no key {key_id} in {where}", err=True)
        raise typer.Exit(1)


def register(app: typer.Typer, groups: dict[str, typer.Typer]) -> None:
    g = groups["keys"]
    g.command("create")(create)
    g.command("list")(list_)
    g.command("revoke")(revoke)
