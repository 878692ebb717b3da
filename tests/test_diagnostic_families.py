"""Each detector family of twin_core.twin.diagnostics on its own: it fires on its fault,
stays quiet on nominal data, and leaves its inputs and its state as they were."""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from twin_core.model.instruments import default_specs
from twin_core.model.models import get_model
from twin_core.model.rating import SIGNALS, Rating
from twin_core.twin import diagnostics as dg
from twin_core.twin.diagnostics import balances as bal
from twin_core.twin.diagnostics import fouling as fo
from twin_core.twin.diagnostics import governors as gv
from twin_core.twin.diagnostics import level_pair as lp
from twin_core.twin.diagnostics import outliers as ol
from twin_core.twin.diagnostics import secured as se
from twin_core.twin.diagnostics import sensors as sn
from twin_core.twin.diagnostics.rates import balances
from twin_core.twin.estimation import filter_params

B = 2
DT = 0.1
N = len(SIGNALS)
S = {s: k for k, s in enumerate(SIGNALS)}
CHECK_EVERY = 37
NOMINAL = np.array([16.0, 0.0, 0.0, 59.0, 22.0, 15.0, 3.0])  # SIGNALS order


@pytest.fixture(scope="module")
def p() -> dg.DiagnosticParams:
    fp = filter_params(get_model("seed"), batch=B)
    return dg.diagnostic_params(fp, default_specs(Rating()), Rating())


def _same(a: Any, b: Any) -> None:
    """a and b hold equal arrays, field by field (NaN equal to NaN)."""
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b


def _run(
    step: Callable[[Any, Any, dg.DiagnosticParams], tuple[Any, Any]],
    state: Any,
    inputs: list[Any],
    p: dg.DiagnosticParams,
) -> tuple[Any, list[Any]]:
    """Run a family over ``inputs``, checking every CHECK_EVERY ticks that it mutates
    neither its state nor its inputs."""
    out = []
    for k, x in enumerate(inputs):
        if k % CHECK_EVERY:
            state, found = step(state, x, p)
        else:
            before_s, before_x = copy.deepcopy(state), copy.deepcopy(x)
            new, found = step(state, x, p)
            _same(state, before_s)
            _same(x, before_x)
            state = new
        out.append(found)
    return state, out


def _noise(rng: np.random.Generator, p: dg.DiagnosticParams, k: int) -> np.ndarray:
    return NOMINAL + p.noise_std * rng.standard_normal((k, B, N))


# -- sensor checks ----------------------------------------------------------------------


def _sensor_inputs(values: np.ndarray, present: np.ndarray | None = None) -> list[Any]:
    out, age = [], np.zeros((B, N))
    for k, v in enumerate(values):
        pr = np.ones((B, N), bool) if present is None else present[k]
        age = np.where(pr, 0.0, age + DT)
        out.append(sn.SensorInputs(k * DT, np.where(pr, v, np.nan), pr, age, np.zeros_like(pr)))
    return out


def test_sensor_checks_are_quiet_on_noisy_samples(p: dg.DiagnosticParams) -> None:
    v = _noise(np.random.default_rng(1), p, 300)
    _, found = _run(sn.sensor_step, sn.initial_sensor_state(B, 0.0), _sensor_inputs(v), p)
    last = found[-1]
    assert not last.stale.any() and not last.at_limit.any()
    assert (last.bad_s == 0).all() and (last.range_s == 0).all()
    assert (last.frozen_s < 1.0).all()


def test_sensor_checks_find_stuck_bad_out_of_range_and_stale(p: dg.DiagnosticParams) -> None:
    v = _noise(np.random.default_rng(2), p, 200)
    v[:, 0, S["level_a"]] = 3.0  # stuck
    v[:, 0, S["drum_pressure"]] = np.nan  # bad value
    v[:, 1, S["level_b"]] = 600.0  # beyond the range
    present = np.ones((200, B, N), bool)
    present[:, 1, S["steam_flow"]] = False  # dropped out
    _, found = _run(sn.sensor_step, sn.initial_sensor_state(B, 0.0), _sensor_inputs(v, present), p)
    last = found[-1]
    assert last.frozen_s[0, S["level_a"]] >= p.frozen_s
    assert last.bad_s[0, S["drum_pressure"]] >= 19.0
    assert last.range_s[1, S["level_b"]] >= 19.0 and last.at_limit[1, S["level_b"]]
    assert last.stale[1, S["steam_flow"]] and not last.stale[0].any()
    assert last.frozen_s[1, S["level_a"]] < 1.0 and last.bad_s[1].max() == 0.0


