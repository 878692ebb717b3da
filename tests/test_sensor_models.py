"""Sensor models: rates, quantization, noise, ranges, independence, seeded determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin_core.model.instruments import (
    RULES,
    SensorSpec,
    default_rating,
    default_specs,
    with_overrides,
)
from twin_core.model.rating import SIGNALS, UNITS, Rating
from twin_core.plant.sensors import SensorBank, initial_sensor_state, make_bank, sample

BANK = make_bank(default_specs(Rating()))
DT_S = 0.1


def mid_range(bank: SensorBank, batch: int) -> np.ndarray:
    return np.tile(0.5 * (bank.lo + bank.hi), (batch, 1))


def run(
    bank: SensorBank, true: np.ndarray, seconds: float, seed: int = 0, dt_s: float = DT_S
) -> list:
    """Samples of every step of ``seconds`` with constant true values."""
    rng = np.random.default_rng(seed)
    state = initial_sensor_state(bank, true.shape[0])
    out = []
    for k in range(round(seconds / dt_s)):
        state, s = sample(bank, state, true, round(k * dt_s, 9), rng)
        out.append(s)
    return out


def emitted_values(samples: list, boiler: int, col: int) -> np.ndarray:
    return np.array([s.value[boiler, col] for s in samples if s.emitted[boiler, col]])


def test_every_signal_has_a_spec_with_its_unit_and_the_rates_of_the_brief() -> None:
    assert BANK.signals == SIGNALS
    assert BANK.units == tuple(UNITS[s] for s in SIGNALS)
    rates = {s.signal: s.rate_hz for s in BANK.specs}
    assert rates["drum_pressure"] == rates["level_a"] == rates["level_b"] == 10.0
    for s in ("fuel_valve", "feed_valve", "steam_valve", "steam_flow"):
        assert rates[s] == 2.0
    assert set(RULES) == set(SIGNALS)


def test_each_sensor_samples_at_its_rate_on_its_own_clock_with_consecutive_seq() -> None:
    samples = run(BANK, mid_range(BANK, 2), 100.0)
    for j, spec in enumerate(BANK.specs):
        times = np.array([s.t_s for s in samples if s.emitted[0, j]])
        seqs = np.array([s.seq[1, j] for s in samples if s.emitted[1, j]])
        assert len(times) == round(100.0 * spec.rate_hz)
        np.testing.assert_allclose(np.diff(times), spec.period_s, atol=1e-9)
        assert seqs.tolist() == list(range(len(seqs)))


def test_a_rate_that_is_not_a_multiple_of_the_step_keeps_its_average_rate() -> None:
    bank = make_bank(with_overrides(BANK.specs, {"steam_flow": {"rate_hz": 3.0}}))
    samples = run(bank, mid_range(bank, 1), 100.0)
    n = sum(bool(s.emitted[0, bank.index("steam_flow")]) for s in samples)
    assert abs(n - 300) <= 1


def test_values_are_quantized_and_print_short() -> None:
    samples = run(BANK, mid_range(BANK, 3) + 0.123456, 10.0)
    for j, spec in enumerate(BANK.specs):
        values = emitted_values(samples, 0, j)
        steps = values / spec.quantum
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
        d = spec.decimals
        assert d is not None
        for v in values:
            assert repr(float(v)) == repr(round(float(v), d))
            assert len(repr(float(v)).split(".")[-1]) <= max(d, 1)


def test_noise_has_the_spec_std_and_no_bias() -> None:
    true = mid_range(BANK, 1)
    samples = run(BANK, true, 2000.0, seed=3)
    for j, spec in enumerate(BANK.specs):
        v = emitted_values(samples, 0, j)
        expected = math.sqrt(spec.noise_std**2 + spec.quantum**2 / 12.0)
        assert np.std(v) == pytest.approx(expected, rel=0.06), spec.signal
        assert np.mean(v) == pytest.approx(true[0, j], abs=4 * expected / math.sqrt(len(v)))


def test_the_two_level_transmitters_are_independent() -> None:
    samples = run(BANK, mid_range(BANK, 1), 1000.0, seed=5)
    a = emitted_values(samples, 0, BANK.index("level_a"))
    b = emitted_values(samples, 0, BANK.index("level_b"))
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.05
    assert not np.array_equal(a, b)


def test_boilers_get_their_own_noise() -> None:
    samples = run(BANK, mid_range(BANK, 2), 100.0, seed=5)
    j = BANK.index("drum_pressure")
    assert not np.array_equal(emitted_values(samples, 0, j), emitted_values(samples, 1, j))


def test_a_value_outside_the_range_is_clipped_and_flagged() -> None:
    true = mid_range(BANK, 2)
    true[0] = BANK.hi + 100.0
    true[1] = BANK.lo - 100.0
    (s,) = run(BANK, true, DT_S)
    np.testing.assert_array_equal(s.value[0], BANK.hi)
    np.testing.assert_array_equal(s.value[1], BANK.lo)
    assert s.out_of_range.all()


def test_the_same_seed_gives_the_same_samples_and_another_seed_others() -> None:
    true = mid_range(BANK, 4)
    a = np.stack([s.value for s in run(BANK, true, 20.0, seed=11)])
    b = np.stack([s.value for s in run(BANK, true, 20.0, seed=11)])
    c = np.stack([s.value for s in run(BANK, true, 20.0, seed=12)])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_specs_follow_the_rating() -> None:
    big = make_bank(default_specs(default_rating("bell_astrom")))
    small = BANK
    p = big.index("drum_pressure")
    assert big.hi[p] > 150 and small.hi[p] == pytest.approx(24.0)
    assert big.quantum[p] == pytest.approx(0.1) and small.quantum[p] == pytest.approx(0.01)
    assert small.quantum[small.index("level_a")] == 1.0
    with pytest.raises(ValueError, match="rate_hz"):
        SensorSpec("x", "mm", 0.0, 1.0, 1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="range"):
        SensorSpec("x", "mm", 1.0, 1.0, 1.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="not a signal"):
        with_overrides(BANK.specs, {"nope": {"rate_hz": 1.0}})
    with pytest.raises(ValueError, match="no default rating"):
        default_rating("steam_engine")


@settings(max_examples=60, deadline=None)
@given(
    true=st.lists(st.floats(-1e9, 1e9), min_size=7, max_size=7),
    t_s=st.floats(0.0, 1e6),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_finite_truth_gives_finite_values_within_the_range(
    true: list[float], t_s: float, seed: int
) -> None:
    state = initial_sensor_state(BANK, 1, t_s)
    _, s = sample(BANK, state, np.array([true]), t_s, np.random.default_rng(seed))
    assert s.emitted.all()
    assert np.isfinite(s.value).all()
    assert ((s.value >= BANK.lo) & (s.value <= BANK.hi)).all()
