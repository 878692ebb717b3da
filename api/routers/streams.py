"""``/vessels/{vessel}/stream`` and ``/vessels/{vessel}/boilers/{boiler}/stream``: the
twins' states, forecasts and alarm events as Server-Sent Events (sse-starlette), resumed
with ``Last-Event-ID`` from the API's ring of recent events and the voyage store
(api/stream.py has the rules)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Annotated, Any

import orjson
from fastapi import APIRouter, Header, Query, Request
from sse_starlette import EventSourceResponse

from api.deps import BoilerDep, BusDep, SettingsDep, VesselPath
from api.errors import ApiError, responses
from api.routers.history import history_of
from api.stream import (
    STORE_KIND,
    STREAM_KINDS,
    Event,
    StreamHub,
    StreamKey,
    StreamKind,
    Topic,
    event_id,
    parse_event_id,
    resume_plan,
    stream_events,
    t_us,
)
from services.bus.keys import BoilerId
from services.store.history import History, HistoryQuery

router = APIRouter(prefix="/vessels", tags=["streams"])

MAX_REPLAY_ROWS = 200_000
"""Rows of one key replayed from the store at most (a day of states is 864,000)."""

_ANSWERS = {
    **responses(404, 503),
    200: {
        "description": "an endless text/event-stream: events `state`, `forecast`, `alarm` "
        "(the bus documents), `state.history`, `forecast.history`, `alarm.history` (rows "
        "of the store, on a resume), `dropped` (the reason, then the stream ends); a "
        "comment line every stream_heartbeat_s",
        "content": {"text/event-stream": {"schema": {"type": "string"}}},
    },
}
Kinds = Annotated[
    list[StreamKind] | None, Query(description="any of state, forecast, alarm; default all")
]
LastEventId = Annotated[
    str | None,
    Header(
        alias="Last-Event-ID",
        max_length=1000,
        pattern=r"^-?[0-9]{1,20}:((state|forecast):[^/]+/[^/]+|alarm:[^/]+/[^/]+/[^/]+)$",
        description="resume after this event (an id this API gave): `{t_us}:{kind}:"
        "{vessel}/{boiler}` (alarms `/{tag}` after it)",
    ),
]


def _hub(request: Request) -> StreamHub:
    hub: StreamHub | None = getattr(request.app.state, "streams", None)
    if hub is None:
        raise ApiError(503, "bus_unavailable", "the zenoh session is not open")
    return hub


def _store(request: Request) -> History | None:
    try:
        return history_of(request)
    except ApiError:
        return None


def _stored_boilers(history: History | None, vessel: str) -> list[BoilerId]:
    if history is None:
        return []
    names: set[str] = set()
    for kind in STORE_KIND.values():
        where = history.root / kind / f"vessel={vessel}"
        if where.is_dir():
            names |= {d.name.removeprefix("boiler=") for d in where.iterdir() if d.is_dir()}
    return [BoilerId(vessel, n) for n in sorted(names) if n]


def _rows_after(
    history: History, kind: str, boiler: BoilerId, after: Callable[[StreamKey], int | None]
) -> list[Event]:
    """The store's events of ``kind`` of ``boiler`` (its latest run) after the plan's time."""
    store_kind = STORE_KIND[kind]
    run = history.latest_run(store_kind, boiler.vessel, boiler.boiler)
    lowest = after((kind, str(boiler), ""))
    if run is None or lowest is None:
        return []
    since_s = (lowest - 2 * t_us(5.0)) / 1e6  # alarms: their own key may start later
    q = HistoryQuery(store_kind, boiler.vessel, boiler.boiler, since_s=since_s, run=run)  # type: ignore[arg-type]
    rows: list[dict[str, Any]] = []
    cursor = None
    while len(rows) < MAX_REPLAY_ROWS:
        page = history.page(HistoryQuery(**{**q.__dict__, "after": cursor, "limit": 20_000}))
        if page is None:
            break
        rows += page.table.to_pylist()
        cursor = page.next_key
        if cursor is None:
            break
    events: list[Event] = []
    if kind == "forecast":
        by: dict[float, list[dict[str, Any]]] = {}
        for r in rows:
            by.setdefault(r["issued_t_s"], []).append(r)
        for t, group in by.items():
            key = (kind, str(boiler), "")
            data = orjson.dumps({"issued_t_s": t, "signals": group})
            events.append(Event(event_id(kind, boiler, t), "forecast.history", key, t_us(t), data))
    else:
        for r in rows:
            tag = r["alarm"] if kind == "alarm" else ""
            key = (kind, str(boiler), tag)
            t = r["t_s"]
            events.append(
                Event(
                    event_id(kind, boiler, t, tag), f"{kind}.history", key, t_us(t), orjson.dumps(r)
                )
            )
    return [e for e in events if (lim := after(e.key)) is not None and e.t > lim]


async def _open(
    request: Request,
    hub: StreamHub,
    settings: SettingsDep,
    boilers: list[BoilerId],
    topic: Topic,
    kinds: list[StreamKind] | None,
    last_event_id: str | None,
) -> EventSourceResponse:
    last = None
    if last_event_id is not None and last_event_id.strip():
        last = parse_event_id(last_event_id)
        if last is None:
            raise ApiError(
                422,
                "validation_error",
                "header.Last-Event-ID: not an id this API gave ({t_us}:{kind}:{vessel}/{boiler})",
                field="header.Last-Event-ID",
            )
    wanted = frozenset(kinds or STREAM_KINDS)
    ring = list(topic.ring)  # with the join below, on the loop: no event falls between
    client = hub.join(topic, wanted)
    replay: list[Event] = []
    sent: dict[StreamKey, int] = {}
    if last is not None:
        after = resume_plan(last)
        history = _store(request)
        if history is not None:
            for boiler in boilers:
                for kind in STREAM_KINDS:
                    if kind in wanted:
                        replay += await asyncio.to_thread(_rows_after, history, kind, boiler, after)
        replay.sort(key=lambda e: e.t)
        for e in replay:
            sent[e.key] = max(sent.get(e.key, e.t), e.t)
        for e in ring:
            lim = after(e.key)
            if e.key[0] in wanted and lim is not None and e.t > max(lim, sent.get(e.key, lim)):
                replay.append(e)
                sent[e.key] = e.t

    async def events() -> Any:
        try:
            async for item in stream_events(client, replay, sent):
                yield item
        finally:
            hub.leave(topic, client)

    return EventSourceResponse(
        events(),
        ping=settings.stream_heartbeat_s,
        headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"},
        send_timeout=max(30.0, 2 * settings.stream_heartbeat_s),
    )


_DESCRIPTION = (
    "Server-Sent Events: each state, forecast and alarm event the twin publishes (`data`: "
    "the bus document, as `GET …/state` gives it), with an `id` of its sensor time and "
    "kind (`{t_us}:{kind}:{vessel}/{boiler}`, alarms `/{tag}` after it). Reconnect with "
    "`Last-Event-ID` to resume: every event after it that the API's ring of recent events "
    "(stream_replay_s) or the voyage store holds comes first (from the store as "
    "`….history` events, its rows), then the live ones; events of other keys up to 5 s of "
    "sensor time before the id may come again (drop ids already seen). A comment line "
    "every stream_heartbeat_s; a client that falls stream_queue events behind gets a "
    "`dropped` event with the reason and the stream ends."
)


_SSE: dict[str, Any] = {
    "description": _DESCRIPTION,
    "response_class": EventSourceResponse,
    "responses": _ANSWERS,
}


@router.get(
    "/{vessel}/boilers/{boiler}/stream",
    summary="A boiler's live states, forecasts and alarm events (Server-Sent Events)",
    **_SSE,
)
async def stream_boiler(
    request: Request, bus: BusDep, settings: SettingsDep, boiler: BoilerDep,
    kinds: Kinds = None, last_event_id: LastEventId = None,
) -> EventSourceResponse:  # fmt: skip
    hub, history = _hub(request), _store(request)
    state, _ = bus.liveness(boiler)
    if state == "unknown" and boiler not in _stored_boilers(history, boiler.vessel):
        bus.require_alive(boiler)  # the 404 naming it
    topic = hub.topic(boiler, boiler.vessel)
    return await _open(request, hub, settings, [boiler], topic, kinds, last_event_id)


@router.get(
    "/{vessel}/stream",
    summary="A vessel's live states, forecasts and alarm events (Server-Sent Events)",
    **_SSE,
)
async def stream_vessel(
    request: Request, bus: BusDep, settings: SettingsDep, vessel: VesselPath,
    kinds: Kinds = None, last_event_id: LastEventId = None,
) -> EventSourceResponse:  # fmt: skip
    hub, history = _hub(request), _store(request)
    heard = [b for b in bus.known() if b.vessel == vessel]
    boilers = sorted({*heard, *_stored_boilers(history, vessel)}, key=str)
    if not boilers:
        raise ApiError(
            404,
            "unknown_vessel",
            f"no vessel {vessel!r} is known: no twin has served it since the API started, "
            "and the store holds none of it",
            field="path.vessel",
        )
    topic = hub.topic(None, vessel)
    return await _open(request, hub, settings, boilers, topic, kinds, last_event_id)
