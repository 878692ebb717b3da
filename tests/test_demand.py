"""The steam demand's movement, learned per boiler (twin_core/twin/demand.py), and the
forecast bands that carry it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tests import twin_truth as tt
from twin_core.twin.demand import DemandParams, DemandState, observe, psd
from twin_core.twin.forecast import Governors, InputPlan, default_governors, forecast

P = DemandParams()


def _learn(paths: np.ndarray, dt_s: float, noise_var: float = 0.0) -> DemandState:
    """Feed (T, b) steam-valve samples taken every dt_s to the learner."""
    b = paths.shape[1]
    ds, rows = DemandState.empty(b), np.arange(b)
    for k, u in enumerate(paths):
        ds = observe(ds, P, rows, np.full(b, k * dt_s), u, np.full(b, noise_var))
    return ds


def test_a_random_walk_is_learned_within_its_sampling_error() -> None:
    """200 boilers, walks of PSD 1e-5 /s sampled at 0.5 s with a valve sensor of σ 0.5 %
    (its noise alone would read as 1.25e-5 /s if not taken out), over 3 h: the learned
    PSDs' mean within 5 % of the truth, their spread 0.15 of it (the weighting holds
    about 180 increments of 10 s, each half noise: measured 0.11), none off by half."""
    rng = np.random.default_rng(11)
    q, dt, sigma = 1e-5, 0.5, 0.005
    steps = rng.normal(0.0, np.sqrt(q * dt), (round(3 * 3600 / dt), 200))
    paths = 0.5 + np.cumsum(steps, axis=0) + rng.normal(0.0, sigma, steps.shape)
    learned = psd(_learn(paths, dt, sigma**2), P)
    ratio = learned / q
    assert abs(float(np.mean(ratio)) - 1.0) < 0.05
    assert float(np.std(ratio)) < 0.15 and np.all(np.abs(ratio - 1.0) < 0.5), np.std(ratio)


def test_steps_are_learned_as_the_walk_of_their_second_moments() -> None:
    """A demand that jumps by ±J at rate λ (a compound Poisson process) has the second
    moments of a walk of PSD λ·J²: learned within 30 % on average over 100 boilers."""
    rng = np.random.default_rng(12)
    lam, jump, dt, hours = 1 / 120.0, 0.05, 1.0, 4
    n = round(hours * 3600 / dt)
    jumps = (rng.random((n, 100)) < lam * dt) * rng.choice([-jump, jump], (n, 100))
    learned = psd(_learn(0.5 + np.cumsum(jumps, axis=0), dt), P)
    assert abs(float(np.mean(learned)) / (lam * jump**2) - 1.0) < 0.3


def test_before_history_the_prior_and_a_gap_starts_afresh() -> None:
    """No checkpoint yet: the prior; a gap longer than max_gap_s takes no increment across
    it (a valve that moved during a feed loss is not a sudden demand); a NaN valve is
    skipped; a checkpoint waits for every_s."""
    ds = DemandState.empty(2)
    np.testing.assert_allclose(psd(ds, P), P.prior_psd)
    rows = np.arange(2)
    ds = observe(ds, P, rows, np.zeros(2), np.array([0.5, 0.5]), np.zeros(2))
    assert np.all(ds.weight_s == 0)
    early = observe(ds, P, rows, np.full(2, 5.0), np.array([0.9, 0.9]), np.zeros(2))
    assert early is ds  # within every_s: nothing taken
    after_gap = observe(ds, P, rows, np.full(2, 500.0), np.array([0.9, np.nan]), np.zeros(2))
    assert np.all(after_gap.weight_s == 0) and np.all(after_gap.rate == 0)
    np.testing.assert_array_equal(after_gap.t_s, [500.0, 0.0])  # the NaN valve: skipped
    moved = observe(after_gap, P, rows, np.full(2, 510.0), np.array([1.0, 0.6]), np.zeros(2))
    # boiler 2's last checkpoint is 510 s back, beyond max_gap_s: a fresh start again
    np.testing.assert_allclose(moved.rate, [0.01 / 10.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="demand every_s"):
        DemandParams(every_s=0.0)


@pytest.mark.parametrize("name", ["seed", "bell_astrom"])
def test_the_demand_widens_the_bands_and_leaves_the_mean(name: str) -> None:
    """A demand PSD widens the pressure and level bands (never narrows them; the governors
    hold the variables, so the widening need not grow with the lead); the mean is the
    same; a plan that sets the steam valve knows the demand (no widening), unless it may be
    off (``walk_planned``)."""
    s = tt.suite(name)
    st = s.filtered.states[round(90 / tt.DT_S)]
    gov = default_governors(st, s.fp)
    b = st.s.shape[0]
    kw = dict(horizon_s=120.0, step_s=10.0)
    held = forecast(st, s.fp, gov, **kw)  # type: ignore[arg-type]
    moving = forecast(st, s.fp, gov, demand_psd=np.full(b, 2e-5), **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(moving.mean, held.mean, rtol=1e-12, atol=1e-12)
    for var in (tt.PRESSURE[name], tt.LEVEL[name]):
        ratio = moving[var][1][1:] / held[var][1][1:]
        assert np.all(ratio >= 1.0 - 1e-12) and np.all(ratio.max(axis=0) > 1.05), var
    steam = s.fp.model.inputs[s.fp.am.roles.steam]
    plan = InputPlan(np.array([0.0]), {steam: st.u[:, s.fp.am.roles.steam][None, :]})
    a = forecast(st, s.fp, gov, plan=plan, **kw)  # type: ignore[arg-type]
    c = forecast(st, s.fp, gov, plan=plan, demand_psd=np.full(b, 2e-5), **kw)  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.std, c.std)
    # unless the plan may be off (walk_planned): then its bands widen as a held valve's do
    w = forecast(st, s.fp, gov, plan=plan, demand_psd=np.full(b, 2e-5), walk_planned=True, **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(w.mean, a.mean, rtol=1e-12, atol=1e-12)
    assert w.demand_psd is not None and c.demand_psd is None
    for var in (tt.PRESSURE[name], tt.LEVEL[name]):
        assert np.all(w[var][1][1:] >= a[var][1][1:] - 1e-12)
        assert np.all((w[var][1][1:] / a[var][1][1:]).max(axis=0) > 1.05), var


def test_the_compiled_forecast_carries_the_demand_as_numpy_does() -> None:
    s = tt.suite("seed")
    st = s.filtered.states[1500]
    gov: Governors = default_governors(st, s.fp)
    q = np.random.default_rng(5).uniform(0.0, 5e-5, st.s.shape[0])
    kw = dict(horizon_s=60.0, step_s=5.0, demand_psd=q)
    ref = forecast(st, s.fp, gov, engine="numpy", **kw)  # type: ignore[arg-type]
    out = forecast(st, s.fp, dataclasses.replace(gov), engine="numba", **kw)  # type: ignore[arg-type]
    np.testing.assert_allclose(out.mean, ref.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.std, ref.std, rtol=1e-9, atol=1e-15)


def test_a_twin_started_cold_learns_no_demand_from_its_placeholder_valve() -> None:
    """The twin's pure step on a boiler in port (the steam valve steady at 15 %): before
    its first valve sample (heard 12 s late here) the filter holds the model's placeholder
    (50 %); the demand
    learns from valve samples only, so 2 minutes in its PSD is near the prior, not the
    jump 50 % → 15 % (which read as 48 %/min in a newcomer's run)."""
    from services.sensors.service import build
    from services.sensors.settings import SensorSettings
    from twin_core.model.rating import SIGNALS
    from twin_core.plant.onboard import fleet_step
    from twin_core.twin import step as ts

    setup = build(SensorSettings(boilers=2, duration_s=130.0, seed=3, scenario="in_port"))
    fleet, fs, rng = setup.fleet, setup.state, setup.noise_rng
    p = ts.twin_params(2, ts.TwinConfig(alarms=False))
    state = ts.initial_state(p)
    for _ in range(round(120.0 / fleet.dt_s)):
        fs, s = fleet_step(fleet, fs, rng, setup.faults)
        emitted = s.emitted.copy()
        if s.t_s < 12.0:  # the valves heard late: the filter holds its placeholder till then
            emitted[:, [SIGNALS.index(v) for v in ("fuel_valve", "feed_valve", "steam_valve")]] = (
                False
            )
        r, c = np.nonzero(emitted)
        if 2.0 < s.t_s < 12.0:  # started, but no forecast from the placeholder valves
            assert state.initialized.all() and not ts.forecastable(state).any()
        state, _ = ts.step(
            state, ts.Samples(r, c, np.full(len(r), s.t_s), s.seq[r, c], s.value[r, c]), p
        )
    assert ts.forecastable(state).all()
    q = psd(state.demand, p.config.demand)
    assert np.all(state.demand.weight_s > 60.0)  # it has learned, from samples
    assert np.all(q < 1.5 * p.config.demand.prior_psd), q
    fc = ts.forecast(state, p)
    assert fc.demand_psd is not None
    np.testing.assert_allclose(fc.demand_psd, q)
