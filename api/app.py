"""The FastAPI application: ``create_app(settings)``.

The lifespan opens the shared resources and closes them in reverse: the zenoh session
(config from ``services.bus.zenoh_config``: endpoints or a config file from the
settings), the live bus on it (liveliness and queries), the run manager (its worker
processes and their directory). Middleware, outermost first: CORS (only when origins
are configured), metrics, the body-size limit. Every router is mounted under ``/v1``
and at its old unversioned path (deprecated); api/contract.py names the operations and
finishes the document; api/docs_ui.py serves the interactive docs offline.
"""

from __future__ import annotations

import asyncio
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import zenoh
from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from api.auth_limit import FailureLimiter
from api.body_limit import BodyLimitMiddleware
from api.bus import LiveBus
from api.contract import V1, install_document, operation_id, servers
from api.deps import ReadAccess
from api.docs_ui import install_docs
from api.errors import install_error_handlers
from api.fleet import fleet_of
from api.identities import KeyRing
from api.metrics import ApiMetrics, MetricsMiddleware
from api.routers import (
    alarms,
    boilers,
    calibrations,
    health,
    history,
    models,
    plans,
    scenarios,
    streams,
    vessels,
)
from api.routers.health import VERSION
from api.runs import RunManager
from api.settings import API_KEY_ENV, API_KEY_HEADER, ApiSettings
from api.stream import StreamHub
from services.bus.hearing import DeafWatch
from services.bus.keys import KeySpace
from services.bus.zenoh_config import (
    announce_if_open,
    connect_endpoints,
    service_config,
    session_mode,
)

DESCRIPTION = f"""
The Boiler Twin's REST API for ship-management software: the model catalogue, offline
scenario runs, the live boilers (state, forecast, what-if) as the twin knows them over
zenoh, alarms, health and metrics.

**Auth.** Writes need a key in the `{API_KEY_HEADER}` header whose role is the one the
operation names (`x-role`): alarm commands `operator`, starting and deleting runs
`engineer`; roles are cumulative (viewer < operator < engineer < admin). Keys are named
(`boiler-twin api-key new`, the server keeps their hashes), or the single key of
`{API_KEY_ENV}` (role admin). Reads need nothing unless the server closes them
(`BOILER_TWIN_API_READS_OPEN=false`); then they need a key (viewer). No or a wrong key:
401; a key without the role: 403 `role_required`, naming it and the key's id; too many
failed authentications from an address: 429 with `Retry-After`. `/health`, `/metrics`
and this document are always open.

**Versions.** Every operation is under `/v1`, its operation id the name a generated
client gets (`getBoilerState`, `listAlarms`). The paths from before `/v1` still answer
the same and are marked deprecated (operation ids ending in `Unversioned`); `/health`
and `/metrics` stay at the root as well, for probes and Prometheus.

**Errors.** Every 4xx and 5xx is an RFC 9457 problem (`application/problem+json`,
`ErrorBody`): `type` (`tag:boiler-twin,2026:problem/` and the error code), `title`,
`status`, `detail`, `instance` (the path asked), and as extensions a stable `error`
code, a `message` (as `detail`), the `field` at fault (`body.duration_s`,
`query.horizon_s`, `path.vessel`) and, for a request that asks too much, the `limit` it
broke with its `allowed` value. Rules an operation checks beyond its schema (since_s ≤
until_s, a forecast's points, a scenario's rules, the server's limits) are listed in
its description and its 422, and in its `x-rules` extension.

**Docs.** `/docs` (Swagger UI) and `/redoc` load nothing from the internet.
"""

TAGS = [
    {"name": "models", "description": "The model catalogue, parameters, causal structure"},
    {"name": "scenarios", "description": "Built-in scenarios and offline runs"},
    {"name": "boilers", "description": "Live boilers: state, forecast, what-if (from the twin)"},
    {"name": "alarms", "description": "Active and historical alarms, operator actions"},
    {"name": "history", "description": "A boiler's history out of the voyage store"},
    {"name": "streams", "description": "Live states, forecasts and alarm events (SSE)"},
    {"name": "plans", "description": "Voyage plans: the steam demand a boiler's forecasts follow"},
    {"name": "health", "description": "Health and Prometheus metrics"},
]


