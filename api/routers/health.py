"""``/health`` and ``/metrics``: open to everyone, for probes and Prometheus."""

from __future__ import annotations

import time
from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST

from api.deps import BusDep, MetricsDep, RunsDep
from api.schemas import Health, ZenohHealth

router = APIRouter(tags=["health"])

try:
    VERSION = version("boiler-twin")
except PackageNotFoundError:  # running from a source tree that is not installed
    VERSION = "0.0.0"


@router.get("/health", summary="Whether the API is up and connected to the bus")
async def get_health(request: Request, bus: BusDep, runs: RunsDep) -> Health:
    info = bus.session.info
    deaf = request.app.state.deaf
    peers, routers = len(info.peers_zid()), len(info.routers_zid())
    alive, _ = bus.counts()
    return Health(
        status="ok" if peers + routers > 0 else "degraded",
        version=VERSION,
        uptime_s=time.monotonic() - request.app.state.started,
        zenoh=ZenohHealth(
            zid=str(info.zid()),
            mode=deaf.mode,
            peers=peers,
            routers=routers,
            warnings=list(deaf.warnings),
        ),
        boilers_alive=alive,
        runs_active=runs.active(),
    )


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}},
)
async def get_metrics(
    request: Request, metrics: MetricsDep, bus: BusDep, runs: RunsDep
) -> Response:
    alive, _ = bus.counts()
    hub = getattr(request.app.state, "streams", None)
    clients = 0 if hub is None else hub.counts()["clients"]
    tracked = len(request.app.state.auth_limiter)
    body = metrics.render(alive, runs.active(), clients, tracked)
    return Response(body, media_type=CONTENT_TYPE_LATEST)
