"""``/alarms``: active alarms as the twins report them now (a zenoh get on each twin's
``.../twin/alarms``), the journal's history and alarm-performance figures (the twin's
SQLite journal, read only), and operator actions (acknowledge, shelve, unshelve, remove
from and return to service), each a get on the twin's ``.../twin/alarms`` with an
``AlarmCommand`` payload, answered with the resulting ``AlarmEvent``."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Annotated, Any, TypeVar

from fastapi import APIRouter, Body, Path, Query
from fastapi.responses import Response
from pydantic import ValidationError

from api import examples
from api.alarm_schemas import (
    ActiveAlarm,
    ActiveAlarms,
    AlarmHistory,
    JournalEntry,
    OperatorNote,
    ReasonedNote,
    ShelveRequest,
)
from api.contract import rules
from api.deps import NAME, BoilerDep, BusDep, JournalDep, OperatorDep, SettingsDep
from api.errors import ApiError, responses
from api.identities import LEGACY_ID, Identity
from services.bus.codec import DecodeError, decode, encode
from services.bus.keys import BoilerId, KeyExprError, validate_chunk
from services.bus.schemas import (
    AlarmAction,
    AlarmCommand,
    AlarmEvent,
    AlarmList,
    AlarmPerformance,
    AlarmPriority,
    AlarmState,
)
from services.journal.store import MAX_LIMIT, JournalError
from twin_core.twin.alarms.definitions import DEFAULT_MAX_SHELVE_S

router = APIRouter(prefix="/alarms", tags=["alarms"])
log = logging.getLogger("boiler_twin.api")
F = TypeVar("F", bound=Callable[..., Any])

BoilerFilter = Annotated[
    str | None,
    Query(
        description="one boiler, vessel/boiler",
        examples=["aurora/b1"],
        max_length=401,
        pattern=f"^{NAME}/{NAME}$",
    ),
]
SinceS = Annotated[
    float | None, Query(description="from this sensor time [s]", allow_inf_nan=False)
]
UntilS = Annotated[
    float | None, Query(description="up to this sensor time [s]", allow_inf_nan=False)
]
AlarmTag = Annotated[
    str,
    Path(description="the alarm's tag", examples=["LAH-drum"], max_length=200, pattern=f"^{NAME}$"),
]


def _boiler_filter(text: str | None) -> BoilerId | None:
    if text is None:
        return None
    try:
        return BoilerId.parse(text)
    except KeyExprError as exc:
        raise ApiError(
            422, "validation_error", f"query.boiler: {exc}", field="query.boiler"
        ) from None


_WINDOW = rules("since_s at most until_s")


def _check_window(since_s: float | None, until_s: float | None) -> None:
    if since_s is not None and until_s is not None and until_s < since_s:
        raise ApiError(
            422,
            "validation_error",
            "query.until_s: must not be before since_s",
            field="query.until_s",
        )


def _journal_failed(exc: JournalError) -> ApiError:
    return ApiError(503, "journal_unavailable", str(exc))


@router.get(
    "",
    summary="Active alarms, as the twins report them now",
    description="Every alarm not in normal (or every alarm, with include_normal), of "
    "every boiler a twin serves (or of one), "
    "highest priority first per boiler, filtered by priority, state and the time of "
    "their last change.",
    responses=responses(404, 502, 503, 504),
    openapi_extra=_WINDOW,
)
async def list_alarms(
    bus: BusDep,
    settings: SettingsDep,
    boiler: BoilerFilter = None,
    priority: Annotated[list[AlarmPriority] | None, Query(description="any of")] = None,
    state: Annotated[list[AlarmState] | None, Query(description="any of")] = None,
    since_s: SinceS = None,
    until_s: UntilS = None,
    include_normal: Annotated[
        bool, Query(description="also the alarms in normal (the twin's ?all=true)")
    ] = False,
) -> ActiveAlarms:
    one = _boiler_filter(boiler)
    _check_window(since_s, until_s)
    if one is not None:
        bus.require_alive(one)
        selector = bus.keys.alarm_lists(one)
        expected = [one]
    else:
        selector = bus.keys.alarm_lists()
        expected = [b for b, _ in bus.alive()]
    if include_normal:
        selector += "?all=true"
    replies = []
    if expected:
        try:
            replies = await bus.query(
                selector,
                timeout_s=settings.query_timeout_s,
                first_only=one is not None,
                what="alarms",
            )
        except ApiError as exc:
            if one is not None or exc.status not in (503, 504):
                raise
            # over the fleet, twins that do not answer are listed as unanswered
    found: list[ActiveAlarm] = []
    answered: set[str] = set()
    for reply in replies:
        if not reply.ok:
            continue
        try:
            who = str(bus.keys.parse(reply.key).boiler_id)
            listed = decode(reply.payload, AlarmList)
        except (KeyExprError, DecodeError):
            continue
        answered.add(who)
        found += [
            ActiveAlarm(boiler=who, **a.model_dump())
            for a in listed.alarms
            if (not priority or a.priority in priority)
            and (not state or a.state in state)
            and (since_s is None or a.since_s >= since_s)
            and (until_s is None or a.since_s <= until_s)
        ]
    if one is not None and str(one) not in answered:
        raise ApiError(502, "twin_bad_reply", f"the twin of {one} sent no valid alarm list")
    unanswered = sorted(str(b) for b in expected if str(b) not in answered)
    return ActiveAlarms(alarms=found, count=len(found), unanswered=unanswered)


@router.get(
    "/history",
    summary="Journaled alarm transitions, newest first",
    responses=responses(503),
    openapi_extra=_WINDOW,
)
async def list_alarm_history(
    journal: JournalDep,
    boiler: BoilerFilter = None,
    alarm: Annotated[str | None, Query(description="one alarm tag", max_length=200)] = None,
    priority: Annotated[AlarmPriority | None, Query()] = None,
    state: Annotated[AlarmState | None, Query()] = None,
    since_s: SinceS = None,
    until_s: UntilS = None,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT, description="rows at most")] = 100,
    offset: Annotated[int, Query(ge=0, le=10**9, description="rows skipped")] = 0,
) -> AlarmHistory:
    one = _boiler_filter(boiler)
    _check_window(since_s, until_s)
    try:
        entries = await asyncio.to_thread(
            journal.history,
            boiler=None if one is None else str(one),
            alarm=alarm,
            priority=priority,
            state=state,
            since_s=since_s,
            until_s=until_s,
            limit=limit,
            offset=offset,
        )
    except JournalError as exc:
        raise _journal_failed(exc) from None
    rows = [JournalEntry.model_validate(e.as_dict()) for e in entries]
    return AlarmHistory(entries=rows, count=len(rows), limit=limit, offset=offset)


@router.get(
    "/performance",
    summary="Alarm-system performance (ISA-18.2 / EEMUA 191) from the journal",
    description="Activations, the rate per 10 minutes (guideline: about 1), floods, "
    "chattering and stale alarms and the most frequent, over a window of sensor time "
    "(default: all the journal holds), of one boiler or the fleet.",
    response_model=AlarmPerformance,
    responses={**responses(503), **examples.ok(examples.PERFORMANCE, "the figures")},
    openapi_extra=_WINDOW,
)
async def get_alarm_performance(
    journal: JournalDep,
    boiler: BoilerFilter = None,
    since_s: SinceS = None,
    until_s: UntilS = None,
    stale_after_s: Annotated[
        float | None,
        Query(gt=0, allow_inf_nan=False, description="active longer than this is stale [s]"),
    ] = None,
) -> Response:
    one = _boiler_filter(boiler)
    _check_window(since_s, until_s)
    try:
        perf = await asyncio.to_thread(
            journal.performance,
            None if one is None else str(one),
            since_s,
            until_s,
            stale_after_s=stale_after_s,
        )
    except JournalError as exc:
        raise _journal_failed(exc) from None
    return Response(encode(perf), media_type="application/json")


# -- operator actions ---------------------------------------------------------------------

_COMMAND = {
    **responses(401, 403, 404, 409, 502, 503, 504),
    **examples.ok(
        examples.ALARM_EVENT, "the alarm's resulting change, as the twin journaled and published it"
    ),
}


def acting_user(who: Identity, user: str | None) -> str:
    """Who an alarm command acts for: the key's owner, naming the body's user where it
    gives another (``c.engineer via bridge``), and a named key's id (``bridge (key
    bridge-1)``); the body's user where the key has no owner (the single ``api_key``
    without ``key_owner``, or open writes). ApiError 422 naming ``body.user`` if that
    leaves no one or is too long for the command (200 characters)."""
    owner = who.owner
    if owner is None:
        if user is None:
            raise ApiError(
                422,
                "validation_error",
                "body.user: required (the API key has no owner, key_owner)",
                field="body.user",
            )
        return user
    acting = owner if user is None or user == owner else f"{user} via {owner}"
    if who.key_id is not None and who.key_id != LEGACY_ID:
        acting += f" (key {who.key_id})"
    if len(acting) > 200:
        raise ApiError(
            422,
            "validation_error",
            f"body.user: {acting!r} is longer than 200 characters",
            field="body.user",
        )
    return acting


async def _command(
    bus: BusDep,
    settings: SettingsDep,
    who: Identity,
    boiler: BoilerId,
    alarm: str,
    action: AlarmAction,
    note: OperatorNote,
    shelve_s: float | None = None,
) -> Response:
    try:
        validate_chunk(alarm, "alarm")
    except KeyExprError as exc:
        raise ApiError(422, "validation_error", f"path.alarm: {exc}", field="path.alarm") from None
    user = acting_user(who, note.user)
    try:
        command = AlarmCommand(
            action=action, alarm=alarm, user=user, comment=note.comment, shelve_s=shelve_s
        )
    except ValidationError as exc:
        msg = exc.errors()[0]["msg"].removeprefix("Value error, ")
        field = next((f"body.{f}" for f in ("shelve_s", "comment") if f in msg), "body")
        raise ApiError(422, "validation_error", f"{field}: {msg}", field=field) from None
    bus.require_alive(boiler)

    def refused(text: str) -> ApiError:
        # the twin's AlarmError: "field: message"
        field, _, _ = text.partition(":")
        if field == "alarm" or "no alarm" in text or "unknown alarm" in text:
            return ApiError(404, "unknown_alarm", text, field="path.alarm")
        if field in ("shelve_s", "comment", "user"):
            return ApiError(422, "validation_error", f"body.{text}", field=f"body.{field}")
        return ApiError(409, "command_refused", f"the twin refused to {action}: {text}")

    log.info("alarm %s of %s/%s for %r (key %s)", action, boiler, alarm, user, who.key_id)
    _, raw = await bus.ask(
        bus.keys.alarm_list(boiler),
        AlarmEvent,
        timeout_s=settings.query_timeout_s,
        payload=encode(command),
        what=f"alarm {action}",
        refused=refused,
    )
    return Response(raw, media_type="application/json")


def _action(path: str, summary: str, *beyond: str) -> Callable[[F], F]:
    """The POST route of one operator action on ``/{vessel}/{boiler}/{alarm}/{path}``;
    ``beyond``: the rules it checks beyond its schema."""
    return router.post(
        f"/{{vessel}}/{{boiler}}/{{alarm}}/{path}",
        summary=summary,
        response_model=AlarmEvent,
        responses=_COMMAND,
        openapi_extra=rules(*beyond) if beyond else None,
    )


def _noted(action: AlarmAction, name: str) -> Callable[..., Awaitable[Response]]:
    """The handler of an action that takes an operator's note only; ``name`` gives its
    operation id (api/contract.py)."""

    async def handler(
        bus: BusDep,
        settings: SettingsDep,
        who: OperatorDep,
        boiler: BoilerDep,
        alarm: AlarmTag,
        note: OperatorNote,
    ) -> Response:
        return await _command(bus, settings, who, boiler, alarm, action, note)

    handler.__name__ = name
    return handler


_NOTED: tuple[tuple[str, AlarmAction, str, str], ...] = (
    ("acknowledge", "ack", "Acknowledge an alarm", "acknowledge_alarm"),
    ("unshelve", "unshelve", "Unshelve an alarm", "unshelve_alarm"),
    (
        "return-to-service",
        "return_to_service",
        "Return an alarm to service",
        "return_alarm_to_service",
    ),
)
for _path, _act, _summary, _name in _NOTED:
    _action(_path, _summary)(_noted(_act, _name))


@_action("remove-from-service", "Take an alarm out of service (needs a comment)")
async def remove_alarm_from_service(
    bus: BusDep,
    settings: SettingsDep,
    who: OperatorDep,
    boiler: BoilerDep,
    alarm: AlarmTag,
    note: Annotated[ReasonedNote, Body()],
) -> Response:
    return await _command(bus, settings, who, boiler, alarm, "remove_from_service", note)


@_action(
    "shelve",
    "Shelve an alarm for a while (needs a comment and shelve_s)",
    "shelve_s at most the alarm's own max_shelve_s (its definition in the twin; "
    f"{DEFAULT_MAX_SHELVE_S:g} s unless it says otherwise)",
)
async def shelve_alarm(
    bus: BusDep,
    settings: SettingsDep,
    who: OperatorDep,
    boiler: BoilerDep,
    alarm: AlarmTag,
    body: Annotated[ShelveRequest, Body()],
) -> Response:
    return await _command(bus, settings, who, boiler, alarm, "shelve", body, body.shelve_s)
