"""Payload schemas and their codec: round trips, every reject reason, and Hypothesis
properties that no input makes ``decode`` raise anything but DecodeError."""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar, Final, Literal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic import Field, ValidationError, field_validator

from services.bus.codec import (
    MAX_DEPTH,
    DecodeError,
    Reason,
    RejectCounter,
    decode,
    decode_any,
    encode,
)
from services.bus.schemas import (
    ALARM_ACTIONS,
    ALARM_STATES,
    QUALITY_FLAGS,
    SCHEMAS,
    SENSOR_FAULT_KINDS,
    UNITS,
    AlarmChatter,
    AlarmCommand,
    AlarmCount,
    AlarmEvent,
    AlarmFlood,
    AlarmList,
    AlarmPerformance,
    AlarmStale,
    AlarmStatus,
    Band,
    BusModel,
    Covariance,
    Estimate,
    FaultCommand,
    FaultTruth,
    Forecast,
    LimitCrossing,
    PlanSeries,
    Reading,
    SensorBatch,
    SensorSample,
    TwinState,
    VoyagePlan,
    WhatIfRequest,
    split_schema,
)

# -- strategies for valid messages ----------------------------------------------------

names = st.from_regex(r"[a-z][a-z0-9_]{0,11}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False)
small = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
positive = st.floats(min_value=0.0, max_value=1e6, allow_nan=False)
units: st.SearchStrategy[Any] = st.sampled_from(sorted(UNITS))


@st.composite
def readings(draw: st.DrawFn) -> dict[str, Any]:
    return {
        "signal": draw(names),
        "value": draw(finite),
        "unit": draw(units),
        "t_s": draw(finite),
        "seq": draw(st.integers(0, 2**53 - 1)),
        "quality": draw(st.lists(st.sampled_from(sorted(QUALITY_FLAGS)), max_size=3)),
    }


sensor_samples = readings().map(lambda r: SensorSample(**r))
sensor_batches = st.lists(readings(), min_size=1, max_size=5).map(
    lambda rs: SensorBatch(samples=[Reading(**r) for r in rs])
)


@st.composite
def twin_states(draw: st.DrawFn) -> TwinState:
    state_names = draw(st.lists(names, min_size=1, max_size=4, unique=True))
    states = {
        n: Estimate(mean=draw(finite), std=draw(positive), unit=draw(units)) for n in state_names
    }
    covariance = None
    if draw(st.booleans()):
        diag = [draw(positive) for _ in state_names]
        matrix = [
            [diag[i] if i == j else 0.0 for j in range(len(state_names))]
            for i in range(len(state_names))
        ]
        covariance = Covariance(names=state_names, matrix=matrix)
    return TwinState(
        t_s=draw(finite),
        model=draw(st.sampled_from(["seed", "bell_astrom"])),
        states=states,
        covariance=covariance,
        status=draw(st.sampled_from(["initializing", "ok", "degraded", "stale"])),
        input_age_s=draw(st.dictionaries(names, positive, max_size=3)),
    )


@st.composite
def forecasts(draw: st.DrawFn) -> Forecast:
    issued = draw(st.floats(min_value=0.0, max_value=1e6))
    horizon = draw(st.floats(min_value=1.0, max_value=1e4))
    n = draw(st.integers(1, 8))
    times = [issued + horizon * (i + 1) / n for i in range(n)]
    signals = {}
    for name in draw(st.lists(names, min_size=1, max_size=3, unique=True)):
        mean = [draw(small) for _ in range(n)]
        lower = [m - draw(positive) for m in mean]
        upper = [m + draw(positive) for m in mean]
        signals[name] = Band(unit=draw(units), mean=mean, lower=lower, upper=upper)
    crossings = []
    if draw(st.booleans()):
        crossings.append(
            LimitCrossing(
                signal=next(iter(signals)),
                limit="LAHH",
                threshold=draw(small),
                direction=draw(st.sampled_from(["rising", "falling"])),
                t_s=times[-1],
                probability=draw(st.none() | st.floats(0.0, 1.0)),
            )
        )
    planned = draw(st.booleans())
    return Forecast(
        issued_t_s=issued,
        horizon_s=horizon,
        t_s=times,
        coverage=draw(st.floats(0.5, 0.99)),
        assumption="voyage_plan" if planned else "governors",
        plan_source=draw(st.text(min_size=1, max_size=20)) if planned else None,
        signals=signals,
        crossings=crossings,
    )


alarm_events = st.builds(
    AlarmEvent,
    alarm=names,
    state=st.sampled_from(ALARM_STATES),
    previous=st.none() | st.sampled_from(ALARM_STATES),
    priority=st.sampled_from(["low", "medium", "high", "critical"]),
    message=st.text(max_size=40),
    t_s=finite,
    value=st.none() | finite,
    limit=st.none() | finite,
    user=st.none() | st.text(min_size=1, max_size=10),
    comment=st.none() | st.text(max_size=20),
)


@st.composite
def fault_fields(draw: st.DrawFn) -> dict[str, Any]:
    start = draw(st.floats(0.0, 1e6))
    return {
        "fault_id": draw(names),
        "kind": draw(st.sampled_from(sorted(SENSOR_FAULT_KINDS | {"leak", "actuator_bias"}))),
        "target": draw(names),
        "start_s": start,
        "end_s": draw(st.none() | st.floats(1.0, 1e3).map(lambda d: start + d)),
        "magnitude": draw(finite),
    }


fault_commands = fault_fields().map(lambda f: FaultCommand(**f))
fault_truths = st.tuples(fault_fields(), finite, st.booleans()).map(
    lambda x: FaultTruth(**x[0], t_s=x[1], active=x[2])
)

plan_series = st.lists(st.floats(0.0, 100.0), min_size=1, max_size=5).map(
    lambda values: PlanSeries(times_s=[10.0 * i for i in range(len(values))], values=values)
)
# a step within the bounds of twin_core.twin.bounds: at most 3,600 points over the horizon
what_ifs = st.floats(1.0, 3600.0).flatmap(
    lambda horizon: st.builds(
        WhatIfRequest,
        horizon_s=st.just(horizon),
        step_s=st.none() | st.floats(max(0.1, horizon / 3600.0), min(60.0, horizon)),
        inputs=st.dictionaries(
            st.sampled_from(["fuel_valve", "feed_valve", "steam_valve"]), plan_series
        ),
    )
)

voyage_plans = st.lists(st.floats(0.0, 100.0), max_size=5).flatmap(
    lambda values: st.builds(
        VoyagePlan,
        source=st.text(min_size=1, max_size=20),
        t_s=st.just([30.0 * i for i in range(len(values))]),
        steam_valve=st.just(values),
        valid_until_t_s=st.none() | st.floats(1.0, 1e6).map(lambda d: 30.0 * len(values) + d),
    )
)

alarm_commands = st.builds(
    AlarmCommand,
    action=st.sampled_from(ALARM_ACTIONS),
    alarm=names,
    user=st.text(min_size=1, max_size=10),
    comment=st.text(min_size=1, max_size=20).filter(str.strip),
    shelve_s=st.floats(1.0, 3600.0),
)
alarm_statuses = st.builds(
    AlarmStatus,
    alarm=names,
    state=st.sampled_from(ALARM_STATES),
    priority=st.sampled_from(["low", "medium", "high", "critical"]),
    kind=st.sampled_from(["process", "predictive", "sensor", "diagnostic"]),
    message=st.text(max_size=40),
    since_s=finite,
    active=st.booleans(),
    first_out=st.booleans(),
    value=st.none() | finite,
    limit=st.none() | finite,
    acked_by=st.none() | st.text(min_size=1, max_size=10),
    comment=st.none() | st.text(max_size=20),
    shelved_until_s=st.none() | finite,
)
alarm_lists = st.builds(AlarmList, t_s=finite, alarms=st.lists(alarm_statuses, max_size=3))
alarm_performances = st.builds(
    AlarmPerformance,
    start_s=st.just(0.0),
    end_s=st.floats(0.0, 1e6),
    boiler=st.none() | st.just("ship1/b1"),
    activations=st.integers(0, 1000),
    rate_per_10min=st.floats(0.0, 100.0),
    peak_per_10min=st.integers(0, 1000),
    floods=st.lists(
        st.builds(AlarmFlood, start_s=finite, end_s=finite, activations=st.integers(0, 99)),
        max_size=2,
    ),
    time_in_flood_s=st.floats(0.0, 1e6),
    chattering=st.lists(
        st.builds(AlarmChatter, alarm=names, per_minute=st.integers(3, 60)), max_size=2
    ),
    stale=st.lists(st.builds(AlarmStale, alarm=names, since_s=finite), max_size=2),
    most_frequent=st.lists(
        st.builds(AlarmCount, alarm=names, count=st.integers(0, 99), share=st.floats(0.0, 1.0)),
        max_size=3,
    ),
)

MESSAGES: dict[type[BusModel], st.SearchStrategy[Any]] = {
    SensorSample: sensor_samples,
    SensorBatch: sensor_batches,
    TwinState: twin_states(),
    Forecast: forecasts(),
    AlarmEvent: alarm_events,
    FaultCommand: fault_commands,
    FaultTruth: fault_truths,
    WhatIfRequest: what_ifs,
    VoyagePlan: voyage_plans,
    AlarmCommand: alarm_commands,
    AlarmList: alarm_lists,
    AlarmPerformance: alarm_performances,
}
any_message: st.SearchStrategy[BusModel] = st.one_of(*MESSAGES.values())

json_scalars = (
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | finite | st.text(max_size=10)
)
json_values = st.recursive(
    json_scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)
REASONS_FROM_PAYLOAD = set(Reason) - {Reason.INTERNAL, Reason.WRONG_ENCODING}


def test_every_model_is_registered() -> None:
    older = {old for model in SCHEMAS.values() for old in model.OLDER}
    assert set(SCHEMAS.values()) == set(MESSAGES) | older
    for schema, model in SCHEMAS.items():
        name, version = split_schema(schema)
        assert name.startswith("boiler-twin/")
        assert version >= 1
        assert schema == model.SCHEMA
        for old in model.OLDER:  # an earlier version of the same name, registered
            assert old.schema_name() == name and old.schema_version() < version
            assert SCHEMAS[old.SCHEMA] is old


V1_FORECAST: Final = {
    "schema": "boiler-twin/forecast/1",
    "issued_t_s": 10.0,
    "horizon_s": 5.0,
    "t_s": [11.0, 12.0],
    "assumption": "plan+governors",
    "signals": {
        "drum_level": {"unit": "mm", "mean": [1.0, 2.0], "lower": [0.0, 1.0], "upper": [2.0, 3.0]}
    },
}


def test_a_forecast_of_version_1_is_read_as_version_2() -> None:
    payload = json.dumps(V1_FORECAST).encode()
    for got in (decode(payload, Forecast), decode_any(payload)):
        assert type(got) is Forecast and got.schema_id == "boiler-twin/forecast/2"
        assert got.assumption == "plan+governors" and got.signals["drum_level"].mean == [1.0, 2.0]
        # what version 1 did not say is null, not a default that claims it
        assert got.governor_step_s is None and got.demand_std_1min_pct is None
        assert got.plan_source is None
    assert json.loads(encode(decode(payload, Forecast)))["schema"] == "boiler-twin/forecast/2"


@pytest.mark.parametrize(
    ("changes", "reason", "field"),
    [
        ({"governor_step_s": 1.0}, Reason.UNKNOWN_FIELD, "governor_step_s"),  # a version 2 field
        ({"assumption": "voyage_plan"}, Reason.INVALID_VALUE, "assumption"),
        ({"t_s": [12.0, 11.0]}, Reason.INVALID_VALUE, None),
        ({"horizon_s": -1.0}, Reason.OUT_OF_RANGE, "horizon_s"),
    ],
)
def test_a_bad_forecast_of_version_1_is_rejected_by_name(
    changes: dict[str, Any], reason: Reason, field: str | None
) -> None:
    payload = json.dumps({**V1_FORECAST, **changes}).encode()
    for read in (lambda: decode(payload, Forecast), lambda: decode_any(payload)):
        with pytest.raises(DecodeError) as info:
            read()
        assert info.value.reason is reason and info.value.field == field, str(info.value)


# -- round trips ----------------------------------------------------------------------


@settings(deadline=None)
@given(any_message)
def test_round_trip(message: BusModel) -> None:
    payload = encode(message)
    assert decode(payload, type(message)) == message
    assert decode_any(payload) == message
    doc = json.loads(payload)
    assert doc["schema"] == message.SCHEMA


def test_sensor_sample_json_shape() -> None:
    sample = SensorSample(signal="drum_level", value=-12.5, unit="mm", t_s=3.25, seq=7)
    assert b" " not in encode(sample)  # compact
    assert json.loads(encode(sample)) == {
        "schema": "boiler-twin/sensor-sample/1",
        "signal": "drum_level",
        "value": -12.5,
        "unit": "mm",
        "t_s": 3.25,
        "seq": 7,
        "quality": [],
    }


def test_batch_of_samples_and_back() -> None:
    samples = [
        SensorSample(signal=s, value=float(i), unit="bar(g)", t_s=0.1 * i, seq=i)
        for i, s in enumerate(["drum_pressure", "steam_flow", "drum_level"])
    ]
    batch = SensorBatch.of(samples)
    assert batch.sensor_samples() == samples
    assert decode(encode(batch), SensorBatch).sensor_samples() == samples


# -- every reject reason, explicitly ---------------------------------------------------

GOOD: dict[str, Any] = json.loads(
    encode(SensorSample(signal="drum_level", value=1.5, unit="mm", t_s=2.0, seq=3))
)


def doc(**changes: Any) -> bytes:
    """The good sample with ``changes``; a value of ... removes the field."""
    out = {k: v for k, v in GOOD.items() if changes.get(k, 0) is not ...}
    out.update({k: v for k, v in changes.items() if v is not ...})
    return json.dumps(out).encode()


def forecast_doc(**changes: Any) -> bytes:
    base = Forecast(
        issued_t_s=10.0,
        horizon_s=5.0,
        t_s=[11.0, 12.0],
        signals={"drum_level": Band(unit="mm", mean=[1, 2], lower=[0, 1], upper=[2, 3])},
    )
    out = json.loads(encode(base))
    out.update(changes)
    return json.dumps(out).encode()


class Buggy(BusModel):
    """A model whose validator has a bug, to show the codec still raises DecodeError."""

    SCHEMA: ClassVar[str] = "test/buggy/1"
    schema_id: Literal["test/buggy/1"] = Field(default="test/buggy/1", alias="schema")
    x: float

    @field_validator("x")
    @classmethod
    def _bug(cls, x: float) -> float:
        return x / 0.0


CASES: list[tuple[Reason, bytes, type[BusModel], str | None]] = [
    (Reason.TOO_LARGE, b"{" + b" " * (5 * 1024 * 1024) + b"}", SensorSample, None),
    (Reason.INVALID_UTF8, b'{"schema": "\xff"}', SensorSample, None),
    (Reason.INVALID_UTF8, b"\xed\xa0\x80", SensorSample, None),  # an encoded surrogate
    (Reason.INVALID_JSON, b'{"schema": ', SensorSample, None),
    (Reason.INVALID_JSON, b"", SensorSample, None),
    (Reason.INVALID_JSON, b"{'schema': 1}", SensorSample, None),
    (Reason.INVALID_JSON, b"1" * 5000, SensorSample, None),  # too many digits for int()
    (Reason.DUPLICATE_FIELD, doc()[:-1] + b', "seq": 4}', SensorSample, "seq"),
    (Reason.TOO_DEEP, b"[" * (MAX_DEPTH + 1) + b"]" * (MAX_DEPTH + 1), SensorSample, None),
    (Reason.TOO_DEEP, b"[" * 100_000 + b"]" * 100_000, SensorSample, None),
    (Reason.NOT_AN_OBJECT, b"[1, 2]", SensorSample, None),
    (Reason.NOT_AN_OBJECT, b'"boiler-twin/sensor-sample/1"', SensorSample, None),
    (Reason.UNKNOWN_SCHEMA, doc(schema="sensor-sample"), SensorSample, "schema"),
    (Reason.UNKNOWN_SCHEMA, doc(schema="acme/sensor-sample/1"), SensorSample, "schema"),
    (Reason.SCHEMA_MISMATCH, doc(schema="boiler-twin/forecast/1"), SensorSample, "schema"),
    (
        Reason.UNKNOWN_SCHEMA_VERSION,
        doc(schema="boiler-twin/sensor-sample/2"),
        SensorSample,
        "schema",
    ),
    (
        Reason.UNKNOWN_SCHEMA_VERSION,
        doc(schema="boiler-twin/sensor-sample/01"),
        SensorSample,
        "schema",
    ),
    (Reason.MISSING_FIELD, doc(schema=...), SensorSample, "schema"),
    (Reason.MISSING_FIELD, doc(value=...), SensorSample, "value"),
    (Reason.UNKNOWN_FIELD, doc(vessel="aurora"), SensorSample, "vessel"),
    (Reason.WRONG_TYPE, doc(schema=1), SensorSample, "schema"),
    (Reason.WRONG_TYPE, doc(value="1.5"), SensorSample, "value"),
    (Reason.WRONG_TYPE, doc(value=True), SensorSample, "value"),
    (Reason.WRONG_TYPE, doc(seq=3.0), SensorSample, "seq"),
    (Reason.WRONG_TYPE, doc(unit=5), SensorSample, "unit"),
    (Reason.WRONG_TYPE, doc(quality="bad"), SensorSample, "quality"),
    (Reason.NON_FINITE, doc().replace(b"1.5", b"NaN"), SensorSample, "value"),
    (Reason.NON_FINITE, b"-Infinity", SensorSample, None),
    (Reason.NON_FINITE, doc(value=float("inf")), SensorSample, "value"),
    (Reason.NON_FINITE, doc(t_s=float("-inf")), SensorSample, "t_s"),
    (Reason.NON_FINITE, doc().replace(b"1.5", b"1e999"), SensorSample, "value"),
    (Reason.NON_FINITE, forecast_doc(t_s=[11.0, float("nan")]), Forecast, "t_s[1]"),
    (Reason.UNKNOWN_UNIT, doc(unit="furlong"), SensorSample, "unit"),
    (Reason.UNKNOWN_UNIT, doc(unit="MM"), SensorSample, "unit"),
    (Reason.OUT_OF_RANGE, doc(seq=-1), SensorSample, "seq"),
    (Reason.OUT_OF_RANGE, doc(seq=2**53), SensorSample, "seq"),
    (Reason.OUT_OF_RANGE, forecast_doc(horizon_s=0.0), Forecast, "horizon_s"),
    (Reason.INVALID_VALUE, doc(signal="drum level"), SensorSample, "signal"),
    (Reason.INVALID_VALUE, doc(quality=["great"]), SensorSample, "quality[0]"),
    (Reason.INVALID_VALUE, forecast_doc(t_s=[12.0, 11.0]), Forecast, None),
    (Reason.INVALID_VALUE, forecast_doc(t_s=[11.0, 12.0, 13.0]), Forecast, None),
    (Reason.INTERNAL, b'{"schema": "test/buggy/1", "x": 1.0}', Buggy, None),
]


@pytest.mark.parametrize(
    ("reason", "payload", "model", "field"),
    CASES,
    ids=[f"{c[0].value}-{i}" for i, c in enumerate(CASES)],
)
def test_reject(reason: Reason, payload: bytes, model: type[BusModel], field: str | None) -> None:
    with pytest.raises(DecodeError) as info:
        decode(payload, model)
    assert info.value.reason == reason, str(info.value)
    assert info.value.field == field
    if field is not None:
        assert field.split("[")[0] in str(info.value)  # the message names the field


def test_every_reason_is_exercised() -> None:
    # wrong_encoding is a property of a zenoh sample, exercised in test_bus_zenoh.py
    assert {case[0] for case in CASES} == set(Reason) - {Reason.WRONG_ENCODING}


def test_decode_any_rejects_unknown_schemas() -> None:
    with pytest.raises(DecodeError) as info:
        decode_any(doc(schema="boiler-twin/sensor-sample/9"))
    assert info.value.reason is Reason.UNKNOWN_SCHEMA_VERSION
    with pytest.raises(DecodeError) as info:
        decode_any(doc(schema="boiler-twin/weather/1"))
    assert info.value.reason is Reason.UNKNOWN_SCHEMA


def test_models_refuse_bad_values_at_construction() -> None:
    with pytest.raises(ValidationError):
        SensorSample(signal="x", value=float("nan"), unit="mm", t_s=0.0, seq=0)
    with pytest.raises(ValidationError):
        FaultCommand(fault_id="f1", kind="bias", target="x", start_s=5.0, end_s=5.0)
    with pytest.raises(ValidationError, match="not symmetric"):
        Covariance(names=["a", "b"], matrix=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(ValidationError, match="not among states"):
        TwinState(
            t_s=0.0,
            model="seed",
            states={"phi_k": Estimate(mean=0.0, std=1.0)},
            covariance=Covariance(names=["phi_y"], matrix=[[1.0]]),
        )
    with pytest.raises(ValidationError, match=r"lower\[2\] = 3.0 exceeds upper\[2\] = 2.5"):
        Band(unit="mm", mean=[0.0] * 3, lower=[0.0, 1.0, 3.0], upper=[0.5, 1.0, 2.5])
    band = Band(unit="mm", mean=[1.0] * 4, lower=[0.0] * 4, upper=[2.0] * 4)
    with pytest.raises(ValidationError, match=r"strictly increasing \(at t_s\[2\]\)"):
        Forecast(issued_t_s=0.0, horizon_s=9.0, t_s=[1.0, 2.0, 2.0, 3.0], signals={"x": band})
    assert FaultCommand(fault_id="f", kind="bias", target="x", start_s=0).target_kind == "signal"
    assert FaultCommand(fault_id="f", kind="leak", target="x", start_s=0).target_kind == "process"


def test_encode_takes_only_messages() -> None:
    with pytest.raises(TypeError):
        encode({"schema": "boiler-twin/sensor-sample/1"})  # type: ignore[arg-type]


# -- properties: nothing but DecodeError, and the right reason ------------------------

ALL_TYPES = list(MESSAGES)


def check_never_raises_other(payload: bytes) -> None:
    for model in ALL_TYPES:
        try:
            decode(payload, model)
        except DecodeError as exc:
            assert exc.reason in REASONS_FROM_PAYLOAD, str(exc)
    try:
        decode_any(payload)
    except DecodeError as exc:
        assert exc.reason in REASONS_FROM_PAYLOAD, str(exc)


@settings(deadline=None)
@given(st.binary(max_size=200))
def test_arbitrary_bytes_never_raise_anything_else(payload: bytes) -> None:
    check_never_raises_other(payload)


@settings(deadline=None)
@given(json_values)
def test_arbitrary_json_never_raises_anything_else(value: Any) -> None:
    check_never_raises_other(json.dumps(value).encode())


@settings(deadline=None)
@given(any_message, st.data())
def test_arbitrary_field_values_decode_or_reject(message: BusModel, data: st.DataObject) -> None:
    document = json.loads(encode(message))
    key = data.draw(st.sampled_from(sorted(document)))
    document[key] = data.draw(json_values)
    payload = json.dumps(document).encode()
    try:
        decoded = decode(payload, type(message))
    except DecodeError as exc:
        assert exc.reason in REASONS_FROM_PAYLOAD, str(exc)
    else:  # whatever decodes is a valid message that survives a round trip
        assert decode(encode(decoded), type(message)) == decoded


def required_fields(model: type[BusModel]) -> list[str]:
    return [f.alias or n for n, f in model.model_fields.items() if f.is_required()] + ["schema"]


def float_paths(node: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Where the document holds a float, at any depth."""
    if isinstance(node, float):
        return [path]
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in float_paths(v, (*path, k))]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in float_paths(v, (*path, i))]
    return []


def set_at(document: Any, path: tuple[Any, ...], value: Any) -> None:
    for part in path[:-1]:
        document = document[part]
    document[path[-1]] = value


Mutation = Callable[[dict[str, Any], type[BusModel], st.DataObject], tuple[bytes, Reason]]


def drop_field(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    del d[data.draw(st.sampled_from(required_fields(m)))]
    return json.dumps(d).encode(), Reason.MISSING_FIELD


def add_field(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    name = data.draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in d))
    d[name] = data.draw(json_scalars)
    return json.dumps(d).encode(), Reason.UNKNOWN_FIELD


def retype_float(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    # never valid where a float is (None would be, for an optional float)
    other: st.SearchStrategy[Any] = (
        st.booleans() | st.text(max_size=5) | st.lists(finite, max_size=2) | st.just({})
    )
    set_at(d, data.draw(st.sampled_from(float_paths(d))), data.draw(other))
    return json.dumps(d).encode(), Reason.WRONG_TYPE


def non_finite(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    bad = data.draw(st.sampled_from([float("nan"), float("inf"), float("-inf")]))
    set_at(d, data.draw(st.sampled_from(float_paths(d))), bad)
    return json.dumps(d).encode(), Reason.NON_FINITE  # json writes NaN, Infinity


def bump_version(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    known = {m.schema_version(), *(old.schema_version() for old in m.OLDER)}
    version = data.draw(st.integers(1, 10**6).filter(lambda v: v not in known))
    d["schema"] = f"{m.schema_name()}/{version}"
    return json.dumps(d).encode(), Reason.UNKNOWN_SCHEMA_VERSION


def truncate(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    text = json.dumps(d, separators=(",", ":")).encode()
    return text[: data.draw(st.integers(0, len(text) - 1))], Reason.INVALID_JSON


def bad_byte(d: dict[str, Any], m: type[BusModel], data: st.DataObject) -> tuple[bytes, Reason]:
    text = json.dumps(d).encode()
    at = data.draw(st.integers(0, len(text)))
    byte = data.draw(st.sampled_from([b"\xff", b"\xc0", b"\x80", b"\xfe"]))
    return text[:at] + byte + text[at:], Reason.INVALID_UTF8


MUTATIONS: list[Mutation] = [
    drop_field,
    add_field,
    retype_float,
    non_finite,
    bump_version,
    truncate,
    bad_byte,
]


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(any_message, st.sampled_from(MUTATIONS), st.data())
def test_mutations_are_rejected_with_the_right_reason(
    message: BusModel, mutate: Mutation, data: st.DataObject
) -> None:
    model = type(message)
    payload, reason = mutate(json.loads(encode(message)), model, data)
    with pytest.raises(DecodeError) as info:
        decode(payload, model)
    assert info.value.reason == reason, str(info.value)


@settings(deadline=None)
@given(sensor_samples, st.text(min_size=1, max_size=10).filter(lambda u: u not in UNITS))
def test_any_other_unit_is_unknown(sample: SensorSample, unit: str) -> None:
    document = json.loads(encode(sample))
    document["unit"] = unit
    with pytest.raises(DecodeError) as info:
        decode(json.dumps(document).encode(), SensorSample)
    assert info.value.reason is Reason.UNKNOWN_UNIT
    assert info.value.field == "unit"


# -- counting rejects -----------------------------------------------------------------


def test_reject_counter_counts_per_reason() -> None:
    counter = RejectCounter()
    for payload in [b"", b"[]", b"{", doc(unit="furlong")]:
        try:
            decode(payload, SensorSample)
        except DecodeError as exc:
            counter.record(exc)
    counter.record(Reason.NON_FINITE)
    assert counter.snapshot() == {
        "invalid_json": 2,
        "not_an_object": 1,
        "unknown_unit": 1,
        "non_finite": 1,
    }
    assert counter.total == 5
    assert counter[Reason.INVALID_JSON] == 2
    assert counter["too_large"] == 0
    assert counter.reset()["invalid_json"] == 2
    assert counter.snapshot() == {}
    counter.merge({"invalid_json": 3})
    assert counter.total == 3


def test_reject_counter_is_thread_safe() -> None:
    counter = RejectCounter()
    reasons = [Reason.INVALID_JSON, Reason.WRONG_TYPE, Reason.NON_FINITE]

    def work() -> None:
        for i in range(3000):
            counter.record(reasons[i % 3])

    threads = [threading.Thread(target=work) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert counter.snapshot() == {r.value: 8000 for r in reasons}


def test_the_examples_in_the_docs_decode() -> None:
    text = (Path(__file__).resolve().parents[1] / "docs" / "zenoh.md").read_text()
    blocks = re.findall(r"```json\n(.*?)```", text, re.S)
    decoded: list[BusModel] = []
    for block in blocks:
        try:
            documents = [json.loads(block)]
        except ValueError:  # one document a line
            documents = [json.loads(line) for line in block.strip().splitlines()]
        decoded += [decode_any(json.dumps(d).encode()) for d in documents]
    older = {old for model in SCHEMAS.values() for old in model.OLDER}
    assert {type(m) for m in decoded} == set(SCHEMAS.values()) - older  # read as the newer


# -- the gateway's identity (issue 13) ---------------------------------------------------


def test_a_sample_and_a_batch_carry_their_gateways_source_and_epoch() -> None:
    sample = SensorSample(
        signal="drum_level", value=1.5, unit="mm", t_s=2.0, seq=3, source="gw-1", epoch=42
    )
    assert json.loads(encode(sample))["source"] == "gw-1"
    assert decode(encode(sample), SensorSample) == sample
    batch = SensorBatch.of([sample], source="gw-1", epoch=42)
    assert decode(encode(batch), SensorBatch).sensor_samples() == [sample]
    # an older gateway's payload, without them, is as valid as ever: the defaults
    old = decode(doc(), SensorSample)
    assert (old.source, old.epoch) == ("", 0)
    assert b"source" not in encode(old) and b"epoch" not in encode(old)


@pytest.mark.parametrize(
    ("reason", "payload", "field"),
    [
        (Reason.INVALID_VALUE, doc(source="gw 1"), "source"),
        (Reason.INVALID_VALUE, doc(source="x" * 129), "source"),
        (Reason.WRONG_TYPE, doc(source=7), "source"),
        (Reason.OUT_OF_RANGE, doc(epoch=-1), "epoch"),
        (Reason.OUT_OF_RANGE, doc(epoch=2**53), "epoch"),
        (Reason.WRONG_TYPE, doc(epoch=1.0), "epoch"),
        (Reason.UNKNOWN_FIELD, doc(boot_id=1), "boot_id"),
    ],
)
def test_a_bad_source_or_epoch_is_rejected_naming_it(
    reason: Reason, payload: bytes, field: str
) -> None:
    with pytest.raises(DecodeError) as err:
        decode(payload, SensorSample)
    assert err.value.reason is reason and err.value.field == field