# -- outliers, steps, noise -------------------------------------------------------------


def _outlier_inputs(
    p: dg.DiagnosticParams, nu_sigma: np.ndarray, diff_sigma: np.ndarray
) -> list[Any]:
    """Innovations of ``nu_sigma`` σ of each signal (its NIS their square), jumps between
    samples of ``diff_sigma`` σ (ticks, b, s)."""
    out = []
    for k in range(nu_sigma.shape[0]):
        nu = nu_sigma[k] * p.noise_std
        diff = np.abs(diff_sigma[k]) * p.noise_std
        good = np.ones((B, N), bool)
        x = ol.OutlierInputs(k * DT, np.full(B, DT), nu, nu_sigma[k] ** 2, good, diff, ~good)
        out.append(x)
    return out


def _quiet(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    # samples of unit noise: innovations of 1 σ, and |Δy| of two of them, √2 σ
    return rng.standard_normal((k, B, N)), math.sqrt(2.0) * rng.standard_normal((k, B, N))


def test_outliers_are_quiet_on_nominal_noise(p: dg.DiagnosticParams) -> None:
    nu, diff = _quiet(np.random.default_rng(3), 600)
    _, found = _run(
        ol.outlier_step, ol.initial_outlier_state(p, B), _outlier_inputs(p, nu, diff), p
    )
    last = found[-1]
    assert (last.spikes == 0).all() and (last.step == 0).all() and not last.noisy.any()
    assert last.ratio.min() > 0.7 and last.ratio.max() < 1.3


def test_outliers_find_a_spike_a_step_and_noise(p: dg.DiagnosticParams) -> None:
    nu, diff = _quiet(np.random.default_rng(4), 600)
    ip, ia, ib = S["drum_pressure"], S["level_a"], S["level_b"]
    nu[300, 0, ip], diff[300, 0, ip], diff[301, 0, ip] = 20.0, 20.0, 20.0  # one spike
    nu[300:, 1, ia] += 15.0  # a step that stays
    diff[300, 1, ia] = 15.0
    nu[:, 0, ib] *= 1.5  # noisy: |Δy| four times the expected
    diff[:, 0, ib] *= 4.0
    _, found = _run(
        ol.outlier_step, ol.initial_outlier_state(p, B), _outlier_inputs(p, nu, diff), p
    )
    after_spike, last = found[310], found[-1]
    assert after_spike.spikes[0, ip] >= 0.9 and after_spike.spikes[1, ip] == 0.0
    assert last.step[1, ia] == pytest.approx(15.0 * p.noise_std[ia], rel=0.2)
    assert last.step[0, ia] == 0.0
    assert last.noisy[0, ib] and not last.noisy[1, ib]


def test_a_pressure_step_that_keeps_growing_is_the_process_not_a_transmitter(
    p: dg.DiagnosticParams,
) -> None:
    """Boiler 0: the pressure's innovation jumps by 10 σ and stays (a calibration shift,
    as pressure biases of 0.5 and 1 bar read on seed 13: 0.93-1.0 of the jump a second
    on): a step. Boiler 1: it jumps by 10 σ, then grows 3 %/sample, as a 20 % steam leak's
    does (the seed model's a3·dμP/dt steps the pressure at once, then the pressure goes
    on falling: 1.07-1.49 of the jump a second on): no step."""
    nu, diff = _quiet(np.random.default_rng(6), 400)
    ip = S["drum_pressure"]
    nu[200:, 0, ip] -= 12.0
    nu[200:, 1, ip] -= 12.0 * (1.0 + 0.03 * np.arange(200))
    diff[200, :, ip] = 12.0
    _, found = _run(
        ol.outlier_step, ol.initial_outlier_state(p, B), _outlier_inputs(p, nu, diff), p
    )
    later = found[200 + p.step_confirm + 5]
    assert later.step[0, ip] == pytest.approx(12.0 * p.noise_std[ip], rel=0.2)
    assert later.step[1, ip] == 0.0


# -- the level pair ---------------------------------------------------------------------


def _pair_state() -> lp.LevelPairState:
    return lp.initial_level_pair_state(B, 4)


def _pair_inputs(
    a: np.ndarray,
    b: np.ndarray,
    fault: np.ndarray | None = None,
    at_range: bool = False,
    frozen_s: np.ndarray | None = None,
    rate: np.ndarray | None = None,
) -> list[Any]:
    """Level-pair inputs; ``fault`` (ticks, b, 2) own faults, which are readings at a range
    end if ``at_range``; ``frozen_s`` (ticks, b, 2) how long each reading has not changed
    (0: it changes every sample); ``rate`` (ticks, b) the model's level rate (0: steady)."""
    out = []
    for k in range(a.shape[0]):
        lv = np.stack([a[k], b[k]], axis=1)
        own = np.zeros((B, 2), bool) if fault is None else fault[k]
        frozen = np.zeros((B, 2)) if frozen_s is None else frozen_s[k]
        r = np.zeros(B) if rate is None else rate[k]
        x = lp.LevelPairInputs(
            k * DT, np.full(B, DT), np.ones(B, bool), lv, np.ones((B, 2), bool), own,
            own & at_range, frozen, r, np.full((B, 4), 1.0 + k),
        )  # fmt: skip
        out.append(x)
    return out


def test_the_level_pair_is_quiet_while_both_agree(p: dg.DiagnosticParams) -> None:
    rng = np.random.default_rng(5)
    common = 30.0 * np.sin(np.arange(1200) * DT / 20.0)[:, None]  # a real level change
    a = common + 4.0 * rng.standard_normal((1200, B))
    b = common + 4.0 * rng.standard_normal((1200, B))
    _, found = _run(lp.level_pair_step, _pair_state(), _pair_inputs(a, b), p)
    for f in found[100:]:
        assert not f.blamed.any() and not f.exclude.any() and (f.believed == -1).all()
        assert (f.bias_mm == 0).all() and (f.drift_mm == 0).all()


def test_the_level_pair_blames_the_biased_and_the_drifting_transmitter(
    p: dg.DiagnosticParams,
) -> None:
    rng = np.random.default_rng(6)
    a = 4.0 * rng.standard_normal((1800, B))
    b = 4.0 * rng.standard_normal((1800, B))
    a[600:, 0] += 40.0  # boiler 0: A jumps by 40 mm
    b[600:, 1] += 0.5 * (np.arange(1200) * DT)  # boiler 1: B drifts 0.5 mm/s
    _, found = _run(lp.level_pair_step, _pair_state(), _pair_inputs(a, b), p)
    last = found[-1]
    assert last.bias_mm[0, 0] > p.disagree_mm and last.drift_mm[0].max() == 0.0
    assert last.drift_mm[1, 1] > p.disagree_mm and last.bias_mm[1].max() == 0.0
    assert last.exclude.tolist() == [[True, False], [False, True]]
    assert last.believed.tolist() == [1, 0]


def test_the_level_pair_blames_the_transmitter_with_a_fault_of_its_own(
    p: dg.DiagnosticParams,
) -> None:
    a = np.zeros((300, B))
    b = np.zeros((300, B))
    b[100:] += 40.0
    fault = np.zeros((300, B, 2), bool)
    fault[100:, :, 1] = True  # B is, say, stuck: its own checks found it
    _, found = _run(lp.level_pair_step, _pair_state(), _pair_inputs(a, b, fault), p)
    last = found[-1]
    assert (last.believed == 0).all() and last.exclude[:, 1].all()
    # its own fault explains the disagreement: no bias or drift alarm on top
    assert (last.bias_mm == 0).all() and (last.drift_mm == 0).all()


def test_a_transmitter_at_its_range_end_does_not_take_the_blame_over(
    p: dg.DiagnosticParams,
) -> None:
    """A drifts and is blamed; the feed governor on A drains the drum until B, healthy,
    reads at its range end: A stays blamed, B gets no bias or drift alarm."""
    n = 1800
    a = 0.5 * np.arange(n)[:, None] * DT * np.ones(B)  # A drifts up 0.5 mm/s
    b = np.zeros((n, B))
    fault = np.zeros((n, B, 2), bool)
    fault[1200:, :, 1] = True  # from here B reads at its range end
    for at_range, blamed in ((True, 0), (False, 1)):
        _, found = _run(
            lp.level_pair_step,
            _pair_state(),
            _pair_inputs(a, b, fault, at_range=at_range),
            p,
        )
        assert (found[1199].believed == 1).all() and (found[1199].drift_mm[:, 0] > 20).all()
        last = found[-1]
        # at its range end B is no evidence: A stays blamed; a fault of B's own (stuck,
        # say) takes the blame over
        assert (last.blamed).all() and last.exclude[:, blamed].all(), at_range
        assert (last.bias_mm[:, 1] == 0).all() and (last.drift_mm[:, 1] == 0).all()


def test_a_frozen_transmitter_is_the_stuck_tests_to_name_not_a_bias(
    p: dg.DiagnosticParams,
) -> None:
    """A sticks at 0 mm; the feed governor on A winds and the true level (B, and the
    model's level with it) falls 5 mm/s: A is left out at once, but neither its bias nor
    its drift is named while its frozen test is undecided (frozen_s: its reading has not
    changed since the two parted), and after it decides the fault is A's own (STUCK).
    Before, LT_A_BIAS came 2 s before LT_A_STUCK (bench/fault_table.py, 2 of 9 runs).
    Boiler 1's A jumps by 40 mm and stays live: its bias is named as before."""
    n, k0 = 300, 50
    rng = np.random.default_rng(8)
    a = 4.0 * rng.standard_normal((n, B))
    b = 4.0 * rng.standard_normal((n, B))
    a[k0:, 0] = 0.0
    b[k0:, 0] += -5.0 * np.arange(n - k0) * DT
    a[k0:, 1] += 40.0
    rate = np.zeros((n, B))
    rate[k0:, 0] = -5.0
    frozen = np.zeros((n, B, 2))
    frozen[k0:, 0, 0] = np.arange(n - k0) * DT
    fault = frozen >= p.frozen_s
    _, found = _run(
        lp.level_pair_step,
        _pair_state(),
        _pair_inputs(a, b, fault, frozen_s=frozen, rate=rate),
        p,
    )
    assert all(f.bias_mm[0].max() == 0.0 and f.drift_mm[0].max() == 0.0 for f in found)
    apart = next(k for k, f in enumerate(found) if f.blamed[0] or f.exclude[0, 0])
    assert all(f.exclude[0, 0] and not f.exclude[0, 1] for f in found[apart:])
    assert apart < k0 + round(p.frozen_s / DT), "A is left out before its frozen test decides"
    assert found[-1].bias_mm[1, 0] > p.disagree_mm and found[-1].exclude[1].tolist() == [1, 0]


# -- the balances -----------------------------------------------------------------------


def _balance_inputs(
    p: dg.DiagnosticParams, leak: np.ndarray, steam: np.ndarray | None = None
) -> list[Any]:
    """The balances of a steam draw no meter sees, ``leak`` (ticks, b) of the steam input;
    ``steam`` (ticks, b): the steam demand (default 0.4 throughout)."""
    s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (B, 1))
    u = np.tile([0.6, 0.3, 0.4], (B, 1))
    _, dirs = balances(p, s, u)
    demand = np.full(leak.shape, 0.4) if steam is None else steam
    out = []
    for k in range(leak.shape[0]):
        raw = leak[k][:, None] * dirs[:, 0]
        x = bal.BalanceInputs(
            k * DT, np.full(B, DT), np.ones(B, bool), raw, dirs, demand[k], u[:, [1, 0]],
            np.ones(B, bool), np.full(B, np.nan), np.zeros(B),
        )  # fmt: skip
        out.append(x)
    return out


