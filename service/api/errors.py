"""Error responses in FastAPI's validation shape, so every 422 names its field the same way, and what a client may
read in any 4xx: our own words, never an exception's class or a library's internal text."""

from __future__ import annotations

import logging
import re

from fastapi import HTTPException

log = logging.getLogger(__name__)

# "(TypeError: 'NoneType' object …)", "ValueError: …": a library's exception, class name first
_EXC_CLASS = re.compile(r"\s*[(\[]?\b(?:[A-Za-z_][\w]*\.)*[A-Z]\w*(?:Error|Exception|Warning|Exit)\b\s*:")
# what Python itself says about its objects: never ours, never useful to a client
_INTERNALS = re.compile(r"NoneType|object is not (?:subscriptable|iterable|callable)|has no attribute|"
                        r"not enough values to unpack|too many values to unpack|unhashable type|"
                        r"positional arguments? but|unexpected keyword argument|Traceback|File \"|"
                        r"list index out of range|index \d+ is out of bounds|invalid literal for int\(\)|"
                        r"<[\w.]+ object at 0x", re.IGNORECASE)


def public(msg: str) -> str:
    """``msg`` as a client may read it: an exception's class and text cut off (the text before it stays), a
    message that is Python's own words replaced by the field's name and "could not be read"."""
    text = str(msg)
    if (m := _EXC_CLASS.search(text)) is not None:
        text = text[:m.start()].rstrip(" (:;,-")
    if _INTERNALS.search(text):
        field, sep, _ = text.partition(":")
        text = f"{field}: could not be read" if sep and " " not in field.strip() else "could not be read"
    if text != msg:
        log.debug("client message %r sent as %r", msg, text)
    return text or "could not be read"


def public_detail(detail):
    """An HTTPException's detail (text, or a list of {loc, msg, type}) with every message made ``public``."""
    if isinstance(detail, str):
        return public(detail)
    if isinstance(detail, list):
        return [{**d, "msg": public(d["msg"])} if isinstance(d, dict) and isinstance(d.get("msg"), str) else d
                for d in detail]
    return detail


def unprocessable(loc: tuple, msg: str) -> HTTPException:
    return HTTPException(422, detail=[{"loc": list(loc), "msg": public(msg), "type": "value_error"}])
