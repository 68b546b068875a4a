"""API keys never reach a log: the SSE route accepts ``?api_key=`` (browsers' EventSource cannot set headers),
and uvicorn's access log, httpx's request log, uvicorn's ASGI trace (which prints request headers) and our own
messages would otherwise write it out in clear.

A client may spell the key any way the server accepts it: the parameter's name percent-encoded
(``api%5Fkey=``), the value partly or wholly percent-encoded (``%75%76%73…``), or the key in the ``X-API-Key``
header. Starlette decodes all of them, so the log must not rely on one spelling: a query parameter whose name
*decodes* to the key's name loses its whole raw value, and any percent-encoded text that decodes to something
secret is replaced by its redacted decoded form."""

from __future__ import annotations

import logging
import re
from urllib.parse import unquote

REDACTED = "[redacted]"
# names that carry a key: what Starlette reads (api_key) and what a client might plausibly send instead
_KEY_NAMES = frozenset({"api_key", "apikey", "api-key", "x-api-key", "x_api_key"})

# A template ("api_key=%s", args given) keeps its placeholders: there a value stops at a '%' that is not a
# two-hex-digit escape; plain text (no args) takes every character up to a delimiter. A '?' ends a value too,
# so a URL nested in another parameter's value (next=/x?api_key=…) is read as parameters of its own.
_VALUE_PLAIN = r"[^&;?\s\"'<>]*"
_VALUE_TEMPLATE = r"(?:%[0-9A-Fa-f]{2}|[^&;?\s\"'<>%])*"
_PARAM = r"(?P<lead>^|[?&;\s\"'(\[{<,])(?P<name>[A-Za-z0-9_.%+-]{3,60})="
_PARAM_PLAIN = re.compile(_PARAM + f"(?P<value>{_VALUE_PLAIN})")
_PARAM_TEMPLATE = re.compile(_PARAM + f"(?P<value>{_VALUE_TEMPLATE})")
# header spellings: "X-API-Key: v", {'x-api-key': 'v'}, (b'x-api-key', b'v') in uvicorn's ASGI trace
_HEADER = r"(?P<lead>(?:x[-_])?api[-_]?key['\"]?\s*[:,]\s*b?['\"]?)"
_HEADER_PLAIN = re.compile(_HEADER + r"(?P<value>[^'\"\s,)\]}]+)", re.IGNORECASE)
_HEADER_TEMPLATE = re.compile(_HEADER + r"(?P<value>(?:%[0-9A-Fa-f]{2}|[^'\"\s,)\]}%])+)", re.IGNORECASE)
# the form apikeys.create_key hands out: uvs_<id>_<secret>; the id may stay, it names the key without opening
# it. An escape inside the secret (only its '-' as %2D) is part of it.
_SECRET = re.compile(r"\b(uvs_[0-9a-f]{12}_)(?:[A-Za-z0-9_-]|%[0-9A-Fa-f]{2}){8,}")
# a run of URL-ish characters holding at least one escape: decoded, it may spell a key or its parameter
_ENCODED = re.compile(r"[A-Za-z0-9_.~+%=&;/?:@!$*,-]*%[0-9A-Fa-f]{2}[A-Za-z0-9_.~+%=&;/?:@!$*,-]*")


def _decoded(text: str, rounds: int = 3) -> str:
    """``text`` percent-decoded until it stops changing (double encoding included), at most ``rounds`` times."""
    for _ in range(rounds):
        nxt = unquote(text)
        if nxt == text:
            break
        text = nxt
    return text


def _is_key_name(name: str) -> bool:
    return _decoded(name).strip().lower() in _KEY_NAMES


def _shallow(text: str, template: bool) -> str:
    param = _PARAM_TEMPLATE if template else _PARAM_PLAIN
    header = _HEADER_TEMPLATE if template else _HEADER_PLAIN

    def sub_param(m: re.Match) -> str:
        if not m.group("value") or not _is_key_name(m.group("name")):
            return m.group(0)
        return f"{m.group('lead')}{m.group('name')}={REDACTED}"

    text = param.sub(sub_param, text)
    text = header.sub(lambda m: m.group("lead") + REDACTED, text)
    return _SECRET.sub(r"\1" + REDACTED, text)


def redact(text: str, template: bool = False) -> str:
    """``text`` with every API key spelling replaced by ``[redacted]``. ``template``: ``text`` is a logging
    format string whose ``%s``-style placeholders must survive (their arguments are redacted separately)."""
    text = _shallow(text, template)
    if "%" not in text:
        return text

    def sub_encoded(m: re.Match) -> str:
        raw = m.group(0)
        plain = _decoded(raw)
        clean = _shallow(plain, False)
        return clean if clean != plain else raw

    return _ENCODED.sub(sub_encoded, text)


def _clean(v):
    if isinstance(v, str):
        return redact(v)
    if v is None or isinstance(v, bool | int | float):
        return v
    # URLs (httpx.URL), header lists and ASGI messages (uvicorn's trace) are formatted with %s: redact their
    # text, and keep the object itself when it carries nothing secret
    try:
        text = v.decode("latin-1") if isinstance(v, bytes | bytearray) else str(v)
    except Exception:
        return v
    clean = redact(text)
    return v if clean == text else clean


def install() -> None:
    """Redacts every log record as it is made (message and arguments: uvicorn passes the URL as an argument).
    A record factory, not a logger filter: filters run only on the logger that emits, and uvicorn's dictConfig
    replaces handlers. Idempotent."""
    old = logging.getLogRecordFactory()
    if getattr(old, "_uavscan_redacts", False):
        return

    def factory(*args, **kwargs) -> logging.LogRecord:
        record = old(*args, **kwargs)
        if isinstance(record.msg, str):
            record.msg = redact(record.msg, template=bool(record.args))
        elif not record.args and record.msg is not None:
            record.msg = _clean(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_clean(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _clean(v) for k, v in record.args.items()}
        return record

    factory._uavscan_redacts = True
    logging.setLogRecordFactory(factory)


class RedactingFormatter(logging.Formatter):
    """A last pass over the formatted line: tracebacks and ``extra`` fields are rendered only here."""

    def __init__(self, inner: logging.Formatter):
        super().__init__()
        self.inner = inner

    def format(self, record: logging.LogRecord) -> str:
        return redact(self.inner.format(record))
