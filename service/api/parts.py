"""Multipart uploads read by hand: a JSON part may come as a form field (`-F "meta=<meta.json"`) or as a file
(`-F meta=@meta.json`), and the OpenAPI document describes each part exactly (see ``multipart_body``)."""

from __future__ import annotations

import json
import math
from typing import Any

from fastapi import HTTPException, Request
from pydantic import BaseModel, ValidationError
from starlette.datastructures import FormData, UploadFile

from service.api.errors import unprocessable


async def read_form(request: Request) -> FormData:
    """The request's multipart form. A body that is not one (another content type, or malformed: Starlette's
    own answer) is a 400, like a JSON body that is not JSON; a part that does not parse is a 422 naming it."""
    ctype = request.headers.get("content-type", "")
    if not ctype.startswith("multipart/form-data"):
        raise HTTPException(400, [{"loc": ["body"], "msg": "body: expected multipart/form-data, got "
                                   f"{ctype[:60] or 'no content type'!r}", "type": "multipart_invalid"}])
    return await request.form()


async def part_bytes(form: FormData, name: str, required: bool = False) -> bytes | None:
    """A part's bytes, whether sent as a file or as a plain field; None (or 422 when required) if absent/empty."""
    v = form.get(name)
    data = (await v.read()) if isinstance(v, UploadFile) else (v.encode("utf-8") if isinstance(v, str) else None)
    if not data:
        if required:
            raise unprocessable(("body", name), f"{name}: required part missing or empty")
        return None
    return data


def _no_constant(name: str):
    raise ValueError(f"{name} is not a number JSON allows")


def _finite_float(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"{text[:40]} is out of the float range")
    return x


def strict_json(data: bytes | str, loc: tuple) -> Any:
    """JSON with NaN, Infinity and overflowing numbers (1e999) refused: 422 naming the part."""
    try:
        return json.loads(data, parse_constant=_no_constant, parse_float=_finite_float)
    except (ValueError, UnicodeDecodeError) as e:
        raise unprocessable(loc, f"{'.'.join(str(x) for x in loc[1:])}: not valid JSON ({str(e)[:200]})") from e


def validate_part(model: type[BaseModel], data: Any, loc: tuple) -> BaseModel:
    """``model`` from a decoded JSON part, every error as a 422 naming the field inside the part."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        where = (*loc, *[str(x) for x in err["loc"]])
        raise unprocessable(where, f"{'.'.join(where[1:])}: {err['msg']}") from e


def multipart_body(required: list[str], properties: dict[str, dict], json_parts: tuple[str, ...]) -> dict:
    """``openapi_extra`` for a hand-read multipart body: JSON parts say so in their encoding."""
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {
        "schema": {"type": "object", "required": required, "properties": properties},
        "encoding": {name: {"contentType": "application/json"} for name in json_parts}}}}}


def binary(description: str) -> dict:
    return {"type": "string", "format": "binary", "description": description}


def ref(model: type[BaseModel], description: str) -> dict:
    return {"$ref": f"#/components/schemas/{model.__name__}", "description": description}
