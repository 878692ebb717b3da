"""The sensor service's shell without a network: its wire format against the strict codec,
the fault intake, the CLI's fault specs and its one-line errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from boiler_twin.cli import main as cli_main
from services.bus import (
    BoilerId,
    DecodeError,
    KeySpace,
    Reason,
    SensorBatch,
    SensorSample,
    decode,
    decode_any,
)
from services.bus.schemas import FaultCommand
from services.sensors.commands import FaultIntake
from services.sensors.publishing import MemorySink, Wire
from services.sensors.service import build
from services.sensors.settings import FaultSpecError, SensorSettings, parse_fault_spec
from twin_core.model.instruments import default_specs
from twin_core.model.rating import SIGNALS, UNITS, Rating
from twin_core.plant.sensors import Samples, initial_sensor_state, make_bank, sample

BANK = make_bank(default_specs(Rating()))
WIRE = Wire(BANK.signals, BANK.units)


def one_step(value: np.ndarray, t_s: float = 12.3) -> Samples:
    state = initial_sensor_state(BANK, value.shape[0], t_s)
    _, s = sample(BANK, state, value, t_s, np.random.default_rng(0))
    return s


def test_sample_payloads_decode_strictly_to_the_models_values() -> None:
    s = one_step(np.tile(0.5 * (BANK.lo + BANK.hi), (2, 1)))
    sink = MemorySink(WIRE)
    assert sink.publish(s) == 14
    for (i, text), (bi, j) in zip(sink.payloads, np.argwhere(s.emitted), strict=True):
        message = decode(text.encode(), SensorSample)
        assert i == bi
        assert message == SensorSample(
            signal=SIGNALS[j], value=float(s.value[i, j]), unit=UNITS[SIGNALS[j]], t_s=12.3, seq=0
        )


def test_batches_hold_one_boilers_samples_in_order() -> None:
    s = one_step(np.tile(0.5 * (BANK.lo + BANK.hi), (3, 1)))
    sink = MemorySink(WIRE, batches=True)
    assert sink.publish(s) == 3
    singles = MemorySink(WIRE)
    singles.publish(s)
    for b, text in sink.payloads:
        batch = decode(text.encode(), SensorBatch)
        expected = [decode(t.encode(), SensorSample) for i, t in singles.payloads if i == b]
        assert batch.sensor_samples() == expected


def test_nan_goes_out_flagged_bad_and_a_clipped_value_out_of_range() -> None:
    true = np.tile(0.5 * (BANK.lo + BANK.hi), (1, 1))
    s = one_step(true)
    value = s.value.copy()
    value[0, 0] = np.nan
    oor = s.out_of_range.copy()
    oor[0, 1] = True
    sink = MemorySink(WIRE)
    sink.publish(Samples(s.t_s, s.emitted, value, s.seq, oor))
    first, second = (decode_any(t.encode()) for _, t in sink.payloads[:2])
    assert isinstance(first, SensorSample) and isinstance(second, SensorSample)
    assert first.value == 0.0 and first.quality == ["bad"]
    assert second.quality == ["out_of_range"]


@settings(max_examples=200, deadline=None)
@given(
    value=st.floats(allow_nan=False, allow_infinity=False),
    t_s=st.floats(0.0, 1e9),
    seq=st.integers(0, 2**53 - 1),
    j=st.integers(0, len(SIGNALS) - 1),
)
def test_any_reading_round_trips_exactly(value: float, t_s: float, seq: int, j: int) -> None:
    text = Wire.sample(WIRE.reading(j, value, repr(t_s), seq, "[]"))
    message = decode(text.encode(), SensorSample)
    assert (message.value, message.t_s, message.seq, message.signal) == (
        value,
        t_s,
        seq,
        SIGNALS[j],
    )


def test_the_intake_turns_commands_into_faults_and_names_what_it_rejects() -> None:
    keys = KeySpace()
    boilers = [BoilerId("aurora", "b1"), BoilerId("aurora", "b2")]
    intake = FaultIntake(keys, boilers, SIGNALS)
    command = FaultCommand(fault_id="s", kind="stuck", target="level_a", start_s=3.0)
    f = intake.to_fault("fleet/aurora/b2/sim/fault", command)
    assert (f.boiler, f.kind, f.target, f.start_s) == (1, "stuck", "level_a", 3.0)
    cases = [
        ("fleet/aurora/b9/sim/fault", command, "key"),
        ("fleet/other/b1/sim/fault", command, "key"),
        ("fleet/aurora/b1/sim/truth", command, "key"),
        ("fleet/aurora/b1/sim/fault", command.model_copy(update={"target": "levl"}), "target"),
        (
            "fleet/aurora/b1/sim/fault",
            FaultCommand(fault_id="p", kind="feed_pump", target="feed", start_s=0, magnitude=3),
            "magnitude",
        ),
    ]
    for key, cmd, field in cases:
        with pytest.raises(DecodeError) as info:
            intake.to_fault(key, cmd)
        assert info.value.reason is Reason.INVALID_VALUE and info.value.field == field
    intake.accept(f)
    assert intake.drain() == [f] and intake.drain() == []


def test_fault_specs_of_the_command_line() -> None:
    spec = parse_fault_spec("stuck:level_a,start=30,end=90,boiler=b2,boiler=3,id=lt1")
    assert (spec.kind, spec.target, spec.start_s, spec.end_s, spec.boilers, spec.fault_id) == (
        "stuck",
        "level_a",
        30.0,
        90.0,
        [2, 3],
        "lt1",
    )
    leak = parse_fault_spec("steam_leak,start=60,magnitude=0.1")
    assert (leak.target, leak.magnitude, leak.boilers) == (None, 0.1, None)
    for bad, match in [
        ("stuck:level_a,start", "not key=value"),
        ("stuck:level_a,colour=red", "unknown key"),
        ("stuck:level_a,start=soon", "not a number"),
        ("stuck:level_a,boiler=x1", "boiler"),
        ("bias:level_a,start=1", "needs magnitude"),
        ("teleport:level_a", "kind"),
        ("stuck:levl", "target"),
        ("flame_failure,magnitude=3", "magnitude"),
        ("drift:level_a,magnitude=inf", "finite"),
    ]:
        with pytest.raises(FaultSpecError, match=match):
            parse_fault_spec(bad)


def test_settings_choose_the_demand_and_name_the_boilers() -> None:
    assert SensorSettings().demand_source == "voyage"
    assert SensorSettings(scenario="paper").demand_source == "scenario"
    assert SensorSettings(scenario="paper", demand="voyage").demand_source == "voyage"
    assert SensorSettings(boilers=3).boiler_names() == ["b1", "b2", "b3"]
    with pytest.raises(ValueError, match="vessel"):
        SensorSettings(vessel="a/b")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--boilers", "0"], "--boilers:"),
        (["--speed", "-1"], "--speed:"),
        (["--duration", "0"], "--duration:"),
        (["--fault", "stuck:levl"], "target"),
        (["--scenario", "no_such_scenario"], "unknown scenario"),
        (["--listen", "localhost:7447"], "bad zenoh endpoint"),
        (
            [
                "--scenario",
                "steam_valve_step",
                "--boilers",
                "2",
                "--fault",
                "bias:level_a,magnitude=1,boiler=b3",
            ],
            "no boiler 3",
        ),
    ],
)
def test_bad_input_is_one_line_naming_it_and_status_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        cli_main(
            ["sensors", *argv, "--duration", "1"]
            if "--duration" not in argv
            else ["sensors", *argv]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_model_alone_chooses_that_models_steady_scenario_on_a_voyage() -> None:
    bell = SensorSettings(model="bell_astrom", boilers=1, duration_s=2.0)
    assert (bell.scenario_name, bell.demand_source) == ("steam_valve_step", "voyage")
    assert build(bell).scenario.model == "bell_astrom"
    assert SensorSettings().scenario_name == "in_port"  # the seed's, as before
    with pytest.raises(ValueError, match="--scenario paper runs seed, not --model bell_astrom"):
        build(SensorSettings(model="bell_astrom", scenario="paper", boilers=1))
