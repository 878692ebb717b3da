"""Live streams: the twins' states, forecasts and alarm events of a boiler or a vessel,
fanned out to Server-Sent-Event clients, each through a bounded queue of its own.

``StreamHub`` keeps one ``Topic`` per scope (a boiler, ``aurora/b1``, or a vessel,
``aurora/*``) that some client streams: three zenoh subscribers (``twin/state``,
``twin/forecast``, ``alarm/*`` of the scope) whose callbacks, on zenoh's threads, only
read the event's sensor time and hand it to the event loop (``call_soon_threadsafe``):
nothing a client does reaches back to them or to the twin. On the loop each event is
kept in the topic's ring (the last ``stream_replay_s`` of wall time) and put on every
client's queue; a client whose queue holds ``stream_queue`` events is dropped: it gets a
``dropped`` event with the reason, and its stream ends. A topic lingers for
``stream_replay_s`` after its last client leaves, so that a client that reconnects
finds what it missed in the ring.

Event ids (``event_id``) are sensor time and kind: ``{t_us}:{kind}:{vessel}/{boiler}``,
alarms ``{t_us}:alarm:{vessel}/{boiler}/{tag}``, ``t_us`` the event's sensor time in
integer microseconds (a state's ``t_s``, a forecast's ``issued_t_s``, an alarm event's
``t_s``). A client that resumes with ``Last-Event-ID`` gets, per stream key (kind and
boiler, an alarm's tag too), every event after that time that the store or the ring
holds, then the live ones (see ``resume_plan``).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import orjson
import zenoh

from api.settings import ApiSettings
from services.bus.keys import BoilerId, KeyExprError, KeySpace

StreamKind = Literal["state", "forecast", "alarm"]
STREAM_KINDS: Final[tuple[StreamKind, ...]] = ("state", "forecast", "alarm")
TIME_FIELD: Final = {"state": "t_s", "forecast": "issued_t_s", "alarm": "t_s"}
STORE_KIND: Final = {"state": "states", "forecast": "forecasts", "alarm": "alarms"}
RESUME_SLACK_S: Final = 5.0
"""A resumed stream starts this much sensor time before Last-Event-ID for the keys other
than the id's own: events of other boilers and kinds arrive out of step by up to a
second or so, and a client that drops ids it has seen loses nothing this way."""

StreamKey = tuple[str, str, str]  # kind, "vessel/boiler", alarm tag ("" but alarms)


def t_us(t_s: float) -> int:
    return round(t_s * 1e6)


def event_id(kind: str, boiler: BoilerId, t_s: float, tag: str = "") -> str:
    """``{t_us}:{kind}:{vessel}/{boiler}`` (alarms: ``/{tag}`` after it)."""
    tail = f"/{tag}" if kind == "alarm" else ""
    return f"{t_us(t_s)}:{kind}:{boiler}{tail}"


def parse_event_id(text: str) -> tuple[int, StreamKey] | None:
    """An id as ``event_id`` writes it: (its time in µs, its stream key); None if not."""
    parts = text.strip().split(":", 2)
    if len(parts) != 3 or parts[1] not in STREAM_KINDS:
        return None
    try:
        at = int(parts[0])
    except ValueError:
        return None
    names = parts[2].split("/", 2)
    if len(names) != (3 if parts[1] == "alarm" else 2) or not all(names):
        return None
    return at, (parts[1], f"{names[0]}/{names[1]}", names[2] if len(names) == 3 else "")


@dataclass(frozen=True)
class Event:
    """One event of a stream: ``data`` the bus document as the twin published it, or (a
    ``.history`` event replayed from the store) the store's rows as JSON."""

    id: str
    name: str  # state, forecast, alarm; state.history, …
    key: StreamKey
    t: int  # sensor time [µs]
    data: bytes
    at: float = 0.0  # time.monotonic() of arrival


@dataclass(eq=False)  # hashed by identity: a topic's set of clients
class Client:
    """One SSE client: its queue, and why it was dropped."""

    kinds: frozenset[str]
    limit: int
    queue: asyncio.Queue[Event | None] = field(default_factory=asyncio.Queue)
    dropped: str | None = None

    def offer(self, event: Event) -> bool:
        """Queue ``event``, or drop the client (once: True) if its queue is full."""
        if self.dropped is not None or event.key[0] not in self.kinds:
            return False
        if self.queue.qsize() >= self.limit:
            self.dropped = (
                f"too slow: {self.limit} events waited for this client (stream_queue); "
                "reconnect with Last-Event-ID to resume"
            )
            self.queue.put_nowait(None)  # wakes the stream, which ends with the reason
            return True
        self.queue.put_nowait(event)
        return False


