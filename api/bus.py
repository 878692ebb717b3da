"""The API's side of the zenoh bus: which twins are alive, and queries that await.

``LiveBus`` wraps one zenoh session opened in the app's lifespan. It follows the twins'
liveliness tokens (``{prefix}/{vessel}/{boiler}/twin/alive``) with a liveliness
subscriber, and asks the twins' queryables with ``session.get`` whose replies arrive on
zenoh threads and are handed to the event loop with ``call_soon_threadsafe``: a query
never blocks the server. It decodes nothing itself beyond checking that a reply is a
valid message of the schema asked for (``services.bus.codec``): the twin's logic stays
in the twin.

The latest state and forecast are what the twin also publishes on the same keys. Once a
client has asked for a boiler's key, the bus subscribes to it and keeps the last valid
message; a later ask within ``max_age_s`` of that message's arrival is answered from it
(exactly what the twin's queryable would return: its latest), saving a round trip
through the twin. At most ``MAX_WATCHED`` keys are followed, the least recently asked
dropped first.

Reads that are identical to one in flight (same selector and payload: the same latest
state, the same what-if plan) share its answer (``ask_shared``), so a burst of them costs
the twin one computation. Commands are never shared.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

import zenoh

from api.errors import ApiError
from services.bus.codec import DecodeError, decode
from services.bus.keys import BoilerId, KeyExprError, KeySpace
from services.bus.schemas import BusModel
from services.bus.zenoh_config import JSON, decode_sample

T = TypeVar("T", bound=BusModel)

Liveness = Literal["alive", "gone", "unknown"]


@dataclass(frozen=True)
class Reply:
    """One answer to a query: the key it came from and its payload (or error text)."""

    key: str
    payload: bytes
    encoding: str
    ok: bool


MAX_WATCHED = 512
"""Keys followed for their latest message at most."""


@dataclass
class _Latest:
    payload: bytes
    at: float  # time.monotonic() of arrival


@dataclass
class _Watch:
    subscriber: Any
    asked: float


@dataclass
class _Seen:
    alive: bool
    since_unix_s: float


@dataclass(frozen=True)
class VesselContact:
    """Whether the API hears a vessel's twins now, and since when (Unix s)."""

    vessel: str
    in_contact: bool
    since_unix_s: float
    boilers_alive: int
    boilers_known: int


