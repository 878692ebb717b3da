"""The benchmark's peer implementations (bench/peers.py) agree with each other and with
the model's oracles (docs/model.md section 1) on the paper scenario.

Error budget behind the tolerances (measured values in comments):
- The fuel governor leaves saturation at t ≈ 22.6 s, where the clamping anti-windup
  switches dI_G/dt from 0 to Ki·e ≈ 0.08/3. A fixed-step RK4 step containing that switch
  integrates the jump with the stage weights (1/6, 2/6, 2/6, 1/6) instead of the exact
  fraction of the step, an error of at most Ki·e·dt/3 ≈ 9e-5 in I_G at dt = 0.01 s. It is
  a one-off, first-order error, so RK4 here is *not* fourth order overall: its φK error
  goes 4e-5, 8e-6, 1.6e-6, 6.5e-6, 5.6e-7 at dt = 0.05, 0.02, 0.01, 0.005, 0.001 (it
  depends on where the switch falls in its step). About 1/4 of the I_G error reaches
  φK, so the worst case at dt = 0.01 s is ≈ 2.2e-5: tolerance 3e-5 (measured 1.6e-6).
  Away from the switch RK4's error is O(dt^4) ≈ 1e-10.
- solve_ivp (RK45) at rtol 1e-8 is 2.3e-9 from the DOP853 rtol-1e-11 reference, which
  itself moves by < 1e-8 between rtol 1e-9 and 1e-11: tolerance 1e-7.
- PySD integrates with explicit Euler (checked step by step to 1e-13): global error
  about C·dt with C ≈ 6e-3 for φK here (6.8e-4 at dt = 0.1 s, 5.4e-5 at 0.01 s, 6.3e-6
  at 0.001 s; the anti-windup switch adds its own first-order, position-dependent part).
- At t = 199 s the loop has not fully settled: the fuel loop's slowest pole is the root
  of 30·s² + (k + Kp)·s + Ki = 0, s ≈ −0.031 1/s, leaving |φK − 1| ≈ 5e-4: tolerance 1e-3.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.integrate import solve_ivp

# bench/ is not an installed package: put the repository root on the path.
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from bench import peers  # noqa: E402

P = peers.NOMINAL
AMP = P["mu_p_amp"]
DPHI_K = -P["a3"] * AMP / P["Ta1"]  # φK jump at the pulse start
DPHI_Y = (P["b2"] * P["a3"] / P["Ta1"] - P["b4"]) * AMP / P["Ta2"]  # φY jump


@pytest.fixture(scope="module")
def rk4() -> peers.Result:
    # Two boilers: nominal, and one with a smaller pulse (per-boiler parameter array).
    return peers.rk4_fleet(2, 0.01, params={"mu_p_amp": np.array([AMP, 0.3])})


@pytest.fixture(scope="module")
def ivp() -> peers.Result:
    return peers.solve_ivp_fleet(
        2, rtol=1e-8, atol=1e-10, params={"mu_p_amp": np.array([AMP, 0.3])}
    )


def _at(res: peers.Result, name: str, t: float, b: int = 0) -> float:
    i = int(np.argmin(np.abs(res["t_s"] - t)))
    assert abs(res["t_s"][i] - t) < 1e-9
    return float(res[name][i, b])


def test_z_coordinates_reproduce_the_original_equations() -> None:
    """With a smooth μP(t), equations (1), (2) with their dμP/dt terms, integrated in φ,
    give the same φ as the derivative-free z-system of the peers."""
    w = 0.05

    def mu_p(t: float) -> float:
        return 0.3 + 0.2 * math.sin(w * t)

    def dmu_p(t: float) -> float:
        return 0.2 * w * math.cos(w * t)

    p1 = {n: np.array([v]) for n, v in P.items()}

    def governors(phi_k: float, phi_y: float, i_g: float, i_v: float) -> list[float]:
        e_g, e_v = 1.0 - phi_k, 1.0 - phi_y
        u_g, u_v = P["Kp_g"] * e_g + i_g, P["Kp_v"] * e_v + i_v
        hold_g = (u_g > 1 and e_g > 0) or (u_g < 0 and e_g < 0)
        hold_v = (u_v > 1 and e_v > 0) or (u_v < 0 and e_v < 0)
        return [
            min(1.0, max(0.0, u_g)),
            min(1.0, max(0.0, u_v)),
            0.0 if hold_g else P["Ki_g"] * e_g,
            0.0 if hold_v else P["Ki_v"] * e_v,
        ]

    def original(t: float, x: NDArray[np.float64]) -> list[float]:
        phi_k, phi_y, i_g, i_v = x
        mu_g, mu_v, di_g, di_v = governors(phi_k, phi_y, i_g, i_v)
        m, dm = mu_p(t), dmu_p(t)
        # (1) Ta1·dφK/dt = μG + a1·μV − a2·μP − a3·dμP/dt − k·φK
        dphi_k = (mu_g + P["a1"] * mu_v - P["a2"] * m - P["a3"] * dm - P["k"] * phi_k) / P["Ta1"]
        # (2) Ta2·dφY/dt = μV − b1·φK − b2·dφK/dt − b3·μP − b4·dμP/dt
        dphi_y = (mu_v - P["b1"] * phi_k - P["b2"] * dphi_k - P["b3"] * m - P["b4"] * dm) / P["Ta2"]
        return [dphi_k, dphi_y, di_g, di_v]

    def zsys(t: float, y: NDArray[np.float64]) -> list[float]:
        z1, z2, i_g, i_v = (np.array([v]) for v in y)
        d = peers._closed_loop(z1, z2, i_g, i_v, np.array([mu_p(t)]), p1)[4:]
        return [float(v[0]) for v in d]

    t_eval = np.linspace(0.0, 150.0, 301)
    x0 = [0.5, 0.9, 0.0, 0.0]
    m0 = mu_p(0.0)
    y0 = [x0[0] + P["a3"] * m0 / P["Ta1"], x0[1] + (P["b2"] * x0[0] + P["b4"] * m0) / P["Ta2"]]
    kw = {"t_eval": t_eval, "rtol": 1e-10, "atol": 1e-12, "method": "DOP853"}
    a = solve_ivp(original, (0.0, 150.0), x0, **kw)
    z = solve_ivp(zsys, (0.0, 150.0), [*y0, 0.0, 0.0], **kw)
    m = np.array([mu_p(t) for t in t_eval])
    phi_k = z.y[0] - P["a3"] * m / P["Ta1"]
    phi_y = z.y[1] - (P["b2"] * phi_k + P["b4"] * m) / P["Ta2"]
    np.testing.assert_allclose(phi_k, a.y[0], atol=1e-8)
    np.testing.assert_allclose(phi_y, a.y[1], atol=1e-8)


def test_rk4_agrees_with_solve_ivp(rk4: peers.Result, ivp: peers.Result) -> None:
    np.testing.assert_allclose(rk4["t_s"], ivp["t_s"], atol=1e-9)
    for name, tol in (("phi_k", 3e-5), ("phi_y", 3e-5), ("mu_g", 1e-4), ("mu_v", 1e-4)):
        assert np.abs(rk4[name] - ivp[name]).max() < tol, name
    np.testing.assert_array_equal(rk4["mu_p"], ivp["mu_p"])


def test_solve_ivp_agrees_with_reference(ivp: peers.Result) -> None:
    ref = peers.reference_fine(ivp["t_s"][::10])
    for name in ("phi_k", "phi_y", "mu_g", "mu_v"):
        assert np.abs(ivp[name][::10, 0] - ref[name]).max() < 1e-7, name


def test_steady_state_before_the_pulse(rk4: peers.Result) -> None:
    mu_v_ss = P["b1"]  # b1 + b3·μP with μP = 0
    mu_g_ss = P["k"] - P["a1"] * mu_v_ss  # k − a1·μV + a2·μP
    assert mu_g_ss == pytest.approx(0.48)
    for b in (0, 1):
        assert _at(rk4, "phi_k", 199.0, b) == pytest.approx(1.0, abs=1e-3)
        assert _at(rk4, "phi_y", 199.0, b) == pytest.approx(1.0, abs=1e-3)
        assert _at(rk4, "mu_v", 199.0, b) == pytest.approx(mu_v_ss, abs=1e-3)
        assert _at(rk4, "mu_g", 199.0, b) == pytest.approx(mu_g_ss, abs=1e-3)


def _jump(res: peers.Result, name: str, t_edge: float, b: int) -> float:
    """φ(t_e) − φ(t_e−), the left limit extrapolated linearly from the two samples before
    the edge (error O(dt²·φ''), < 1e-8 here)."""
    i = int(np.argmin(np.abs(res["t_s"] - t_edge)))
    y = res[name][:, b]
    return float(y[i] - (2.0 * y[i - 1] - y[i - 2]))


@pytest.mark.parametrize("b, amp", [(0, AMP), (1, 0.3)])
def test_jumps_at_the_pulse_edges(rk4: peers.Result, ivp: peers.Result, b: int, amp: float) -> None:
    scale = amp / AMP
    for res in (rk4, ivp):
        for t_edge, sign in ((200.0, 1.0), (250.0, -1.0)):
            assert _jump(res, "phi_k", t_edge, b) == pytest.approx(sign * scale * DPHI_K, abs=1e-7)
            assert _jump(res, "phi_y", t_edge, b) == pytest.approx(sign * scale * DPHI_Y, abs=1e-7)
        assert _at(res, "mu_p", 200.0, b) == amp
        assert _at(res, "mu_p", 249.99, b) == amp
        assert _at(res, "mu_p", 250.0, b) == 0.0


def test_recording_every_k_steps_matches_full_record(rk4: peers.Result) -> None:
    sparse = peers.rk4_fleet(1, 0.01, duration=30.0, record_every=7)
    full = {k: v[:3001] for k, v in rk4.items()}
    idx = np.r_[np.arange(0, 3001, 7), 3000]
    np.testing.assert_allclose(sparse["t_s"], full["t_s"][idx])
    np.testing.assert_array_equal(sparse["phi_k"][:, 0], full["phi_k"][idx, 0])


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="multiple of dt"):
        peers.rk4_fleet(1, 0.03, duration=400.0)
    with pytest.raises(ValueError, match="shape"):
        peers.rk4_fleet(3, 0.1, duration=1.0, params={"k": np.ones(2)})
    with pytest.raises(KeyError):
        peers.solve_ivp_fleet(1, duration=1.0, params={"kappa": 1.0})


def test_pysd_is_explicit_euler_on_the_same_equations() -> None:
    pytest.importorskip("pysd")
    model, load_s = peers.load_pysd_model()
    assert load_s > 0.0
    dt = 0.1
    out, _, run_s = peers.pysd_paper(dt, model=model)
    assert run_s > 0.0
    assert out["t_s"].size == round(400.0 / dt) + 1
    # The half-step guards give exact pulse edges despite PySD's accumulated Time.
    on = out["mu_p"][:, 0] > 0.0
    assert on.sum() == round(50.0 / dt)
    assert out["t_s"][on][0] == pytest.approx(200.0)
    # Every PySD step is x[i+1] = x[i] + dt·f(x[i]) with the peers' right-hand side.
    x = np.stack([out[n][:, 0] for n in ("z1", "z2", "i_g", "i_v")])
    p1 = {n: np.array(v) for n, v in P.items()}
    f = np.stack(peers._closed_loop(x[0], x[1], x[2], x[3], out["mu_p"][:, 0], p1)[4:])
    np.testing.assert_allclose(x[:, 1:], x[:, :-1] + dt * f[:, :-1], rtol=0, atol=1e-13)
    # Hence first-order accuracy: global error C·dt with C ≈ 7e-3 (measured 6.8e-4).
    tt = np.arange(0.0, 400.0 + 1e-9, 0.5)
    ref = peers.reference_fine(tt)
    for name in ("phi_k", "phi_y"):
        err = np.abs(peers.sample_at(out["t_s"], out[name][:, 0], tt) - ref[name]).max()
        assert err < 2e-3, name
    i0 = int(np.argmax(on))
    assert out["phi_k"][i0, 0] - out["phi_k"][i0 - 1, 0] == pytest.approx(DPHI_K, abs=1e-4)