def test_the_balances_are_quiet_without_a_fault_and_judged_after_the_offset(
    p: dg.DiagnosticParams,
) -> None:
    leak = np.full((600, B), 0.01)  # the boiler's own healthy offset
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), _balance_inputs(p, leak), p)
    k0 = round(p.baseline_init_s / DT)
    assert not any(f.trusted.any() for f in found[: k0 - 1])
    for f in found[k0 + 1 :]:
        assert f.trusted.all()
        assert np.abs(f.leak_pct).max() < 0.1
        assert np.abs(f.feed_pct).max() < 0.1 and np.abs(f.fuel_pct).max() < 0.1


def test_the_balances_name_a_steam_leak(p: dg.DiagnosticParams) -> None:
    leak = np.full((900, B), 0.01)
    leak[400:, 1] += 0.1  # boiler 1: a 10 % leak
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), _balance_inputs(p, leak), p)
    last = found[-1]
    assert last.leak_pct[1] == pytest.approx(10.0, abs=0.5) and abs(last.leak_pct[0]) < 0.1
    assert last.feed_pct[1] == 0.0 and last.fuel_pct[1] == 0.0


def test_a_departure_no_process_fault_explains_is_unexplained_and_shows_the_fits(
    p: dg.DiagnosticParams,
) -> None:
    """Boiler 0: a 10 % leak, explained (its fit high, nothing unexplained); boiler 1: a
    fuel *surplus* of the same size (a pressure transmitter reading high holds the fuel
    valve below what the model needs), which no loss explains: unexplained, sized."""
    s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (B, 1))
    u = np.tile([0.6, 0.3, 0.4], (B, 1))
    _, dirs = balances(p, s, u)
    xs = _balance_inputs(p, np.full((900, B), 0.01))
    for k in range(400, 900):
        extra = np.stack([0.1 * dirs[0, 0], -0.1 * dirs[1, 2]])
        xs[k] = dataclasses.replace(xs[k], raw=xs[k].raw + extra)
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), xs, p)
    last = found[-1]
    assert last.fit_pct[0, 0] > 75.0 and last.fit_pct[0, 0] == last.fit_pct[0].max()
    assert last.unexplained_pct[0] == 0.0 and last.leak_pct[0] == pytest.approx(10.0, abs=0.5)
    size = 100 * 0.1 * np.linalg.norm(dirs[1, 2]) / np.sqrt(2.0)
    assert last.unexplained_pct[1] == pytest.approx(size, rel=0.05)
    assert (last.fit_pct[1] < 75.0).all() and last.fuel_pct[1] == 0.0
    assert all(np.isnan(f.unexplained_pct).all() for f in found[:10])  # not yet judged