async def _watch_hearing(deaf: DeafWatch, bus: LiveBus) -> None:
    """Once a second until a twin is heard: the warning (once, on stderr) if none is
    within ``deaf_after_s``, and the line that one is heard at last."""
    while not deaf.heard and deaf.after_s > 0:
        await asyncio.sleep(1.0)
        line = deaf.check(bus.session, bus.counts()[1] > 0, time.monotonic())
        if line:
            print(line, file=sys.stderr, flush=True)


def zenoh_config(cfg: ApiSettings) -> zenoh.Config:
    """The API's zenoh session, from its settings."""
    return service_config(
        connect=cfg.zenoh_connect,
        listen=cfg.zenoh_listen,
        config_file=cfg.zenoh_config,
        mode=cfg.zenoh_mode,
    )


def create_app(settings: ApiSettings | None = None) -> FastAPI:
    """The API app; ``settings`` default to the environment's."""
    cfg = settings if settings is not None else ApiSettings()
    metrics = ApiMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loop = asyncio.get_running_loop()
        config = zenoh_config(cfg)
        session = zenoh.open(config)
        announce_if_open(config)
        try:
            keys = KeySpace(cfg.zenoh_prefix)
            app.state.bus = bus = LiveBus(session, keys, loop, on_query=metrics.on_query)
            app.state.deaf = deaf = DeafWatch(
                "api",
                f"no twin heard (no liveliness token on {keys.alives()})",
                "no twin serves this prefix: start boiler-twin twin with the same --prefix "
                "(the API's BOILER_TWIN_API_ZENOH_PREFIX)",
                session_mode(config),
                connect_endpoints(config),
                time.monotonic(),
                cfg.deaf_after_s,
            )
            watch = asyncio.create_task(_watch_hearing(deaf, bus))
            app.state.runs = RunManager(cfg, loop)
            app.state.streams = StreamHub(
                session,
                keys,
                loop,
                cfg,
                on_event=metrics.stream_events.inc,
                on_drop=metrics.stream_dropped.inc,
            )
            try:
                yield
            finally:
                watch.cancel()
                app.state.streams.close()
                app.state.runs.close()
                app.state.bus.close()
                if getattr(app.state, "journal", None) is not None:
                    app.state.journal.close()
                if getattr(app.state, "history", None) is not None:
                    app.state.history.close()
        finally:
            session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh 1.10

    app = FastAPI(
        title="Boiler Twin API",
        version=VERSION,
        description=DESCRIPTION,
        openapi_tags=TAGS,
        servers=servers(cfg),
        generate_unique_id_function=operation_id,
        docs_url=None,
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.settings = cfg
    app.state.fleet = fleet_of(cfg)  # the manifest's boilers, or None
    app.state.metrics = metrics
    app.state.keyring = KeyRing(cfg.named_keys, cfg.api_key, cfg.key_owner)
    app.state.auth_limiter = FailureLimiter(
        cfg.auth_max_failures, cfg.auth_window_s, cfg.auth_max_clients
    )
    app.state.started = time.monotonic()
    install_error_handlers(app)
    # Reads carry the key check only where they are closed, so that the document says
    # exactly which operations need the key.
    reads = [] if cfg.reads_open else [ReadAccess]
    resources = (
        models.router,
        scenarios.router,
        calibrations.router,
        boilers.router,
        vessels.router,
        alarms.router,
        history.router,
        streams.router,
        plans.router,
    )
    for router in resources:
        app.include_router(router, prefix=V1, dependencies=reads)
    app.include_router(health.router, prefix=V1)
    for router in resources:  # the paths from before /v1, for the clients that use them
        app.include_router(router, dependencies=reads, deprecated=True)
    app.include_router(health.router)
    install_docs(app)
    install_document(app, cfg)
    app.add_middleware(BodyLimitMiddleware, max_bytes=cfg.max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=lambda: metrics)
    if cfg.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(cfg.cors_origins),
            allow_methods=["GET", "POST", "DELETE"],
            allow_headers=[API_KEY_HEADER, "Content-Type"],
        )
    return app
