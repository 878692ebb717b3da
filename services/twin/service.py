"""``boiler-twin twin``: the twin of a fleet, in step with its sensor streams over zenoh.

The shell around twin_core.twin.fleet.FleetTwin. Zenoh's callback threads only queue what
arrives; one loop drains the queue, decodes, hands the samples to the core as arrays,
advances the estimates and publishes:

- ``{p}/{v}/{b}/twin/state``: a TwinState after every update of that boiler (or every
  ``state_every_s`` of sensor time); a queryable answers with the latest;
- ``{p}/{v}/{b}/twin/forecast``: a Forecast every ``forecast_every_s`` of sensor time;
  the queryable answers with the latest, with a fresh one for parameters ``horizon_s`` /
  ``step_s``, and with a what-if for a WhatIfRequest payload;
- ``{p}/{v}/{b}/twin/alive``: a liveliness token per boiler served.

Every sample that cannot be used is counted by its reason (the codec's reasons, and
``unknown_boiler``, ``unknown_signal``, ``unit_mismatch``, ``key_mismatch``; the
aligner's ``duplicate``, ``too_late``, ``future``) and reported in the status lines and
the summary. Sensor time, not wall time, drives everything; the run stops on SIGINT /
SIGTERM, after ``duration_s`` of sensor time or ``idle_timeout_s`` without samples.
"""

from __future__ import annotations

import gc
import json
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from typing import Annotated, Any, Literal, TextIO

import msgspec
import numpy as np
import zenoh

from dashboards.live import TwinRecorder
from services.bus import BoilerId, DecodeError, KeySpace, decode, encode
from services.bus.codec import MAX_PAYLOAD_BYTES, RejectCounter
from services.bus.schemas import (
    QUALITY_FLAGS,
    AlarmCommand,
    AlarmEvent,
    QualityFlag,
    Reading,
    SensorBatch,
    SensorSample,
    WhatIfRequest,
)
from services.bus.zenoh_config import JSON, check_encoding, declare_json_publisher
from services.journal.store import Journal, to_event
from services.sensors.service import stop_on_signals
from services.twin import messages
from services.twin.settings import TwinSettings
from twin_core.model.rating import SIGNALS, UNITS
from twin_core.twin.alarms import STATES, Transition
from twin_core.twin.fleet import FleetTwin, Plan, TwinConfig
from twin_core.twin.forecast import engineering_bands
from twin_core.twin.stream import CODES

BAD_QUALITY = frozenset({"bad", "out_of_range"})
JSON_TEXT = str(JSON)
"""Quality flags that make a sample unusable (its value is not the process value)."""


def _log(message: str, out: TextIO = sys.stderr) -> None:
    print(f"twin: {message}", file=out, flush=True)


@dataclass
class Summary:
    """What a run did, printed at the end (and as JSON with --json-summary)."""

    boilers: int
    sensor_time_s: float = 0.0
    wall_s: float = 0.0
    messages: int = 0
    samples: int = 0
    verdicts: dict[str, int] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    missed: int = 0
    unusable: int = 0
    gated: int = 0
    states_published: int = 0
    forecasts_published: int = 0
    alarm_events: int = 0
    excluded: int = 0
    queries: int = 0
    stopped_by: str = ""
    recording: str | None = None

    def to_text(self) -> str:
        lines = [
            f"  {self.boilers} boilers, {self.messages} messages, {self.samples} samples "
            f"over {self.sensor_time_s:.1f} s of sensor time in {self.wall_s:.1f} s",
            f"  verdicts: {json.dumps(self.verdicts, sort_keys=True)}",
            f"  rejected payloads: {json.dumps(self.rejected, sort_keys=True)}",
            f"  missed (sequence gaps) {self.missed}, unusable values {self.unusable}, "
            f"gated by the filter {self.gated}",
            f"  published {self.states_published} states, {self.forecasts_published} "
            f"forecasts, {self.alarm_events} alarm events; answered {self.queries} queries",
            f"  samples of sensors diagnosed faulty, left out of the estimate: {self.excluded}",
        ]
        if self.recording:
            lines.append(f"  recording: {self.recording}")
        return "\n".join(lines)


class _Reading(msgspec.Struct, forbid_unknown_fields=True):
    signal: str
    value: float
    unit: str
    t_s: float
    seq: Annotated[int, msgspec.Meta(ge=0, le=2**53 - 1)]
    quality: Annotated[list[QualityFlag], msgspec.Meta(max_length=len(QUALITY_FLAGS))] = []


class _Sample(_Reading, forbid_unknown_fields=True):
    schema: Literal["boiler-twin/sensor-sample/1"] = "boiler-twin/sensor-sample/1"
    source: Annotated[str, msgspec.Meta(max_length=128, pattern="^[!-~]*$")] = ""
    epoch: Annotated[int, msgspec.Meta(ge=0, le=2**53 - 1)] = 0


