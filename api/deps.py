"""The dependencies of the routers, as ``Annotated`` aliases, in one place.

Shared resources live on ``app.state`` (opened and closed by the lifespan in
api/app.py): the settings, the live bus, the run manager, the metrics, and the alarm
journal (opened at its first use, once the twin has created the file). Access rules:
each route that changes something declares the role it needs (``OperatorDep``,
``EngineerAccess``: one dependency per role, ``NEEDS``); ``ReadAccess`` (viewer) is added
to the read routers by the app only where ``reads_open`` is off. Roles are cumulative
(api/identities.py); a key that has too low a role is a 403 naming the role and the key.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Path, Request, Security
from fastapi.security import APIKeyHeader

from api.auth_limit import FailureLimiter
from api.bus import LiveBus
from api.contract import V1
from api.errors import ApiError
from api.identities import ROLES, Identity, KeyRing, Role
from api.metrics import ApiMetrics
from api.runs import RunManager
from api.settings import API_KEY_ENV, API_KEY_HEADER, ApiSettings
from services.bus.keys import BoilerId, KeyExprError
from services.journal.store import Journal, JournalError

log = logging.getLogger("boiler_twin.api")

api_key_header = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description="A key of the server (boiler-twin api-key new, or the single "
    f"{API_KEY_ENV}): each operation needs the role its description names, reads only "
    "where the server closes them (reads_open = false).",
)


async def _settings(request: Request) -> ApiSettings:
    settings: ApiSettings = request.app.state.settings
    return settings


async def _bus(request: Request) -> LiveBus:
    bus: LiveBus | None = getattr(request.app.state, "bus", None)
    if bus is None:
        raise ApiError(503, "bus_unavailable", "the zenoh session is not open")
    return bus


async def _runs(request: Request) -> RunManager:
    runs: RunManager = request.app.state.runs
    return runs


async def _journal(request: Request) -> Journal:
    journal: Journal | None = getattr(request.app.state, "journal", None)
    if journal is not None:
        return journal
    settings: ApiSettings = request.app.state.settings
    path = settings.journal
    if path is None:
        raise ApiError(503, "journal_unavailable", "no alarm journal is configured (--journal)")
    if not path.is_file():
        raise ApiError(503, "journal_unavailable", f"the alarm journal {path} does not exist yet")
    try:
        journal = Journal(path, readonly=True)
    except JournalError as exc:
        raise ApiError(503, "journal_unavailable", str(exc)) from None
    request.app.state.journal = journal
    return journal


async def _metrics(request: Request) -> ApiMetrics:
    metrics: ApiMetrics = request.app.state.metrics
    return metrics


async def _base(request: Request) -> str:
    """The version prefix the request came in on: ``/v1``, or ``""`` on an old path;
    the links an answer gives keep to it."""
    path = request.url.path.removeprefix(request.scope.get("root_path", ""))
    return V1 if path.startswith(V1 + "/") else ""


SettingsDep = Annotated[ApiSettings, Depends(_settings)]
BaseDep = Annotated[str, Depends(_base)]
BusDep = Annotated[LiveBus, Depends(_bus)]
RunsDep = Annotated[RunManager, Depends(_runs)]
MetricsDep = Annotated[ApiMetrics, Depends(_metrics)]
JournalDep = Annotated[Journal, Depends(_journal)]
KeyHeader = Annotated[str | None, Security(api_key_header)]


def _client(request: Request) -> str:
    return request.client.host if request.client is not None else "unknown"


def _unauthorized(message: str) -> ApiError:
    return ApiError(
        401,
        "unauthorized",
        message,
        field=f"header.{API_KEY_HEADER}",
        headers={"WWW-Authenticate": API_KEY_HEADER},
    )


async def _authenticate(request: Request, given: str | None, what: str) -> Identity:
    """The identity the request's key proves (remembered for the request), or the
    ApiError: 403 where the server has no key, 429 where its address failed too often,
    401 for no or a wrong key (counted against its address)."""
    known: Identity | None = getattr(request.state, "identity", None)
    if known is not None:
        return known
    app = request.app.state
    settings: ApiSettings = app.settings
    ring: KeyRing = app.keyring
    if not ring:
        if settings.allow_open_writes:
            return Identity(None, None, "admin")
        raise ApiError(
            403,
            "writes_disabled" if what == "writes" else "reads_closed",
            f"{what} are disabled: the server has no API key configured ({API_KEY_ENV}, keys_file)",
        )
    limiter: FailureLimiter = app.auth_limiter
    metrics: ApiMetrics = app.metrics
    client = _client(request)
    wait_s = limiter.retry_after_s(client, time.monotonic())
    if wait_s is not None:
        metrics.auth_refused.inc()
        raise ApiError(
            429,
            "auth_rate_limited",
            f"{limiter.max_failures} failed authentications from this address within "
            f"{limiter.window_s:g} s; try again in {wait_s} s",
            field=f"header.{API_KEY_HEADER}",
            limit="auth_max_failures",
            allowed=limiter.max_failures,
            headers={"Retry-After": str(wait_s)},
        )
    if not given:
        metrics.auth_failures.labels("missing").inc()
        raise _unauthorized(f"{what} need the {API_KEY_HEADER} header")
    identity = ring.known(given)
    if identity is None:
        found = await asyncio.to_thread(ring.authenticate, given)  # a scrypt: ~70 ms
        if isinstance(found, str):
            metrics.auth_failures.labels(found).inc()
            limiter.failed(client, time.monotonic())
            log.warning("authentication failed from %s: %s", client, found)
            raise _unauthorized(f"the {API_KEY_HEADER} header does not hold a key of this server")
        identity = found
    request.state.identity = identity
    return identity


def _require(role: Role) -> Callable[..., Awaitable[Identity]]:
    """The dependency of a route that needs ``role`` (or one above it): the identity, or
    401/429 as ``_authenticate`` says, 403 ``role_required`` naming the role and the key."""
    what = "reads" if role == "viewer" else "writes"

    async def needs(request: Request, key: KeyHeader) -> Identity:
        identity = await _authenticate(request, key, what)
        if not identity.may(role):
            request.app.state.metrics.auth_forbidden.labels(role).inc()
            raise ApiError(
                403,
                "role_required",
                f"this needs the {role} role; key {identity.key_id!r} has {identity.role}",
                field=f"header.{API_KEY_HEADER}",
                role=role,
                key_id=identity.key_id,
            )
        return identity

    needs.__name__ = f"require_{role}"
    needs.role = role  # type: ignore[attr-defined]  # read by api.contract.role_of
    return needs


NEEDS = {role: _require(role) for role in ROLES}
"""The one dependency per role; a route declares the role it needs with one of them."""
ReadAccess = Depends(NEEDS["viewer"])
"""Added to the read routers by the app only where ``reads_open`` is off."""
OperatorDep = Annotated[Identity, Depends(NEEDS["operator"])]
"""Alarm actions: the identity, whose owner the command acts for."""
EngineerAccess = Depends(NEEDS["engineer"])
"""Runs: starting and deleting them."""


_NAME_FIRST = r"""[-\w!"%&'()+,.:;<=>\[\\\]^`{|}~]"""
_NAME_REST = _NAME_FIRST[:-1] + "@]"
NAME = _NAME_FIRST + _NAME_REST + "*"
r"""A vessel's, boiler's or alarm's name as a path may give it: letters and digits of any
script, ``_`` and the printable ASCII marks but ``/ * $ # ?`` (which zenoh keys forbid),
``@`` not first; no white space or control characters. The bus allows any printable
character but those; this pattern is the part of that a regular expression states the
same in every engine (``\w``: letters and digits)."""
_CHUNK = f"^{NAME}$"
VesselPath = Annotated[
    str, Path(description="the vessel's name", pattern=_CHUNK, max_length=200, examples=["aurora"])
]
BoilerPath = Annotated[
    str, Path(description="the boiler's name", pattern=_CHUNK, max_length=200, examples=["aux1"])
]


async def _boiler_id(request: Request, vessel: VesselPath, boiler: BoilerPath) -> BoilerId:
    try:
        bid = BoilerId(vessel, boiler)
    except KeyExprError as exc:
        raise ApiError(422, "validation_error", str(exc), field=f"path.{exc.part}") from None
    fleet = getattr(request.app.state, "fleet", None)  # api.fleet: the manifest's
    if fleet is not None:
        fleet.require(bid)
    return bid


BoilerDep = Annotated[BoilerId, Depends(_boiler_id)]
