"""Forecasts on seeded runs with known truth (tests/twin_truth.py), both models.

The scenario suite (twin_truth.suite): a fleet per model in three groups, a steam-demand
step up, a step down and a steam leak opening, all at 100 s; forecasts are issued from
the filter's estimate 5–60 s after the event and before it, under the default assumption
(governors keep acting on the current demand, disturbances keep their estimates), which
the truth then follows.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

from tests import twin_truth as tt
from twin_core.model.instruments import default_rating
from twin_core.model.models import MODELS, SEED
from twin_core.model.rating import SIGNALS, to_engineering
from twin_core.twin.forecast import (
    Crossing,
    Forecast,
    Governors,
    InputPlan,
    Limit,
    default_governors,
    engineering_bands,
    forecast,
)

MODEL_NAMES = ("seed", "bell_astrom")
PRESSURE, LEVEL = tt.PRESSURE, tt.LEVEL
LOW_LOW = tt.LOW_LOW


def _truth(run: tt.Run, model_name: str, var: str) -> np.ndarray:
    return tt.truth_of(run, MODELS[model_name], var)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_forecast_beats_persistence_at_60_s(name: str) -> None:
    """RMS error 60 s ahead, issued 5–60 s after the event, against holding the current
    estimate (measured: pressure 0.06 (seed) and 0.41 (bell_astrom) of persistence's,
    level 0.02 and 0.11)."""
    r = tt.suite_forecasts(name)
    for var in (PRESSURE[name], LEVEL[name]):
        rms = float(np.sqrt(np.mean(r[f"{var}:err"] ** 2)))
        persist = float(np.sqrt(np.mean(r[f"{var}:persist"] ** 2)))
        assert rms < 0.5 * persist, f"{var}: {rms:.3g} vs persistence {persist:.3g}"


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_90_percent_band_holds_about_90_percent(name: str) -> None:
    """Every lead 1–60 s, pressure and level, issued 5–60 s after the event, all boilers
    (thousands of outcomes, strongly correlated along a path): measured 0.89–0.94. In
    steady state the bands are wider than needed (measured 0.93–1.0): at least 0.8."""
    r = tt.suite_forecasts(name)
    for var in (PRESSURE[name], LEVEL[name]):
        z = r[f"{var}:z"]
        coverage = float(np.mean(np.abs(z) <= 1.6449))
        assert 0.8 <= coverage <= 0.97, f"{var}: {coverage:.3f} of {z.size}"
    steady = tt.suite_forecasts(name, tt.STEADY_S)
    for var in (PRESSURE[name], LEVEL[name]):
        assert float(np.mean(np.abs(steady[f"{var}:z"]) <= 1.6449)) >= 0.8, var


def test_lead_zero_is_the_estimate() -> None:
    s = tt.suite("seed")
    st = s.filtered.states[1200]
    fc = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=10.0)
    names, mean, std = tt.estimates(s.filtered, s.fp)
    for var in ("phi_k", "phi_y"):
        m, sd = fc[var]
        np.testing.assert_allclose(m[0], mean[1200, :, names.index(var)], rtol=1e-12)
        # the same std, less the held steam valve's sensor error the estimate adds
        est_sd = std[1200, :, names.index(var)]
        assert np.all(sd[0] <= est_sd * (1 + 1e-9)) and np.all(sd[0] > 0.85 * est_sd)
    # the governors start bumpless: the valves at lead 0 are the held measured ones
    np.testing.assert_allclose(fc["mu_g"][0][0], st.u[:, 0], rtol=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_what_if_feed_lost_reports_the_low_low_crossing(name: str) -> None:
    """What if the feed water stops now? A plan closing the feed valve, the fuel governor
    still acting: the forecast reports when the level reaches low-low, with a 90 % band
    that holds the true crossing (measured: seed in 12–18 s, mean error 0.15 s, band 0.8 s
    wide; bell_astrom 31 s, error 0.4 s, band 2.5 s)."""
    run, f, fp, t0 = tt.feed_trip(name)
    model = MODELS[name]
    k0 = round(t0 / tt.DT_S)
    st = f.states[k0]
    feed_name = model.inputs[fp.am.roles.feed]
    plan = InputPlan(np.array([0.0]), {feed_name: np.zeros(1)})
    limit = Limit("low_low_level", LEVEL[name], LOW_LOW[name], "below")
    fc = forecast(st, fp, default_governors(st, fp), horizon_s=45.0, plan=plan, limits=[limit])
    assert fc.assumption == "plan+governors"
    (c,) = fc.crossings
    assert isinstance(c, Crossing) and c.limit is limit and c.band == 0.9
    truth = _truth(run, name, LEVEL[name])[k0:]
    true_s = np.argmax(truth <= LOW_LOW[name], axis=0) * tt.DT_S
    assert np.all(truth.min(axis=0) <= LOW_LOW[name])
    assert np.all(c.early_s <= c.mean_s) and np.all(c.mean_s <= c.late_s)
    inside = (true_s >= c.early_s - tt.DT_S) & (true_s <= c.late_s + tt.DT_S)
    assert float(np.mean(inside)) >= 0.8
    assert float(np.mean(np.abs(c.mean_s - true_s))) < 1.0
    # without the plan the twin does not know of the trip: no crossing in sight
    calm = forecast(st, fp, default_governors(st, fp), horizon_s=45.0, limits=[limit])
    assert np.all(np.isnan(calm.crossings[0].mean_s))
    # the message, as the operator reads it
    text = c.describe(0)
    m = re.fullmatch(r"low_low_level in (\d+) s, 90 % band (\d+)–(\d+) s", text)
    assert m is not None, text
    lo, mid, hi = int(m[2]), int(m[1]), int(m[3])
    assert lo <= mid <= hi and abs(mid - c.mean_s[0]) <= 0.5


def test_crossing_descriptions() -> None:
    limit = Limit("high_pressure", "phi_k", 1.1, "above")
    nan = np.array([np.nan])
    none = Crossing(limit, nan, nan, nan, 600.0, 0.9)
    assert none.describe() == "high_pressure: no crossing within 600 s"
    possible = Crossing(limit, nan, np.array([400.0]), nan, 600.0, 0.9)
    assert possible.describe() == "high_pressure possible, 90 % band 400–beyond 600 s"
    sure = Crossing(limit, np.array([42.0]), np.array([35.0]), np.array([50.0]), 600.0, 0.9)
    assert sure.describe() == "high_pressure in 42 s, 90 % band 35–50 s"


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_what_if_steam_demand_plan_follows_the_truth(name: str) -> None:
    """A given steam-demand profile (a step 10 s ahead), governors on fuel and feed: the
    planned forecast tracks the truth that gets that profile, and the default forecast,
    which holds the steam valve, does not. At the default 1 s step the governors act ten
    times more coarsely than onboard, which in this sharp transient costs coverage (seed
    level 0.64); at the governors' 0.1 s the band holds (measured 0.89–0.98)."""
    s = tt.suite(name)
    model = MODELS[name]
    t0, step_at = 150.0, 10.0
    k0 = round(t0 / tt.DT_S)
    st = s.filtered.states[k0]
    steam = model.inputs[s.fp.am.roles.steam]
    now = st.u[:, s.fp.am.roles.steam]
    size = tt.SUITE_SIZES[name][0]
    plan = InputPlan(np.array([0.0, step_at]), {steam: np.stack([now, now + size])})
    planned = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=50.0, plan=plan)
    held = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=50.0)
    # at the governors' own rate the closed loop is the onboard one, transient included
    fine = forecast(
        st, s.fp, default_governors(st, s.fp), horizon_s=50.0, plan=plan, step_s=tt.DT_S
    )
    np.testing.assert_allclose(planned[steam][0][-1], now + size)
    # the truth under the same profile, from the same (filtered) start: rerun the suite's
    # boilers with the step; the measurements up to t0 are the same (same seed), so is
    # the filter's estimate at t0
    rerun = _rerun_with_step(s, t0 + step_at, size, t0 + 50.0)
    for var in (PRESSURE[name], LEVEL[name]):
        truth = _truth(rerun, name, var)[k0 + np.round(planned.lead_s / tt.DT_S).astype(int)]
        err_plan = float(np.sqrt(np.mean((planned[var][0] - truth) ** 2)))
        err_held = float(np.sqrt(np.mean((held[var][0] - truth) ** 2)))
        assert err_plan < 0.5 * err_held, var
        m, sd = fine[var]
        fine_truth = _truth(rerun, name, var)[k0 : k0 + len(fine.lead_s)]
        assert float(np.mean(np.abs(m - fine_truth) <= 1.6449 * sd)) > 0.8, var


