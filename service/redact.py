"""API keys never reach a log: the SSE route accepts ``?api_key=`` (browsers' EventSource cannot set headers),
and uvicorn's access log, httpx's request log and our own messages would otherwise write it out in clear."""

from __future__ import annotations

import logging
import re

# '%' ends the value: a message template's "api_key=%s" must stay a placeholder (its argument is redacted)
_QUERY_KEY = re.compile(r"((?:^|[?&;\s])api_key=)[^&\s\"'%]+", re.IGNORECASE)
# the form apikeys.create_key hands out: uvs_<id>_<secret>; the id may stay, it names the key without opening it
_SECRET = re.compile(r"\b(uvs_[0-9a-f]{12}_)[A-Za-z0-9_-]{8,}")
REDACTED = "[redacted]"


def redact(text: str) -> str:
    return _SECRET.sub(r"\1" + REDACTED, _QUERY_KEY.sub(r"\1" + REDACTED, text))


def _clean(v):
    return redact(v) if isinstance(v, str) else v


def install() -> None:
    """Redacts every log record as it is made (message and string arguments: uvicorn passes the URL as an
    argument). A record factory, not a logger filter: filters run only on the logger that emits, and uvicorn's
    dictConfig replaces handlers. Idempotent."""
    old = logging.getLogRecordFactory()
    if getattr(old, "_uavscan_redacts", False):
        return

    def factory(*args, **kwargs) -> logging.LogRecord:
        record = old(*args, **kwargs)
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        if isinstance(record.args, tuple):
            record.args = tuple(_clean(a) for a in record.args)
        elif isinstance(record.args, dict):
            record.args = {k: _clean(v) for k, v in record.args.items()}
        return record

    factory._uavscan_redacts = True
    logging.setLogRecordFactory(factory)
