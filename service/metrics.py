"""Prometheus metrics of one app instance (its own registry, so apps never share counters).

* ``gf_http_requests_total{method,route,status}`` — every response;
* ``gf_http_request_duration_seconds{method,route}`` — wall time per request;
* ``gf_stage_duration_seconds{stage}`` — per pipeline stage (read, queue, decode, encode,
  decode_mesh, fit, refine, metrics, serialize, ...);
* ``gf_queue_depth`` / ``gf_jobs_running`` — admitted requests waiting / in a worker;
* ``gf_rejected_total{reason}`` — ``queue_full`` and ``timeout``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from starlette.types import ASGIApp, Message, Receive, Scope, Send

_LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0,
                    64.0, 128.0)


class ServiceMetrics:
    """The metric families of one app."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter("gf_http_requests", "HTTP responses.",
                                ("method", "route", "status"), registry=self.registry)
        self.latency = Histogram("gf_http_request_duration_seconds", "Request wall time.",
                                 ("method", "route"), buckets=_LATENCY_BUCKETS,
                                 registry=self.registry)
        self.stages = Histogram("gf_stage_duration_seconds", "Time per pipeline stage.",
                                ("stage",), buckets=_LATENCY_BUCKETS, registry=self.registry)
        self.queue_depth = Gauge("gf_queue_depth", "Admitted requests waiting for a worker.",
                                 registry=self.registry)
        self.running = Gauge("gf_jobs_running", "Jobs running in a worker.",
                             registry=self.registry)
        self.rejected = Counter("gf_rejected", "Requests refused or cut off.", ("reason",),
                                registry=self.registry)

    def pool_changed(self, running: int, waiting: int) -> None:
        self.running.set(running)
        self.queue_depth.set(waiting)

    def observe_stages(self, timings: Mapping[str, float]) -> None:
        for stage, seconds in timings.items():
            if stage != "total":
                self.stages.labels(stage=stage).observe(max(0.0, float(seconds)))


class MetricsMiddleware:
    """Pure ASGI middleware counting responses by route template (bounded label set)."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            route = _route_template(scope)
            method = scope.get("method", "")
            self.metrics.requests.labels(method=method, route=route, status=str(status)).inc()
            self.metrics.latency.labels(method=method, route=route).observe(
                time.perf_counter() - start)


def _route_template(scope: Mapping[str, Any]) -> str:
    route = scope.get("route")
    path = getattr(route, "path", None)
    return str(path) if path else "unmatched"
