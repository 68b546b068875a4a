"""API keys: shown once at creation, stored only as a SHA-256 hash (keys are 256-bit random, so a plain
hash is not brute-forceable and lets a lookup stay one indexed query)."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import select

from service.db import ApiKey, Database

LOCAL_OWNER = "local"  # owner of missions made on a loopback server that has no keys configured


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def create_key(db: Database, name: str = "") -> tuple[str, str]:
    """Returns (key id, the secret key to hand out)."""
    key_id = secrets.token_hex(6)
    secret = f"uvs_{key_id}_{secrets.token_urlsafe(32)}"
    with db.session() as s:
        s.add(ApiKey(id=key_id, name=name, key_hash=hash_key(secret)))
    return key_id, secret


def lookup(db: Database, key: str) -> str | None:
    with db.session() as s:
        row = s.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(key), ApiKey.revoked.is_(False)))
        return row.id if row is not None else None


def any_keys(db: Database) -> bool:
    with db.session() as s:
        return s.scalar(select(ApiKey.id).where(ApiKey.revoked.is_(False)).limit(1)) is not None


def list_keys(db: Database) -> list[dict]:
    with db.session() as s:
        return [{"id": k.id, "name": k.name, "created_at": k.created_at, "revoked": k.revoked}
                for k in s.scalars(select(ApiKey).order_by(ApiKey.created_at))]


def revoke(db: Database, key_id: str) -> bool:
    with db.session() as s:
        k = s.get(ApiKey, key_id)
        if k is None:
            return False
        k.revoked = True
        return True
