"""The twin's fast decode path accepts only what the strict codec accepts, and the same."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from services.bus import DecodeError, decode
from services.bus.schemas import SensorBatch, SensorSample
from services.twin.intake import fast_readings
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