def _rerun_with_step(s: tt.Suite, at_s: float, size: float, until_s: float) -> tt.Run:
    fp = s.fp
    b = fp.batch
    steam = fp.am.roles.steam
    g = np.array(s.group)
    step_size = tt.SUITE_SIZES[s.model][0]
    amp = np.where(g == "demand_up", step_size, np.where(g == "demand_down", -step_size, 0.0))
    base = s.run.u[0, :, steam]

    def demand(t: float) -> np.ndarray:
        return base + (amp if t >= tt.EVENT_S else 0.0) + (size if t >= at_s else 0.0)

    def faults(k: int) -> tt.InputFaults:
        f = tt.InputFaults.none(b, fp.am.m)
        if k * tt.DT_S >= tt.EVENT_S:
            f.offset[:, steam] = s.leak
        return f

    op = tt.operating_point(fp.model, b, np.random.default_rng(7))
    run = tt.simulate_fleet(fp, duration_s=until_s, demand=demand, faults=faults, seed=7, **op)
    k = round(at_s / tt.DT_S)
    np.testing.assert_array_equal(run.meas[:k], s.run.meas[:k])  # the same world until then
    return run


def test_plan_for_every_input_is_open_loop() -> None:
    """With every valve planned the forecast needs no governors and says so; without a plan
    and without governors the valves are held."""
    s = tt.suite("seed")
    st = s.filtered.states[600]
    u = st.u
    plan = InputPlan(
        np.array([0.0]),
        {n: u[:, j][None] for j, n in enumerate(SEED.inputs)},
    )
    a = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=20.0, plan=plan)
    b = forecast(st, s.fp, None, horizon_s=20.0)
    assert a.assumption == "plan" and b.assumption == "governors"
    for var in ("phi_k", "phi_y"):
        np.testing.assert_allclose(a[var][0], b[var][0], rtol=1e-12)
        np.testing.assert_allclose(a[var][1], b[var][1], rtol=1e-9)
    with pytest.raises(ValueError, match="not an input"):
        forecast(st, s.fp, None, plan=InputPlan(np.array([0.0]), {"nope": np.zeros(1)}))