def test_the_balances_are_not_judged_on_faulty_sensors(p: dg.DiagnosticParams) -> None:
    xs = _balance_inputs(p, np.full((300, B), 0.1))
    xs = [dataclasses.replace(x, sensors_ok=np.array([True, False])) for x in xs]
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), xs, p)
    assert found[-1].trusted.tolist() == [True, False]
    assert np.isnan(found[-1].leak_pct[1])


def _calibrated(p: dg.DiagnosticParams, *which: bool) -> dg.DiagnosticParams:
    return dataclasses.replace(p, calibrated=np.array(which))


def test_a_leak_from_the_start_is_the_offset_of_a_nominal_twin_and_a_calibrated_ones_finding(
    p: dg.DiagnosticParams,
) -> None:
    """A 10 % leak present from the boilers' first samples: the nominal model's twin takes
    it for boiler 0's healthy offset (nothing named); boiler 1's model is calibrated to it,
    its healthy balances are 0, and the leak is named once isolated."""
    pc = _calibrated(p, False, True)
    xs = _balance_inputs(pc, np.full((600, B), 0.1))
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), xs, pc)
    last = found[-1]
    assert last.trusted.all()
    assert abs(last.leak_pct[0]) < 0.1 and np.isnan(last.departure_pct[0])
    assert last.leak_pct[1] == pytest.approx(10.0, abs=0.5) and last.departure_pct[1] == 0.0


