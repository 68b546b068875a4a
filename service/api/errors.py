"""Error responses in FastAPI's validation shape, so every 422 names its field the same way."""

from __future__ import annotations

from fastapi import HTTPException


def unprocessable(loc: tuple, msg: str) -> HTTPException:
    return HTTPException(422, detail=[{"loc": list(loc), "msg": msg, "type": "value_error"}])
