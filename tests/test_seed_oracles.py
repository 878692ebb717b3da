"""The seed model against the oracles of model.md §1, and its exact discretization."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tests.conftest import scenario_doc
from twin_core.model.models import SEED
from twin_core.model.scenario import parse_scenario
from twin_core.model.simulate import simulate

P = dict(SEED.param_set().values)


def open_loop(
    duration: float, dt: float, initial: dict[str, float], **inputs: dict[str, Any]
) -> Any:
    doc = {
        "name": "oracle",
        "model": "seed",
        "duration_s": duration,
        "dt_s": dt,
        "initial": initial,
        "inputs": {
            "mu_g": {"kind": "constant", "value": 0.0},
            "mu_v": {"kind": "constant", "value": 0.0},
            "mu_p": {"kind": "constant", "value": 0.0},
            **inputs,
        },
    }
    return simulate(parse_scenario(doc))


def test_pressure_is_a_first_order_lag_with_time_constant_ta1_over_k_and_gain_1_over_k() -> None:
    tr = open_loop(300, 0.05, {"phi_k": 0.0}, mu_g={"kind": "constant", "value": 1.0})
    tau, gain = P["ta1"] / P["k"], 1.0 / P["k"]
    expected = gain * (1.0 - np.exp(-tr.time_s / tau))
    # mu_v = mu_p = 0, so (1) is a pure lag; exact discretization matches to round-off
    np.testing.assert_allclose(tr["phi_k"][:, 0], expected, atol=1e-12)
    assert tr.at(tau, "phi_k") == pytest.approx(gain * (1 - np.exp(-1)), abs=1e-12)


def test_level_is_a_pure_integrator_with_slope_imbalance_over_ta2() -> None:
    mu_v = 0.3
    mu_g = P["k"] - P["a1"] * mu_v  # holds phi_k at 1
    tr = open_loop(
        100,
        0.1,
        {"phi_k": 1.0, "phi_y": 1.0},
        mu_g={"kind": "constant", "value": mu_g},
        mu_v={"kind": "constant", "value": mu_v},
    )
    slope = (mu_v - P["b1"] * 1.0 - P["b3"] * 0.0) / P["ta2"]
    np.testing.assert_allclose(tr["phi_k"][:, 0], 1.0, atol=1e-12)
    np.testing.assert_allclose(tr["phi_y"][:, 0], 1.0 + slope * tr.time_s, atol=1e-10)


@pytest.mark.parametrize("name", ["paper", "load_step_up", "load_step_down"])
def test_closed_loop_settles_at_the_steady_state_valve_positions(name: str) -> None:
    tr = simulate(parse_scenario(scenario_doc(name)))
    t_end = 199.0 if name == "paper" else tr.time_s[-1]
    mu_p = tr.at(t_end, "mu_p")
    mu_v = P["b1"] + P["b3"] * mu_p
    mu_g = P["k"] - P["a1"] * mu_v + P["a2"] * mu_p
    assert tr.at(t_end, "phi_k") == pytest.approx(1.0, abs=1e-3)
    assert tr.at(t_end, "phi_y") == pytest.approx(1.0, abs=1e-3)
    assert tr.at(t_end, "mu_v") == pytest.approx(mu_v, abs=1e-3)
    assert tr.at(t_end, "mu_g") == pytest.approx(mu_g, abs=1e-3)


JUMP_K = -P["a3"] / P["ta1"]
JUMP_Y = (P["b2"] * P["a3"] / P["ta1"] - P["b4"]) / P["ta2"]


@pytest.mark.parametrize("amplitude", [0.5, -0.25])
def test_open_loop_jumps_at_a_steam_valve_step_equal_the_formulas_for_any_dt(
    amplitude: float,
) -> None:
    step = {"kind": "step", "at_s": 10.0, "before": 0.3, "after": 0.3 + amplitude}
    runs = [
        open_loop(
            20,
            dt,
            {"phi_k": 1.0, "phi_y": 1.0},
            mu_g={"kind": "constant", "value": 0.5},
            mu_v={"kind": "constant", "value": 0.4},
            mu_p=step,
        )
        for dt in (0.5, 0.1, 0.01)
    ]
    for tr in runs:
        k = int(np.argmin(np.abs(tr.time_s - 10.0)))
        dt = tr.time_s[1]
        # the jump itself, less the smooth motion over the step before it
        before_k = tr["phi_k"][k - 1, 0] + (tr["phi_k"][k - 1, 0] - tr["phi_k"][k - 2, 0])
        before_y = tr["phi_y"][k - 1, 0] + (tr["phi_y"][k - 1, 0] - tr["phi_y"][k - 2, 0])
        assert tr["phi_k"][k, 0] - before_k == pytest.approx(JUMP_K * amplitude, abs=1e-3 * dt)
        assert tr["phi_y"][k, 0] - before_y == pytest.approx(JUMP_Y * amplitude, abs=1e-3 * dt)
    # the whole solution does not depend on dt: same values at the common grid (0.5 s)
    coarse = runs[0]
    for fine in runs[1:]:
        stride = round(0.5 / fine.time_s[1])
        np.testing.assert_allclose(fine.values[::stride], coarse.values, atol=1e-11)


@pytest.mark.parametrize("dt", [0.001, 0.01, 0.05])
def test_closed_loop_jump_at_the_paper_pulse_is_the_formula(dt: float) -> None:
    tr = simulate(parse_scenario(scenario_doc("paper", dt_s=dt)))
    k = int(np.argmin(np.abs(tr.time_s - 200.0)))
    for name, jump in (("phi_k", JUMP_K * 0.5), ("phi_y", JUMP_Y * 0.5)):
        d = tr[name][k, 0] - tr[name][k - 1, 0]
        slope = (tr[name][k - 1, 0] - tr[name][k - 2, 0]) / dt
        assert d == pytest.approx(jump, abs=abs(slope) * dt + 1e-9)
    # falls back by the same amount at the pulse's end
    k_end = int(np.argmin(np.abs(tr.time_s - 250.0)))
    d_end = tr["phi_k"][k_end, 0] - tr["phi_k"][k_end - 1, 0]
    assert d_end == pytest.approx(-JUMP_K * 0.5, abs=0.05 * abs(JUMP_K))


def _smooth_mu_p(t: float) -> tuple[float, float]:
    """0 → 0.5 over [10, 14] s with continuous first derivative; (value, d/dt)."""
    s = min(max((t - 10.0) / 4.0, 0.0), 1.0)
    return 0.5 * (3 * s**2 - 2 * s**3), 0.5 * (6 * s - 6 * s**2) / 4.0


def _reference(times: np.ndarray) -> np.ndarray:
    """Equations (1) and (2) as written, with dμP/dt analytic and dφK/dt from (1)."""
    mu_g, mu_v = 0.5, 0.4

    def f(t: float, x: np.ndarray) -> list[float]:
        mu_p, dmu_p = _smooth_mu_p(t)
        dphi_k = (mu_g + P["a1"] * mu_v - P["a2"] * mu_p - P["a3"] * dmu_p - P["k"] * x[0]) / P[
            "ta1"
        ]
        dphi_y = (mu_v - P["b1"] * x[0] - P["b2"] * dphi_k - P["b3"] * mu_p - P["b4"] * dmu_p) / P[
            "ta2"
        ]
        return [dphi_k, dphi_y]

    sol = solve_ivp(
        f, (0, times[-1]), [1.0, 1.0], t_eval=times, rtol=1e-11, atol=1e-12, max_step=0.05
    )
    return np.asarray(sol.y.T)


def test_exact_discretization_agrees_with_a_fine_reference_integration() -> None:
    times = np.arange(0, 40.0001, 0.01)
    table = {"kind": "table", "times_s": list(times), "values": [_smooth_mu_p(t)[0] for t in times]}
    ref = _reference(np.array([5.0, 12.0, 20.0, 40.0]))
    errors = []
    for dt in (0.02, 0.01):
        tr = open_loop(
            40,
            dt,
            {"phi_k": 1.0, "phi_y": 1.0},
            mu_g={"kind": "constant", "value": 0.5},
            mu_v={"kind": "constant", "value": 0.4},
            mu_p=table,
        )
        got = np.array([[tr.at(t, "phi_k"), tr.at(t, "phi_y")] for t in (5.0, 12.0, 20.0, 40.0)])
        errors.append(np.abs(got - ref).max())
    # exact for held inputs; the only error is holding a smooth input over each step: O(dt)
    assert errors[1] < 2e-3
    assert errors[1] < 0.6 * errors[0]


def test_compiled_and_numpy_engines_agree() -> None:
    for name in ("paper", "load_step_up", "fuel_trip"):
        s = parse_scenario(scenario_doc(name, duration_s=210.0 if name == "fuel_trip" else 260.0))
        a = simulate(s, engine="numba")
        b = simulate(s, engine="numpy")
        np.testing.assert_allclose(a.values, b.values, atol=1e-11)


def test_a_batch_of_boilers_is_the_same_as_each_boiler_alone() -> None:
    s = parse_scenario(scenario_doc("paper", duration_s=260.0))
    ta1 = np.array([20.0, 30.0, 45.0])
    fleet = simulate(s, batch=3, params={"ta1": ta1})
    for i, v in enumerate(ta1):
        alone = simulate(parse_scenario(scenario_doc("paper", duration_s=260.0, params={"ta1": v})))
        np.testing.assert_allclose(fleet.values[:, i, :], alone.values[:, 0, :], atol=1e-12)


def test_steam_demand_pulse_gives_a_pressure_dip_and_a_short_swell_then_a_fall() -> None:
    tr = simulate(parse_scenario(scenario_doc("load_step_up")))
    after = (tr.time_s >= 100) & (tr.time_s < 160)
    phi_y = tr["phi_y"][after, 0]
    assert tr["phi_k"][after, 0].min() < 0.97  # pressure dips
    assert phi_y[:200].max() > 1.0  # swell at once
    assert phi_y.min() < 0.97  # then the level falls


def test_exact_discretization_matches_a_tight_integration_of_the_coupled_z_form() -> None:
    """Piecewise-constant inputs, so the exact step must agree to integration tolerance.

    z-form derived by hand (not by twin_core.model.discretize):
        Ta1·ż1 = μG + a1·μV − a2·μP − k·φK,      φK = z1 − a3·μP/Ta1
        Ta2·ż2 = μV − b1·φK − b3·μP,             φY = z2 − (b2·φK + b4·μP)/Ta2
    The level couples to the pressure through b1 and b2, which the pure lag test misses.
    """
    mu_g, mu_v = 0.45, 0.35
    edges = [(0.0, 7.0, 0.2), (7.0, 19.0, 0.7), (19.0, 30.0, 0.1)]  # μP held on each

    def phi(z: np.ndarray, mu_p: float) -> tuple[float, float]:
        phi_k = z[0] - P["a3"] * mu_p / P["ta1"]
        return phi_k, z[1] - (P["b2"] * phi_k + P["b4"] * mu_p) / P["ta2"]

    z = np.array([0.8 + P["a3"] * 0.2 / P["ta1"], 0.0])
    z[1] = 1.1 + (P["b2"] * 0.8 + P["b4"] * 0.2) / P["ta2"]  # φK = 0.8, φY = 1.1 at t = 0
    ref: dict[float, tuple[float, float]] = {}
    for t0, t1, mu_p in edges:

        def f(t: float, zz: np.ndarray, mu_p: float = mu_p) -> list[float]:
            phi_k, _ = phi(zz, mu_p)
            return [
                (mu_g + P["a1"] * mu_v - P["a2"] * mu_p - P["k"] * phi_k) / P["ta1"],
                (mu_v - P["b1"] * phi_k - P["b3"] * mu_p) / P["ta2"],
            ]

        ts = np.arange(t0, t1 + 1e-9, 0.5)
        sol = solve_ivp(f, (t0, t1), z, t_eval=ts, rtol=1e-12, atol=1e-13, method="DOP853")
        for t, zz in zip(sol.t[:-1], sol.y.T[:-1], strict=True):
            ref[round(float(t), 6)] = phi(zz, mu_p)
        z = sol.y[:, -1]
    ref[30.0] = phi(z, edges[-1][2])
    table = {
        "kind": "table",
        "times_s": [0.0, 7.0, 19.0],
        "values": [0.2, 0.7, 0.1],
        "interpolation": "previous",
    }
    for dt in (0.5, 0.1):
        tr = open_loop(
            30,
            dt,
            {"phi_k": 0.8, "phi_y": 1.1},
            mu_g={"kind": "constant", "value": mu_g},
            mu_v={"kind": "constant", "value": mu_v},
            mu_p=table,
        )
        for t, (phi_k, phi_y) in ref.items():
            assert tr.at(t, "phi_k") == pytest.approx(phi_k, abs=1e-9)
            assert tr.at(t, "phi_y") == pytest.approx(phi_y, abs=1e-9)