def test_a_departure_of_a_calibrated_boiler_is_its_departure_pct(p: dg.DiagnosticParams) -> None:
    """A fuel surplus no loss explains (a pressure transmitter drifting high), on boiler 0
    (nominal: unexplained only) and boiler 1 (calibrated: also its departure)."""
    pc = _calibrated(p, False, True)
    s = np.tile([0.0, 0.0, 0.0, 0.0, 1.0, 1.0], (B, 1))
    _, dirs = balances(pc, s, np.tile([0.6, 0.3, 0.4], (B, 1)))
    xs = _balance_inputs(pc, np.zeros((900, B)))
    for k in range(400, 900):
        xs[k] = dataclasses.replace(xs[k], raw=xs[k].raw - 0.1 * dirs[:, 2])
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), xs, pc)
    last = found[-1]
    size = 100 * 0.1 * np.linalg.norm(dirs[1, 2]) / np.sqrt(2.0)
    assert last.unexplained_pct == pytest.approx([size, size], rel=0.05)
    assert np.isnan(last.departure_pct[0])
    assert last.departure_pct[1] == pytest.approx(size, rel=0.05)
    assert all(f.departure_pct[1] == 0.0 for f in found[200:400])  # healthy before


# -- fouling ----------------------------------------------------------------------------


