"""Peer implementations of the seed boiler closed loop, for the simulation benchmark.

These are deliberately *independent* of ``twin_core``: the benchmark compares the
project's engine against what a user without it would write (plain numpy RK4, scipy's
``solve_ivp`` one boiler at a time, a Vensim model run by PySD), plus a tight-tolerance
reference for accuracy figures.

The system (docs/model.md section 1, nominal parameters, an assumption):

    Ta1 · dφK/dt = μG + a1·μV − a2·μP − a3·dμP/dt − k·φK              (1)
    Ta2 · dφY/dt = μV − b1·φK − b2·dφK/dt − b3·μP − b4·dμP/dt          (2)

closed by two PI governors, u = Kp·e + I, dI/dt = Ki·e (I is the integral *term*, in
valve units), μ = clip(u, 0, 1), with clamping anti-windup: dI/dt = 0 while u is beyond a
limit and the error e pushes it further out (u > 1 and e > 0, or u < 0 and e < 0).
Fuel: e_G = 1 − φK, Kp = 3.0, Ki = 0.08 1/s. Feed: e_V = 1 − φY, Kp = 4.0, Ki = 0.2 1/s.

Removing the derivative terms. Let

    z1 = φK + a3·μP/Ta1
    z2 = φY + (b2·φK + b4·μP)/Ta2

Then dz1/dt = dφK/dt + (a3/Ta1)·dμP/dt, and by (1) the a3·dμP/dt terms cancel:

    Ta1 · dz1/dt = μG + a1·μV − a2·μP − k·φK                           (1')

and dz2/dt = dφY/dt + (b2·dφK/dt + b4·dμP/dt)/Ta2, and by (2) the b2·dφK/dt and
b4·dμP/dt terms cancel:

    Ta2 · dz2/dt = μV − b1·φK − b3·μP                                   (2')

The right-hand sides of (1') and (2') are bounded (μ's are clipped), so z1, z2 are
continuous through a step of μP; only the recovered

    φK = z1 − a3·μP/Ta1,    φY = z2 − (b2·φK + b4·μP)/Ta2

jump. At a step of size A: ΔφK = −a3·A/Ta1 and ΔφY = −(b2·ΔφK + b4·A)/Ta2 =
(b2·a3/Ta1 − b4)·A/Ta2, the impulse responses stated in model.md. Checked numerically in
tests/test_bench_peers.py.

Conventions shared by every peer here:
- μP is right-continuous: at a pulse edge t_e the reported value and the recovered φ are
  the ones *after* the step (μP(200) = amplitude, μP(250) = 0).
- Results are ``dict[str, ndarray]``: ``t_s`` of shape (m,), and signals of shape
  (m, n_boilers): ``phi_k, phi_y, mu_g, mu_v, mu_p, z1, z2, i_g, i_v``.
- ``params`` is an optional mapping overriding :data:`NOMINAL`; each value a float or an
  array of shape (n_boilers,).
"""

from __future__ import annotations

import atexit
import contextlib
import itertools
import shutil
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

FloatArray = NDArray[np.float64]
Result = dict[str, FloatArray]
ParamsLike = Mapping[str, ArrayLike] | None

#: Nominal parameter set of model.md section 1 (an assumption, not published values),
#: the governor gains, and the paper scenario's pulse amplitude and initial state.
NOMINAL: dict[str, float] = {
    "Ta1": 30.0,  # s
    "Ta2": 20.0,  # s
    "k": 0.5,
    "a1": 0.2,
    "a2": 0.8,
    "a3": 2.0,  # s
    "b1": 0.1,
    "b2": 10.0,  # s
    "b3": 0.8,
    "b4": 0.2,  # s
    "Kp_g": 3.0,
    "Ki_g": 0.08,  # 1/s
    "Kp_v": 4.0,
    "Ki_v": 0.2,  # 1/s
    "mu_p_amp": 0.5,  # steam-valve pulse amplitude (not published; assumed)
    "phi_k0": 0.0,
    "phi_y0": 0.9999,
}

PULSE_ON_S = 200.0
PULSE_OFF_S = 250.0
PAPER_DURATION_S = 400.0
MU_MIN, MU_MAX = 0.0, 1.0  # valve position limits

#: Output signals (besides ``t_s``) of every peer that reports a full trajectory.
SIGNALS: tuple[str, ...] = ("phi_k", "phi_y", "mu_g", "mu_v", "mu_p", "z1", "z2", "i_g", "i_v")

