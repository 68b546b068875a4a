"""Prometheus metrics, one registry per app instance (tests run several apps in one process)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.frames = Counter("uavscan_frames_total", "Frames processed", ["accepted"], registry=self.registry)
        self.frame_seconds = Histogram(
            "uavscan_frame_seconds", "Frame received → next view proposed", registry=self.registry,
            buckets=(0.01, 0.025, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0))
        self.requests = Counter("uavscan_http_requests_total", "HTTP requests", ["method", "status"],
                                registry=self.registry)
        self.server_errors = Counter("uavscan_http_server_errors_total", "HTTP 5xx responses, by route template",
                                     ["route", "status"], registry=self.registry)
        self.running = Gauge("uavscan_missions_running", "Missions with a live runner", registry=self.registry)
        self.mc_samples = Gauge("uavscan_perception_mc_samples", "MC-dropout decoder passes the perception network "
                                "runs per frame (0: classical completion or no sampling)", registry=self.registry)

    def observe_frame(self, seconds: float, accepted: bool) -> None:
        self.frames.labels(accepted=str(accepted).lower()).inc()
        self.frame_seconds.observe(seconds)

    def render(self) -> bytes:
        return generate_latest(self.registry)