def _fouling_inputs(fuel_deficit: np.ndarray) -> list[Any]:
    """1 Hz ticks of a fuel deficit (ticks, b), the only fault the balances see."""
    out = []
    for k in range(fuel_deficit.shape[0]):
        amounts = np.zeros((B, 3))
        amounts[:, 2] = fuel_deficit[k]
        x = fo.FoulingInputs(
            float(k), 0.0, np.ones(B), np.ones(B, bool), np.zeros(B), amounts,
            np.ones(B, bool), np.ones(B, bool), 100.0 * fuel_deficit[k], np.full(B, 0.15),
        )  # fmt: skip
        out.append(x)
    return out


def test_fouling_is_a_trend_of_the_fuel_deficit_not_an_offset(p: dg.DiagnosticParams) -> None:
    t = np.arange(1800.0)
    deficit = np.stack([0.3 * np.maximum(t - 600.0, 0.0) / 3600.0, np.full(t.size, 0.05)], axis=1)
    _, found = _run(fo.fouling_step, fo.initial_fouling_state(B), _fouling_inputs(deficit), p)
    f = np.array(found)
    warm = round(p.fouling_warmup_s)
    assert np.isnan(f[: warm - 1]).all()
    assert f[-1, 0] > 15.0  # 30 %/h
    assert np.nanmax(f[:, 1]) < 1.0


def test_a_calibrated_boilers_fouling_trend_has_no_load_regressor(p: dg.DiagnosticParams) -> None:
    """Fouling of 15 %/h with a load change half-way: the nominal twin regresses the load
    out (its model's mismatch follows the load); a calibrated boiler's model has no such
    mismatch, its regression no load column, and both trends are the fouling's."""
    t = np.arange(1800.0)
    deficit = 0.15 * t / 3600.0
    xs = _fouling_inputs(np.stack([deficit, deficit], axis=1))
    load = np.where(t < 900.0, 0.15, 0.45)
    xs = [dataclasses.replace(x, steam=np.full(B, load[k])) for k, x in enumerate(xs)]
    state, found = _run(
        fo.fouling_step, fo.initial_fouling_state(B), xs, _calibrated(p, False, True)
    )
    assert np.array(found)[-1] == pytest.approx([15.0, 15.0], rel=0.05)
    assert state.ew_xx[0, 2, 2] > 0.01 and (state.ew_xx[1, 2] == 0.0).all()  # no load column


# -- governors --------------------------------------------------------------------------


def _governor_inputs(
    p: dg.DiagnosticParams,
    fuel_pct: np.ndarray,
    pressure: np.ndarray,
    ratio: np.ndarray,
    std_bar: float = 0.01,
) -> list[Any]:
    """Governor inputs: the fuel valve and the estimated pressure (its σ ``std_bar``) per
    tick, the feed valve in range at the level's set point."""
    out = []
    for k in range(fuel_pct.shape[0]):
        pos = np.stack([fuel_pct[k], np.full(B, 22.0)], axis=1)
        x = gv.GovernorInputs(
            k * DT, np.full(B, DT), np.ones(B, bool), pos, ratio[k], np.zeros((B, 2), bool),
            pressure[k], np.zeros(B), np.full(B, std_bar), np.full(B, 2.0),
        )  # fmt: skip
        out.append(x)
    return out


def test_governors_are_quiet_inside_their_range(p: dg.DiagnosticParams) -> None:
    k = 3000
    xs = _governor_inputs(p, np.full((k, B), 59.0), np.full((k, B), 16.0), np.full((k, B, 2), 2.0))
    _, found = _run(gv.governor_step, gv.initial_governor_state(B), xs, p)
    assert all((f.saturated_s == 0).all() for f in found)
    assert np.allclose(found[-1].motion, 2.0)  # a loop that moves, judged


def test_a_governor_at_its_limit_off_set_point_is_saturated(p: dg.DiagnosticParams) -> None:
    k = 600
    fuel = np.full((k, B), 59.0)
    fuel[300:, 0] = 100.0  # boiler 0: the fuel valve wide open …
    pressure = np.full((k, B), 16.0)
    pressure[300:, 0] = 15.0  # … and the pressure a bar short
    xs = _governor_inputs(p, fuel, pressure, np.full((k, B, 2), 2.0))
    _, found = _run(gv.governor_step, gv.initial_governor_state(B), xs, p)
    last = found[-1]
    assert last.saturated_s[0, 0] == pytest.approx((k - 1 - 300) * DT)
    assert last.saturated_s[1].max() == 0.0 and last.saturated_s[0, 1] == 0.0
    assert np.isnan(last.motion[0, 0])  # at a limit: its motion is not judged


