"""Prometheus metrics (`GET /metrics`), one registry per app, and the middleware that gives every request an id.

Counted as they happen: HTTP requests and their latency (by route template), stream frames by outcome and the
frames skipped, one-shot fixes by status, time per engine stage. Read at each scrape: open sessions, jobs
by kind and state, regions by state, and the region cache's hits, misses and loads.
"""

from __future__ import annotations

import re
import time
import uuid
from collections.abc import Iterator
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from app.api.guard import ASGIApp, Message, Receive, Scope, Send
from app.api.logs import request_id
from app.services import Services

LATENCY_BUCKETS = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
GOOD_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class StateCollector(Collector):
    """Gauges read from the service at scrape time."""

    def __init__(self, services: Services) -> None:
        self.services = services

    def collect(self) -> Iterator[Any]:
        s = self.services
        sessions = GaugeMetricFamily("vnps_sessions", "open streaming sessions")
        sessions.add_metric([], len(s.engine.sessions))
        yield sessions
        jobs = GaugeMetricFamily("vnps_jobs", "jobs by kind and state", labels=["kind", "state"])
        for (kind, state), n in s.stores.jobs.counts().items():
            jobs.add_metric([kind, state], n)
        yield jobs
        regions = GaugeMetricFamily("vnps_regions", "regions by state", labels=["state"])
        for state, n in s.stores.regions.counts().items():
            regions.add_metric([state], n)
        yield regions
        cache = s.engine.cache
        for name, value, doc in (("hits", cache.hits, "region context requests served from the cache"),
                                 ("misses", cache.misses, "region context requests that had to load"),
                                 ("loads", cache.loads, "region contexts loaded from the store")):
            family = CounterMetricFamily(f"vnps_region_cache_{name}", doc)
            family.add_metric([], value)
            yield family


class Metrics:
    """The app's metrics."""

    def __init__(self, services: Services) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter("vnps_http_requests", "HTTP requests answered", ["method", "route", "status"], registry=r)
        self.latency = Histogram("vnps_http_request_seconds", "HTTP request latency", ["method", "route"],
                                 buckets=LATENCY_BUCKETS, registry=r)
        self.stages = Histogram("vnps_stage_seconds", "time per engine stage", ["kind", "stage"],
                                buckets=LATENCY_BUCKETS, registry=r)
        self.frames = Counter("vnps_frames", "stream frames by outcome (fix or an error code)", ["outcome"], registry=r)
        self.skipped = Counter("vnps_frames_skipped", "stream frames replaced by a newer one before processing",
                               registry=r)
        self.oneshots = Counter("vnps_oneshots", "one-shot requests by fix status or error code", ["outcome"],
                                registry=r)
        r.register(StateCollector(services))

    def stage_times(self, kind: str, timing_ms: dict[str, float]) -> None:
        for stage, ms in timing_ms.items():
            self.stages.labels(kind, stage).observe(ms / 1e3)


class RequestIds:
    """ASGI middleware: an id per request (the caller's `X-Request-ID` when well formed), echoed in the
    response, set for log lines, and the request counted in the metrics once answered."""

    def __init__(self, app: ASGIApp, state: Any) -> None:
        self.app = app
        self.state = state  # the app's state: `metrics` appears there once the lifespan has built it

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        given = dict(scope.get("headers", [])).get(b"x-request-id", b"").decode("latin-1")
        rid = given if GOOD_ID.match(given) else uuid.uuid4().hex[:16]
        token = request_id.set(rid)
        started = time.perf_counter()
        status = {"code": 500}

        async def send_with_id(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message["headers"] = [*message.get("headers", []), (b"x-request-id", rid.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            request_id.reset(token)
            metrics: Metrics | None = getattr(self.state, "metrics", None)
            if metrics is not None and scope["type"] == "http":
                route = getattr(scope.get("route"), "path", None) or "other"
                method = scope.get("method", "GET")
                metrics.requests.labels(method, route, str(status["code"])).inc()
                metrics.latency.labels(method, route).observe(time.perf_counter() - started)
