"""Where the vehicle's camera frames go: a callback, a dataset directory, or an HTTP POST (conventions/wire.py)."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

from conventions.frames import DatasetWriter, Frame

log = logging.getLogger(__name__)


class FrameSink:
    """Receives (frame, meta); ``delivered`` / ``failed`` count outcomes. ``deliver`` may block (run it off-loop)."""

    def __init__(self) -> None:
        self.delivered = 0
        self.failed = 0

    def deliver(self, frame: Frame, meta: dict) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class CallbackSink(FrameSink):
    def __init__(self, fn: Callable[[Frame, dict], None]):
        super().__init__()
        self.fn = fn

    def deliver(self, frame: Frame, meta: dict) -> None:
        self.fn(frame, meta)
        self.delivered += 1


class DatasetSink(FrameSink):
    """Writes frames in the dataset format; the writer is created at the first frame (it needs intrinsics)."""

    def __init__(self, root: Path, scene: dict | None = None):
        super().__init__()
        self.root = Path(root)
        self.scene = scene or {}
        self._writer: DatasetWriter | None = None

    def deliver(self, frame: Frame, meta: dict) -> None:
        if self._writer is None:
            self._writer = DatasetWriter(self.root, frame.intrinsics, scene={**self.scene, "source": "vehicle",
                                                                          "origin": meta.get("origin")})
        self._writer.add(frame)
        self.delivered += 1


class HttpSink(FrameSink):
    """POSTs each frame as multipart (conventions/wire.py); never raises.

    A transient failure (connection refused, timeout, 5xx) is retried with exponential backoff for up to
    ``retry_for_s`` (and at most ``retries`` attempts when given): a frame outlives a server restart. A 4xx is
    the receiver refusing this frame; resending it cannot help, so it is counted as failed at once.
    """

    def __init__(self, url: str, api_key: str | None = None, timeout_s: float = 10.0, retries: int | None = None,
                 retry_for_s: float = 60.0, backoff_s: float = 0.25, max_backoff_s: float = 4.0):
        import httpx

        super().__init__()
        self.url = url
        headers = {"X-API-Key": api_key} if api_key else {}
        self._client = httpx.Client(timeout=timeout_s, headers=headers)
        self.retries, self.retry_for_s = retries, retry_for_s
        self.backoff_s, self.max_backoff_s = backoff_s, max_backoff_s
        self.last_error: str | None = None
        self.attempts = 0

    def deliver(self, frame: Frame, meta: dict) -> None:
        import httpx

        from conventions.wire import encode_frame

        files, data = encode_frame(frame, meta)
        t0, delay, attempt = time.monotonic(), self.backoff_s, 0
        while True:
            attempt += 1
            self.attempts += 1
            try:
                r = self._client.post(self.url, files=files, data=data)
                if r.status_code < 300:
                    self.delivered += 1
                    return
                self.last_error = f"HTTP {r.status_code}: {r.text[:200]}"
                if r.status_code < 500:
                    break
            except httpx.HTTPError as e:
                self.last_error = f"{type(e).__name__}: {e}"
            if self.retries is not None and attempt >= self.retries:
                break
            if time.monotonic() - t0 + delay > self.retry_for_s:
                break
            time.sleep(delay)
            delay = min(delay * 2.0, self.max_backoff_s)
        self.failed += 1
        log.error("frame %s not delivered to %s after %d attempts: %s", meta.get("mission_seq"), self.url, attempt,
                  self.last_error)

    def close(self) -> None:
        self._client.close()


def make_sink(target: str | Path | Callable | FrameSink | None, api_key: str | None = None) -> FrameSink | None:
    """A URL (http/https) → HttpSink, a callable → CallbackSink, a path → DatasetSink, None → no sink."""
    if target is None or isinstance(target, FrameSink):
        return target
    if callable(target):
        return CallbackSink(target)
    s = str(target)
    if s.startswith(("http://", "https://")):
        return HttpSink(s, api_key=api_key)
    return DatasetSink(Path(s))