def test_a_saturation_is_seen_with_confidence_and_holds_through_the_band_edge(
    p: dg.DiagnosticParams,
) -> None:
    """The fuel valve wide open throughout; the estimated pressure below its band by less
    than its σ's confidence (not seen), by more (seen), then back to just inside the band
    (held: no chatter at the edge), then well inside (cleared)."""
    std, sigma = 0.02, float(p.noise_std[SIGNALS.index("drum_pressure")])
    edge = p.pressure_setpoint[0] - p.pressure_band[0]
    z, h = p.saturation_confidence, p.saturation_hysteresis_sigma
    legs = [edge - 0.5 * z * std, edge - 2 * z * std, edge + 0.5 * h * sigma, edge + 2 * h * sigma]
    pressure = np.repeat(np.array(legs), 300)[:, None] * np.ones(B)
    xs = _governor_inputs(
        p, np.full((1200, B), 100.0), pressure, np.full((1200, B, 2), 2.0), std_bar=std
    )
    _, found = _run(gv.governor_step, gv.initial_governor_state(B), xs, p)
    sat = np.array([f.saturated_s[0, 0] for f in found])
    assert (sat[:300] == 0).all()
    assert (sat[301:900] > 0).all() and sat[899] == pytest.approx(599 * DT)
    assert (sat[900:] == 0).all()
    assert found[500].error[0, 0] == pytest.approx(legs[1] - p.pressure_setpoint[0])


def test_a_valve_that_stops_moving_reads_as_stuck(p: dg.DiagnosticParams) -> None:
    k = 3000
    ratio = np.full((k, B, 2), 2.0)
    ratio[2000:, 1, 1] = 0.5  # boiler 1's feed valve stops: its motion falls to its noise
    xs = _governor_inputs(p, np.full((k, B), 59.0), np.full((k, B), 16.0), ratio)
    _, found = _run(gv.governor_step, gv.initial_governor_state(B), xs, p)
    assert found[-1].motion[1, 1] == 0.5 and found[-1].motion[0, 1] == 2.0


# -- secured ----------------------------------------------------------------------------


def test_a_boiler_without_fire_and_steam_for_a_minute_is_secured(
    p: dg.DiagnosticParams,
) -> None:
    k = 900
    fuel = np.tile([59.0, 0.0], (k, 1))
    steam = np.tile([3.0, 0.1], (k, 1))
    xs = [se.SecuredInputs(i * DT, fuel[i], steam[i]) for i in range(k)]
    _, found = _run(se.secured_step, se.initial_secured_state(B), xs, p)
    first = next(i for i, f in enumerate(found) if f[1])
    assert first * DT == pytest.approx(p.secured_after_s)
    assert not any(f[0] for f in found)


def _isolation_run(
    p: dg.DiagnosticParams,
    shares: list[list[float]],
    dt_s: float = 1.0,
    sizes: list[float] | None = None,
) -> list[float]:
    """The hypothesis isolated (NaN: none) each second for a sequence of unexplained
    shares (leak, feed, fuel) of one boiler's balances, and their departure's sizes
    (default 0.1 throughout)."""
    state = bal.initial_balance_state(1)
    out = []
    for k, sh in enumerate(shares):  # a boiler whose balances are scored
        size = np.array([0.1 if sizes is None else sizes[k]])
        cand, since, least, isolated, _, iso_size = bal._isolate(
            state, np.array([sh]), np.array([True]), size, np.array([True]), k * dt_s, p
        )
        state = dataclasses.replace(
            state,
            candidate=cand,
            candidate_since_s=since,
            candidate_min=least,
            isolated_size=iso_size,
        )
        out.append(float(isolated[0]))
    return out