SEED_MODEL_MDL = Path(__file__).with_name("seed_model.mdl")


# --------------------------------------------------------------------------- parameters


def resolve_params(params: ParamsLike, n_boilers: int) -> dict[str, FloatArray]:
    """Nominal values overridden by ``params``, each broadcast to shape (n_boilers,)."""
    if n_boilers < 1:
        raise ValueError(f"n_boilers must be >= 1, got {n_boilers}")
    given = dict(params or {})
    unknown = set(given) - set(NOMINAL)
    if unknown:
        raise KeyError(f"unknown parameter(s) {sorted(unknown)}; known: {sorted(NOMINAL)}")
    out: dict[str, FloatArray] = {}
    for name, default in NOMINAL.items():
        value = np.asarray(given.get(name, default), dtype=np.float64)
        if value.ndim > 1 or (value.ndim == 1 and value.shape != (n_boilers,)):
            raise ValueError(f"parameter {name!r}: shape {value.shape}, want () or ({n_boilers},)")
        out[name] = np.broadcast_to(value, (n_boilers,)).copy()
    for name in ("Ta1", "Ta2"):
        if np.any(out[name] <= 0.0):
            raise ValueError(f"{name} must be > 0")
    return out


def _segments(duration: float) -> list[tuple[float, float, bool]]:
    """(t0, t1, pulse_on) intervals of constant μP covering [0, duration]."""
    edges = [0.0, *(e for e in (PULSE_ON_S, PULSE_OFF_S) if 0.0 < e < duration), duration]
    return [(t0, t1, PULSE_ON_S <= t0 < PULSE_OFF_S) for t0, t1 in itertools.pairwise(edges)]


def _initial_state(p: Mapping[str, FloatArray]) -> tuple[FloatArray, ...]:
    """(z1, z2, I_G, I_V) at t = 0 (μP(0) follows the right-continuous convention)."""
    mu_p0 = p["mu_p_amp"] * float(PULSE_ON_S <= 0.0 < PULSE_OFF_S)
    # z1 = φK + a3·μP/Ta1 ; z2 = φY + (b2·φK + b4·μP)/Ta2 ; governor integrators start at 0
    z1 = p["phi_k0"] + p["a3"] * mu_p0 / p["Ta1"]
    z2 = p["phi_y0"] + (p["b2"] * p["phi_k0"] + p["b4"] * mu_p0) / p["Ta2"]
    return z1, z2, np.zeros_like(z1), np.zeros_like(z1)


# --------------------------------------------------------------------------- vectorised RHS


def _closed_loop(
    z1: FloatArray,
    z2: FloatArray,
    i_g: FloatArray,
    i_v: FloatArray,
    mu_p: FloatArray,
    p: Mapping[str, FloatArray],
) -> tuple[FloatArray, ...]:
    """Outputs and state derivatives of the closed loop, batched over boilers.

    Returns (phi_k, phi_y, mu_g, mu_v, dz1, dz2, di_g, di_v).
    """
    # φK = z1 − a3·μP/Ta1 ; φY = z2 − (b2·φK + b4·μP)/Ta2
    phi_k = z1 - p["a3"] * mu_p / p["Ta1"]
    phi_y = z2 - (p["b2"] * phi_k + p["b4"] * mu_p) / p["Ta2"]
    # PI: u = Kp·e + I, μ = clip(u, 0, 1), dI/dt = Ki·e unless saturated the way e pushes
    e_g = 1.0 - phi_k
    u_g = p["Kp_g"] * e_g + i_g
    mu_g = np.clip(u_g, MU_MIN, MU_MAX)
    hold_g = ((u_g > MU_MAX) & (e_g > 0.0)) | ((u_g < MU_MIN) & (e_g < 0.0))
    di_g = np.where(hold_g, 0.0, p["Ki_g"] * e_g)
    e_v = 1.0 - phi_y
    u_v = p["Kp_v"] * e_v + i_v
    mu_v = np.clip(u_v, MU_MIN, MU_MAX)
    hold_v = ((u_v > MU_MAX) & (e_v > 0.0)) | ((u_v < MU_MIN) & (e_v < 0.0))
    di_v = np.where(hold_v, 0.0, p["Ki_v"] * e_v)
    # (1') Ta1·dz1/dt = μG + a1·μV − a2·μP − k·φK
    dz1 = (mu_g + p["a1"] * mu_v - p["a2"] * mu_p - p["k"] * phi_k) / p["Ta1"]
    # (2') Ta2·dz2/dt = μV − b1·φK − b3·μP
    dz2 = (mu_v - p["b1"] * phi_k - p["b3"] * mu_p) / p["Ta2"]
    return phi_k, phi_y, mu_g, mu_v, dz1, dz2, di_g, di_v


