"""The filter on seeded runs with known truth (tests/twin_truth.py), both models.

Figures quoted in the assertions are measured on these seeds; docs/estimation.md has the
table and bench/estimation.py reproduces it.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from tests import twin_truth as tt
from twin_core.model.instruments import default_rating, default_specs
from twin_core.model.jacobians import expm, expm_phi1, output_jacobians, rate_jacobians
from twin_core.model.models import MODELS, SEED
from twin_core.model.rating import SIGNALS, VARIABLE, Rating, to_engineering
from twin_core.model.terms import evaluate_rates
from twin_core.twin import augmented as aug
from twin_core.twin.estimation import (
    DEFAULT_SENSOR_STD,
    TUNING,
    FilterParams,
    Measurements,
    apply_inputs,
    estimate,
    filter_params,
    initial_state,
    predict,
    sensor_std,
    step,
    update,
    valve_jitter_std,
)

MODEL_NAMES = ("seed", "bell_astrom")
SETTLE_S = 30.0
PRESSURE, LEVEL = tt.PRESSURE, tt.LEVEL


def _truth(s: tt.Suite, name: str) -> np.ndarray:
    return tt.truth_of(s.run, s.fp.model, name)


# --- noise defaults from the sensor specifications -------------------------------------


def test_sensor_std_is_the_specs_noise_with_quantization() -> None:
    for spec in default_specs(Rating()):
        expected = math.sqrt(spec.noise_std**2 + spec.quantum**2 / 12.0)
        assert DEFAULT_SENSOR_STD[spec.signal] == pytest.approx(expected)
    # 0.1 % of a 24 bar span, ±4 mm on a 1000 mm gauge glass
    assert DEFAULT_SENSOR_STD["drum_pressure"] == pytest.approx(0.0242, abs=1e-4)
    assert DEFAULT_SENSOR_STD["level_a"] == pytest.approx(4.01, abs=0.01)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_measurement_noise_follows_each_boilers_rating(name: str) -> None:
    model = MODELS[name]
    small, big = Rating(nominal_pressure_bar_g=10.0), Rating(nominal_pressure_bar_g=40.0)
    fp = filter_params(model, batch=2, ratings=[small, big])
    k = aug.MEASURED.index("drum_pressure")
    # σ in engineering units scales with the span; in model units: σ_eng·|gain|
    for b, r in enumerate((small, big)):
        sigma = sensor_std(r)["drum_pressure"] * abs(fp.gain[b, 0])
        assert math.sqrt(fp.R[b, k]) == pytest.approx(sigma)
    assert sensor_std(big)["drum_pressure"] > 3.9 * sensor_std(small)["drum_pressure"]
    default = filter_params(model, batch=1)
    expected = sensor_std(default_rating(name))["level_a"] * abs(default.gain[0, 1])
    assert math.sqrt(default.R[0, aug.MEASURED.index("level_a")]) == pytest.approx(expected)


def test_from_engineering_inverts_the_rating() -> None:
    rating = Rating(nominal_pressure_bar_g=12.0, level_span_mm=400.0, rated_steam_t_h=15.0)
    fp = filter_params(SEED, batch=3, ratings=rating)
    rng = np.random.default_rng(0)
    v = {n: rng.uniform(0.2, 1.1, 3) for n in SEED.states + SEED.inputs}
    eng = to_engineering(SEED, rating, v)
    values = np.stack([eng[s] for s in SIGNALS], axis=1)
    meas = Measurements.from_engineering(fp, values, np.ones((3, len(SIGNALS)), dtype=bool))
    for k, sig in enumerate(SIGNALS):
        np.testing.assert_allclose(meas.values[:, k], v[VARIABLE["seed"][sig]], rtol=1e-12)


# --- accuracy against the truth ---------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_estimate_error_well_inside_raw_sensor_noise(name: str) -> None:
    """Measured (seed 7, 30 and 18 boilers, after 30 s): pressure RMS error 0.34σ (seed) and
    0.10σ (bell_astrom) of one pressure sample; level 0.18σ and 0.33σ of one transmitter."""
    s = tt.suite(name)
    names, mean, _ = tt.estimates(s.filtered, s.fp)
    k0 = round(SETTLE_S / tt.DT_S)
    for signal, var, bound in (
        ("drum_pressure", PRESSURE[name], 0.45),
        ("level_a", LEVEL[name], 0.45),
    ):
        err = mean[k0:, :, names.index(var)] - _truth(s, var)[k0:]
        rms = float(np.sqrt(np.mean(err**2)))
        sigma = math.sqrt(s.fp.R[0, aug.MEASURED.index(signal)])
        assert rms < bound * sigma, f"{signal}: RMS error {rms:.3g} vs σ {sigma:.3g}"
        # and well inside what averaging the two transmitters alone would give
        if signal == "level_a":
            assert rms < bound * sigma / math.sqrt(2.0) * 1.5


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_reported_std_matches_the_actual_error(name: str) -> None:
    """The published band is honest on a realistic run too: normalized errors of pressure
    and level have an RMS near 1 (measured 0.87–1.21)."""
    s = tt.suite(name)
    names, mean, std = tt.estimates(s.filtered, s.fp)
    k0 = round(SETTLE_S / tt.DT_S)
    for var in (PRESSURE[name], LEVEL[name]):
        i = names.index(var)
        z = (mean[k0:, :, i] - _truth(s, var)[k0:]) / std[k0:, :, i]
        assert 0.6 < float(np.sqrt(np.mean(z**2))) < 1.6, var


@pytest.fixture(scope="module", params=MODEL_NAMES)
def matched(request: pytest.FixtureRequest) -> tuple[tt.Run, tt.Filtered, int]:
    """A truth drawn from the filter's own model of the world (twin_truth.matched)."""
    return tt.matched(request.param)


