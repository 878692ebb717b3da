"""The twin's intake: sensor payloads decoded (a fast msgspec path for what is certainly
valid, the strict codec for the rest), offered to the core as arrays, and every payload or
reading that cannot be used counted by its reason."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from dashboards.live import TwinRecorder
from services.bus import BoilerId, DecodeError, decode
from services.bus.codec import MAX_PAYLOAD_BYTES, RejectCounter
from services.bus.schemas import QUALITY_FLAGS, QualityFlag, Reading, SensorBatch, SensorSample
from services.bus.zenoh_config import JSON, check_encoding
from services.store.twin import TwinStore
from services.twin.settings import TwinSettings
from services.twin.watchdog import FeedWatch
from twin_core.model.rating import SIGNALS, UNITS
from twin_core.twin.fleet import FleetTwin
from twin_core.twin.stream import CODES

BAD_QUALITY = frozenset({"bad"})
"""Quality flags that make a sample's value unusable (NaN to the twin). A clipped sample
(``out_of_range``) keeps its value: the diagnostics read it at the range end (the RANGE
alarm) and the estimate leaves it out, as it does any transmitter reading at or beyond its
range end (twin_core.twin.diagnostics.measurable)."""
JSON_TEXT = str(JSON)
MAX_DRAIN = 20_000
"""Messages taken per drain at most, so that states go out while a backlog is worked off."""
DRAIN_SCANS = 20
"""A drain takes at most this many scans of the fleet (one message per signal each):
a small fleet behind its gateway publishes states every few scans, not every 20,000
messages (seven seconds of two boilers' samples at 20x)."""


def drain_limit(n_boilers: int, n_signals: int) -> int:
    """Messages a drain takes at most for a fleet of ``n_boilers``."""
    return int(min(MAX_DRAIN, max(DRAIN_SCANS * n_signals * n_boilers, 100)))


Item = tuple[str, bytes, str]
"""A received message: its key, its payload and its encoding."""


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


def fast_message(payload: bytes, batch: bool) -> tuple[Sequence[_Reading], str, int] | None:
    """The readings, source and epoch of a payload that is certainly valid, else None
    (the codec decides).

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
        msg: _Sample | _Batch = (_DECODE_BATCH if batch else _DECODE_SAMPLE).decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        return None
    readings: Sequence[_Reading] = msg.samples if isinstance(msg, _Batch) else [msg]
    for r in readings:
        if UNITS.get(r.signal) != r.unit:
            return None
    return readings, msg.source, msg.epoch


def fast_readings(payload: bytes, batch: bool) -> Sequence[_Reading] | None:
    """The readings of ``fast_message``, without their source."""
    got = fast_message(payload, batch)
    return None if got is None else got[0]


Taken = tuple[list[int], list[int], list[float], list[int], list[float], list[int], list[int]]
"""What ``Intake.take`` finds: boiler, signal, t_s, seq, value, source and epoch lists."""


def drain(subs: list[Any], limit: int = MAX_DRAIN) -> list[Item]:
    """What waits in the subscribers' FIFOs, up to ``limit`` messages, a fair share of
    each FIFO per pass (a capped drain must not take one boiler's backlog and leave the
    next boiler's samples to age), each FIFO's messages in their order."""
    items: list[Item] = []
    share = max(1, limit // max(len(subs), 1))
    todo = subs
    while todo and len(items) < limit:
        full = []  # the FIFOs that gave their whole share: they may hold more
        for sub in todo:
            took = 0
            while took < share and len(items) < limit:
                sample = sub.try_recv()
                if sample is None:
                    break
                key = str(sample.key_expr)
                items.append((key, sample.payload.to_bytes(), str(sample.encoding)))
                took += 1
            if took == share:
                full.append(sub)
        todo = full
    return items


class Intake:
    """Turns received payloads into arrays for the core, counting what it cannot use."""

    def __init__(self, settings: TwinSettings, boilers: list[BoilerId]) -> None:
        self.head = settings.prefix + "/"
        self.index = {(b.vessel, b.boiler): i for i, b in enumerate(boilers)}
        self.signal_index = {s: j for j, s in enumerate(SIGNALS)}
        self.rejects = RejectCounter()
        self.other: dict[str, int] = {}
        self.messages = 0
        self.source_names: dict[int, str] = {0: ""}  # the aligner's codes, for snapshots

    def _count(self, reason: str) -> None:
        self.other[reason] = self.other.get(reason, 0) + 1

    def take(self, items: list[Item], source_code: Callable[[str], int]) -> Taken:
        """(boiler, signal, t_s, seq, value, source, epoch) lists of every usable reading
        in ``items``; ``source_code`` interns a gateway's name (the aligner's)."""
        src: list[int] = []
        ep: list[int] = []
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
            got = fast_message(payload, batch) or self._slow(payload, batch)
            if got is None:
                continue
            readings, source, epoch = got
            code = source_code(source)
            self.source_names[code] = source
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
                src.append(code)
                ep.append(epoch)
                b.append(boiler)
                j.append(sig)
                t.append(r.t_s)
                q.append(r.seq)
                bad = r.quality and BAD_QUALITY.intersection(r.quality)
                v.append(float("nan") if bad else r.value)
        return b, j, t, q, v, src, ep

    def _slow(self, payload: bytes, batch: bool) -> tuple[Sequence[Reading], str, int] | None:
        try:
            if batch:
                m = decode(payload, SensorBatch)
                return m.samples, m.source, m.epoch
            s = decode(payload, SensorSample)
            return [s], s.source, s.epoch
        except DecodeError as err:
            self.rejects.record(err)
            return None

    def rejected(self) -> dict[str, int]:
        return {**self.rejects.snapshot(), **self.other}

    def offer(
        self,
        twin: FleetTwin,
        items: list[Item],
        recorder: TwinRecorder | None,
        recorded: list[BoilerId],
        feed: FeedWatch | None = None,
        now: float = 0.0,
        store: TwinStore | None = None,
    ) -> int:
        """Offer the usable readings of ``items`` to the twin (and the recording, the
        store, and the feed watch at wall time ``now``); how many there were."""
        b, j, t, q, v, src, ep = self.take(items, twin.aligner.source_code)
        if not b:
            return 0
        bi = np.asarray(b, dtype=np.int64)
        ji = np.asarray(j, dtype=np.int64)
        ti, vi = np.asarray(t), np.asarray(v)
        qi = np.asarray(q, dtype=np.int64)
        srci, epi = np.asarray(src, dtype=np.int64), np.asarray(ep, dtype=np.int64)
        codes = twin.offer_many(bi, ji, ti, qi, vi, srci, epi)
        if store is not None:
            store.samples((bi, ji, ti, qi, vi, srci, epi), codes, self.source_names)
        if feed is not None:
            feed.heard(bi, codes, now)
        if recorder is not None:
            record_samples(recorder, recorded, bi, ji, ti, vi, codes)
        return len(b)


def record_samples(
    recorder: TwinRecorder,
    recorded: list[BoilerId],
    b: np.ndarray,
    j: np.ndarray,
    t: np.ndarray,
    v: np.ndarray,
    codes: np.ndarray,
) -> None:
    """Log the offered samples of the recorded boilers: measurements, or their verdict."""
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