class _Batch(msgspec.Struct, forbid_unknown_fields=True):
    schema: Literal["boiler-twin/sensor-batch/1"]
    samples: Annotated[list[_Reading], msgspec.Meta(min_length=1, max_length=10_000)]
    source: Annotated[str, msgspec.Meta(max_length=128, pattern="^[!-~]*$")] = ""
    epoch: Annotated[int, msgspec.Meta(ge=0, le=2**53 - 1)] = 0


_DECODE_SAMPLE = msgspec.json.Decoder(_Sample)
_DECODE_BATCH = msgspec.json.Decoder(_Batch)


def fast_readings(payload: bytes, batch: bool) -> Sequence[_Reading] | None:
    """The readings of a payload that is certainly valid, else None (the codec decides).

    msgspec decodes into typed structs mirroring services/bus/schemas.py (strict types,
    no unknown fields, no NaN or infinity, which JSON lacks), and a reading passes only
    with a known signal in its own unit. Anything else, including what is valid but
    unusual, goes the slow way through services.bus.codec, which names the reason if it
    is rejected. Like most JSON parsers msgspec keeps the last of duplicated keys, which
    the codec would reject: the one leniency of this path.
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        return None
    try:
        readings: Sequence[_Reading] = (
            _DECODE_BATCH.decode(payload).samples if batch else [_DECODE_SAMPLE.decode(payload)]
        )
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    for r in readings:
        if UNITS.get(r.signal) != r.unit:
            return None
    return readings


FIFO_CAPACITY = 1_000
"""Messages zenoh holds per boiler and key for the twin before it holds the sender back."""
IDLE_POLL_S = (0.0002, 0.004)
"""Bounds on the loop's sleep when nothing has arrived: it starts at the first and doubles
while idle up to a cap, between the first and the second, at which polling every FIFO
costs POLL_SHARE of a core (the cap bounds the latency a sample waits to be seen)."""
POLL_SHARE = 0.02
MAX_DRAIN = 20_000
"""Messages taken per drain at most, so that states go out while a backlog is worked off."""
TOP_UPS = 2
"""Drains after the first that join its round when samples keep coming."""
FORECASTER_YIELD_S = 0.2
"""How long the forecaster waits at most in all, over one forecast's documents, for the
loop to have sent its states (a bound, so that forecasts still go out while the loop
never rests)."""


def _drain(subs: list[Any]) -> list[tuple[str, bytes, str]]:
    """Everything waiting in the subscribers' FIFOs, up to MAX_DRAIN messages."""
    items: list[tuple[str, bytes, str]] = []
    for sub in subs:
        while len(items) < MAX_DRAIN:
            sample = sub.try_recv()
            if sample is None:
                break
            items.append((str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding)))
    return items


BELL_PATIENCE = 10
"""Bursts of samples that may come without the doorbell ringing before it moves."""
BELL_MOVE_S = 1.0
"""Wall time the doorbell stays on a key at least, between moves."""
BELL_GATHER_S = 0.002
"""How long a round waits at most for a bell that rang in the last burst, when a poll
found a scan before its bell rang (the rest of the scan is on its way)."""