# --------------------------------------------------------------------------- peer 1: RK4


def _steps_on_grid(t: float, dt: float, what: str) -> int:
    n = round(t / dt)
    if abs(n * dt - t) > 1e-9 * max(1.0, abs(t)):
        raise ValueError(f"{what} = {t} s is not a multiple of dt = {dt} s")
    return n


class _Rk4Coeffs:
    """Per-boiler coefficient arrays (n,) folded once for the RK4 kernel, plus the
    μP-dependent offsets for the two values μP takes (pulse off, pulse on)."""

    def __init__(self, p: Mapping[str, FloatArray]) -> None:
        self.b2_ta2 = p["b2"] / p["Ta2"]
        self.kp_g, self.ki_g, self.kp_v, self.ki_v = p["Kp_g"], p["Ki_g"], p["Kp_v"], p["Ki_v"]
        self.a1, self.k, self.b1 = p["a1"], p["k"], p["b1"]
        self.inv_ta1, self.inv_ta2 = 1.0 / p["Ta1"], 1.0 / p["Ta2"]
        # For μP in {0, amplitude}: (μP, a3·μP/Ta1, b4·μP/Ta2, −a2·μP, −b3·μP)
        self.offsets = [
            (mu, p["a3"] * mu / p["Ta1"], p["b4"] * mu / p["Ta2"], -p["a2"] * mu, -p["b3"] * mu)
            for mu in (np.zeros_like(p["mu_p_amp"]), p["mu_p_amp"])
        ]