class LiveBus:
    """Liveliness of the twins and awaitable queries over one zenoh session."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        loop: asyncio.AbstractEventLoop,
        *,
        on_query: Callable[[str, str, float], None] | None = None,
    ) -> None:
        self.session = session
        self.keys = keys
        self.loop = loop
        self._on_query = on_query
        self._lock = threading.Lock()
        self._boilers: dict[BoilerId, _Seen] = {}
        self._latest: dict[str, _Latest] = {}
        self._watched: dict[str, _Watch] = {}
        self._inflight: dict[tuple[str, bytes | None], asyncio.Future[bytes]] = {}
        self._subscriber = session.liveliness().declare_subscriber(
            keys.alives(), self._on_liveliness, history=True
        )

    # -- liveliness -------------------------------------------------------------------

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        try:
            parsed = self.keys.parse(str(sample.key_expr))
        except KeyExprError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._boilers[parsed.boiler_id] = _Seen(alive, time.time())

    def alive(self) -> list[tuple[BoilerId, float]]:
        """The boilers a twin serves now, with the time (Unix s) its token appeared."""
        with self._lock:
            items = [(b, s.since_unix_s) for b, s in self._boilers.items() if s.alive]
        return sorted(items, key=lambda item: (item[0].vessel, item[0].boiler))

    def liveness(self, boiler: BoilerId) -> tuple[Liveness, float | None]:
        """Whether a twin serves ``boiler`` now, did once (since this API started), or
        never did; and since when (Unix s)."""
        with self._lock:
            seen = self._boilers.get(boiler)
        if seen is None:
            return "unknown", None
        return ("alive" if seen.alive else "gone"), seen.since_unix_s

    def require_alive(self, boiler: BoilerId) -> None:
        """ApiError 404 for a boiler never seen, 503 for one whose twin is gone."""
        state, _ = self.liveness(boiler)
        if state == "unknown":
            raise ApiError(
                404,
                "unknown_boiler",
                f"no boiler {boiler} is known: no twin has served it since the API started",
                field="path.boiler",
            )
        if state == "gone":
            raise ApiError(
                503,
                "twin_unavailable",
                f"no twin serves {boiler} now (its liveliness token is gone)",
                headers={"Retry-After": "5"},
            )

    def vessels(self) -> list[VesselContact]:
        """Each vessel a twin has served since the API started: in contact while a twin
        serves any of its boilers (its liveliness token is there), out of contact since
        its last token went (the link ashore cut, or its twins stopped)."""
        with self._lock:
            seen = list(self._boilers.items())
        by: dict[str, list[_Seen]] = {}
        for boiler, s in seen:
            by.setdefault(boiler.vessel, []).append(s)
        out = []
        for vessel, items in sorted(by.items()):
            alive = [s for s in items if s.alive]
            since = max(s.since_unix_s for s in (alive or items))
            if alive:  # in contact since its first token of the current spell
                since = min(s.since_unix_s for s in alive)
            out.append(VesselContact(vessel, bool(alive), since, len(alive), len(items)))
        return out

    def known(self) -> list[BoilerId]:
        """Every boiler a twin has served since the API started, alive or not."""
        with self._lock:
            return sorted(self._boilers, key=str)

    def counts(self) -> tuple[int, int]:
        """(alive, ever seen) boilers."""
        with self._lock:
            return sum(s.alive for s in self._boilers.values()), len(self._boilers)

    # -- queries ----------------------------------------------------------------------

    async def query(
        self,
        selector: str,
        *,
        timeout_s: float,
        payload: bytes | None = None,
        first_only: bool = True,
        what: str = "query",
    ) -> list[Reply]:
        """Ask the queryables matching ``selector``; the replies, or ApiError 503 (nobody
        answers the key) / 504 (no answer within ``timeout_s``).

        With ``first_only`` the first reply ends the wait (one twin per boiler)."""
        fut: asyncio.Future[list[Reply]] = self.loop.create_future()
        replies: list[Reply] = []
        lock = threading.Lock()
        loop = self.loop

        def settle(result: list[Reply]) -> None:
            if not fut.done():
                fut.set_result(result)

        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is not None:
                item = Reply(
                    str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), True
                )
            else:
                err = reply.err
                text = err.payload.to_bytes() if err is not None else b""
                if text == b"Timeout" and time.perf_counter() - start >= 0.9 * timeout_s:
                    return  # zenoh's own word that the time is up: no reply, see below
                item = Reply(selector, text, str(err.encoding) if err else "", False)
            with lock:
                replies.append(item)
                if first_only and len(replies) == 1:
                    loop.call_soon_threadsafe(settle, [item])

        def on_done() -> None:
            with lock:
                done = list(replies)
            loop.call_soon_threadsafe(settle, done)

        start = time.perf_counter()
        try:
            self.session.get(
                selector,
                zenoh.handlers.Callback(on_reply, on_done, indirect=False),
                timeout=timeout_s,
                payload=payload,
                encoding=JSON if payload is not None else None,
            )
            result = await asyncio.wait_for(fut, timeout_s + 1.0)
        except (zenoh.ZError, TimeoutError) as exc:
            self._count(what, "error", start)
            raise ApiError(
                503, "bus_unavailable", f"the zenoh query for {selector} failed: {exc}"
            ) from None
        if not result:
            elapsed = time.perf_counter() - start
            if elapsed >= 0.9 * timeout_s:
                self._count(what, "timeout", start)
                raise ApiError(
                    504,
                    "twin_timeout",
                    f"no answer to the {what} within {timeout_s:g} s ({selector})",
                    headers={"Retry-After": "1"},
                )
            self._count(what, "no_queryable", start)
            raise ApiError(
                503,
                "twin_unavailable",
                f"nothing on the bus answers the {what} ({selector})",
                headers={"Retry-After": "5"},
            )
        self._count(what, "ok", start)
        return result

    async def ask_shared(
        self,
        selector: str,
        model: type[T],
        *,
        timeout_s: float,
        payload: bytes | None = None,
        what: str = "query",
    ) -> bytes:
        """``ask`` for a read, shared: a request identical to one in flight (same
        selector, same payload) waits for that one's answer instead of asking the twin
        again. For reads only; never for commands."""
        token = (selector, payload)
        task = self._inflight.get(token)
        if task is None:

            async def once() -> bytes:
                return (
                    await self.ask(selector, model, timeout_s=timeout_s, payload=payload, what=what)
                )[1]

            task = asyncio.ensure_future(once())
            self._inflight[token] = task

            def done(t: asyncio.Future[bytes]) -> None:
                self._inflight.pop(token, None)
                if not t.cancelled():
                    t.exception()  # retrieved, even if every waiter went away

            task.add_done_callback(done)
        else:
            self._count(what, "shared", time.perf_counter())
        return await asyncio.shield(task)

    async def ask(
        self,
        selector: str,
        model: type[T],
        *,
        timeout_s: float,
        payload: bytes | None = None,
        what: str = "query",
        refused: Callable[[str], ApiError] | None = None,
    ) -> tuple[T, bytes]:
        """The first reply as a valid ``model`` message, with its raw JSON bytes (to pass
        on unchanged); ApiError 502 when the twin answers with an error or garbage, or
        ``refused(its message)`` for an error reply where the twin judges the request."""
        reply = (await self.query(selector, timeout_s=timeout_s, payload=payload, what=what))[0]
        if not reply.ok:
            text = _error_text(reply.payload)
            if text.startswith("busy:"):
                raise ApiError(
                    429, "twin_busy", f"the twin is busy ({text})", headers={"Retry-After": "1"}
                )
            if refused is not None and "no estimate yet" not in text:
                raise refused(text)
            if "no estimate yet" in text:
                raise ApiError(
                    503,
                    "twin_not_ready",
                    f"the twin has no estimate yet ({text}); ask again in a few seconds",
                    headers={"Retry-After": "2"},
                )
            raise ApiError(502, "twin_error", f"the twin refused the {what}: {text}")
        if reply.encoding.split(";", 1)[0] != str(JSON):
            raise ApiError(
                502, "twin_bad_reply", f"the twin's {what} reply is {reply.encoding}, not JSON"
            )
        try:
            return decode(reply.payload, model), reply.payload
        except DecodeError as exc:
            raise ApiError(
                502,
                "twin_bad_reply",
                f"the twin's {what} reply is not a valid {model.SCHEMA}: {exc}",
            ) from None

    async def latest(
        self, key: str, model: type[T], *, timeout_s: float, max_age_s: float, what: str
    ) -> bytes:
        """The twin's latest ``model`` message on ``key``: the one it published last if
        that arrived within ``max_age_s``, else asked of its queryable (``ask``)."""
        if max_age_s > 0:
            now = time.monotonic()
            watch = self._watched.get(key)
            if watch is None:
                self._watch(key, model, now)
            else:
                watch.asked = now
            entry = self._latest.get(key)
            if entry is not None and now - entry.at <= max_age_s:
                self._count(what, "cached", time.perf_counter())
                return entry.payload
        return await self.ask_shared(key, model, timeout_s=timeout_s, what=what)

    def _watch(self, key: str, model: type[T], now: float) -> None:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                decode_sample(sample, model)
            except DecodeError:
                return
            self._latest[key] = _Latest(sample.payload.to_bytes(), time.monotonic())

        if len(self._watched) >= MAX_WATCHED:
            oldest = min(self._watched, key=lambda k: self._watched[k].asked)
            self._watched.pop(oldest).subscriber.undeclare()
            self._latest.pop(oldest, None)
        self._watched[key] = _Watch(self.session.declare_subscriber(key, on_sample), now)

    def _count(self, what: str, outcome: str, start: float) -> None:
        if self._on_query is not None:
            self._on_query(what, outcome, time.perf_counter() - start)

    def close(self) -> None:
        for watch in self._watched.values():
            watch.subscriber.undeclare()
        self._subscriber.undeclare()  # type: ignore[no-untyped-call]


def _error_text(payload: bytes) -> str:
    """The message of a twin's error reply (``{"error": "...", "field": ...}``, or plain
    text), at most 500 characters."""
    text = payload[:65536].decode("utf-8", "replace")
    try:
        doc = json.loads(text)
    except ValueError:
        doc = None
    if isinstance(doc, dict) and "error" in doc:
        text = str(doc["error"])
    return text if len(text) <= 500 else text[:499] + "…"