def test_bands_widen_with_a_disturbance_walk() -> None:
    s = tt.suite("seed")
    st = s.filtered.states[600]
    held = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=300.0)
    walk = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=300.0, disturbance_walk=True)
    np.testing.assert_allclose(held["phi_y"][0], walk["phi_y"][0], rtol=1e-12)
    assert np.all(walk["phi_y"][1][-1] > held["phi_y"][1][-1])


def test_forecast_rejects_bad_arguments() -> None:
    s = tt.suite("seed")
    st = s.filtered.states[10]
    with pytest.raises(ValueError, match="step_s"):
        forecast(st, s.fp, None, horizon_s=0.5)
    with pytest.raises(ValueError, match="band"):
        forecast(st, s.fp, None, horizon_s=10.0, band=1.0)
    with pytest.raises(KeyError, match="variables"):
        forecast(st, s.fp, None, horizon_s=2.0)["nope"]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_engineering_bands(name: str) -> None:
    s = tt.suite(name)
    st = s.filtered.states[900]
    fc = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=30.0)
    rating = default_rating(name)
    bands = engineering_bands(fc, MODELS[name], rating)
    assert set(bands) == set(SIGNALS)
    means = {n: fc.mean[:, :, i] for i, n in enumerate(fc.names)}
    eng = to_engineering(MODELS[name], rating, means)
    for sig, (mid, lo, hi) in bands.items():
        assert mid.shape == (31, s.fp.batch)
        np.testing.assert_allclose(mid, eng[sig])
        assert np.all(lo <= mid + 1e-12) and np.all(mid <= hi + 1e-12)
    # a 90 % band of pressure in bar: 2·1.645·σ wide
    _, p_lo, p_hi = bands["drum_pressure"]
    _, sd = fc[PRESSURE[name]]
    moved = {**means, PRESSURE[name]: means[PRESSURE[name]] + 1.0}
    per_unit = to_engineering(MODELS[name], rating, moved)["drum_pressure"] - eng["drum_pressure"]
    np.testing.assert_allclose(p_hi - p_lo, 2 * fc.z * sd * per_unit, rtol=1e-9)


