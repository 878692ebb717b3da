"""The twin's fast decode path accepts only what the strict codec accepts, and the same."""

from __future__ import annotations

import json
import math
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from services.bus import BoilerId, DecodeError, KeySpace, decode
from services.bus.schemas import SensorBatch, SensorSample
from services.twin.intake import Intake, fast_readings
from services.twin.settings import TwinSettings
from twin_core.model.rating import SIGNALS, UNITS

scalars = (
    st.none() | st.booleans() | st.integers(-(2**60), 2**60) | st.floats() | st.text(max_size=8)
)
readings = st.fixed_dictionaries(
    {
        "signal": st.sampled_from(SIGNALS) | st.text(max_size=8),
        "value": st.floats() | scalars,
        "unit": st.sampled_from(sorted(set(UNITS.values()))) | scalars,
        "t_s": st.floats(-1e6, 1e6) | scalars,
        "seq": st.integers(-5, 2**54) | scalars,
        "quality": st.lists(st.sampled_from(["bad", "stale", "weird", "suspect"]), max_size=3)
        | scalars,
    },
    optional={"extra": scalars},
)


def dumps(doc: Any) -> bytes:
    return json.dumps(doc, allow_nan=True).encode()


@settings(max_examples=400, deadline=None)
@given(readings, st.booleans(), st.sampled_from(["", "drop_schema", "bad_schema"]))
def test_what_the_fast_path_accepts_the_codec_accepts_identically(
    reading: dict[str, Any], batch: bool, mangle: str
) -> None:
    doc: dict[str, Any] = (
        {"schema": SensorBatch.SCHEMA, "samples": [reading]}
        if batch
        else {"schema": SensorSample.SCHEMA, **reading}
    )
    if mangle == "drop_schema":
        del doc["schema"]
    elif mangle == "bad_schema":
        doc["schema"] += "0"
    payload = dumps(doc)
    fast = fast_readings(payload, batch)
    if fast is None:
        return
    try:
        strict = decode(payload, SensorBatch if batch else SensorSample)
    except DecodeError as err:  # pragma: no cover - the property
        raise AssertionError(f"fast path accepted what the codec rejects: {err}") from None
    got = strict.samples if isinstance(strict, SensorBatch) else [strict]
    assert [(r.signal, r.value, r.unit, r.t_s, r.seq, r.quality) for r in got] == [
        (r.signal, r.value, r.unit, r.t_s, r.seq, r.quality) for r in fast
    ]


def test_a_good_sample_takes_the_fast_path() -> None:
    sample = SensorSample(signal="level_a", value=-3.5, unit="mm", t_s=1.0, seq=4)
    assert fast_readings(sample.model_dump_json(by_alias=True).encode(), False) is not None


class _Fifo:
    """A stand-in for a zenoh FIFO handler: ``try_recv`` until empty."""

    def __init__(self, name: str, n: int) -> None:
        self.left = [(name, k) for k in range(n)]

    def try_recv(self) -> object | None:
        if not self.left:
            return None
        name, k = self.left.pop(0)
        return type(
            "S", (), {"key_expr": f"{name}/{k}", "payload": b"", "encoding": "application/json"}
        )()


def test_a_capped_drain_takes_a_fair_share_of_every_fifo_in_order() -> None:
    from services.twin.intake import drain, drain_limit

    class _Bytes(bytes):
        def to_bytes(self) -> bytes:
            return bytes(self)

    fifos = [_Fifo("b1", 100), _Fifo("b2", 100), _Fifo("b3", 3)]
    for f in fifos:  # payloads with the zenoh method the drain calls
        f.try_recv = _wrap(f.try_recv, _Bytes)  # type: ignore[method-assign]
    items = drain(fifos, 60)
    keys = [k for k, _, _ in items]
    by = {b: [int(k.split("/")[1]) for k in keys if k.startswith(b)] for b in ("b1", "b2", "b3")}
    assert len(keys) == 60 and by["b3"] == [0, 1, 2]
    assert by["b1"] == sorted(by["b1"]) and by["b2"] == sorted(by["b2"])
    assert abs(len(by["b1"]) - len(by["b2"])) <= 20  # no FIFO starves the next
    assert drain_limit(2, 7) == 280 and drain_limit(1_000, 7) == 20_000


def _wrap(recv, cls):  # type: ignore[no-untyped-def]
    def inner():  # type: ignore[no-untyped-def]
        s = recv()
        if s is not None:
            s.payload = cls(b"{}")
        return s

    return inner


def test_a_clipped_sample_keeps_its_value_and_a_bad_one_is_nan() -> None:
    """A sample flagged out_of_range (clipped at the instrument's range) keeps its value,
    which the diagnostics read at the range end and the estimate leaves out; one flagged
    bad has no value the twin may use."""
    settings = TwinSettings()
    boiler = BoilerId("aurora", "b1")
    intake = Intake(settings, [boiler])
    key = KeySpace(settings.prefix).sensor(boiler, "level_b")
    items = [
        (key, SensorSample(signal="level_b", value=v, unit="mm", t_s=t, seq=k, quality=q)
         .model_dump_json(by_alias=True).encode(), "application/json")
        for k, (t, v, q) in enumerate([(1.0, -500.0, ["out_of_range"]), (1.1, 3.0, ["bad"])])
    ]  # fmt: skip
    b, j, t, seq, v, _, _ = intake.take(items, lambda source: 0)
    assert (b, j, t, seq) == ([0, 0], [SIGNALS.index("level_b")] * 2, [1.0, 1.1], [0, 1])
    assert v[0] == -500.0 and math.isnan(v[1])
