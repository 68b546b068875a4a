"""An API key never reaches a log, however the client spells it: plain, wholly or partly percent-encoded, under a
percent-encoded parameter name (``api%5Fkey``), or in the X-API-Key header; every logger at its most verbose
(uvicorn's ASGI trace prints the request headers and the raw query string)."""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from urllib.parse import unquote

import httpx
import pytest
from helpers import free_tcp_port
from svc_helpers import mission_body

from service import apikeys, logging_setup
from service.db import Database
from service.redact import redact


@contextlib.contextmanager
def logging_restored():
    """The logging configuration as it was before the block (logging_setup.configure changes process state)."""
    root = logging.getLogger()
    names = set(logging_setup.OURS) | {"uvicorn", "uvicorn.access", "uvicorn.asgi", "mavsdk", "httpx", "httpcore"}
    saved = {n: (lg.level, lg.propagate, list(lg.handlers)) for n in names for lg in [logging.getLogger(n)]}
    root_saved = (root.level, list(root.handlers))
    try:
        yield
    finally:
        for n, (level, prop, handlers) in saved.items():
            lg = logging.getLogger(n)
            lg.setLevel(level)
            lg.propagate = prop
            lg.handlers[:] = handlers
        root.setLevel(root_saved[0])
        root.handlers[:] = root_saved[1]


@contextlib.contextmanager
def live_server(settings, level: str = "trace", fmt: str = "text"):
    """`uavscan serve`'s logging and uvicorn set-up, in a thread: yields (base URL, the log's StringIO)."""
    import uvicorn

    from service.app import create_app

    buf = io.StringIO()
    with logging_restored():
        logging_setup.configure(level, fmt, stream=buf)
        port = free_tcp_port()
        server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port,
                                               **logging_setup.uvicorn_options()))
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            for _ in range(1200):
                if server.started:
                    break
                time.sleep(0.05)
            assert server.started, buf.getvalue()[-3000:]
            yield f"http://127.0.0.1:{port}", buf
        finally:
            server.should_exit = True
            thread.join(timeout=30)


def _spellings(key: str) -> dict[str, tuple[str, dict]]:
    """(query string, headers) per spelling; the query strings go on the wire as written."""
    full = "".join(f"%{b:02X}" for b in key.encode())
    partly = "".join(f"%{ord(ch):02X}" if i % 4 == 1 or ch == "-" else ch for i, ch in enumerate(key))
    return {
        "plain": (f"api_key={key}&follow=false", {}),
        "fully percent-encoded": (f"api_key={full}&follow=false", {}),
        "partly encoded": (f"follow=false&api_key={partly}", {}),
        "api%5Fkey": (f"api%5Fkey={key}&follow=false", {}),
        "api%5Fkey, encoded value": (f"follow=false&%61pi%5fkey={full}", {}),
        "header": ("follow=false", {"X-API-Key": key}),
    }


def _leaks(secret: str, text: str, n: int = 6) -> list[str]:
    """Substrings (n characters) of ``secret`` found in ``text`` or in its percent-decoded form."""
    decoded = text
    for _ in range(3):
        decoded = unquote(decoded)
    return sorted({secret[i:i + n] for i in range(len(secret) - n + 1)
                   if secret[i:i + n] in text or secret[i:i + n] in decoded})


def test_the_key_in_five_spellings_reaches_no_log(settings):
    settings.data_dir.mkdir(parents=True)
    db = Database(settings.resolved_database_url())
    _, key = apikeys.create_key(db, "t")
    db.dispose()
    secret = key.split("_", 2)[2]
    with live_server(settings, "trace") as (base, buf):
        mid = httpx.post(f"{base}/v1/missions", json=mission_body(), headers={"X-API-Key": key}).json()["id"]
        for name, (query, headers) in _spellings(key).items():
            url = httpx.URL(f"{base}/v1/missions/{mid}/events?{query}")
            assert url.query.decode() == query, "httpx re-encoded the query: the test would not send the spelling"
            r = httpx.get(url, headers=headers)
            assert r.status_code == 200 and "event: state" in r.text, (name, r.status_code, r.text[:200])
            logging.getLogger("service.test").info("a message naming the URL %s", f"{base}/x?{query}")
        # a wrong key in every spelling is refused (the spellings really are read as the key)
        bad = key[:-1] + ("A" if key[-1] != "A" else "B")
        for name, (query, headers) in _spellings(bad).items():
            r = httpx.get(httpx.URL(f"{base}/v1/missions/{mid}/events?{query}"), headers=headers)
            assert r.status_code == 401, name
    text = buf.getvalue()
    assert "ASGI" in text and "/events" in text, "the trace and access logs were not captured"
    assert "api%5Fkey=[redacted]" in text
    assert not _leaks(secret, text), _leaks(secret, text)
    assert not _leaks(secret[:-1], text)


@pytest.mark.parametrize("template", [
    "GET /e?api_key={k}&follow=false", "GET /e?api_key={full}", "GET /e?api_key={partly}",
    "GET /e?api%5Fkey={k}", "GET /e?api%5fkey={full}", "GET /e?%61%70%69%5F%6B%65%79={partly}",
    "headers [(b'x-api-key', b'{k}')]", "{{'x-api-key': '{k}'}}", "X-API-Key: {k}",
    "GET /e?next=%2Fy%3Fapi_key%3D{k}", "GET /e?api_key={double}",
])
def test_redact_every_spelling(template):
    key = "uvs_0123456789ab_" + "Qx-7_Zy-3pLm9-Rt2VwKs8-Hn4Jd6Fg1Bc5Ne0Ma"
    full = "".join(f"%{b:02X}" for b in key.encode())
    partly = key.replace("-", "%2D")
    double = full.replace("%", "%25")
    out = redact(template.format(k=key, full=full, partly=partly, double=double))
    assert "[redacted]" in out
    assert not _leaks(key.split("_", 2)[2], out, 5), out


def test_a_logging_template_keeps_its_placeholders(caplog):
    from service import redact as r

    r.install()
    key = "uvs_0123456789ab_" + "S" * 43
    logging.getLogger("service.test").warning("url ?api_key=%s&x=%d", key, 3)
    assert caplog.records[-1].getMessage() == "url ?api_key=uvs_0123456789ab_[redacted]&x=3"