def test_a_steady_leak_is_isolated_after_the_hold_and_kept(p: dg.DiagnosticParams) -> None:
    """A leak leaving 0.10-0.14 of the balances unexplained (as a 10 % leak does): named
    after isolation_hold_s, and kept through a wobble up to the release share."""
    rng = np.random.default_rng(3)
    shares = [[0.1 + 0.04 * rng.random(), 0.7, 0.9] for _ in range(60)]
    shares += [[0.45, 0.7, 0.9]] * 5 + [[0.12, 0.7, 0.9]] * 5  # a wobble, within release
    got = _isolation_run(p, shares)
    hold = round(p.isolation_hold_s)
    assert all(math.isnan(v) for v in got[:hold]) and all(v == 0.0 for v in got[hold:])


def test_a_signature_turning_away_from_a_leak_is_never_named_one(p: dg.DiagnosticParams) -> None:
    """A fuel loss's balances (measured in the fault suite, seed 31): a leak's fit best at
    first, 0.04 unexplained and worsening 0.01/s, until fuel explains them better: never
    isolated as a leak, isolated as fuel once fuel's fit holds."""
    leak = [min(0.04 + 0.01 * k, 1.0) for k in range(120)]
    fuel = [max(0.95 - 0.012 * k, 0.03) for k in range(120)]
    got = _isolation_run(p, [[a, 0.9, f] for a, f in zip(leak, fuel, strict=True)])
    assert 0.0 not in got
    assert got[-1] == 2.0


def test_a_leak_on_a_small_feed_deficit_is_weighed_afresh_not_named_a_feed_loss(
    p: dg.DiagnosticParams,
) -> None:
    """A feed deficit of 0.02 (below FEED_LOSS's set point) isolated as one, then a leak
    on top (measured, seed 13 in port, onset 400 s: the level row moves first, so the feed
    hypothesis still fits, 0.2 unexplained, while the departure grows fivefold; it was
    named FEED_LOSS 6 s after the onset): the grown departure is weighed afresh, the
    feed loss is no longer isolated, and the leak is once its own hold has passed."""
    small = [[0.8, 0.2, 1.0]] * 40
    onset = [[0.4, 0.2, 1.0]] * 5  # the level row first: still best explained by feed
    leak = [[0.2, 0.4, 1.0]] * 40
    sizes = [0.02] * 40 + [0.07] * 5 + [0.12] * 40
    got = _isolation_run(p, small + onset + leak, sizes=sizes)
    hold = round(p.isolation_hold_s)
    assert all(v == 1.0 for v in got[hold:40])  # the small feed deficit, isolated
    assert all(math.isnan(v) for v in got[40 : 45 + hold])  # weighed afresh: nothing named
    assert all(v == 0.0 for v in got[45 + hold :])  # then the leak
    # the same departure not growing keeps its name (a feed loss that is one)
    same = _isolation_run(p, small + onset, sizes=[0.02] * 45)
    assert same[40:] == [1.0] * 5


def test_a_load_change_on_an_off_nominal_boiler_is_its_offset_not_a_leak(
    p: dg.DiagnosticParams,
) -> None:
    """Both boilers' healthy offsets follow the load (0.1 leak-equivalent per unit load,
    along the leak's signature: a steam coefficient off the model's, as on boilers of seed
    211's nominal voyage); the load goes from port (0.12) to sea (0.55) at 300 s. Boiler 0
    stays healthy: its departure (0.043) is within the slack of a slope not yet learnt,
    and is learnt, not a leak. Boiler 1 gets a 10 % leak at 600 s, at sea: named."""
    n = 1500
    t = np.arange(n) * DT * 10  # 1 Hz
    steam = np.where(t < 300.0, 0.12, np.minimum(0.12 + (t - 300.0) / 60.0 * 0.43, 0.55))
    steam = np.stack([steam, steam], axis=1)
    offset = 0.01 + 0.1 * steam
    offset[:, 1] += np.where(t >= 600.0, 0.1, 0.0)
    xs = [dataclasses.replace(x, t_s=float(t[k]), dt_s=np.ones(B)) for k, x in enumerate(
        _balance_inputs(p, offset, steam)
    )]  # fmt: skip
    _, found = _run(bal.balance_step, bal.initial_balance_state(B), xs, p)
    leak0 = np.array([f.leak_pct[0] for f in found])
    assert np.nanmax(leak0) < 2.0  # the alarm's set point is 4 % (here, the demand's lag)
    leak1 = np.array([f.leak_pct[1] for f in found])
    assert np.nanmax(leak1[:600]) < 2.0
    assert leak1[-1] > 6.0  # the leak, less what the load's slack still holds
