"""Each fault kind does what it says: sensor faults on the measurements, process faults on
the plant (through twin_core.plant.onboard, governors acting on measured values)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from tests.conftest import scenario_doc
from twin_core.model.fault_kinds import FAULT_KINDS, PROCESS_FAULT_KINDS, SENSOR_FAULT_KINDS
from twin_core.model.instruments import SPIKE_PROBABILITY, default_specs
from twin_core.model.rating import SIGNALS, Rating
from twin_core.model.scenario import parse_scenario
from twin_core.plant.faults import (
    Fault,
    FaultError,
    actuator_inputs,
    input_faults,
    make_fault,
    sensor_effects,
)
from twin_core.plant.onboard import Fleet, build_fleet, fleet_step, initial_fleet_state
from twin_core.plant.sensors import initial_sensor_state, make_bank, sample

BANK = make_bank(default_specs(Rating()))
DT_S = 0.1


def fault(kind: str, target: str | None, start_s: float = 10.0, **kw: float | None) -> Fault:
    return make_fault(
        f"f-{kind}", kind, target, kw.pop("boiler", 0) or 0, start_s, signals=SIGNALS, batch=2, **kw
    )  # type: ignore[arg-type]


def sensor_run(
    faults: list[Fault], seconds: float = 60.0, seed: int = 0
) -> tuple[list, np.ndarray]:
    """Two boilers with constant true values; faults act on boiler 0."""
    rng = np.random.default_rng(seed)
    true = np.tile(0.5 * (BANK.lo + BANK.hi), (2, 1))
    state = initial_sensor_state(BANK, 2)
    out = []
    for k in range(round(seconds / DT_S)):
        t = round(k * DT_S, 9)
        state, s = sample(BANK, state, true, t, rng, sensor_effects(faults, t, BANK, 2))
        out.append(s)
    return out, true


def series(samples: list, signal: str, boiler: int = 0) -> tuple[np.ndarray, np.ndarray]:
    j = BANK.index(signal)
    kept = [s for s in samples if s.emitted[boiler, j]]
    return np.array([s.t_s for s in kept]), np.array([s.value[boiler, j] for s in kept])


def test_the_kinds_are_one_list_shared_with_the_bus() -> None:
    from services.bus import schemas

    assert set(FAULT_KINDS) == schemas.FAULT_KINDS
    assert SENSOR_FAULT_KINDS == schemas.SENSOR_FAULT_KINDS
    assert PROCESS_FAULT_KINDS == schemas.PROCESS_FAULT_KINDS
    assert not SENSOR_FAULT_KINDS & PROCESS_FAULT_KINDS


# -- sensor faults ----------------------------------------------------------------------


def test_stuck_holds_the_last_value_before_the_onset_until_the_end() -> None:
    samples, _ = sensor_run([fault("stuck", "level_a", 10.0, end_s=30.0)])
    t, v = series(samples, "level_a")
    before = v[t < 10.0][-1]
    during = v[(t >= 10.0) & (t < 30.0)]
    assert (during == before).all() and len(during) == 200
    assert len(np.unique(v[t >= 30.0])) > 3  # alive again after the end
    _, other = series(samples, "level_a", boiler=1)
    assert len(np.unique(other)) > 3  # the other boiler is unaffected


def test_drift_grows_linearly_with_the_magnitude_per_second() -> None:
    samples, true = sensor_run([fault("drift", "drum_pressure", 10.0, magnitude=0.05)])
    t, v = series(samples, "drum_pressure")
    j = BANK.index("drum_pressure")
    on = t >= 10.0
    slope, _ = np.polyfit(t[on] - 10.0, v[on] - true[0, j], 1)
    assert slope == pytest.approx(0.05, rel=0.02)
    assert abs(np.mean(v[~on] - true[0, j])) < 0.01


def test_bias_offsets_by_the_magnitude_and_gain_scales() -> None:
    samples, true = sensor_run(
        [
            fault("bias", "level_b", 0.0, magnitude=25.0),
            fault("gain", "steam_flow", 0.0, magnitude=1.1),
        ]
    )
    _, v = series(samples, "level_b")
    assert np.mean(v) - true[0, BANK.index("level_b")] == pytest.approx(25.0, abs=0.5)
    _, f = series(samples, "steam_flow")
    assert np.mean(f) / true[0, BANK.index("steam_flow")] == pytest.approx(1.1, rel=0.01)


def test_a_noise_burst_adds_noise_in_quadrature() -> None:
    samples, _ = sensor_run([fault("noise", "level_a", 0.0, magnitude=12.0)], seconds=300.0)
    _, v = series(samples, "level_a")
    spec = BANK.specs[BANK.index("level_a")]
    assert np.std(v) == pytest.approx(np.hypot(spec.noise_std, 12.0), rel=0.08)


def test_spikes_are_outliers_the_first_at_the_onset() -> None:
    samples, true = sensor_run(
        [fault("spike", "drum_pressure", 10.0, magnitude=5.0)], seconds=400.0
    )
    t, v = series(samples, "drum_pressure")
    dev = v - true[0, BANK.index("drum_pressure")]
    spikes = dev > 2.5
    assert not spikes[t < 10.0].any()
    assert spikes[np.searchsorted(t, 10.0)]  # the first sample of the fault
    assert spikes[t >= 10.0].mean() == pytest.approx(SPIKE_PROBABILITY, abs=0.015)
    assert dev[spikes] == pytest.approx(5.0, abs=0.2)


def test_dropout_publishes_nothing_and_keeps_the_sequence_gapless() -> None:
    samples, _ = sensor_run([fault("dropout", "feed_valve", 10.0, end_s=20.0)])
    t, _ = series(samples, "feed_valve")
    assert not ((t >= 10.0) & (t < 20.0)).any()
    assert (t >= 20.0).any()
    j = BANK.index("feed_valve")
    seqs = [int(s.seq[0, j]) for s in samples if s.emitted[0, j]]
    assert seqs == list(range(len(seqs)))  # a dropout is not a loss


def test_nan_makes_the_value_nan_and_is_still_sent() -> None:
    samples, _ = sensor_run([fault("nan", "level_a", 10.0, end_s=20.0)])
    t, v = series(samples, "level_a")
    window = (t >= 10.0) & (t < 20.0)
    assert np.isnan(v[window]).all() and window.sum() == 100
    assert np.isfinite(v[~window]).all()
    assert not any(s.out_of_range[0, BANK.index("level_a")] for s in samples)


def test_bad_fault_definitions_name_the_field() -> None:
    cases = [
        (("stuck", "levl"), "target"),
        (("steam_leak", "feed"), "target"),
        (("actuator_bias", None), "target"),
        (("teleport", "level_a"), "kind"),
    ]
    for (kind, target), field in cases:
        with pytest.raises(FaultError) as info:
            make_fault("f", kind, target, 0, 0.0, signals=SIGNALS, batch=1)
        assert info.value.field == field
    with pytest.raises(FaultError, match="magnitude"):
        make_fault("f", "feed_pump", None, 0, 0.0, magnitude=1.5, signals=SIGNALS, batch=1)
    with pytest.raises(FaultError, match="magnitude"):
        make_fault("f", "bias", "level_a", 0, 0.0, magnitude=float("nan"), signals=SIGNALS, batch=1)
    with pytest.raises(FaultError, match="end_s"):
        make_fault("f", "bias", "level_a", 0, 5.0, 5.0, signals=SIGNALS, batch=1)
    with pytest.raises(FaultError, match="boiler"):
        make_fault("f", "bias", "level_a", 3, 5.0, signals=SIGNALS, batch=2)
    assert make_fault("f", "fouling", None, 0, 0.0, signals=SIGNALS, batch=1).target == "fuel"


# -- process faults through the fleet -------------------------------------------------


@dataclass
class Record:
    t_s: np.ndarray  # (T,)
    x: np.ndarray  # (T, b, n) true states
    valve: np.ndarray  # (T, b, m)
    measured: dict[str, np.ndarray]  # signal → (T, b), NaN where no sample


def fleet_run(
    doc: dict, faults: list[Fault], seconds: float, batch: int = 2
) -> tuple[Fleet, Record]:
    s = parse_scenario(doc)
    fleet = build_fleet(s, batch, np.random.default_rng(0), spread=0.0)
    state = initial_fleet_state(fleet)
    rng = np.random.default_rng(1)
    ts, xs, vs, ms = [], [], [], []
    for _ in range(round(seconds / fleet.dt_s)):
        state, smp = fleet_step(fleet, state, rng, faults)
        ts.append(smp.t_s)
        xs.append(state.plant.x)
        vs.append(state.valve)
        ms.append(np.where(smp.emitted, smp.value, np.nan))
    m = np.stack(ms)
    return fleet, Record(
        np.array(ts),
        np.stack(xs),
        np.stack(vs),
        {sig: m[:, :, j] for j, sig in enumerate(fleet.signals)},
    )


def steady(feed: str = "pid") -> dict:
    """Seed model at steady state, demand 0.3, fuel governed; feed governed or fixed."""
    doc = scenario_doc("load_step_up", duration_s=600.0)
    doc["inputs"]["mu_p"] = {"kind": "constant", "value": 0.3}
    if feed != "pid":
        doc["inputs"]["mu_v"] = {"kind": "constant", "value": 0.34}
    return doc


def seed_fault(kind: str, target: str | None, boiler: int, start_s: float, **kw: float) -> Fault:
    return make_fault(f"f-{kind}", kind, target, boiler, start_s, signals=SIGNALS, batch=2, **kw)


def test_a_steam_leak_makes_the_level_fall_with_the_valves_unchanged() -> None:
    leak = seed_fault("steam_leak", None, 1, 20.0, magnitude=0.05)
    _, r = fleet_run(steady(feed="fixed"), [leak], 120.0)
    level = r.x[:, :, 1]  # φY
    after = r.t_s >= 40.0
    slope = np.polyfit(r.t_s[after], level[after, 1] - level[after, 0], 1)[0]
    # dφY/dt falls by b3·leak/Ta2 (the fuel governor holds φK)
    assert slope == pytest.approx(-0.8 * 0.05 / 20.0, rel=0.1)
    np.testing.assert_allclose(r.valve[:, 0, 1:], r.valve[:, 1, 1:])  # feed and steam valves
    for signal in ("steam_valve", "steam_flow"):
        a, b = r.measured[signal][:, 0], r.measured[signal][:, 1]
        ok = ~np.isnan(a)
        assert np.mean(a[ok]) == pytest.approx(np.mean(b[ok]), rel=0.01)
    # about −0.002 /s × 100 s × 500 mm: the level transmitters see it fall
    assert np.nanmean(r.measured["level_b"][-100:, 1]) < -75.0


def test_a_failed_feed_pump_drains_the_drum_though_the_feed_valve_opens() -> None:
    pump = seed_fault("feed_pump", None, 0, 10.0, magnitude=1.0)
    _, r = fleet_run(steady(), [pump], 60.0)
    assert r.x[-1, 0, 1] < 0.95 and abs(r.x[-1, 1, 1] - 1.0) < 0.01
    assert np.nanmean(r.measured["feed_valve"][-20:, 0]) == pytest.approx(100.0, abs=1.0)


def test_a_flame_failure_drops_the_pressure_though_the_fuel_valve_opens() -> None:
    flame = seed_fault("flame_failure", None, 0, 10.0, magnitude=1.0)
    _, r = fleet_run(steady(), [flame], 60.0)
    p = r.measured["drum_pressure"]
    assert np.nanmean(p[-20:, 0]) < 0.8 * 16.0
    assert np.nanmean(p[-20:, 1]) == pytest.approx(16.0, abs=0.2)
    assert np.nanmean(r.measured["fuel_valve"][-20:, 0]) == pytest.approx(100.0, abs=1.0)


def test_fouling_lowers_the_fuels_effect_by_the_magnitude_per_hour() -> None:
    fouling = seed_fault("fouling", None, 0, 0.0, magnitude=0.2)
    columns = actuator_inputs("seed", ("mu_g", "mu_v", "mu_p"))
    u = np.full((2, 3), 0.5)
    for hours, gain in [(0.0, 1.0), (1.0, 0.8), (2.5, 0.5), (10.0, 0.0)]:
        fx = input_faults([fouling], hours * 3600.0, u, columns)
        assert fx is not None
        assert fx.gain[0, 0] == pytest.approx(gain) and fx.gain[1, 0] == 1.0
    _, r = fleet_run(steady(), [seed_fault("fouling", None, 0, 0.0, magnitude=20.0)], 120.0)
    # the fuel governor opens the valve to make up for the lost effect
    assert (
        np.nanmean(r.measured["fuel_valve"][-20:, 0])
        > np.nanmean(r.measured["fuel_valve"][-20:, 1]) + 5.0
    )


def test_a_leak_of_feed_never_makes_the_flow_negative() -> None:
    leak = seed_fault("leak", "feed", 0, 0.0, magnitude=0.5)
    columns = actuator_inputs("seed", ("mu_g", "mu_v", "mu_p"))
    u = np.array([[0.5, 0.2, 0.3], [0.5, 0.2, 0.3]])
    fx = input_faults([leak], 1.0, u, columns)
    assert fx is not None
    u_eff = fx.gain * u + fx.offset
    assert u_eff[0, 1] == 0.0 and u_eff[1, 1] == 0.2


def test_actuator_faults_move_the_valve_and_its_position_sensor_sees_it() -> None:
    stuck = seed_fault("actuator_stuck", "feed", 0, 10.0)
    bias = seed_fault("actuator_bias", "fuel", 1, 10.0, magnitude=0.1)
    doc = steady()
    doc["inputs"]["mu_p"] = {"kind": "step", "at_s": 20.0, "before": 0.3, "after": 0.5}
    _, r = fleet_run(doc, [stuck, bias], 60.0)
    after = r.t_s > 10.05
    feed = r.valve[after, 0, 1]
    assert (feed == feed[0]).all()  # stuck while the demand changes
    assert np.std(r.valve[after, 1, 1]) > 0.01
    # the fuel governor works against its biased valve: it settles 0.1 lower
    assert r.valve[-1, 1, 0] == pytest.approx(r.valve[-1, 0, 0], abs=0.15)


def test_a_stuck_level_transmitter_misleads_the_feed_governor_but_the_other_does_not() -> None:
    a = seed_fault("stuck", "level_a", 0, 5.0)  # level_a is what the feed governor reads
    b = seed_fault("stuck", "level_b", 1, 5.0)
    doc = steady()
    doc["inputs"]["mu_p"] = {"kind": "step", "at_s": 10.0, "before": 0.3, "after": 0.5}
    _, r = fleet_run(doc, [a, b], 120.0)
    level = r.x[:, :, 1]
    assert abs(level[-1, 1] - 1.0) < 0.01  # boiler 1: governed on its good transmitter
    assert abs(level[-1, 0] - 1.0) > 0.05  # boiler 0: the governor believes the stuck one
    stuck_a = r.measured["level_a"][r.t_s > 5.05, 0]
    assert len(np.unique(stuck_a[~np.isnan(stuck_a)])) == 1
