"""Key expressions: building, parsing, rejecting, and agreement with zenoh's own rules."""

from __future__ import annotations

import dataclasses

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from services.bus.keys import (
    DEFAULT_PREFIX,
    BoilerId,
    KeyExprError,
    KeyKind,
    KeySpace,
    ParsedKey,
    validate_chunk,
)

B = BoilerId("aurora", "aux1")
KEYS = KeySpace()

names = st.from_regex(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,15}", fullmatch=True)


def test_default_prefix_is_fleet() -> None:
    assert DEFAULT_PREFIX == "fleet"
    assert KeySpace().prefix == "fleet"


def test_every_key_of_one_boiler() -> None:
    assert KEYS.sensor(B, "drum_level") == "fleet/aurora/aux1/sensor/drum_level"
    assert KEYS.sensor_batch(B) == "fleet/aurora/aux1/batch/sensor"
    assert KEYS.state(B) == "fleet/aurora/aux1/twin/state"
    assert KEYS.forecast(B) == "fleet/aurora/aux1/twin/forecast"
    assert KEYS.alive(B) == "fleet/aurora/aux1/twin/alive"
    assert KEYS.alarm(B, "LAHH-drum") == "fleet/aurora/aux1/alarm/LAHH-drum"
    assert KEYS.fault(B) == "fleet/aurora/aux1/sim/fault"
    assert KEYS.truth(B) == "fleet/aurora/aux1/sim/truth"
    assert KEYS.plan(B) == "fleet/aurora/aux1/plan/demand"


def test_selectors() -> None:
    assert KEYS.sensors() == "fleet/*/*/sensor/*"
    assert KEYS.sensors(B) == "fleet/aurora/aux1/sensor/*"
    assert KEYS.sensors(vessel="aurora") == "fleet/aurora/*/sensor/*"
    assert KEYS.sensors(signal="drum_level") == "fleet/*/*/sensor/drum_level"
    assert KEYS.sensor_batches() == "fleet/*/*/batch/sensor"
    assert KEYS.states() == "fleet/*/*/twin/state"
    assert KEYS.forecasts(B) == "fleet/aurora/aux1/twin/forecast"
    assert KEYS.alives() == "fleet/*/*/twin/alive"
    assert KEYS.alarms() == "fleet/*/*/alarm/*"
    assert KEYS.alarms(B, alarm="LAHH") == "fleet/aurora/aux1/alarm/LAHH"
    assert KEYS.faults() == "fleet/*/*/sim/fault"
    assert KEYS.truths(vessel="aurora") == "fleet/aurora/*/sim/truth"
    assert KEYS.plans(vessel="aurora") == "fleet/aurora/*/plan/demand"
    assert KEYS.of_boiler(B) == "fleet/aurora/aux1/**"
    assert KEYS.everything() == "fleet/**"


def test_selector_takes_boiler_or_vessel_not_both() -> None:
    with pytest.raises(ValueError, match="either boiler or vessel"):
        KEYS.states(B, vessel="aurora")


def all_keys(keys: KeySpace, boiler: BoilerId, name: str) -> dict[str, ParsedKey]:
    v, b = boiler.vessel, boiler.boiler
    return {
        keys.sensor(boiler, name): ParsedKey(v, b, KeyKind.SENSOR, name),
        keys.sensor_batch(boiler): ParsedKey(v, b, KeyKind.BATCH, "sensor"),
        keys.state(boiler): ParsedKey(v, b, KeyKind.TWIN, "state"),
        keys.forecast(boiler): ParsedKey(v, b, KeyKind.TWIN, "forecast"),
        keys.alive(boiler): ParsedKey(v, b, KeyKind.TWIN, "alive"),
        keys.alarm(boiler, name): ParsedKey(v, b, KeyKind.ALARM, name),
        keys.fault(boiler): ParsedKey(v, b, KeyKind.SIM, "fault"),
        keys.truth(boiler): ParsedKey(v, b, KeyKind.SIM, "truth"),
        keys.plan(boiler): ParsedKey(v, b, KeyKind.PLAN, "demand"),
    }


def test_parse_round_trip_of_every_key() -> None:
    for key, expected in all_keys(KEYS, B, "drum_level").items():
        parsed = KEYS.parse(key)
        assert parsed == expected
        vessel, boiler, kind, name = parsed  # unpacks as a tuple
        assert (vessel, boiler, kind, name) == tuple(expected)
        assert parsed.boiler_id == B