def _rk4_rhs(
    x: FloatArray, c: _Rk4Coeffs, off: tuple[FloatArray, ...]
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Same closed loop as :func:`_closed_loop`, on a stacked state x = (z1, z2, I_G, I_V)
    of shape (4, n), with μP folded into ``off``. Returns (dx, phi_k, phi_y, mu_g, mu_v)."""
    _, ck, cy, c1, c2 = off
    phi_k = x[0] - ck  # φK = z1 − a3·μP/Ta1
    phi_y = x[1] - c.b2_ta2 * phi_k - cy  # φY = z2 − (b2·φK + b4·μP)/Ta2
    e_g = 1.0 - phi_k
    u_g = c.kp_g * e_g + x[2]
    mu_g = np.minimum(np.maximum(u_g, MU_MIN), MU_MAX)
    e_v = 1.0 - phi_y
    u_v = c.kp_v * e_v + x[3]
    mu_v = np.minimum(np.maximum(u_v, MU_MIN), MU_MAX)
    dx = np.empty_like(x)
    # (1') Ta1·dz1/dt = μG + a1·μV − a2·μP − k·φK ; (2') Ta2·dz2/dt = μV − b1·φK − b3·μP
    dx[0] = (mu_g + c.a1 * mu_v + c1 - c.k * phi_k) * c.inv_ta1
    dx[1] = (mu_v - c.b1 * phi_k + c2) * c.inv_ta2
    # clamping anti-windup: hold while the clipped-off excess u − μ has the sign of e
    # (u > 1 with e > 0, or u < 0 with e < 0)
    dx[2] = np.where((u_g - mu_g) * e_g > 0.0, 0.0, c.ki_g * e_g)
    dx[3] = np.where((u_v - mu_v) * e_v > 0.0, 0.0, c.ki_v * e_v)
    return dx, phi_k, phi_y, mu_g, mu_v


def rk4_fleet(
    n_boilers: int,
    dt: float,
    duration: float = PAPER_DURATION_S,
    params: ParamsLike = None,
    *,
    record_every: int = 1,
) -> Result:
    """Classic fixed-step RK4 on (z1, z2, I_G, I_V), numpy-vectorised over the fleet.

    Python loop over time steps. μP is constant over each step; the pulse edges (200 s,
    250 s, when inside the run) and ``duration`` must be multiples of ``dt``. Samples are
    kept every ``record_every`` steps (plus the final one) to bound memory for big fleets.
    """
    if dt <= 0.0 or record_every < 1:
        raise ValueError("need dt > 0 and record_every >= 1")
    p = resolve_params(params, n_boilers)
    n_steps = _steps_on_grid(duration, dt, "duration")
    i_on = _steps_on_grid(PULSE_ON_S, dt, "pulse start") if duration > PULSE_ON_S else n_steps + 1
    i_off = _steps_on_grid(PULSE_OFF_S, dt, "pulse end") if duration > PULSE_OFF_S else n_steps + 1
    c = _Rk4Coeffs(p)

    rec_idx = np.unique(np.r_[np.arange(0, n_steps + 1, record_every), n_steps])
    out: Result = {name: np.empty((rec_idx.size, n_boilers)) for name in SIGNALS}
    x = np.stack(_initial_state(p))
    half = 0.5 * dt
    sixth = dt / 6.0
    r = 0
    next_rec = rec_idx[0]
    for i in range(n_steps + 1):
        off = c.offsets[1 if i_on <= i < i_off else 0]
        k1, phi_k, phi_y, mu_g, mu_v = _rk4_rhs(x, c, off)
        if i == next_rec:
            for name, val in zip(SIGNALS, (phi_k, phi_y, mu_g, mu_v, off[0], *x), strict=True):
                out[name][r] = val
            r += 1
            next_rec = rec_idx[r] if r < rec_idx.size else -1
        if i == n_steps:
            break
        k2 = _rk4_rhs(x + half * k1, c, off)[0]
        k3 = _rk4_rhs(x + half * k2, c, off)[0]
        k4 = _rk4_rhs(x + dt * k3, c, off)[0]
        x = x + sixth * (k1 + 2.0 * (k2 + k3) + k4)
    out["t_s"] = rec_idx * dt
    return out


# --------------------------------------------------------------------------- peer 2: solve_ivp


def _scalar_rhs(p: Mapping[str, float], mu_p: float) -> Callable[[float, FloatArray], list[float]]:
    """Closed-loop RHS for one boiler on one constant-μP segment, on Python floats."""
    ta1, ta2, k, a1, a2, a3 = (p[n] for n in ("Ta1", "Ta2", "k", "a1", "a2", "a3"))
    b1, b2, b3, b4 = (p[n] for n in ("b1", "b2", "b3", "b4"))
    kp_g, ki_g, kp_v, ki_v = (p[n] for n in ("Kp_g", "Ki_g", "Kp_v", "Ki_v"))

    def rhs(_t: float, y: FloatArray) -> list[float]:
        z1, z2, i_g, i_v = y.tolist()
        phi_k = z1 - a3 * mu_p / ta1
        phi_y = z2 - (b2 * phi_k + b4 * mu_p) / ta2
        e_g = 1.0 - phi_k
        u_g = kp_g * e_g + i_g
        mu_g = min(MU_MAX, max(MU_MIN, u_g))
        hold_g = (u_g > MU_MAX and e_g > 0.0) or (u_g < MU_MIN and e_g < 0.0)
        e_v = 1.0 - phi_y
        u_v = kp_v * e_v + i_v
        mu_v = min(MU_MAX, max(MU_MIN, u_v))
        hold_v = (u_v > MU_MAX and e_v > 0.0) or (u_v < MU_MIN and e_v < 0.0)
        return [
            (mu_g + a1 * mu_v - a2 * mu_p - k * phi_k) / ta1,  # (1')
            (mu_v - b1 * phi_k - b3 * mu_p) / ta2,  # (2')
            0.0 if hold_g else ki_g * e_g,
            0.0 if hold_v else ki_v * e_v,
        ]

    return rhs


def _solve_one(
    p: Mapping[str, float],
    times: FloatArray,
    duration: float,
    *,
    method: str,
    rtol: float,
    atol: float,
) -> tuple[FloatArray, FloatArray, int]:
    """Integrate one boiler piecewise between pulse edges; states (4, m) at ``times``.

    Each sample time goes to the segment with t0 <= t < t1 (the last segment also takes
    t = duration), so edge samples carry the post-step μP. Returns (y, mu_p, nfev).
    """
    y0 = np.array([float(v) for v in _initial_state({n: np.array(v) for n, v in p.items()})])
    ys = np.empty((4, times.size))
    mu_ps = np.empty(times.size)
    nfev = 0
    segs = _segments(duration)
    for j, (t0, t1, on) in enumerate(segs):
        mu_p = p["mu_p_amp"] if on else 0.0
        sel = (times >= t0) & (times < t1)
        t_eval = np.r_[times[sel], t1]  # t1 appended: the state handed to the next segment
        sol = solve_ivp(
            _scalar_rhs(p, mu_p),
            (t0, t1),
            y0,
            method=method,
            t_eval=t_eval,
            rtol=rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: {sol.message}")
        nfev += int(sol.nfev)
        ys[:, sel] = sol.y[:, :-1]
        mu_ps[sel] = mu_p
        y0 = sol.y[:, -1]
        if j == len(segs) - 1:  # samples at t = duration take the final state
            at_end = times == t1
            ys[:, at_end] = y0[:, None]
            mu_ps[at_end] = mu_p
    return ys, mu_ps, nfev


def _outputs_from_states(
    ys: FloatArray, mu_p: FloatArray, p: Mapping[str, FloatArray]
) -> dict[str, FloatArray]:
    z1, z2, i_g, i_v = ys
    phi_k, phi_y, mu_g, mu_v = _closed_loop(z1, z2, i_g, i_v, mu_p, p)[:4]
    return {
        "phi_k": phi_k,
        "phi_y": phi_y,
        "mu_g": mu_g,
        "mu_v": mu_v,
        "mu_p": mu_p,
        "z1": z1,
        "z2": z2,
        "i_g": i_g,
        "i_v": i_v,
    }


def solve_ivp_fleet(
    n_boilers: int,
    duration: float = PAPER_DURATION_S,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    params: ParamsLike = None,
    *,
    method: str = "RK45",
    t_eval_dt: float = 0.01,
) -> Result:
    """``scipy.integrate.solve_ivp``, one solve per boiler (a Python loop over the fleet).

    Piecewise between the pulse edges so the μP discontinuities never sit inside a step;
    outputs on a ``t_eval_dt`` grid (must divide ``duration``). The governor saturation
    switches are left to the step-size control. ``out["nfev"]`` holds, per boiler, the
    number of RHS evaluations (shape (n_boilers,)).
    """
    p = resolve_params(params, n_boilers)
    m = _steps_on_grid(duration, t_eval_dt, "duration")
    times: FloatArray = np.arange(m + 1, dtype=np.float64) * t_eval_dt
    out: Result = {name: np.empty((times.size, n_boilers)) for name in SIGNALS}
    nfev = np.empty(n_boilers)
    for b in range(n_boilers):
        pb = {name: float(v[b]) for name, v in p.items()}
        ys, mu_p, nfev[b] = _solve_one(pb, times, duration, method=method, rtol=rtol, atol=atol)
        pb_arr = {name: np.array(v) for name, v in pb.items()}
        for name, val in _outputs_from_states(ys, mu_p, pb_arr).items():
            out[name][:, b] = val
    out["t_s"] = times
    out["nfev"] = nfev
    return out


# --------------------------------------------------------------------------- peer 4: reference


def reference_fine(
    times: ArrayLike,
    params: ParamsLike = None,
    *,
    rtol: float = 1e-11,
    atol: float = 1e-13,
    method: str = "DOP853",
) -> Result:
    """High-accuracy paper-scenario trajectory of one boiler at the given ``times`` [s].

    ``solve_ivp`` (DOP853, rtol 1e-11 by default) piecewise between the pulse edges;
    returns 1-D arrays ``t_s, phi_k, phi_y, mu_g, mu_v, mu_p, z1, z2, i_g, i_v``.
    Edge times carry post-step values (right-continuous μP). Accuracy about 1e-10: it
    moves by < 1e-8 when rtol goes to 1e-9 and agrees with RK45 at rtol 1e-10 to 1.3e-10.
    """
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.size == 0 or t.min() < 0.0:
        raise ValueError("times must be a non-empty 1-D array of times >= 0")
    ts, inv = np.unique(t, return_inverse=True)
    duration = float(ts[-1]) if ts[-1] > 0.0 else 1.0
    p = resolve_params(params, 1)
    pb = {name: float(v[0]) for name, v in p.items()}
    ys, mu_p, _ = _solve_one(pb, ts, duration, method=method, rtol=rtol, atol=atol)
    res = _outputs_from_states(ys[:, inv], mu_p[inv], {n: np.array(v) for n, v in pb.items()})
    res["t_s"] = t
    return res


# --------------------------------------------------------------------------- peer 3: PySD

#: Vensim names in seed_model.mdl for the signals reported by :func:`pysd_paper`.
PYSD_COLUMNS: dict[str, str] = {
    "phi_k": "phi K",
    "phi_y": "phi Y",
    "mu_g": "mu G",
    "mu_v": "mu V",
    "mu_p": "mu P",
    "z1": "z1",
    "z2": "z2",
    "i_g": "I G",
    "i_v": "I V",
}


@contextlib.contextmanager
def _quiet_pysd() -> Iterator[None]:
    """Silence the warnings PySD 3.14 raises from its own modules under pandas 3 and a
    recent chardet (DeprecationWarning for ``chardet.universaldetector``, Pandas4Warning
    for ``set_index(inplace=True)``): noise in benchmark output, not about the model."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module=r"pysd(\.|$)")
        yield


def load_pysd_model(workdir: Path | None = None) -> tuple[Any, float]:
    """Translate and load bench/seed_model.mdl with ``pysd.read_vensim``.

    The .mdl is copied into ``workdir`` (a fresh temporary directory by default) so the
    translated ``seed_model.py`` never lands in the repository. Returns (model, seconds).
    """
    if workdir is None:
        wd = Path(tempfile.mkdtemp(prefix="bench_pysd_"))
        atexit.register(shutil.rmtree, wd, ignore_errors=True)
    else:
        wd = workdir
    mdl = wd / SEED_MODEL_MDL.name
    shutil.copyfile(SEED_MODEL_MDL, mdl)
    with _quiet_pysd():
        import pysd  # here: only a dev dependency, and its import warns (see _quiet_pysd)

        t0 = time.perf_counter()  # translation + load, not the import of pysd itself
        model = pysd.read_vensim(str(mdl))
        load_s = time.perf_counter() - t0
    return model, load_s


def pysd_paper(
    dt: float,
    duration: float = PAPER_DURATION_S,
    *,
    model: Any = None,
    params: Mapping[str, float] | None = None,
) -> tuple[Result, float, float]:
    """Run the paper scenario with PySD (explicit Euler: PySD has no other integrator).

    Returns (result, load_seconds, run_seconds), ``result`` in the module's layout with
    signals of shape (m, 1) and samples every ``dt``. ``load_seconds`` is the
    ``read_vensim`` (translate + load) time, 0.0 when a loaded ``model`` is passed in.
    ``params`` maps Vensim names (e.g. ``"pulse amplitude"``) to constants.
    """
    load_s = 0.0
    if model is None:
        model, load_s = load_pysd_model()
    m = _steps_on_grid(duration, dt, "duration")
    stamps = np.arange(m + 1) * dt
    t0 = time.perf_counter()
    with _quiet_pysd():
        df = model.run(
            params=dict(params or {}),
            return_columns=list(PYSD_COLUMNS.values()),
            return_timestamps=stamps,
            time_step=dt,
            final_time=duration,
        )
    run_s = time.perf_counter() - t0
    out: Result = {"t_s": df.index.to_numpy(dtype=np.float64)}
    for name, col in PYSD_COLUMNS.items():
        out[name] = df[col].to_numpy(dtype=np.float64).reshape(-1, 1)
    return out, load_s, run_s


def sample_at(t_src: Sequence[float] | FloatArray, y: FloatArray, t_dst: FloatArray) -> FloatArray:
    """Values of ``y`` (m,) sampled at ``t_src`` picked at ``t_dst`` (nearest sample)."""
    src = np.asarray(t_src, dtype=np.float64)
    idx = np.clip(np.searchsorted(src, t_dst - 1e-9), 0, src.size - 1)
    if np.any(np.abs(src[idx] - t_dst) > 1e-6):
        raise ValueError("t_dst not on the source grid")
    return np.asarray(y[idx], dtype=np.float64)


__all__ = [
    "NOMINAL",
    "PAPER_DURATION_S",
    "PULSE_OFF_S",
    "PULSE_ON_S",
    "PYSD_COLUMNS",
    "SEED_MODEL_MDL",
    "SIGNALS",
    "load_pysd_model",
    "pysd_paper",
    "reference_fine",
    "resolve_params",
    "rk4_fleet",
    "sample_at",
    "solve_ivp_fleet",
]
