"""Request dependencies: the per-app context (from the lifespan state) and the caller's identity."""

from __future__ import annotations

from dataclasses import dataclass

from fastapi import Depends, HTTPException, Query, Request, Security
from fastapi.security import APIKeyHeader

from service import apikeys
from service.config import Settings
from service.db import Database, Mission
from service.runner import MissionManager
from service.store import get_owned


@dataclass
class AppContext:
    settings: Settings
    db: Database
    manager: MissionManager
    metrics: object
    recon: object


def ctx(request: Request) -> AppContext:
    return request.state.ctx


_key_header = APIKeyHeader(name="X-API-Key", auto_error=False,
                           description="API key from `uavscan keys create`; optional only on a loopback server "
                           "that has no keys.")


def owner(c: AppContext = Depends(ctx), key: str | None = Security(_key_header)) -> str:
    if key:
        who = apikeys.lookup(c.db, key)
        if who is None:
            raise HTTPException(401, "invalid API key", headers={"WWW-Authenticate": "X-API-Key"})
        return who
    if apikeys.any_keys(c.db):
        raise HTTPException(401, "X-API-Key header required", headers={"WWW-Authenticate": "X-API-Key"})
    return apikeys.LOCAL_OWNER


def owner_or_query(c: AppContext = Depends(ctx), key: str | None = Security(_key_header),
                   api_key: str | None = Query(None, max_length=200, description="The API key, for clients that "
                                               "cannot set headers (browser EventSource); X-API-Key wins.")) -> str:
    return owner(c, key or api_key)


def owned_mission(mission_id: str, who: str = Depends(owner), c: AppContext = Depends(ctx)) -> Mission:
    """The caller's mission; another key's mission is indistinguishable from a missing one (404)."""
    return _owned(c, mission_id, who)


def owned_mission_q(mission_id: str, who: str = Depends(owner_or_query), c: AppContext = Depends(ctx)) -> Mission:
    """owned_mission, with the key also accepted as ``?api_key=``."""
    return _owned(c, mission_id, who)


def _owned(c: AppContext, mission_id: str, who: str) -> Mission:
    with c.db.session() as s:
        m = get_owned(s, mission_id, who)
    if m is None:
        raise HTTPException(404, f"mission {mission_id} not found")
    return m