@settings(deadline=None)
@given(vessel=names, boiler=names, name=names, prefix=st.lists(names, min_size=1, max_size=3))
def test_build_parse_round_trip_and_zenoh_agrees(
    vessel: str, boiler: str, name: str, prefix: list[str]
) -> None:
    keys = KeySpace("/".join(prefix))
    bid = BoilerId(vessel, boiler)
    selectors = {
        KeyKind.SENSOR: keys.sensors(),
        KeyKind.BATCH: keys.sensor_batches(),
        KeyKind.ALARM: keys.alarms(),
        KeyKind.PLAN: keys.plans(),
    }
    for key, expected in all_keys(keys, bid, name).items():
        assert keys.parse(key) == expected
        ke = zenoh.KeyExpr(key)  # zenoh accepts every key we build, unchanged
        assert str(ke) == key
        assert zenoh.KeyExpr(keys.everything()).includes(ke)
        assert zenoh.KeyExpr(keys.of_boiler(bid)).includes(ke)
        if expected.kind in selectors:
            assert zenoh.KeyExpr(selectors[expected.kind]).includes(ke)
    assert zenoh.KeyExpr(keys.states()).includes(keys.state(bid))
    assert zenoh.KeyExpr(keys.states(vessel=vessel)).includes(keys.state(bid))
    assert not zenoh.KeyExpr(keys.states()).intersects(keys.forecast(bid))


@settings(deadline=None)
@given(st.text(max_size=12))
def test_any_accepted_chunk_is_a_zenoh_chunk_matched_by_star(text: str) -> None:
    try:
        validate_chunk(text, "signal")
    except KeyExprError as exc:
        assert exc.part == "signal"
        return
    key = zenoh.KeyExpr(f"fleet/{text}")
    assert str(key) == f"fleet/{text}"
    assert zenoh.KeyExpr("fleet/*").includes(key)


@pytest.mark.parametrize(
    ("value", "problem"),
    [
        ("", "empty"),
        ("a/b", "/"),
        ("a*", "*"),
        ("$x", "$"),
        ("a#b", "#"),
        ("what?", "?"),
        ("drum level", "whitespace"),
        ("tab\there", "whitespace"),
        ("nbsp\u00a0", "whitespace"),
        ("nul\x00", "control"),
        ("@verbatim", "@"),
    ],
)
def test_bad_chunks_are_rejected_naming_the_part(value: str, problem: str) -> None:
    with pytest.raises(KeyExprError, match="signal") as info:
        KEYS.sensor(B, value)
    assert info.value.part == "signal"
    assert problem in info.value.problem
    with pytest.raises(KeyExprError) as info:
        BoilerId(value, "aux1")
    assert info.value.part == "vessel"
    with pytest.raises(KeyExprError) as info:
        BoilerId("aurora", value)
    assert info.value.part == "boiler"
    with pytest.raises(KeyExprError) as info:
        KEYS.alarm(B, value)
    assert info.value.part == "alarm"


def test_bad_prefix_is_rejected() -> None:
    for prefix in ["", "/fleet", "fleet/", "a//b", "fl*et", "fleet/**"]:
        with pytest.raises(KeyExprError) as info:
            KeySpace(prefix)
        assert info.value.part == "prefix"
    assert KeySpace("acme/fleet").state(B) == "acme/fleet/aurora/aux1/twin/state"


@pytest.mark.parametrize(
    ("key", "part"),
    [
        ("other/aurora/aux1/twin/state", "key"),  # wrong prefix
        ("fleetx/aurora/aux1/twin/state", "key"),
        ("fleet/aurora/aux1/twin", "key"),  # too short
        ("fleet/aurora/aux1/twin/state/extra", "key"),  # too long
        ("fleet/aurora/aux1/engine/rpm", "kind"),
        ("fleet/aurora/aux1/twin/health", "name"),
        ("fleet/aurora/aux1/sim/noise", "name"),
        ("fleet/aurora/aux1/batch/alarm", "name"),
        ("fleet/*/aux1/twin/state", "vessel"),  # a selector is not a key
        ("fleet/aurora/**/twin/state", "boiler"),
        ("fleet/aurora/aux1/sensor/*", "signal"),
        ("fleet/aurora/aux1/alarm/$*", "alarm"),
        ("fleet//aux1/twin/state", "vessel"),
        ("fleet/aurora/aux1/sensor/", "signal"),
    ],
)
def test_parse_rejects_what_does_not_match(key: str, part: str) -> None:
    with pytest.raises(KeyExprError) as info:
        KEYS.parse(key)
    assert info.value.part == part
    assert part in str(info.value)


def test_parse_with_another_prefix() -> None:
    keys = KeySpace("acme/fleet")
    assert keys.parse("acme/fleet/aurora/aux1/sensor/x") == ParsedKey(
        "aurora", "aux1", KeyKind.SENSOR, "x"
    )
    with pytest.raises(KeyExprError):
        keys.parse("fleet/aurora/aux1/sensor/x")


def test_boiler_id() -> None:
    assert str(B) == "aurora/aux1"
    assert BoilerId.parse("aurora/aux1") == B
    assert {B, BoilerId("aurora", "aux1")} == {B}
    with pytest.raises(dataclasses.FrozenInstanceError):
        B.vessel = "other"  # type: ignore[misc]
    for bad in ["aurora", "aurora/aux1/x", "/aux1", "aurora/"]:
        with pytest.raises(KeyExprError):
            BoilerId.parse(bad)


def test_keys_need_a_boiler_id() -> None:
    with pytest.raises(TypeError):
        KEYS.state("aurora/aux1")  # type: ignore[arg-type]