def test_governors_pass_their_sensor_noise_to_the_forecast() -> None:
    """The governors act on noisy samples over the horizon: the valves' and the states'
    bands are wider than with governors on the true value; the mean is the same."""
    s = tt.suite("seed")
    st = s.filtered.states[600]
    gov = default_governors(st, s.fp)
    assert gov.noise_psd is not None and np.all(gov.noise_psd > 0)
    noisy = forecast(st, s.fp, gov, horizon_s=60.0)
    exact = forecast(st, s.fp, dataclasses.replace(gov, noise_psd=None), horizon_s=60.0)
    np.testing.assert_allclose(noisy.mean, exact.mean, rtol=1e-12)
    for var in ("mu_v", "phi_y"):
        assert np.all(noisy[var][1][5:] > exact[var][1][5:]), var


def _stressed(gov: Governors, rng: np.random.Generator) -> Governors:
    """Governors pushed into every branch of their linearization: tight output limits
    (saturated, winding), slow slew rates (rate-limited) and a derivative term."""
    p = gov.params
    b, g = p.kp.shape

    def some(lo: float, hi: float) -> np.ndarray:
        return rng.uniform(lo, hi, (b, g))

    return dataclasses.replace(
        gov,
        params=dataclasses.replace(
            p,
            hi=np.where(rng.random((b, g)) < 0.5, p.hi, gov.state.prev_output + some(0, 0.02)),
            lo=np.where(rng.random((b, g)) < 0.5, p.lo, gov.state.prev_output - some(0, 0.02)),
            rate_up=np.where(rng.random((b, g)) < 0.5, p.rate_up, some(1e-4, 1e-3)),
            rate_down=np.where(rng.random((b, g)) < 0.5, p.rate_down, some(1e-4, 1e-3)),
            kd=some(0.0, 0.5),
        ),
    )


@pytest.mark.parametrize(
    "case", ["governors", "stressed", "plan", "held", "walk", "no_noise", "coarse"]
)
def test_compiled_forecast_equals_the_numpy_reference(case: str) -> None:
    """twin_core.twin.kernels.linear_forecast against the numpy loop, every branch: means to
    1e-12, standard deviations to 1e-9 relative (fused multiply-adds and reordered sums
    are the only difference); "coarse" reports every 5th governor step only."""
    s = tt.suite("seed")
    st = s.filtered.states[1500]
    rng = np.random.default_rng(3)
    gov: Governors | None = default_governors(st, s.fp)
    plan = None
    walk = case == "walk"
    if case == "stressed":
        gov = _stressed(default_governors(st, s.fp), rng)
    elif case == "plan":  # the steam valve stepped, the fuel valve planned per boiler
        b = st.s.shape[0]
        plan = InputPlan(
            np.array([0.0, 12.0, 31.0]),
            {"mu_p": np.array([0.6, 0.9, 0.4]), "mu_g": rng.uniform(0.3, 0.9, (3, b))},
        )
    elif case == "held":
        gov = None
    elif case == "no_noise":
        assert gov is not None
        gov = dataclasses.replace(gov, noise_psd=None)
    kw = dict(horizon_s=120.0, step_s=5.0 if case == "coarse" else 1.0, plan=plan)
    kw["disturbance_walk"] = walk
    ref = forecast(st, s.fp, gov, engine="numpy", **kw)  # type: ignore[arg-type]
    out = forecast(st, s.fp, gov, engine="numba", **kw)  # type: ignore[arg-type]
    assert out.assumption == ref.assumption and out.names == ref.names
    np.testing.assert_allclose(out.mean, ref.mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out.std, ref.std, rtol=1e-9, atol=1e-15)
    if case == "stressed":  # the limits and slew rates did bind
        free = forecast(st, s.fp, default_governors(st, s.fp), engine="numpy", **kw)  # type: ignore[arg-type]
        moved = np.abs(out["mu_g"][0] - free["mu_g"][0]).max(axis=0)
        assert np.count_nonzero(moved > 1e-3) > len(moved) // 4


