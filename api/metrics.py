"""Prometheus metrics of the API (``GET /metrics``), one registry per app.

Requests are counted by method, route template and status, and timed by route; zenoh
queries by what was asked and how it ended; failed authentications by reason, the
requests refused for them (429) and for a role the key lacks (403); gauges tell the
boilers alive, the runs active and the client addresses whose failures are remembered
when scraped.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

_LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5)


class ApiMetrics:
    """The API's collectors in their own registry."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "boiler_twin_api_requests_total",
            "HTTP requests answered",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "boiler_twin_api_request_seconds",
            "HTTP request latency",
            ["route"],
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.queries = Counter(
            "boiler_twin_api_zenoh_queries_total",
            "zenoh queries to the twins",
            ["what", "outcome"],
            registry=self.registry,
        )
        self.query_latency = Histogram(
            "boiler_twin_api_zenoh_query_seconds",
            "zenoh query round trip",
            ["what"],
            buckets=_LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.boilers_alive = Gauge(
            "boiler_twin_api_boilers_alive",
            "boilers a twin serves (liveliness)",
            registry=self.registry,
        )
        self.runs_active = Gauge(
            "boiler_twin_api_runs_active", "scenario runs queued or running", registry=self.registry
        )
        self.runs_started = Counter(
            "boiler_twin_api_runs_started_total", "scenario runs started", registry=self.registry
        )

        self.stream_clients = Gauge(
            "boiler_twin_api_stream_clients", "SSE clients connected", registry=self.registry
        )
        self.stream_events = Counter(
            "boiler_twin_api_stream_events_total",
            "events the streams' subscribers took from the bus",
            registry=self.registry,
        )
        self.stream_dropped = Counter(
            "boiler_twin_api_stream_dropped_total",
            "SSE clients dropped for falling stream_queue events behind",
            registry=self.registry,
        )

        self.auth_failures = Counter(
            "boiler_twin_api_auth_failures_total",
            "failed authentications: missing (no key), unknown_key, wrong_secret",
            ["reason"],
            registry=self.registry,
        )
        self.auth_refused = Counter(
            "boiler_twin_api_auth_rate_limited_total",
            "requests refused (429) for their address's failed authentications",
            registry=self.registry,
        )
        self.auth_forbidden = Counter(
            "boiler_twin_api_auth_forbidden_total",
            "requests refused (403) with a key that lacks the role needed",
            ["role"],
            registry=self.registry,
        )
        self.auth_clients = Gauge(
            "boiler_twin_api_auth_clients_tracked",
            "client addresses whose failed authentications are remembered (auth_max_clients)",
            registry=self.registry,
        )

    def on_query(self, what: str, outcome: str, seconds: float) -> None:
        self.queries.labels(what, outcome).inc()
        self.query_latency.labels(what).observe(seconds)

    def render(
        self,
        boilers_alive: int,
        runs_active: int,
        stream_clients: int = 0,
        auth_clients: int = 0,
    ) -> bytes:
        self.boilers_alive.set(boilers_alive)
        self.auth_clients.set(auth_clients)
        self.stream_clients.set(stream_clients)
        self.runs_active.set(runs_active)
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Counts and times every HTTP request by its route template (never the raw path,
    which would make one series per boiler or run id)."""

    def __init__(self, app: ASGIApp, metrics: Callable[[], ApiMetrics]) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            m = self.metrics()
            m.requests.labels(scope["method"], template, str(status)).inc()
            m.latency.labels(template).observe(time.perf_counter() - start)