def test_nees_within_chi_square_bounds(matched: tuple[tt.Run, tt.Filtered, int]) -> None:
    """Normalized estimation error squared of the whole augmented state, averaged over the
    fleet every 5 s after 10 s: N·NEES ~ χ²(N·ns) at each checkpoint. Measured: 95 % (seed)
    and 92 % (bell_astrom) of checkpoints inside the two-sided 95 % bounds."""
    run, f, ns = matched
    b = run.x.shape[1]
    ks = np.arange(round(10.0 / tt.DT_S), len(run.t_s), round(5.0 / tt.DT_S))
    avg = tt.nees(f, run)[ks].mean(axis=1)
    lo, hi = chi2.ppf([0.025, 0.975], b * ns) / b
    inside = float(np.mean((avg >= lo) & (avg <= hi)))
    assert inside >= 0.8, f"{inside:.0%} of checkpoints inside [{lo:.2f}, {hi:.2f}]"
    # over the whole run, the average sits inside the same bounds (neither over- nor
    # underconfident on the whole)
    assert lo <= float(avg.mean()) <= hi


def test_nis_is_chi_square_with_one_dof(matched: tuple[tt.Run, tt.Filtered, int]) -> None:
    _, f, _ = matched
    nis = np.stack([i.nis for i in f.innovations])[round(10.0 / tt.DT_S) :]
    for k, sig in enumerate(aug.MEASURED):
        v = nis[:, :, k][~np.isnan(nis[:, :, k])]
        lo, hi = chi2.ppf([0.001, 0.999], v.size) / v.size
        # the samples are correlated in time, so the bound is widened by 3
        width = 3.0 * (hi - lo) / 2.0
        assert abs(float(v.mean()) - 1.0) < max(width, 0.03), sig


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_injected_steam_leak_is_estimated(name: str) -> None:
    """A leak opening at 100 s (seed 0.03–0.08, bell_astrom 0.01–0.03 in steam-valve units)
    is estimated 60 s and 120 s later within 0.015 (seed) and 0.02 (bell_astrom) on every
    leaking boiler (measured max 0.012 and 0.016; RMS 0.006 and 0.009); healthy boilers
    show no leak beyond 3σ."""
    s = tt.suite(name)
    names, mean, std = tt.estimates(s.filtered, s.fp)
    i = names.index("d_leak")
    tol, rms_tol = {"seed": (0.015, 0.008), "bell_astrom": (0.02, 0.012)}[name]
    leaking = s.members("leak")
    for after_s in (60.0, 120.0):
        k = round((tt.EVENT_S + after_s) / tt.DT_S)
        err = mean[k, leaking, i] - s.leak[leaking]
        assert np.all(np.abs(err) < tol), f"+{after_s:.0f} s: {np.abs(err).max():.4f}"
        assert float(np.sqrt(np.mean(err**2))) < rms_tol
        assert np.all(np.abs(err) < 3.0 * std[k, leaking, i])
        z_healthy = mean[k, ~leaking, i] / std[k, ~leaking, i]
        assert np.all(np.abs(z_healthy) < 3.0)
    # before the leak opens, nobody has one
    k = round((tt.EVENT_S - 1.0) / tt.DT_S)
    assert np.all(np.abs(mean[k, :, i]) < 3.0 * std[k, :, i])