class Doorbell:
    """Wakes the idle loop when a sample comes on one chosen key, instead of at its next
    poll (which can be IDLE_POLL_S[1] away, half of it on average).

    A second subscriber on one of the fleet's keys, with a ring of one sample (only the
    bell: the samples themselves still come through the FIFOs, in order), and a thread
    blocked in zenoh's receive, without the GIL, that counts the rings and sets an Event
    the loop sleeps on. The bell starts on the key a gateway publishing in the fleet's
    order sends last, so that a woken drain finds the scan whole; if it has not rung over
    BELL_PATIENCE bursts of samples (that boiler gone quiet, or its samples on other
    keys), it moves to a key of the latest burst, at most once in BELL_MOVE_S.

    A poll that finds a scan before its bell rang (``due``) waits for the bell, up to
    BELL_GATHER_S, so that the scan makes one round, not two: only a burst that begins as
    bursts that rang it began (the same first key in the drain's FIFO order), so that
    with several gateways out of phase, the scans of those the bell is not on do not
    wait for it; they are seen at the loop's polls, as without a bell.
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._session = session
        self.rung = threading.Event()
        self.key = ""
        self.moves = self.rings = 0  # rings: written by the bell's thread only
        self._sub: Any = None
        self._thread: threading.Thread | None = None
        self._moved = -np.inf
        self._silent = 0  # bursts the bell has not rung in
        self._burst = False
        self._rings0 = 0  # rings when the last burst ended: more since, it rang in this one
        self._first = self._last = ""  # the burst's first and last keys, in FIFO order
        self._ringing: set[str] = set()  # the first keys of bursts that rang it
        self._move(key)

    def _move(self, key: str) -> None:
        self.close()
        self.key, self._moved, self._silent = key, time.monotonic(), 0
        self._ringing.clear()
        self._sub = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        handler = self._sub.handler  # received on (not the subscriber, which closes it)
        self._thread = threading.Thread(
            target=self._ring, args=(handler,), name="doorbell", daemon=True
        )
        self._thread.start()
        self.moves += 1

    def _ring(self, handler: Any) -> None:
        while True:
            try:
                handler.recv()
            except zenoh.ZError:  # undeclared: the channel is closed
                return
            self.rings += 1
            self.rung.set()

    def wait(self, timeout_s: float) -> None:
        """Sleep until the bell rings or ``timeout_s`` has passed."""
        self.rung.wait(timeout_s)

    def due(self) -> bool:
        """Whether the burst being drained has not rung the bell yet and began as bursts
        that rang it: a poll came in the middle of the bell's scan, whose end the bell
        will tell."""
        return self._burst and self.rings == self._rings0 and self._first in self._ringing

    def after(self, items: Sequence[tuple[str, bytes, str]]) -> None:
        """Learn from a drain of the loop (empty: the burst before it is over)."""
        if items:
            if not self._burst:
                self._burst, self._first = True, items[0][0]
            self._last = items[-1][0]
            return
        if not self._burst:
            return
        rings = self.rings
        if rings > self._rings0:
            if len(self._ringing) >= 64:  # bounded; it learns them again
                self._ringing.clear()
            self._ringing.add(self._first)
            self._silent = 0
        else:
            self._silent += 1
        self._burst, self._rings0 = False, rings
        if self._silent >= BELL_PATIENCE and time.monotonic() - self._moved >= BELL_MOVE_S:
            self._move(self._last)

    def close(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._thread is not None:
            self._thread.join(1.0)
            self._thread = None


class Intake:
    """Turns received payloads into arrays for the core, counting what it cannot use."""

    def __init__(self, settings: TwinSettings, boilers: list[BoilerId]) -> None:
        self.head = settings.prefix + "/"
        self.index = {(b.vessel, b.boiler): i for i, b in enumerate(boilers)}
        self.signal_index = {s: j for j, s in enumerate(SIGNALS)}
        self.rejects = RejectCounter()
        self.other: dict[str, int] = {}
        self.messages = 0

    def _count(self, reason: str) -> None:
        self.other[reason] = self.other.get(reason, 0) + 1

    def take(
        self, items: list[tuple[str, bytes, str]]
    ) -> tuple[list[int], list[int], list[float], list[int], list[float]]:
        """(boiler, signal, t_s, seq, value) lists of every usable reading in ``items``."""
        b: list[int] = []
        j: list[int] = []
        t: list[float] = []
        q: list[int] = []
        v: list[float] = []
        for key, payload, encoding in items:
            self.messages += 1
            parts = key[len(self.head) :].split("/") if key.startswith(self.head) else []
            if len(parts) != 4:
                self._count("bad_key")
                continue
            boiler = self.index.get((parts[0], parts[1]))
            if boiler is None:
                self._count("unknown_boiler")
                continue
            if encoding != JSON_TEXT:
                try:
                    check_encoding(encoding)
                except DecodeError as err:
                    self.rejects.record(err)
                    continue
            batch = parts[2] == "batch"
            readings = fast_readings(payload, batch) or self._slow(payload, batch)
            if readings is None:
                continue
            if not batch and readings[0].signal != parts[3]:
                self._count("key_mismatch")
                continue
            for r in readings:
                sig = self.signal_index.get(r.signal)
                if sig is None:
                    self._count("unknown_signal")
                    continue
                if r.unit != UNITS[r.signal]:
                    self._count("unit_mismatch")
                    continue
                b.append(boiler)
                j.append(sig)
                t.append(r.t_s)
                q.append(r.seq)
                bad = r.quality and BAD_QUALITY.intersection(r.quality)
                v.append(float("nan") if bad else r.value)
        return b, j, t, q, v

    def _slow(self, payload: bytes, batch: bool) -> Sequence[Reading] | None:
        try:
            if batch:
                return decode(payload, SensorBatch).samples
            return [decode(payload, SensorSample)]
        except DecodeError as err:
            self.rejects.record(err)
            return None

    def rejected(self) -> dict[str, int]:
        return {**self.rejects.snapshot(), **self.other}


def _param(query: zenoh.Query, name: str) -> float | None:
    """A numeric selector parameter, or None; ValueError naming it if it is not one."""
    text = query.parameters.get(name)
    if text is None or text == "":
        return None
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"parameter {name}={text!r} is not a number") from None
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"parameter {name}={text!r} must be a positive number")
    return value


class Publisher:
    """Per-boiler state and forecast publishers, and the latest documents for queries."""

    def __init__(self, session: zenoh.Session, keys: KeySpace, boilers: list[BoilerId]) -> None:
        self.state_keys = [keys.state(b) for b in boilers]
        self.forecast_keys = [keys.forecast(b) for b in boilers]
        self.state_pubs = [declare_json_publisher(session, k) for k in self.state_keys]
        self.forecast_pubs = [declare_json_publisher(session, k) for k in self.forecast_keys]
        self.latest_state: list[bytes | None] = [None] * len(boilers)
        self.latest_forecast: list[bytes | None] = [None] * len(boilers)
        self.states = self.forecasts = 0

    def states_out(self, idx: np.ndarray, docs: Iterable[bytes]) -> None:
        for i, doc in zip(idx.tolist(), docs, strict=True):
            self.latest_state[i] = doc
            self.state_pubs[i].put(doc, encoding=JSON)
        self.states += len(idx)

    def forecasts_out(
        self, idx: np.ndarray, docs: Iterable[bytes], pause: Callable[[], object] | None = None
    ) -> None:
        """``pause``: called before each document is made and sent (the forecaster waits
        there while the loop takes samples in and sends their states)."""
        it = iter(docs)
        for i in idx.tolist():
            if pause is not None:
                pause()
            doc = next(it, None)
            if doc is None:
                raise ValueError(f"{len(idx)} boilers and fewer forecast documents")
            self.latest_forecast[i] = doc
            self.forecast_pubs[i].put(doc, encoding=JSON)
        if next(it, None) is not None:
            raise ValueError(f"{len(idx)} boilers and more forecast documents")
        self.forecasts += len(idx)

    def close(self) -> None:
        for p in self.state_pubs + self.forecast_pubs:
            p.undeclare()  # type: ignore[no-untyped-call]


class _Yield:
    """The forecaster's pause: waits until ``quiet`` is set, FORECASTER_YIELD_S at most in
    all over one forecast's documents (so that they still go out while the loop never
    rests)."""

    def __init__(self, quiet: threading.Event) -> None:
        self.quiet, self.left = quiet, FORECASTER_YIELD_S

    def __call__(self) -> None:
        if self.left <= 0.0 or self.quiet.is_set():
            return
        t0 = time.monotonic()
        self.quiet.wait(self.left)
        self.left -= time.monotonic() - t0


class Forecaster:
    """Publishes the fleet's forecasts on a thread of its own, so that the loop keeps
    taking samples in while a forecast is computed (the core's forecast only reads the
    filter state, an immutable value the loop replaces). A request while one is running
    is dropped: the next cadence takes the newest estimate anyway."""

    def __init__(self, work: Callable[[], None], out: TextIO) -> None:
        self._work, self._out = work, out
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._busy = threading.Lock()
        self.errors = 0
        self._thread = threading.Thread(target=self._run, name="forecaster", daemon=True)
        self._thread.start()

    def request(self) -> None:
        if not self._busy.locked():
            self._wake.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._wake.wait(0.1):
                continue
            self._wake.clear()
            with self._busy:
                try:
                    self._work()
                except Exception as err:  # reported and counted; the twin goes on
                    self.errors += 1
                    _log(f"forecast failed: {err!r}", self._out)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(10.0)


@dataclass
class WhatIf:
    """A fresh or what-if forecast asked for, waiting to be computed."""

    query: zenoh.Query
    boilers: list[int]
    horizon_s: float | None
    step_s: float | None
    plan: Plan | None


class WhatIfBatcher:
    """Computes the forecasts queries ask for on a thread of its own, the ones waiting
    together: queries with the same horizon, step and planned valves become the rows of
    one batched FleetTwin.forecast (one row per boiler and plan), so thirty what-ifs cost
    little more than one. Each query is answered and finalized here."""

    def __init__(self, twin: FleetTwin, keys: list[str], out: TextIO) -> None:
        self._twin, self._keys, self._out = twin, keys, out
        self._queue: deque[WhatIf | None] = deque()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="what-if", daemon=True)
        self._thread.start()

    def submit(self, item: WhatIf) -> None:
        self._queue.append(item)
        self._wake.set()

    def close(self) -> None:
        self._queue.append(None)
        self._wake.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            items: list[WhatIf] = []
            while self._queue:
                item = self._queue.popleft()
                if item is None:
                    self._answer_all(items)
                    return
                items.append(item)
            self._answer_all(items)

    def _answer_all(self, items: list[WhatIf]) -> None:
        groups: dict[tuple[Any, ...], list[WhatIf]] = {}
        for it in items:
            planned = tuple(sorted(it.plan)) if it.plan else ()
            groups.setdefault((it.horizon_s, it.step_s, planned), []).append(it)
        for group in groups.values():
            try:
                self._answer(group)
            except Exception as err:  # reported to every asker of the group
                if not isinstance(err, ValueError):
                    _log(f"what-if: internal error {err!r}", self._out)
                body = json.dumps(
                    {"error": str(err) if isinstance(err, ValueError) else "internal error"}
                )
                for it in group:
                    it.query.reply_err(body.encode(), encoding=JSON)
            finally:
                for it in group:
                    it.query.drop()  # type: ignore[no-untyped-call]

    def _answer(self, group: list[WhatIf]) -> None:
        twin = self._twin
        rows = [(it, i) for it in group for i in it.boilers]
        idx = np.array([i for _, i in rows], dtype=np.int64)
        first = group[0]
        plans = [it.plan for it, _ in rows] if first.plan else None
        fc = twin.forecast(
            idx,
            horizon_s=first.horizon_s,
            step_s=first.step_s,
            plans=[p for p in plans if p is not None] if plans else None,
        )
        # all made before any is sent: an error answers every query of the group alike
        docs = list(messages.forecast_documents(fc, twin.model, twin.rating, twin.limits, idx))
        for (it, i), doc in zip(rows, docs, strict=True):
            it.query.reply(self._keys[i], doc, encoding=JSON)


def main(
    config: zenoh.Config,
    settings: TwinSettings,
    *,
    stop: threading.Event | None = None,
    ready: Callable[[str], None] | None = None,
    out: TextIO = sys.stderr,
) -> Summary:
    """Serve the fleet until stopped; return what was done."""
    stop = stop or threading.Event()
    caught: list[str] = []
    keys = KeySpace(settings.prefix)
    boilers = [BoilerId(settings.vessel, n) for n in settings.boiler_names()]
    twin = FleetTwin(
        len(boilers),
        TwinConfig(
            model=settings.model,
            lateness_s=settings.lateness_s,
            stale_after_s=settings.stale_after_s,
            max_future_s=settings.max_future_s,
            horizon_s=settings.horizon_s,
            forecast_step_s=settings.forecast_step_s,
        ),
    )
    model = twin.model
    # the forecast's compiled loop is built (or loaded from numba's cache) now, not on the
    # forecaster thread while samples come in: a first build holds the GIL for seconds
    twin.forecast(np.arange(1))
    intake = Intake(settings, boilers)
    summary = Summary(len(boilers))
    recorded = boilers[: settings.record_boilers]
    recorder = (
        TwinRecorder(settings.rrd, [str(b) for b in recorded], prefix=settings.prefix)
        if settings.rrd is not None
        else None
    )
    queries = [0]

    index = {keys.state(b): i for i, b in enumerate(boilers)}
    findex = {keys.forecast(b): i for i, b in enumerate(boilers)}

    def matching(selector: str, table: dict[str, int]) -> list[int]:
        if selector in table:
            return [table[selector]]
        ke = zenoh.KeyExpr(selector)
        return [i for k, i in table.items() if ke.intersects(zenoh.KeyExpr(k))]

    def on_state_query(query: zenoh.Query) -> None:
        queries[0] += 1
        with query:
            for i in matching(str(query.key_expr), index):
                doc = pub.latest_state[i]
                if doc is not None:
                    query.reply(pub.state_keys[i], doc, encoding=JSON)

    def on_forecast_query(query: zenoh.Query) -> None:
        queries[0] += 1
        try:
            deferred = answer_forecast(query)
        except Exception as err:  # a zenoh thread must not die; the asker hears why
            _log(f"forecast query: internal error {err!r}", out)
            query.reply_err(json.dumps({"error": "internal error"}).encode(), encoding=JSON)
            deferred = False
        if not deferred:
            query.drop()  # type: ignore[no-untyped-call]  # answered: finalize it now

    def answer_forecast(query: zenoh.Query) -> bool:
        """Answer at once, or hand a fresh forecast to the batcher (True)."""
        try:
            horizon, step = _param(query, "horizon_s"), _param(query, "step_s")
            plan: Mapping[str, tuple[Sequence[float], Sequence[float]]] | None = None
            if query.payload is not None and len(query.payload.to_bytes()):
                check_encoding(query.encoding)
                req = decode(query.payload.to_bytes(), WhatIfRequest)
                horizon = horizon or req.horizon_s
                step = step or req.step_s
                plan = {str(s): (p.times_s, p.values) for s, p in req.inputs.items()}
            if horizon is not None and horizon > 3600:
                raise ValueError(f"parameter horizon_s={horizon:g} exceeds 3600 s")
        except (ValueError, DecodeError) as err:
            query.reply_err(json.dumps({"error": str(err)}).encode(), encoding=JSON)
            return False
        hits = matching(str(query.key_expr), findex)
        if horizon is None and step is None and plan is None:
            for i in hits:
                doc = pub.latest_forecast[i]
                if doc is not None:
                    query.reply(pub.forecast_keys[i], doc, encoding=JSON)
            return False
        ready_hits = [i for i in hits if twin.initialized[i]]
        if not ready_hits:
            if hits:
                query.reply_err(b'{"error": "no estimate yet for this boiler"}', encoding=JSON)
            return False
        whatifs.submit(WhatIf(query, ready_hits, horizon, step, plan))
        return True

    names = [str(b) for b in boilers]
    journal = Journal(settings.journal) if settings.journal is not None else None
    if journal is not None:
        restored = journal.restored(names)
        twin.restore(restored)
        if restored:
            _log(f"restored {len(restored)} alarm states from {settings.journal}", out)
    lock = threading.Lock()  # the loop and the command queries both change the alarms
    aindex = {keys.alarm_list(b): i for i, b in enumerate(boilers)}

    def on_alarms_query(query: zenoh.Query) -> None:
        queries[0] += 1
        with query:
            try:
                answer_alarms(query)
            except Exception as err:  # a zenoh thread must not die; the asker hears why
                _log(f"alarms query: internal error {err!r}", out)
                query.reply_err(json.dumps({"error": "internal error"}).encode(), encoding=JSON)

    def answer_alarms(query: zenoh.Query) -> None:
        hits = matching(str(query.key_expr), aindex)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        if not payload:
            include = query.parameters.get("all") in ("1", "true")
            for i in hits:
                doc = messages.alarm_list(twin, i, include)
                query.reply(keys.alarm_list(boilers[i]), doc, encoding=JSON)
            return
        try:
            check_encoding(query.encoding)
            cmd = decode(payload, AlarmCommand)
            if len(hits) != 1:
                raise ValueError("a command is for one boiler: give its key, not a wildcard")
            with lock:
                tr = twin.command(
                    hits[0], cmd.alarm, cmd.action, cmd.user, cmd.comment, cmd.shelve_s
                )
                published = alarm_out([tr])
        except (ValueError, DecodeError) as err:
            field = getattr(err, "field", None)
            body = {"error": str(err), "field": field}
            query.reply_err(json.dumps(body).encode(), encoding=JSON)
            return
        for _, ev in published:  # on the queried key: a reply must match the query
            query.reply(keys.alarm_list(boilers[hits[0]]), encode(ev), encoding=JSON)

    def alarm_out(trs: Sequence[Transition]) -> list[tuple[str, AlarmEvent]]:
        """Journal the transitions (committed), then publish them; what was published."""
        if not trs:
            return []
        if journal is not None:
            pairs = journal.record_all(names, trs)
        else:
            pairs = [(names[tr.boiler], to_event(tr)) for tr in trs]
        outgoing = []
        for (name, ev), tr in zip(pairs, trs, strict=True):
            key = keys.alarm(boilers[tr.boiler], ev.alarm)
            session_ref[0].put(key, encode(ev), encoding=JSON)
            outgoing.append((key, ev))
            if recorder is not None and tr.boiler < len(recorded):
                level = "ERROR" if ev.state == "unack" else "INFO"
                text = f"{ev.alarm} {ev.previous} → {ev.state}: {ev.message}"
                recorder.event(name, ev.t_s, level, text)
        alarms_published[0] += len(outgoing)
        return outgoing

    session_ref: list[Any] = [None]
    alarms_published = [0]
    sys.setswitchinterval(0.0005)  # the forecaster thread yields the GIL often
    started = time.monotonic()
    last_status = started
    last_sample = started
    next_forecast = -np.inf
    last_state = np.full(len(boilers), -np.inf)
    with zenoh.open(config) as session, stop_on_signals(stop, caught):
        pub = Publisher(session, keys, boilers)
        # the forecaster's documents (Python, holding the GIL) wait while the loop takes a
        # scan in and sends its states: each put of the loop gives the GIL up, and would
        # wait for it back behind the forecaster
        quiet = threading.Event()
        quiet.set()
        forecaster = Forecaster(
            lambda: _publish_forecasts(twin, pub, recorder, recorded, _Yield(quiet)),
            out,
        )
        whatifs = WhatIfBatcher(twin, pub.forecast_keys, out)
        entities = ExitStack()  # leaving it undeclares them
        vessel = settings.vessel
        # samples wait in zenoh's own FIFO (no Python on zenoh's receive thread, no GIL
        # to contend for); a full FIFO holds the sender back (BLOCK), so nothing is lost
        # one pair per boiler, on its own keys: with a wildcard over the boilers, zenoh's
        # receive path would match every message against every declaration under the
        # fleet's tree, the twin's own tokens and publishers among them (0.9 of a core at
        # 1,000 boilers: bench/zenoh_declarations.py); each FIFO keeps its boiler's order
        subs = [
            entities.enter_context(
                session.declare_subscriber(key, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
            )
            for boiler in boilers
            for key in (keys.sensors(boiler), keys.sensor_batch(boiler))
        ]
        # a gateway publishes its scan in the fleet's order, most likely: the bell starts
        # on the last boiler's batches and learns from there
        bell = Doorbell(session, keys.sensor_batch(boilers[-1]))
        entities.callback(bell.close)
        entities.enter_context(
            session.declare_queryable(keys.states(vessel=vessel), on_state_query)
        )
        entities.enter_context(
            session.declare_queryable(keys.forecasts(vessel=vessel), on_forecast_query)
        )
        entities.enter_context(
            session.declare_queryable(keys.alarm_lists(vessel=vessel), on_alarms_query)
        )
        session_ref[0] = session
        for boiler in boilers:
            entities.enter_context(session.liveliness().declare_token(keys.alive(boiler)))
        # everything built so far lives as long as the twin: out of the collector's sight,
        # so that a full collection does not walk it in the middle of a burst of samples
        gc.collect()
        gc.freeze()
        msg = (
            f"ready: serving {len(boilers)} boilers of {settings.vessel} ({model.name}), "
            f"listening on {keys.sensors(vessel=settings.vessel)}"
        )
        _log(msg, out)
        if ready is not None:
            ready(msg)

        def drain() -> list[tuple[str, bytes, str]]:
            bell.rung.clear()  # a sample that rings it from now on is in a later drain
            items = _drain(subs)
            bell.after(items)
            return items

        def take_in(items: list[tuple[str, bytes, str]]) -> None:
            b, j, t, q, v = intake.take(items)
            if b:
                summary.samples += len(b)
                bi = np.asarray(b, dtype=np.int64)
                ji = np.asarray(j, dtype=np.int64)
                ti, vi = np.asarray(t), np.asarray(v)
                codes = twin.offer_many(bi, ji, ti, np.asarray(q, dtype=np.int64), vi)
                if recorder is not None:
                    _record_samples(recorder, recorded, bi, ji, ti, vi, codes)

        def round_out() -> None:
            """A round of the filter over what has been taken in, and its states out."""
            with lock:
                upd = twin.advance(defer_diagnostics=True)
                alarm_out(upd.transitions)
            if len(upd.boilers):
                _publish_states(twin, pub, upd.boilers, settings, last_state, recorder, recorded)

        try:
            idle_s, poll_s = IDLE_POLL_S[0], 0.0  # poll_s: what an empty poll costs
            carry: list[tuple[str, bytes, str]] = []
            while not stop.is_set():
                polled = time.perf_counter()
                items, carry = carry or drain(), []
                if items:
                    idle_s = IDLE_POLL_S[0]
                else:
                    cost = time.perf_counter() - polled
                    poll_s = cost if poll_s == 0.0 else 0.9 * poll_s + 0.1 * cost
                    bell.wait(idle_s)
                    cap = min(max(poll_s / POLL_SHARE, IDLE_POLL_S[0]), IDLE_POLL_S[1])
                    idle_s = min(2 * idle_s, cap)
                now = time.monotonic()
                took = bool(items)
                if took:
                    quiet.clear()
                    last_sample = now
                    take_in(items)
                    # what came while these were taken in joins their round (a scan of the
                    # fleet that zenoh delivers over a millisecond makes one round, not two);
                    # a poll that came before the scan's bell waits for it, once
                    waited = False
                    for _ in range(TOP_UPS):
                        if not waited and bell.due():
                            waited = True
                            bell.wait(BELL_GATHER_S)
                        items = drain()
                        if not items:
                            break
                        take_in(items)
                round_out()
                quiet.set()
                # what came while the states went out goes first in the next loop; its
                # round may be the rest of their scan, diagnosed with them (FleetTwin.
                # advance), so their diagnostics wait for it rather than delay it
                carry = drain() if took else []
                if not carry:
                    with lock:
                        alarm_out(twin.diagnose_pending())
                clock = _fleet_clock(twin)
                if np.isfinite(clock) and clock >= next_forecast and twin.initialized.any():
                    forecaster.request()  # a no-op while the previous one is running
                    next_forecast = clock + settings.forecast_every_s
                if settings.duration_s is not None and clock >= settings.duration_s:
                    summary.stopped_by = "duration"
                    break
                if (
                    settings.idle_timeout_s is not None
                    and now - last_sample > settings.idle_timeout_s
                ):
                    summary.stopped_by = "idle"
                    break
                if settings.status_every_s and now - last_status >= settings.status_every_s:
                    last_status = now
                    _log(_status_line(twin, intake, names, clock), out)
            if carry:  # taken from zenoh: counted and applied before the twin stops
                take_in(carry)
                round_out()
            with lock:
                alarm_out(twin.diagnose_pending())
            if not summary.stopped_by:
                summary.stopped_by = caught[0] if caught else "stop"
        finally:
            quiet.set()  # a forecast under way goes on without waiting for the loop
            forecaster.close()
            whatifs.close()
            entities.close()
            pub.close()
            if journal is not None:
                journal.close()
            if recorder is not None:
                recorder.close()
    summary.wall_s = time.monotonic() - started
    summary.sensor_time_s = max(0.0, _fleet_clock(twin))
    summary.messages = intake.messages
    summary.verdicts = {k: v for k, v in twin.aligner.counts.items() if k != "released"}
    summary.rejected = intake.rejected()
    summary.missed = int(twin.aligner.missed.sum())
    summary.unusable = twin.counters.unusable
    summary.gated = twin.counters.gated
    summary.states_published = pub.states
    summary.forecasts_published = pub.forecasts
    summary.alarm_events = alarms_published[0]
    summary.excluded = twin.counters.excluded
    summary.queries = queries[0]
    summary.recording = str(settings.rrd) if settings.rrd is not None else None
    _log(f"stopped by {summary.stopped_by}", out)
    return summary


def _fleet_clock(twin: FleetTwin) -> float:
    if not twin.initialized.any():
        return -np.inf
    return float(twin.state.t_s[twin.initialized].max())


def _status_line(twin: FleetTwin, intake: Intake, names: list[str], clock: float) -> str:
    status = twin.status()
    counts = {s: status.count(s) for s in sorted(set(status))}
    pub = twin.bank.published()
    rows, cols = np.nonzero(pub != STATES.index("normal"))
    shown = [
        f"{names[i]} {twin.table.defs[j].tag}" for i, j in zip(rows[:8], cols[:8], strict=True)
    ]
    more = f" and {len(rows) - 8} more" if len(rows) > 8 else ""
    alarms = ", ".join(shown) + more if shown else "none"
    return (
        f"sensor time {clock:.1f} s; boilers {counts}; alarms not normal: {alarms}; "
        f"verdicts {dict(twin.aligner.counts)}; rejected {intake.rejected()}"
    )


def _publish_states(
    twin: FleetTwin,
    pub: Publisher,
    touched: np.ndarray,
    settings: TwinSettings,
    last_state: np.ndarray,
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
) -> None:
    t = twin.state.t_s
    due = touched[t[touched] - last_state[touched] >= settings.state_every_s]
    due = due[twin.initialized[due]]
    if not len(due):
        return
    last_state[due] = t[due]
    e = twin.estimate(due)  # row r is boiler due[r]
    eng = twin.engineering(e, due)
    status, ages = twin.quality()
    rows = np.arange(len(due))
    docs = messages.state_documents(
        t[due], twin.model, rows, e, eng, [status[i] for i in due], ages[due]
    )
    pub.states_out(due, docs)
    if recorder is not None:
        for r, i in enumerate(due.tolist()):
            if i >= len(recorded):
                continue
            name = str(recorded[i])
            for sig, (m, s) in eng.items():
                recorder.estimate(name, sig, float(t[i]), float(m[r]), float(s[r]))


def _publish_forecasts(
    twin: FleetTwin,
    pub: Publisher,
    recorder: TwinRecorder | None,
    recorded: list[BoilerId],
    pause: Callable[[], object] | None = None,
) -> None:
    idx = np.flatnonzero(twin.initialized)
    fc = twin.forecast(idx)
    twin.set_crossings(fc, idx)
    bands = engineering_bands(fc, twin.model, twin.rating)
    docs = messages.forecast_documents(fc, twin.model, twin.rating, twin.limits, idx, bands)
    pub.forecasts_out(idx, docs, pause)
    if recorder is None:
        return
    for r, i in enumerate(idx.tolist()):
        if i >= len(recorded):
            break
        for sig in ("drum_pressure", "level_a"):
            m, lo, hi = (a[:, r] for a in bands[sig])
            name = "drum_level" if sig == "level_a" else sig
            recorder.forecast(str(recorded[i]), name, float(fc.t0_s[r]), fc.lead_s, m, lo, hi)
        for c in fc.crossings:
            if not np.isnan(c.mean_s[r]):
                recorder.event(str(recorded[i]), float(fc.t0_s[r]), "WARN", c.describe(r))


def _record_samples(
    recorder: TwinRecorder,
    recorded: list[BoilerId],
    b: np.ndarray,
    j: np.ndarray,
    t: np.ndarray,
    v: np.ndarray,
    codes: np.ndarray,
) -> None:
    keep = b < len(recorded)
    for bi, ji, ti, vi, ci in zip(
        b[keep].tolist(),
        j[keep].tolist(),
        t[keep].tolist(),
        v[keep].tolist(),
        codes[keep].tolist(),
        strict=True,
    ):
        name = str(recorded[bi])
        verdict = CODES[ci]
        if verdict.value in ("accepted", "out_of_order"):
            recorder.measurement(name, SIGNALS[ji], ti, vi)
        else:
            recorder.event(name, ti, "WARN", f"{SIGNALS[ji]} sample at {ti:.2f} s: {verdict.value}")


def print_summary(summary: Summary, *, as_json: bool = False, out: TextIO = sys.stdout) -> None:
    if as_json:
        print(json.dumps(asdict(summary), sort_keys=True), file=out)
    else:
        print(summary.to_text(), file=out)