def test_compiled_forecast_is_used_for_the_seed_model_only() -> None:
    """A nonlinear model (bell_astrom) runs in numpy under either engine; an unknown
    engine is refused by name."""
    s = tt.suite("bell_astrom")
    st = s.filtered.states[900]
    a = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=10.0, engine="numba")
    b = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=10.0, engine="numpy")
    np.testing.assert_array_equal(a.mean, b.mean)
    with pytest.raises(ValueError, match="unknown engine 'jax'"):
        forecast(st, s.fp, None, horizon_s=10.0, engine="jax")  # type: ignore[arg-type]


def _at_common_times(a: Forecast, b: Forecast) -> tuple[np.ndarray, np.ndarray]:
    """The rows of a and b at the lead times both report (to 1e-9 s)."""
    ia, ib = np.nonzero(np.abs(a.lead_s[:, None] - b.lead_s[None, :]) <= 1e-9)
    assert len(ia) >= 2
    return ia, ib


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("planned", [False, True])
def test_a_forecast_does_not_depend_on_its_output_step(name: str, planned: bool) -> None:
    """The same forecast asked at output steps 1, 5, 20 and 60 s (and 0.5 and 2.5 s, between
    the governors' samples) agrees wherever its times coincide: means and bands to 1e-9,
    with and without a plan (a what-if closing the feed valve at 30 s and the steam valve
    stepped at 90 s), on a state just after a demand step (the governors busy)."""
    s = tt.suite(name)
    st = s.filtered.states[round(110 / tt.DT_S)]
    model = MODELS[name]
    plan = None
    if planned:
        r = s.fp.am.roles
        plan = InputPlan(
            np.array([0.0, 30.0, 90.0]),
            {
                model.inputs[r.feed]: np.array([st.u[0, r.feed], 0.0, 0.0]),
                model.inputs[r.steam]: np.array([st.u[0, r.steam]] * 2 + [0.9 * st.u[0, r.steam]]),
            },
        )
    gov = default_governors(st, s.fp)
    runs = {
        step: forecast(st, s.fp, gov, horizon_s=240.0, step_s=step, plan=plan)
        for step in (1.0, 5.0, 20.0, 60.0, 0.5, 2.5)
    }
    ref = runs[1.0]
    for step, fc in runs.items():
        ia, ib = _at_common_times(ref, fc)
        scale = np.maximum(np.abs(ref.mean[ia]), 1.0)
        np.testing.assert_allclose(fc.mean[ib], ref.mean[ia], rtol=0, atol=1e-9 * scale.max())
        np.testing.assert_allclose(fc.std[ib], ref.std[ia], rtol=1e-9, atol=1e-12)
        assert fc.lead_s[-1] == pytest.approx(240.0), step
    ia, ib = _at_common_times(runs[0.5], runs[2.5])  # between samples too: 2.5, 7.5, ...
    assert np.any(np.abs(runs[2.5].lead_s[ib] % 1.0 - 0.5) < 1e-9)
    np.testing.assert_allclose(runs[2.5].mean[ib], runs[0.5].mean[ia], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(runs[2.5].std[ib], runs[0.5].std[ia], rtol=1e-9, atol=1e-12)


def test_a_time_between_governor_samples_lies_between_its_neighbours() -> None:
    """At 0.5 s past a sample the plant has moved part of the way to the next sample: on a
    level falling after the feed stops, the value lies between those at the two samples."""
    _, f, fp, t0 = tt.feed_trip("seed")
    st = f.states[round(t0 / tt.DT_S)]
    plan = InputPlan(np.array([0.0]), {MODELS["seed"].inputs[fp.am.roles.feed]: np.zeros(1)})
    fc = forecast(st, fp, default_governors(st, fp), horizon_s=20.0, step_s=0.5, plan=plan)
    level = fc[LEVEL["seed"]][0]
    mid, lo, hi = level[1:-1:2], level[0:-2:2], level[2::2]
    assert np.all((mid - lo) * (hi - mid) >= 0)
    assert np.count_nonzero((mid != lo) & (mid != hi)) >= 0.8 * mid.size
