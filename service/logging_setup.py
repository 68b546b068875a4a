"""One log for a person (or a log shipper) to read: our own records at the chosen level, every third-party one
(MAVSDK, uvicorn's access log, httpx, OpenCV…) at WARNING unless the level is ``debug``, one timestamp format,
no colour codes, and every line redacted (service.redact).

MAVSDK's C++ core prints to stdout by itself, with colour codes and a 12-hour clock; its log callback routes it
here instead, as the ``mavsdk`` logger. OpenCV writes its own lines to stderr with no hook to route them, so it is
held at ERROR unless the level is ``debug``."""

from __future__ import annotations

import atexit
import json
import logging
import sys
import time
from pathlib import Path
from typing import IO

from service import redact

LEVELS = ("critical", "error", "warning", "info", "debug", "trace")
FORMATS = ("text", "json")
TRACE = 5  # uvicorn's level below DEBUG (its ASGI messages)
# the project's loggers (``uavscan.*``: a command's own lines to its user): they log at the chosen level;
# everyone else's stay at WARNING unless debugging
OURS = ("uavscan", "service", "planner", "perception", "flightsim", "conventions", "uvicorn.error")
_MARK = "_uavscan_handler"
# LogRecord attributes; anything else on a record came from ``extra=`` and goes into the JSON line
_STD_ATTRS = frozenset(vars(logging.LogRecord("", 0, "", 0, "", (), None))) | {"message", "asctime",
                                                                               "taskName"}


def timestamp(created: float) -> str:
    """UTC, ISO 8601 to the millisecond: the one format of every line (text and JSON)."""
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(created)) + f".{int(created % 1 * 1000):03d}Z"


class TextFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        line = f"{timestamp(record.created)} {record.levelname:<7} {record.name}: {record.getMessage()}"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        elif record.exc_text:
            line += "\n" + record.exc_text
        return line


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {"ts": timestamp(record.created), "level": record.levelname.lower(), "logger": record.name,
               "msg": record.getMessage()}
        out.update({k: v for k, v in vars(record).items() if k not in _STD_ATTRS and not k.startswith("_")})
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str, ensure_ascii=False)


def level_number(level: str) -> int:
    level = level.lower()
    if level not in LEVELS:
        raise ValueError(f"log level {level!r}: one of {', '.join(LEVELS)}")
    return TRACE if level == "trace" else logging.getLevelName(level.upper())


def make_handler(stream: IO[str] | None = None, fmt: str = "text", path: Path | None = None) -> logging.Handler:
    if fmt not in FORMATS:
        raise ValueError(f"log format {fmt!r}: one of {', '.join(FORMATS)}")
    handler: logging.Handler = (logging.FileHandler(path, encoding="utf-8") if path is not None
                                else logging.StreamHandler(stream or sys.stderr))
    handler.setFormatter(redact.RedactingFormatter(JsonFormatter() if fmt == "json" else TextFormatter()))
    return handler


def configure(level: str = "info", fmt: str = "text", stream: IO[str] | None = None) -> None:
    """Replaces the root logger's handler (ours, from an earlier call, or basicConfig's) with one writing
    ``stream`` (default stderr). Safe to call again: the last call wins."""
    redact.install()
    n = level_number(level)
    logging.addLevelName(TRACE, "TRACE")
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, _MARK, False) or isinstance(h, logging.StreamHandler) and not isinstance(
                h, logging.FileHandler) and h.stream in (sys.stderr, sys.stdout):
            root.removeHandler(h)
    handler = make_handler(stream, fmt)
    setattr(handler, _MARK, True)
    root.addHandler(handler)
    debugging = n <= logging.DEBUG
    root.setLevel(n if debugging else max(n, logging.WARNING))
    for name in OURS:
        logging.getLogger(name).setLevel(n)
    for name in ("uvicorn.access", "uvicorn.asgi", "mavsdk", "httpx", "httpcore"):
        logging.getLogger(name).setLevel(n if debugging else max(n, logging.WARNING))
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access", "uvicorn.asgi"):
        lg = logging.getLogger(name)  # uvicorn's own handlers (if a dictConfig ran) would print a second copy
        for h in list(lg.handlers):
            lg.removeHandler(h)
        lg.propagate = True
    route_mavsdk()
    quiet_opencv(debugging)


def uvicorn_options() -> dict:
    """uvicorn.run/Config keywords that leave logging as ``configure`` made it: no dictConfig of uvicorn's own
    (its colour formatters and handlers), no level of its own on its loggers."""
    return {"log_config": None, "log_level": None}


_MAVSDK_LEVELS = {0: logging.DEBUG, 1: logging.INFO, 2: logging.WARNING, 3: logging.ERROR}
_mavsdk_routed = False


def route_mavsdk() -> None:
    """MAVSDK's core log into the ``mavsdk`` logger (its default printer is switched off). Idempotent."""
    global _mavsdk_routed
    if _mavsdk_routed:
        return
    try:
        from mavsdk import log_subscribe, log_unsubscribe
    except Exception:  # not installed, or its native library does not load: nothing to route
        return
    log = logging.getLogger("mavsdk")

    def on_log(level, message: str, file: str | None, line: int) -> bool:
        lvl = _MAVSDK_LEVELS.get(int(level), logging.INFO)
        if log.isEnabledFor(lvl):
            log.log(lvl, "%s", message.rstrip())
        return True  # handled: the core prints nothing itself

    log_subscribe(on_log)
    atexit.register(log_unsubscribe)  # no callback into a finalising interpreter
    _mavsdk_routed = True


def quiet_opencv(debugging: bool) -> None:
    try:
        import cv2
    except Exception:
        return
    try:  # 5 = DEBUG, 2 = ERROR (OpenCV's own scale)
        cv2.setLogLevel(5 if debugging else 2)
    except Exception:
        pass


def route_to_file(names: tuple[str, ...], path: Path, level: int = logging.DEBUG, fmt: str = "text") -> logging.Handler:
    """Sends the named loggers to ``path`` only (not to the console): a simulated vehicle's chatter beside a
    report. Returns the handler, for ``unroute``."""
    handler = make_handler(fmt=fmt, path=Path(path))
    for name in names:
        lg = logging.getLogger(name)
        lg.addHandler(handler)
        lg.setLevel(level)
        lg.propagate = False
    return handler


def unroute(names: tuple[str, ...], handler: logging.Handler) -> None:
    for name in names:
        lg = logging.getLogger(name)
        lg.removeHandler(handler)
        lg.propagate = True
    handler.close()
