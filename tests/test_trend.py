"""The steam valve's damped trend (twin_core/twin/demand.py) and the forecast mean that
continues it (twin_core/twin/forecast.py ``demand_trend``)."""

from __future__ import annotations

import numpy as np
import pytest

from tests import twin_truth as tt
from twin_core.twin.demand import TrendParams, TrendState, observe_trend, trend, trend_path
from twin_core.twin.forecast import default_governors, forecast

P = TrendParams()
DT, SIGMA = 0.5, 0.002  # the steam valve's sensor: 2 Hz, σ 0.2 % of travel


def _feed(paths: np.ndarray, every: int = 1) -> list[TrendState]:
    """Feed (T, b) steam-valve samples taken every DT to the trend; the state after each
    ``every`` samples."""
    b = paths.shape[1]
    ts, rows, out = TrendState.empty(b, P), np.arange(b), []
    for k, u in enumerate(paths):
        ts = observe_trend(ts, P, rows, np.full(b, k * DT), u, np.full(b, SIGMA**2))
        if (k + 1) % every == 0:
            out.append(ts)
    return out


def test_a_ramp_in_progress_is_found_and_continues() -> None:
    """200 boilers hold at 30 %, then ramp at 0.5 %/s for 60 s, with the sensor's noise:
    20 s into the ramp every boiler has a trend of the ramp's sign, its rate within 10 %
    of the truth; once the ramp has ended,
    within 12 s no boiler has one left."""
    rng = np.random.default_rng(21)
    rate, b = 0.005, 200
    t = np.arange(0.0, 140.0, DT)
    truth = 0.3 + rate * np.clip(t - 40.0, 0.0, 60.0)
    paths = truth[:, None] + rng.normal(0.0, SIGMA, (len(t), b))
    states = _feed(paths)
    during = states[round(60.0 / DT) - 1]
    v, tau = trend(during, P)
    assert np.all(np.abs(v / rate - 1.0) < 0.1), (v.min(), v.max())
    assert np.all(tau > 0)
    after = states[round(112.0 / DT) - 1]
    assert np.all(after.rate == 0.0)
    # the mean forecast's steam valve: the damped path, within the valve's travel
    lead = np.arange(0.0, 61.0, 10.0)
    path = trend_path(np.full(b, 0.4), v, tau, lead, np.zeros(b), np.ones(b))
    assert np.all(np.diff(path, axis=0) > 0) and np.all(path[-1] < 0.4 + v * tau + 1e-12)


def test_a_hold_or_a_step_is_not_turned_into_a_trend() -> None:
    """200 boilers over 1 h at 2 Hz: a held valve with the sensor's noise, and the same with
    steps of ±5-30 % every 20-120 s (as a manoeuvring leg at its fastest): the noise alone
    gives a trend in under 0.1 % of bins and never one that would move the valve 0.5 %
    within a minute; a step, wherever it falls among the bins, gives none."""
    rng = np.random.default_rng(22)
    n, b = round(3600 / DT), 200
    noise = rng.normal(0.0, SIGMA, (n, b))
    held = _feed(0.5 + noise, every=round(P.bin_s / DT))
    rates = np.array([s.rate for s in held])
    assert np.mean(rates != 0) < 1e-3
    _, tau = trend(held[-1], P)
    assert np.max(np.abs(rates) * tau) < 0.005
    jumps = np.zeros((n, b))
    at = np.cumsum(rng.uniform(20.0, 120.0, (60, b)), axis=0)
    for j in range(b):
        k = (at[:, j][at[:, j] < 3600.0] / DT).astype(int)
        jumps[k, j] = rng.uniform(0.05, 0.3, len(k)) * rng.choice([-1.0, 1.0], len(k))
    level = np.clip(0.5 + np.cumsum(jumps, axis=0), 0.05, 0.95)
    stepped = _feed(level + noise, every=round(P.bin_s / DT))
    assert np.mean(np.array([s.rate for s in stepped]) != 0) < 1e-3


def test_the_damping_is_learned_from_the_ramps_seen() -> None:
    """Ramps of 40 s up and 40 s down, then 20 s held, for an hour: each runs its trend
    about 35 s (found once four bins have ramped, 7.5-10 s in; lost a bin after it ends),
    so the mean remaining run E[A²]/(2·E[A]) learned is near half of that (16-19 s), the
    prior (15 s) outweighed by the 72 ramps seen; a boiler that saw none keeps the prior."""
    rng = np.random.default_rng(23)
    t = np.arange(0.0, 3600.0, DT)
    phase = np.mod(t, 100.0)
    slope = np.where(phase < 40.0, 0.004, np.where(phase < 80.0, -0.004, 0.0))
    ramps = 0.3 + np.cumsum(slope) * DT
    paths = np.column_stack([ramps, np.full_like(t, 0.3)])[:, :, None].repeat(20, axis=2)
    paths = paths.reshape(len(t), -1) + rng.normal(0.0, SIGMA, (len(t), 40))
    last = _feed(paths, every=len(t))[-1]
    _, tau = trend(last, P)
    ramped, still = tau.reshape(2, 20)
    assert np.all(last.ramps.reshape(2, 20)[0] > 20)
    assert np.all((ramped > 16.0) & (ramped < 19.0)), ramped
    np.testing.assert_allclose(still, P.prior_s)


def test_bad_trend_params_are_refused() -> None:
    with pytest.raises(ValueError, match="trend bins"):
        TrendParams(bins=2)
    with pytest.raises(ValueError, match="trend bin_s"):
        TrendParams(bin_s=0.0)


@pytest.mark.parametrize("name", ["seed", "bell_astrom"])
def test_the_forecast_mean_takes_the_steam_valve_along_the_trend(name: str) -> None:
    """With a trend the forecast's steam valve follows the damped path at the governors'
    samples (in numpy and compiled alike), the pressure moves off the held forecast the way
    a rising demand pulls it (down), the assumption says so; a zero trend is the held
    forecast; a plan ignores the trend (a what-if holds the valves it leaves out)."""
    kw = dict(horizon_s=60.0, step_s=5.0)
    s = tt.suite(name)
    st = s.filtered.states[round(90 / tt.DT_S)]
    rate, tau = np.full(st.s.shape[0], 0.002), np.full(st.s.shape[0], 20.0)
    b, gov = len(rate), default_governors(st, s.fp)
    held = forecast(st, s.fp, gov, **kw)  # type: ignore[arg-type]
    up = forecast(st, s.fp, gov, demand_trend=(rate, tau), **kw)  # type: ignore[arg-type]
    steam = s.fp.model.inputs[s.fp.am.roles.steam]
    u0 = st.u[:, s.fp.am.roles.steam]
    expect = u0[None, :] + rate * tau * (1.0 - np.exp(-up.lead_s[:, None] / tau))
    np.testing.assert_allclose(up[steam][0], expect, rtol=1e-12, atol=1e-12)
    assert held.assumption == "governors" and up.assumption == "governors+trend"
    assert up.demand_trend is not None and held.demand_trend is None
    p_up, p_held = up[tt.PRESSURE[name]][0], held[tt.PRESSURE[name]][0]
    assert np.all(p_up[-1] < p_held[-1])
    zero = forecast(st, s.fp, gov, demand_trend=(np.zeros(b), tau), **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(zero.mean, held.mean, rtol=1e-12, atol=1e-12)
    numpy = forecast(st, s.fp, gov, demand_trend=(rate, tau), engine="numpy", **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(numpy.mean, up.mean, rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="demand_trend"):
        forecast(st, s.fp, gov, demand_trend=(rate, np.zeros(b)), **kw)  # type: ignore[arg-type]