# --- gating --------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_spike_is_gated_and_does_not_corrupt_the_estimate(name: str) -> None:
    """Spikes of 30σ on one level transmitter and on the pressure, single samples and a
    1 s burst: each is rejected, and the estimate stays where the spike-free run puts it."""
    model = MODELS[name]
    b = 6
    fp = filter_params(model, batch=b)
    op = tt.operating_point(model, b, np.random.default_rng(3))
    steam = fp.am.roles.steam
    base = op["u0"][:, steam].copy()
    run = tt.simulate_fleet(fp, duration_s=34.5, demand=lambda t: base, seed=4, drop=0.0, **op)
    first = initial_state(fp, 0.0, op["x0"], op["u0"])
    clean = tt.run_filter(run, fp, first, keep_states=True)
    meas = run.meas.copy()
    sigma = np.sqrt(fp.R[0])
    la, p = SIGNALS.index("level_a"), SIGNALS.index("drum_pressure")
    spikes = {200: (la, +30.0), 250: (p, -30.0), 300: (la, -30.0), 301: (p, 30.0)}
    for k, (col, size) in spikes.items():
        meas[k, :, col] += size * sigma[aug.MEASURED.index(SIGNALS[col])]
    burst = range(320, 330)  # 1 s, half the re-acquisition time
    for k in burst:
        meas[k, :, la] += 30.0 * sigma[1]
    spiky = tt.run_filter(replace(run, meas=meas), fp, first, keep_states=True)
    for k, (col, _) in spikes.items():
        inn = spiky.innovations[k]
        j = aug.MEASURED.index(SIGNALS[col])
        assert np.all(inn.present[:, j]) and not np.any(inn.accepted[:, j]), k
        assert np.all(inn.nis[:, j] > fp.tuning.gate_nis)
    for k in burst:
        assert not np.any(spiky.innovations[k].accepted[:, aug.MEASURED.index("level_a")])
    assert not any(np.any(i.reacquired) for i in spiky.innovations)
    # a gated spike is a sample that never came: the same estimate as with it dropped
    present = run.present.copy()
    for k, (col, _) in spikes.items():
        present[k, :, col] = False
    for k in burst:
        present[k, :, la] = False
    dropped = tt.run_filter(replace(run, present=present), fp, first)
    np.testing.assert_allclose(spiky.s, dropped.s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(spiky.P, dropped.P, rtol=0, atol=1e-15)
    # while the same spikes let through would have thrown the estimate off by many σ
    ungated = replace(fp, tuning=replace(fp.tuning, gate_nis=np.inf))
    through = tt.run_filter(replace(run, meas=meas), ungated, first, keep_states=True)
    names, m_clean, sd = tt.estimates(clean, fp)
    _, m_through, _ = tt.estimates(through, ungated)
    i = names.index(LEVEL[name])
    assert float(np.max(np.abs(m_through - m_clean)[:, :, i] / sd[:, :, i])) > 3.0


def test_a_real_step_is_reacquired() -> None:
    """A sudden large leak (0.3: a burst tube) jumps the pressure and level by many σ: the
    first samples are gated, then after reacquire_s the filter takes it as a real change and
    tracks it; the innovations say so."""
    b = 4
    fp = filter_params(SEED, batch=b)
    op = tt.operating_point(SEED, b, np.random.default_rng(5))
    leak = np.array([0.0, 0.0, 0.3, 0.3])
    run = _leaking_run(fp, op, leak, onset_s=20.0, duration_s=60.0, seed=6)
    f = tt.run_filter(run, fp, initial_state(fp, 0.0, op["x0"], op["u0"]), keep_states=True)
    reacq = np.stack([i.reacquired for i in f.innovations])  # (T, b, k)
    rejected = np.stack([i.present & ~i.accepted for i in f.innovations])
    k20 = round(20.0 / tt.DT_S)
    assert np.all(rejected[k20 : k20 + 3, 2:, 0].any(axis=0)), "the jump is gated at first"
    hit = reacq[:, 2:].any(axis=2)
    assert np.all(hit.any(axis=0)) and not reacq[:, :2].any()
    first_reacq = np.argmax(hit, axis=0) * tt.DT_S
    assert np.all((first_reacq >= 20.0 + fp.tuning.reacquire_s - 0.15) & (first_reacq < 26.0))
    est = estimate(f.states[-1], fp)
    m, sd = est["d_leak"]
    assert np.all(np.abs(m[2:] - 0.3) < 0.015) and np.all(np.abs(m[:2]) < 3 * sd[:2])
    phi_k, _ = est["phi_k"]
    np.testing.assert_allclose(phi_k, run.x[-1, :, 0], atol=3e-3)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_a_biased_transmitter_is_outvoted_by_its_partner(name: str) -> None:
    """With the redundancy veto, one level transmitter reading 30 mm or 100 mm high from
    20 s on (a sensor fault, not the plant) stays gated, is never re-acquired while the
    other transmitter agrees with the model, and the level estimate stays on the truth
    (without it: re-acquired 9–14 times a minute, g_feed swinging to 5)."""
    model = MODELS[name]
    b = 3
    fp = filter_params(model, batch=b, tuning=replace(TUNING[name], redundancy_veto=True))
    op = tt.operating_point(model, b, np.random.default_rng(5))
    base = op["u0"][:, fp.am.roles.steam].copy()
    run = tt.simulate_fleet(fp, duration_s=45.0, demand=lambda t: base, seed=6, **op)
    la = SIGNALS.index("level_a")
    per_mm = abs(float(fp.gain[0, la]))  # model units per mm
    meas = run.meas.copy()
    meas[200:, :, la] += np.array([0.0, 30.0, 100.0]) * per_mm
    f = tt.run_filter(
        replace(run, meas=meas), fp, initial_state(fp, 0.0, op["x0"], op["u0"]), keep_states=True
    )
    inn = f.innovations[200:]
    assert not any(np.any(i.reacquired) for i in inn)
    k = aug.MEASURED.index("level_a")
    assert not any(np.any(i.accepted[1:, k]) for i in inn)
    names, mean, std = tt.estimates(f, fp)
    i = names.index(LEVEL[name])
    err = np.abs(mean[200:, :, i] - tt.truth_of(run, model, LEVEL[name])[200:])
    assert np.all(err < 4.0 * std[200:, :, i]), float((err / std[200:, :, i]).max())


def test_rows_and_where_keep_every_field() -> None:
    s = tt.suite("seed")
    a, b = s.filtered.states[50], s.filtered.states[60]
    sub = b.rows(np.array([2, 0]))
    np.testing.assert_array_equal(sub.s, b.s[[2, 0]])
    assert sub.last_accepted_s is not None and sub.last_accepted_s.shape == (2, 4)
    mask = np.arange(s.fp.batch) % 2 == 0
    mixed = type(a).where(mask, a, b)
    np.testing.assert_array_equal(mixed.P[mask], a.P[mask])
    np.testing.assert_array_equal(mixed.rejecting_since_s[~mask], b.rejecting_since_s[~mask])
    assert mixed.last_accepted_s is not None
    np.testing.assert_array_equal(mixed.last_accepted_s[~mask], b.last_accepted_s[~mask])


def _leaking_run(
    fp: FilterParams,
    op: dict[str, np.ndarray],
    leak: np.ndarray,
    *,
    onset_s: float,
    duration_s: float,
    seed: int,
) -> tt.Run:
    """A run at steady steam demand in which each boiler loses ``leak`` (steam-valve
    units, an offset on the steam the plant receives) from ``onset_s`` on."""
    b, steam = fp.batch, fp.am.roles.steam
    base = op["u0"][:, steam].copy()

    def faults(k: int) -> tt.InputFaults:
        f = tt.InputFaults.none(b, fp.am.m)
        f.offset[:, steam] = leak if k * tt.DT_S >= onset_s else 0.0
        return f

    return tt.simulate_fleet(
        fp, duration_s=duration_s, demand=lambda t: base, faults=faults, seed=seed, **op
    )


# --- the innovations, the API ----------------------------------------------------------


def test_innovations_are_exposed_per_signal() -> None:
    s = tt.suite("seed")
    inn = s.filtered.innovations[500]
    b = s.fp.batch
    assert inn.signals == aug.MEASURED == ("drum_pressure", "level_a", "level_b", "steam_flow")
    for a in (inn.nu, inn.S, inn.nis, inn.present, inn.accepted, inn.reacquired):
        assert a.shape == (b, len(aug.MEASURED))
    cols = [SIGNALS.index(sig) for sig in aug.MEASURED]
    np.testing.assert_array_equal(inn.present, s.run.present[500][:, cols])
    assert np.all(np.isnan(inn.nu[~inn.present])) and not np.any(inn.accepted[~inn.present])
    ok = inn.present
    np.testing.assert_allclose(inn.nis[ok], inn.nu[ok] ** 2 / inn.S[ok])
    assert np.all(inn.S[ok] > s.fp.R[:, :][ok])  # S = HPHᵀ + R + …: above R


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_batch_equals_one_boiler_at_a_time(name: str) -> None:
    """Vectorized over the fleet, each boiler's estimate is what a fleet of one computes."""
    m = MODELS[name]
    b = 3
    fp = filter_params(m, batch=b)
    op = tt.operating_point(m, b, np.random.default_rng(8))
    base = op["u0"][:, fp.am.roles.steam].copy()
    run = tt.simulate_fleet(fp, duration_s=5.0, demand=lambda t: base + 0.01, seed=9, **op)
    whole = tt.run_filter(run, fp, initial_state(fp, 0.0, op["x0"], op["u0"]))
    for j in range(b):
        one = filter_params(m, batch=1)
        part = replace(run, meas=run.meas[:, j : j + 1], present=run.present[:, j : j + 1])
        st = initial_state(one, 0.0, op["x0"][j : j + 1], op["u0"][j : j + 1])
        alone = tt.run_filter(part, one, st)
        np.testing.assert_allclose(alone.s[:, 0], whole.s[:, j], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(alone.P[:, 0], whole.P[:, j], rtol=1e-7, atol=1e-15)


def test_step_is_predict_then_inputs_then_update() -> None:
    s = tt.suite("seed")
    state = s.filtered.states[100]
    k = 101
    meas = Measurements(s.run.meas[k], s.run.present[k])
    via_step, inn = step(state, meas, s.fp, float(s.run.t_s[k]))
    manual = apply_inputs(predict(state, s.fp, float(s.run.t_s[k])), s.fp, meas)
    manual, inn2 = update(manual, s.fp, meas)
    np.testing.assert_array_equal(via_step.s, manual.s)
    np.testing.assert_array_equal(inn.nu, inn2.nu)


def test_time_runs_forward_only_and_per_boiler_times() -> None:
    fp = filter_params(SEED, batch=2)
    st = initial_state(fp, 5.0, np.ones((2, 2)), np.tile([0.6, 0.4, 0.4], (2, 1)))
    with pytest.raises(ValueError, match="backwards"):
        predict(st, fp, 4.0)
    # each boiler at its own sensor time
    later = predict(st, fp, np.array([5.1, 6.0]))
    np.testing.assert_allclose(later.t_s, [5.1, 6.0])
    leak = fp.am.n + aug.LEAK  # a random walk: its variance grows with the time predicted
    assert later.P[1, leak, leak] > later.P[0, leak, leak] > st.P[0, leak, leak]


def test_estimate_is_in_model_variables_not_z() -> None:
    """The seed filter works in z = x − J·u_eff; the estimate reports x itself."""
    fp = filter_params(SEED, batch=1)
    x0, u0 = np.array([[0.98, 1.02]]), np.array([[0.6, 0.4, 0.45]])
    est = estimate(initial_state(fp, 0.0, x0, u0), fp)
    assert est.names[:2] == ("phi_k", "phi_y") and est.names[-4:] == aug.DISTURBANCES
    np.testing.assert_allclose(est.mean[0, :2], x0[0])
    np.testing.assert_allclose(est["g_fuel"][0], 1.0)
    assert est["phi_k"][1][0] > 0
    with pytest.raises(KeyError, match="variables"):
        est["nope"]


def test_tuning_defaults_are_per_model() -> None:
    for name, tun in TUNING.items():
        fp = filter_params(MODELS[name])
        assert len(tun.prior_std) == fp.am.ns and len(tun.state_rw) == fp.am.n
        assert not tun.leak_nonnegative


# --- the derivatives the EKF and the forecaster rest on --------------------------------


def test_jacobians_match_central_differences() -> None:
    """The term table's analytic Jacobian and the outputs' complex-step one (bell_astrom:
    the seed model is linear and goes through its exact discretization instead)."""
    name = "bell_astrom"
    model = MODELS[name]
    fp = filter_params(model, batch=4)
    rng = np.random.default_rng(2)
    op = tt.operating_point(model, 4, rng)
    x = op["x0"] * (1 + 0.05 * rng.standard_normal(op["x0"].shape))
    u = np.clip(op["u0"] + 0.05 * rng.standard_normal(op["u0"].shape), 0.05, 0.95)
    coeffs = fp.am.coeffs
    dfdx, dfdu = rate_jacobians(model.definition, x, u, coeffs)
    y, dydx, dydu = output_jacobians(model, x, u)
    np.testing.assert_allclose(y, model.output_fn(x, u))
    for j in range(x.shape[1] + u.shape[1]):
        h = 1e-6 * (1.0 + abs(float((x if j < x.shape[1] else u)[0, j % x.shape[1]])))
        dx, du = np.zeros_like(x), np.zeros_like(u)
        if j < x.shape[1]:
            dx[:, j] = h
        else:
            du[:, j - x.shape[1]] = h

        up = evaluate_rates(model.definition, x + dx, u + du, coeffs)
        down = evaluate_rates(model.definition, x - dx, u - du, coeffs)
        num = (up - down) / (2 * h)
        ana = dfdx[:, :, j] if j < x.shape[1] else dfdu[:, :, j - x.shape[1]]
        np.testing.assert_allclose(ana, num, rtol=1e-6, atol=1e-8)
        num_y = (model.output_fn(x + dx, u + du) - model.output_fn(x - dx, u - du)) / (2 * h)
        ana_y = dydx[:, :, j] if j < x.shape[1] else dydu[:, :, j - x.shape[1]]
        np.testing.assert_allclose(ana_y, num_y, rtol=1e-6, atol=1e-8)


def test_expm_matches_scipy() -> None:
    rng = np.random.default_rng(4)
    M = rng.standard_normal((5, 6, 6)) * np.array([0.01, 0.3, 1.0, 3.0, 20.0])[:, None, None]
    ours = expm(M)
    for i in range(5):
        np.testing.assert_allclose(ours[i], scipy.linalg.expm(M[i]), rtol=1e-10, atol=1e-12)
    # e^X and φ₁(X) from the augmented exponential [X I; 0 0], both branches (‖X‖ ≶ 1/2)
    X = rng.standard_normal((4, 3, 3)) * np.array([1e-3, 0.05, 0.15, 2.0])[:, None, None]
    E, phi1 = expm_phi1(X)
    for i in range(4):
        aug_m = np.zeros((6, 6))
        aug_m[:3, :3], aug_m[:3, 3:] = X[i], np.eye(3)
        ref = scipy.linalg.expm(aug_m)
        np.testing.assert_allclose(E[i], ref[:3, :3], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(phi1[i], ref[:3, 3:], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_augmented_step_jacobian_matches_differences(name: str) -> None:
    """F = ∂s'/∂s and G = ∂s'/∂u of one filter step, against central differences (exact
    for the linear seed model; first order in dt for bell_astrom's RK4 step)."""
    model = MODELS[name]
    fp = filter_params(model, batch=2)
    op = tt.operating_point(model, 2, np.random.default_rng(6))
    st = initial_state(fp, 0.0, op["x0"], op["u0"])
    s = st.s + 0.01 * np.abs(st.s) * np.random.default_rng(7).standard_normal(st.s.shape)
    dt = np.full(2, 0.1)
    _, F, G = aug.step(fp.am, s, st.u, dt)
    rtol = 1e-6 if name == "seed" else 2e-3
    for j in range(fp.am.ns):
        h = 1e-6 * (1.0 + abs(float(s[0, j])))
        e = np.zeros_like(s)
        e[:, j] = h
        num = (aug.step(fp.am, s + e, st.u, dt)[0] - aug.step(fp.am, s - e, st.u, dt)[0]) / (2 * h)
        np.testing.assert_allclose(F[:, :, j], num, rtol=rtol, atol=1e-6)
    for j in range(fp.am.m):
        h = 1e-6
        e = np.zeros_like(st.u)
        e[:, j] = h
        num = (aug.step(fp.am, s, st.u + e, dt)[0] - aug.step(fp.am, s, st.u - e, dt)[0]) / (2 * h)
        np.testing.assert_allclose(G[:, :, j], num, rtol=rtol, atol=1e-6)


@pytest.mark.timeout(300)  # 25 random examples took over 120 s once at load 10
@settings(max_examples=25, deadline=None)
@given(
    data=st.data(),
    name=st.sampled_from(MODEL_NAMES),
)
def test_bad_samples_never_corrupt_the_state(data: st.DataObject, name: str) -> None:
    """Any mix of present, absent, NaN, infinite and wild samples at any forward times
    leaves every boiler's estimate finite and its covariance symmetric positive definite."""
    model = MODELS[name]
    b = 3
    fp = filter_params(model, batch=b)
    op = tt.operating_point(model, b, np.random.default_rng(0))
    state = initial_state(fp, 0.0, op["x0"], op["u0"])
    base = tt.engineering_at(model, op)
    weird = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1e6, -1e6])
    t = 0.0
    for _ in range(data.draw(st.integers(1, 6))):
        t += data.draw(st.sampled_from([0.0, 0.1, 0.5, 3.0]))
        values = base.copy()
        for _ in range(data.draw(st.integers(0, 4))):
            i, j = data.draw(st.integers(0, b - 1)), data.draw(st.integers(0, len(SIGNALS) - 1))
            values[i, j] = data.draw(weird)
        present = np.array(
            data.draw(st.lists(st.booleans(), min_size=b * 7, max_size=b * 7))
        ).reshape(b, 7)
        meas = Measurements.from_engineering(fp, values, present)
        state, inn = step(state, meas, fp, t)
        assert np.all(np.isfinite(state.s)) and np.all(np.isfinite(state.u))
        np.testing.assert_allclose(state.P, state.P.transpose(0, 2, 1), atol=1e-12)
        assert np.all(np.linalg.eigvalsh(state.P) > 0)
        assert not np.any(inn.accepted & ~inn.present)


def test_governed_valves_jitter_by_gain_times_sensor_noise() -> None:
    """kp·σ of the regulated sensor (seed: fuel kp 3 on the pressure, feed kp 4 on level_a),
    capped by the rate limit times the step (bell_astrom's fuel valve: 0.007/s)."""
    for name, expected in (
        ("seed", lambda s: [3.0 * s[0], 4.0 * s[1], 0.0]),
        ("bell_astrom", lambda s: [min(0.02 * s[0], 0.0007), 0.0, min(0.5 * s[1], 0.005)]),
    ):
        model = MODELS[name]
        plain = filter_params(model, tuning=replace(TUNING[name], governor_jitter=False))
        fp = filter_params(model)
        sigma = np.sqrt(plain.R[0])  # pressure, level_a, level_b, steam flow
        every = np.zeros((1, len(SIGNALS)))
        every[0, [SIGNALS.index(s) for s in aug.MEASURED]] = sigma
        jitter = valve_jitter_std(model, every, plain.am.dt_s)[0]
        np.testing.assert_allclose(jitter, expected(sigma), rtol=1e-12)
        extra = fp.input_var[0] - plain.input_var[0]
        np.testing.assert_allclose(extra, jitter**2 * (1 + 0.1 / 0.5), rtol=1e-12)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_compiled_updates_equal_the_numpy_reference(name: str) -> None:
    """twin_core.twin.kernels.scalar_updates against the numpy updates, step by step through
    a run with every branch: accepted samples, 30σ spikes gated, a biased level
    transmitter held off by the redundancy veto, absent and NaN samples, and a burst
    tube (a 0.3 leak) that makes boilers re-acquire, which the kernel hands back (the
    numpy update runs instead, so both agree there by construction)."""
    model = MODELS[name]
    b = 4
    fp = filter_params(model, batch=b, tuning=replace(TUNING[name], redundancy_veto=True))
    op = tt.operating_point(model, b, np.random.default_rng(8))
    leak = np.array([0.0, 0.0, 0.0, 0.3])
    run = _leaking_run(fp, op, leak, onset_s=25.0, duration_s=40.0, seed=9)
    meas, present = run.meas.copy(), run.present.copy()
    la, p = SIGNALS.index("level_a"), SIGNALS.index("drum_pressure")
    meas[120:, 1, la] += 60.0 * abs(float(fp.gain[1, la]))  # a biased transmitter
    meas[150, :, p] += 30.0 * math.sqrt(fp.R[0, 0]) / abs(float(fp.gain[0, p]))  # a spike
    meas[160, 2, la] = np.nan
    present[170:175, 0] = False
    state = initial_state(fp, 0.0, op["x0"], op["u0"])
    handed_back = gated = vetoed_runs = 0
    for k, t in enumerate(run.t_s):
        m = Measurements(meas[k], present[k])
        pred = apply_inputs(predict(state, fp, float(t)), fp, m)
        ref, inn_ref = update(pred, fp, m, engine="numpy")
        out, inn = update(pred, fp, m, engine="numba")
        handed_back += int(np.any(inn_ref.reacquired))
        gated += int(np.sum(inn_ref.present & ~inn_ref.accepted))
        vetoed_runs += int(np.sum(~np.isnan(ref.rejecting_since_s[1, 1:3])))
        for field in ("s", "P", "rejecting_since_s", "last_accepted_s"):
            np.testing.assert_allclose(
                getattr(out, field), getattr(ref, field), rtol=1e-9, atol=1e-14, err_msg=field
            )
        for field in ("nu", "S", "nis", "present", "accepted", "reacquired"):
            np.testing.assert_allclose(
                getattr(inn, field), getattr(inn_ref, field), rtol=1e-9, atol=1e-14
            )
        state = ref
    assert handed_back and gated > 20 and vetoed_runs > 50, (handed_back, gated, vetoed_runs)
    with pytest.raises(ValueError, match="unknown engine"):
        update(state, fp, Measurements(meas[0], present[0]), engine="jax")  # type: ignore[arg-type]