class Topic:
    """A scope's subscribers, its ring of recent events and its clients."""

    def __init__(self, hub: StreamHub, scope: str, selectors: list[tuple[str, str]]) -> None:
        self.hub, self.scope = hub, scope
        self.ring: deque[Event] = deque()
        self.clients: set[Client] = set()
        self.idle_since: float | None = None
        self.events = 0
        self._subscribers = [
            hub.session.declare_subscriber(sel, self._callback(kind)) for kind, sel in selectors
        ]

    def _callback(self, kind: str) -> Callable[[zenoh.Sample], None]:
        keys, loop, publish = self.hub.keys, self.hub.loop, self.publish

        def on_sample(sample: zenoh.Sample) -> None:  # a zenoh thread: read, hand over
            try:
                parsed = keys.parse(str(sample.key_expr))
                raw = sample.payload.to_bytes()
                t_s = float(orjson.loads(raw)[TIME_FIELD[kind]])
            except (KeyExprError, ValueError, TypeError, KeyError):
                return
            boiler = parsed.boiler_id
            tag = str(sample.key_expr).rsplit("/", 1)[-1] if kind == "alarm" else ""
            key = (kind, str(boiler), tag)
            event = Event(event_id(kind, boiler, t_s, tag), kind, key, t_us(t_s), raw)
            with contextlib.suppress(RuntimeError):  # the loop closed at shutdown
                loop.call_soon_threadsafe(publish, event)

        return on_sample

    def publish(self, event: Event) -> None:
        now = time.monotonic()
        event = Event(event.id, event.name, event.key, event.t, event.data, now)
        self.events += 1
        self.ring.append(event)
        horizon = now - self.hub.settings.stream_replay_s
        while self.ring and self.ring[0].at < horizon:
            self.ring.popleft()
        self.hub.on_event()
        for client in self.clients:
            if client.offer(event):
                self.hub.on_drop()

    def close(self) -> None:
        for sub in self._subscribers:
            sub.undeclare()  # type: ignore[no-untyped-call]  # untyped in zenoh 1.10


class StreamHub:
    """The topics of the API's streams (see the module)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        loop: asyncio.AbstractEventLoop,
        settings: ApiSettings,
        *,
        on_event: Callable[[], None] = lambda: None,
        on_drop: Callable[[], None] = lambda: None,
    ) -> None:
        self.session, self.keys, self.loop, self.settings = session, keys, loop, settings
        self.on_event, self.on_drop = on_event, on_drop
        self.topics: dict[str, Topic] = {}

    def topic(self, boiler: BoilerId | None, vessel: str) -> Topic:
        scope = str(boiler) if boiler is not None else f"{vessel}/*"
        self._expire()
        topic = self.topics.get(scope)
        if topic is None:
            k = self.keys
            if boiler is not None:
                sels = [k.states(boiler), k.forecasts(boiler), k.alarms(boiler)]
            else:
                sels = [
                    k.states(vessel=vessel),
                    k.forecasts(vessel=vessel),
                    k.alarms(vessel=vessel),
                ]
            topic = Topic(self, scope, list(zip(STREAM_KINDS, sels, strict=True)))
            self.topics[scope] = topic
        return topic

    def _expire(self) -> None:
        """Close the topics without clients for longer than stream_replay_s."""
        now = time.monotonic()
        for scope, topic in list(self.topics.items()):
            idle = topic.idle_since
            if idle is not None and now - idle > self.settings.stream_replay_s:
                topic.close()
                del self.topics[scope]

    def join(self, topic: Topic, kinds: frozenset[str]) -> Client:
        client = Client(kinds, self.settings.stream_queue)
        topic.clients.add(client)
        topic.idle_since = None
        return client

    def leave(self, topic: Topic, client: Client) -> None:
        topic.clients.discard(client)
        if not topic.clients:
            topic.idle_since = time.monotonic()

    def counts(self) -> dict[str, int]:
        return {
            "topics": len(self.topics),
            "clients": sum(len(t.clients) for t in self.topics.values()),
        }

    def close(self) -> None:
        for topic in self.topics.values():
            for client in topic.clients:
                client.queue.put_nowait(None)
            topic.close()
        self.topics.clear()


def resume_plan(last: tuple[int, StreamKey] | None) -> Callable[[StreamKey], int | None]:
    """For each stream key, the time [µs] after which a resumed stream sends its events:
    after Last-Event-ID's time for the id's own key, ``RESUME_SLACK_S`` before it for the
    others; None (nothing replayed) without an id."""
    if last is None:
        return lambda key: None
    at, own = last
    slack = t_us(RESUME_SLACK_S)
    return lambda key: at if key == own else at - slack


async def stream_events(
    client: Client,
    replay: list[Event],
    sent: dict[StreamKey, int],
) -> AsyncIterator[dict[str, Any]]:
    """The client's events as sse-starlette's dicts: ``replay`` first, then its queue,
    an event of a key at or before ``sent[key]`` left out (it was replayed); a
    ``dropped`` event with the reason where the client fell behind."""
    for event in replay:
        yield {"id": event.id, "event": event.name, "data": event.data.decode()}
    while True:
        live = await client.queue.get()
        if live is None:
            break
        if live.t <= sent.get(live.key, -(1 << 62)):
            continue
        yield {"id": live.id, "event": live.name, "data": live.data.decode()}
    if client.dropped is not None:
        reason = orjson.dumps({"reason": client.dropped}).decode()
        yield {"event": "dropped", "data": reason}
