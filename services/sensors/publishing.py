"""Sensor samples out: their JSON on the wire, and the sinks that put them.

The payloads are exactly the bus schemas' (``boiler-twin/sensor-sample/1`` and
``boiler-twin/sensor-batch/1``, services/bus/schemas.py) but written with string
templates rather than through pydantic, which would cost several times the put itself
for a fleet at full rate; a test decodes them with the strict codec and compares them
with the models'. A NaN (the ``nan`` fault) cannot travel in JSON and the schema forbids
it: such a sample goes out with quality ``["bad"]`` and the placeholder value 0.0, as a
gateway flags a failed input. A clipped value carries ``["out_of_range"]``. Every
message carries the gateway's ``source`` and ``epoch`` when it has them (see ``Wire``).

Sinks (``SampleSink``): ``ZenohSampleSink`` puts one message per sample on
``{prefix}/{vessel}/{boiler}/sensor/{signal}``, ``ZenohBatchSink`` one ``SensorBatch``
per boiler and step on ``.../batch/sensor``, ``MemorySink`` keeps the payloads (tests).
Both zenoh sinks publish with congestion control BLOCK: a slow subscriber slows the
simulator rather than losing samples. With ``history > 0`` they are zenoh.ext advanced
publishers that cache that many samples per key and send heartbeats, so an advanced
subscriber can fetch what it missed (late join, a lost route); plain subscribers
receive the same samples either way.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any, Protocol

import numpy as np
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.durable import declare_publisher
from twin_core.plant.sensors import Samples

SAMPLE_HEAD = '{"schema":"boiler-twin/sensor-sample/1",'
BATCH_HEAD = '{"schema":"boiler-twin/sensor-batch/1","samples":['
NAN_PLACEHOLDER = 0.0


QUALITY = ("[]", '["out_of_range"]', '["bad"]')
"""The quality field by code: good, clipped, NaN (see ``Wire.fields``)."""


def _quality(out_of_range: bool, nan: bool) -> str:
    if nan:
        return QUALITY[2]
    return QUALITY[1] if out_of_range else QUALITY[0]


class Wire:
    """String templates of every signal's reading, built once.

    One f-string per sample writes the whole JSON text from the templates; at 38,000
    samples/s (1,000 boilers at full rate) that is most of the publishing loop's own
    work, so it avoids function calls and string slicing per sample.
    """

    def __init__(
        self, signals: Sequence[str], units: Sequence[str], *, source: str = "", epoch: int = 0
    ) -> None:
        self.signals = tuple(signals)
        self.units = tuple(units)
        self.source, self.epoch = source, epoch
        # the gateway's identity, as the schema writes it: left out at its defaults
        identity = (f'"source":{json.dumps(source)},' if source else "") + (
            f'"epoch":{int(epoch)},' if epoch else ""
        )
        # json.dumps escapes the names and units exactly as a JSON writer would
        self._head = [
            f'{{"signal":{json.dumps(s)},"value":' for s in self.signals
        ]  # a reading starts here
        # a SensorSample
        self._sample_head = [SAMPLE_HEAD + identity + h[1:] for h in self._head]
        self._batch_head = BATCH_HEAD.replace('"samples":[', identity + '"samples":[')
        self._unit = [f',"unit":{json.dumps(u)},"t_s":' for u in units]

    def reading(self, j: int, value: float, t_s: str, seq: int, quality: str) -> str:
        return f'{self._head[j]}{value!r}{self._unit[j]}{t_s},"seq":{seq},"quality":{quality}}}'

    @staticmethod
    def sample(reading: str) -> str:
        """A reading as a SensorSample message (without the gateway's identity)."""
        return SAMPLE_HEAD + reading[1:]

    @staticmethod
    def batch(readings: Sequence[str]) -> str:
        """Readings of one boiler as a SensorBatch message (without the identity)."""
        return BATCH_HEAD + ",".join(readings) + "]}"

    @staticmethod
    def fields(samples: Samples) -> tuple[list[int], list[int], list[float], list[int], list[int]]:
        """Boiler, signal column, value (NaN replaced), seq and quality code of every
        sample emitted, boiler-major, as Python lists."""
        rows, cols = np.nonzero(samples.emitted)
        values = samples.value[rows, cols]
        nan = np.isnan(values)
        codes = np.where(nan, 2, samples.out_of_range[rows, cols].astype(np.int64))
        return (
            rows.tolist(),
            cols.tolist(),
            np.where(nan, NAN_PLACEHOLDER, values).tolist(),
            samples.seq[rows, cols].tolist(),
            codes.tolist(),
        )

    def _texts(
        self, samples: Samples, heads: Sequence[str]
    ) -> tuple[list[int], list[int], list[str]]:
        rows, cols, values, seqs, codes = self.fields(samples)
        unit = self._unit
        t = repr(float(samples.t_s))
        texts = [
            f'{heads[j]}{v!r}{unit[j]}{t},"seq":{q},"quality":{QUALITY[c]}}}'
            for j, v, q, c in zip(cols, values, seqs, codes, strict=True)
        ]
        return rows, cols, texts

    def messages(self, samples: Samples) -> list[tuple[int, int, str]]:
        """(boiler, signal column, reading JSON) of every sample emitted, boiler-major."""
        return list(zip(*self._texts(samples, self._head), strict=True))

    def sample_messages(self, samples: Samples) -> list[tuple[int, int, str]]:
        """(boiler, signal column, SensorSample JSON) of every sample emitted."""
        return list(zip(*self._texts(samples, self._sample_head), strict=True))

    def batch_messages(self, samples: Samples) -> list[tuple[int, str]]:
        """(boiler, SensorBatch JSON) of every boiler with samples, in boiler order."""
        rows, _, texts = self._texts(samples, self._head)
        if not rows:
            return []
        cuts = (np.flatnonzero(np.diff(rows)) + 1).tolist()
        starts, ends = [0, *cuts], [*cuts, len(rows)]
        return [
            (rows[a], self._batch_head + ",".join(texts[a:b]) + "]}")
            for a, b in zip(starts, ends, strict=True)
        ]


class SampleSink(Protocol):
    """Where the samples of each step go."""

    def publish(self, samples: Samples) -> int:
        """Send the samples emitted; return the number of messages sent."""
        ...

    def matched(self) -> bool:
        """Whether a subscriber matches any of the sink's publishers."""
        ...

    def close(self) -> None: ...


def _matched(pubs: Iterable[Any]) -> bool:
    # an advanced publisher has no matching status of its own: it counts as matched
    return any(not hasattr(p, "matching_status") or p.matching_status.matching for p in pubs)


class ZenohSampleSink:
    """One publisher per boiler and signal; one message per sample."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        boilers: Sequence[BoilerId],
        wire: Wire,
        *,
        history: int = 0,
    ) -> None:
        self.wire = wire
        self._pubs: list[list[Any]] = [
            [declare_publisher(session, keys.sensor(b, s), history) for s in wire.signals]
            for b in boilers
        ]

    def publish(self, samples: Samples) -> int:
        messages = self.wire.sample_messages(samples)
        pubs = self._pubs
        for i, j, text in messages:
            pubs[i][j].put(text)
        return len(messages)

    def matched(self) -> bool:
        return _matched(pub for row in self._pubs for pub in row)

    def close(self) -> None:
        for row in self._pubs:
            for pub in row:
                pub.undeclare()
        self._pubs = []


class ZenohBatchSink:
    """One publisher per boiler; one SensorBatch per boiler and step with samples."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: KeySpace,
        boilers: Sequence[BoilerId],
        wire: Wire,
        *,
        history: int = 0,
    ) -> None:
        self.wire = wire
        self._pubs: list[Any] = [
            declare_publisher(session, keys.sensor_batch(b), history) for b in boilers
        ]

    def publish(self, samples: Samples) -> int:
        messages = self.wire.batch_messages(samples)
        pubs = self._pubs
        for i, text in messages:
            pubs[i].put(text)
        return len(messages)

    def matched(self) -> bool:
        return _matched(self._pubs)

    def close(self) -> None:
        for pub in self._pubs:
            pub.undeclare()
        self._pubs = []


class MemorySink:
    """Keeps every payload as (boiler index, JSON text); for tests."""

    def __init__(self, wire: Wire, *, batches: bool = False) -> None:
        self.wire = wire
        self.batches = batches
        self.payloads: list[tuple[int, str]] = []

    def publish(self, samples: Samples) -> int:
        if not self.batches:
            messages = self.wire.sample_messages(samples)
            self.payloads.extend((i, text) for i, _, text in messages)
            return len(messages)
        batches = self.wire.batch_messages(samples)
        self.payloads.extend(batches)
        return len(batches)

    def matched(self) -> bool:
        return True

    def close(self) -> None:
        pass
