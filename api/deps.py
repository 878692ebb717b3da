"""The dependencies of the routers, as ``Annotated`` aliases, in one place.

Shared resources live on ``app.state`` (opened and closed by the lifespan in
api/app.py): the settings, the live bus, the run manager, the metrics, and the alarm
journal (opened at its first use, once the twin has created the file). Access rules:
``WriteAccess`` on every route that changes something; ``ReadAccess`` is added to
the read routers by the app only where ``reads_open`` is off.
"""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Path, Request, Security
from fastapi.security import APIKeyHeader

from api.bus import LiveBus
from api.contract import V1
from api.errors import ApiError
from api.metrics import ApiMetrics
from api.runs import RunManager
from api.settings import API_KEY_ENV, API_KEY_HEADER, ApiSettings
from services.bus.keys import BoilerId, KeyExprError
from services.journal.store import Journal, JournalError

api_key_header = APIKeyHeader(
    name=API_KEY_HEADER,
    auto_error=False,
    description=f"The API key (environment {API_KEY_ENV}); needed for writes, and for "
    "reads where the server closes them (reads_open = false).",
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


def _check_key(settings: ApiSettings, given: str | None, what: str) -> None:
    expected = settings.api_key
    if expected is None:
        if settings.allow_open_writes:
            return
        raise ApiError(
            403,
            "writes_disabled" if what == "writes" else "reads_closed",
            f"{what} are disabled: the server has no API key configured ({API_KEY_ENV})",
        )
    if given is None or given == "":
        raise ApiError(
            401,
            "unauthorized",
            f"{what} need the {API_KEY_HEADER} header",
            field=f"header.{API_KEY_HEADER}",
            headers={"WWW-Authenticate": API_KEY_HEADER},
        )
    if not secrets.compare_digest(given.encode(), expected.get_secret_value().encode()):
        raise ApiError(
            401,
            "unauthorized",
            f"the {API_KEY_HEADER} header does not hold the right key",
            field=f"header.{API_KEY_HEADER}",
            headers={"WWW-Authenticate": API_KEY_HEADER},
        )


async def require_write(settings: SettingsDep, key: KeyHeader) -> None:
    """Writes need the API key."""
    _check_key(settings, key, "writes")


async def require_read(settings: SettingsDep, key: KeyHeader) -> None:
    """Reads need the key only where ``reads_open`` is off."""
    if not settings.reads_open:
        _check_key(settings, key, "reads")


WriteAccess = Depends(require_write)
ReadAccess = Depends(require_read)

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
