"""State estimation: a Kalman filter over a fleet of boilers, extended for nonlinear models.

The filter estimates the augmented state of twin_core/twin/augmented.py, ``s = [ξ; d_leak;
d_p; g_fuel; g_feed]``, from the measured valve positions (its inputs) and the measured drum
pressure, two drum-level transmitters and the steam flow (its measurements). For the
linear seed model it is a Kalman filter with the exact discretization; for bell_astrom it
is an extended Kalman filter with the term table's analytic Jacobian. See
docs/estimation.md for the derivation and the figures.

State in, state out: ``state, innovations = step(state, measurements, params, t_s)``
predicts every boiler to its measurement time t_s (a scalar, or one time per boiler),
takes in whichever valve samples are present as the new held inputs, then updates with
whichever measurements are present, one scalar update per signal:

    ν = y − h(s)                     innovation
    S = H·P·Hᵀ + R + D·Σu·Dᵀ         its variance (D = ∂h/∂u: the inputs are measured too)
    gate: rejected if ν²/S > gate_nis (1 dof; 12.25 is 3.5σ)
    K = P·Hᵀ / S
    s ← s + K·ν
    P ← (I − K·H)·P·(I − K·H)ᵀ + K·R_eff·Kᵀ      (Joseph form: symmetric PSD for any K)

A signal rejected for reacquire_s without a break is taken as a real change, not a spike
(with Tuning.redundancy_veto, not while a redundant transmitter of the same variable is
in its gate: then it is the sensor that is wrong, and it stays rejected): the
disturbances' covariance gets the tuning's event σ² as of when the rejections began,
carried to now through the model (so the states' drift since is covered too); if the
sample is still out of the gate, P is inflated along P·Hᵀ (the directions this signal
informs) so that its innovation is one standard deviation; and it is accepted.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Literal

import numpy as np

from twin_core.model.instruments import default_rating, default_specs
from twin_core.model.instruments import ranges as instrument_ranges
from twin_core.model.models import Model
from twin_core.model.rating import KG_S_TO_T_H, SIGNALS, VARIABLE, Rating, to_model
from twin_core.model.scenario import Pid, builtin, measured_of
from twin_core.model.terms import FloatArray
from twin_core.twin import augmented as aug
from twin_core.twin import kernels
from twin_core.twin.augmented import (
    DISTURBANCES,
    FEED_GAIN,
    GAIN,
    INPUT_SIGNALS,
    LEAK,
    MEASURED,
    NEUTRAL,
    AugmentedModel,
)


def sensor_std(rating: Rating) -> dict[str, float]:
    """Measurement σ of every signal in engineering units, from the sensor specifications.

    twin_core.model.instruments gives each instrument a white noise σ and a quantization step q
    for a boiler of this rating; rounding adds an error uniform on ±q/2, so the filter
    takes σ_eff = √(σ² + q²/12).
    """
    return {
        spec.signal: math.sqrt(spec.noise_std**2 + spec.quantum**2 / 12.0)
        for spec in default_specs(rating)
    }


MAX_INFLATION = 1e6
"""The largest factor re-acquisition inflates P by along one measurement's direction."""

DEFAULT_RATING = Rating()
"""The seed model's default rating (twin_core.model.instruments.default_rating)."""

DEFAULT_SENSOR_STD: Mapping[str, float] = MappingProxyType(sensor_std(DEFAULT_RATING))
"""Measurement σ in engineering units (twin_core.model.rating.UNITS) for the default rating:
drum pressure 0.024 bar, each level transmitter 4.0 mm, valves 0.20 %, steam flow
0.125 t/h."""


sensor_std_of = sensor_std  # the name filter_params' argument shadows


@dataclass(frozen=True)
class Tuning:
    """Process noise, prior and gating of the filter, in the model's units.

    prior_std: initial standard deviation of each augmented state (ξ, then d_leak, d_p,
        g_fuel, g_feed).
    state_rw: model error as white noise on each state's rate, σ per √s.
    disturbance_rw: random-walk σ per √s of d_leak [1/√s], d_p [pressure unit/s/√s],
        g_fuel and g_feed [1/√s].
    input_hold_s: a valve sample is held this long until the next (2 Hz: 0.5 s); its
        error acts as white input noise of PSD σ²·hold.
    gate_nis: reject a measurement whose ν²/S exceeds this (chi-square, 1 dof).
    reacquire_s: a signal rejected this long without a break means the plant changed: the
        disturbances' covariance grows by diag(event_std²) (a jump: a leak opens, a pump
        trips), P is inflated further along P·Hᵀ if the sample is still out of the gate,
        and the sample is accepted.
    governor_jitter: add the governed valves' motion between their samples to the input
        noise (valve_jitter_std): on the onboard simulator, whose governors act on noisy
        samples, the level estimate was overconfident by 2.5 without it.
    redundancy_veto: a level transmitter is not re-acquired while its partner is in its
        gate (its latest sample accepted within reacquire_s): a step bias on one
        transmitter then stays gated instead of being re-acquired again and again. Off by
        default: on a slow drift the estimate can follow the drifting transmitter while
        both are in their gates, and the veto then locks the healthy one out; telling
        which transmitter to believe is twin_core.twin.diagnostics' job.
    leak_nonnegative: project the mean onto d_leak ≥ 0 after each update. Off by default:
        repeated projection of the mean (not of P) ratchets the correlated disturbances
        (g_feed, d_p) away from the truth on a healthy boiler; a reader wanting a
        physical leak clips the reported value.
    """

    prior_std: tuple[float, ...]
    state_rw: tuple[float, ...]
    disturbance_rw: tuple[float, float, float, float]
    event_std: tuple[tuple[float, float, float, float], ...] = ()
    input_hold_s: float = 0.5
    gate_nis: float = 12.25
    reacquire_s: float = 2.0
    leak_nonnegative: bool = False
    redundancy_veto: bool = False
    governor_jitter: bool = True


TUNING: Mapping[str, Tuning] = MappingProxyType(
    {
        # relative units: φK, φY [1]; d_p [1/s]; ta1 = 30 s turns a fuel offset o into o/30
        "seed": Tuning(
            prior_std=(0.05, 0.05, 0.05, 0.0005, 0.02, 0.01),
            state_rw=(2e-5, 2e-5),
            disturbance_rw=(2e-3, 1e-5, 1e-4, 5e-5),
            event_std=(
                (0.3, 0.002, 0.3, 0.0),  # drum_pressure: a steam- or fuel-side change
                (0.3, 0.0, 0.0, 0.3),  # level_a: a steam- or water-side change
                (0.3, 0.0, 0.0, 0.3),  # level_b
                (0.0, 0.0, 0.0, 0.0),  # steam_flow
            ),
        ),
        # x1 [kg/cm²], x2 [MW], x3 [kg/m³]; d_p [kg/cm²/s]
        "bell_astrom": Tuning(
            prior_std=(1.0, 2.0, 2.0, 0.02, 0.005, 0.05, 0.05),
            state_rw=(1e-3, 1e-2, 1e-2),
            disturbance_rw=(2e-3, 1e-5, 2e-4, 2e-4),
            event_std=(
                (0.1, 0.05, 0.3, 0.0),
                (0.1, 0.0, 0.0, 0.3),
                (0.1, 0.0, 0.0, 0.3),
                (0.0, 0.0, 0.0, 0.0),
            ),
        ),
    }
)


DEFAULT_GOVERNOR_SCENARIO: Mapping[str, str] = MappingProxyType(
    {"seed": "paper", "bell_astrom": "steam_valve_step"}
)
"""The scenario whose governors a boiler of each model is taken to run (gains, limits)."""


def valve_jitter_std(model: Model, sensor_std_model: FloatArray, dt_s: float) -> FloatArray:
    """How far a governed valve moves between two of its 2 Hz samples, σ (b, m), model units.

    A governor aboard acts on every new sample of the signal it regulates, noise and all,
    so its valve jitters by kp·σ of that sensor each step of dt_s (at most its rate limit
    times dt_s); the twin sees the valve only at its samples and holds it in between.
    That motion is input noise on top of the valve sensor's own (sensor_std_model: (b, 7)
    σ of every signal in model units). The gains are the model's default scenario's.
    """
    sc = builtin(DEFAULT_GOVERNOR_SCENARIO[model.name])
    var = VARIABLE[model.name]
    out = np.zeros((sensor_std_model.shape[0], len(model.inputs)))
    for j, name in enumerate(model.inputs):
        spec = sc.inputs[name]
        if not isinstance(spec, Pid):
            continue
        regulated = measured_of(sc, name)
        signal = next(s for s in SIGNALS if var[s] == regulated)
        sigma = spec.kp * sensor_std_model[:, SIGNALS.index(signal)]
        if spec.rate_limits is not None:
            sigma = np.minimum(sigma, max(spec.rate_limits) * dt_s)
        out[:, j] = sigma
    return out


@dataclass(frozen=True)
class FilterParams:
    """Everything the filter needs besides its state, built once by ``filter_params``."""

    am: AugmentedModel
    tuning: Tuning
    gain: FloatArray  # (b, len(SIGNALS)): model value = gain·engineering + offset
    offset: FloatArray
    R: FloatArray  # (b, len(MEASURED)) measurement variances, model units
    input_var: FloatArray  # (b, m) variances of the measured inputs, model units
    q_s: FloatArray  # (ns,) white-noise PSD on the augmented state's rates
    q_u: FloatArray  # (b, m) input-noise PSD, input_var·input_hold_s
    valid_lo: FloatArray | None = None  # (b, 7) each instrument's range, engineering units:
    valid_hi: FloatArray | None = None  # a value outside it is no measurement of the process

    @property
    def model(self) -> Model:
        return self.am.model

    @property
    def batch(self) -> int:
        return self.am.batch


def _signal_map(model: Model, rating: Rating) -> tuple[FloatArray, FloatArray]:
    """Affine map engineering → model units of every signal, through twin_core.model.rating."""
    gain, offset = np.empty(len(SIGNALS)), np.empty(len(SIGNALS))
    for k, sig in enumerate(SIGNALS):
        if sig == "steam_flow" and model.name != "seed":
            # kg/s in the filter (rating.to_model has no single variable for it)
            gain[k], offset[k] = 1.0 / KG_S_TO_T_H, 0.0
            continue
        zero, one = (float(to_model(model, rating, sig, np.array(v))) for v in (0.0, 1.0))
        gain[k], offset[k] = one - zero, zero
    return gain, offset


def filter_params(
    model: Model,
    *,
    batch: int = 1,
    coeffs: Mapping[str, FloatArray] | None = None,
    ratings: Rating | Sequence[Rating] | None = None,
    sensor_std: Mapping[str, float] | None = None,
    tuning: Tuning | None = None,
    dt_s: float = 0.1,
) -> FilterParams:
    """Filter parameters for ``batch`` boilers; the exact step for ``dt_s`` is cached.

    coeffs: per-boiler model coefficients (b,) (default: the nominal set). ratings: one
    for the fleet or one per boiler (default: twin_core.model.instruments.default_rating of
    the model). sensor_std: σ per signal in engineering units for the whole fleet
    (default: each boiler's from its rating's sensor specifications, ``sensor_std``).
    """
    base = model.param_set().arrays(batch)
    for k, v in (coeffs or {}).items():
        if k not in base:
            raise ValueError(f"coeffs.{k}: not a parameter of {model.name}")
        base[k] = np.broadcast_to(np.asarray(v, dtype=np.float64), (batch,)).copy()
    if sensor_std is not None:
        missing = sorted(set(SIGNALS) - set(sensor_std))
        if missing:
            raise ValueError(f"sensor_std: missing {missing[0]!r}")
    tun = tuning or TUNING[model.name]
    am = aug.make_augmented(model, base, dt_s)
    if len(tun.prior_std) != am.ns or len(tun.state_rw) != am.n:
        raise ValueError(f"tuning: prior_std needs {am.ns} values and state_rw {am.n}")
    if ratings is None:
        ratings = default_rating(model.name)
    per_boiler = [ratings] * batch if isinstance(ratings, Rating) else list(ratings)
    if len(per_boiler) != batch:
        raise ValueError(f"ratings: {len(per_boiler)} given for {batch} boilers")
    maps = {r: _signal_map(model, r) for r in set(per_boiler)}
    gain = np.stack([maps[r][0] for r in per_boiler])
    offset = np.stack([maps[r][1] for r in per_boiler])
    if sensor_std is None:
        stds = {r: sensor_std_of(r) for r in set(per_boiler)}
        std_eng = np.array([[stds[r][s] for s in SIGNALS] for r in per_boiler])
    else:
        std_eng = np.array([sensor_std[s] for s in SIGNALS])
    std = std_eng * np.abs(gain)  # (b, 7), model units
    R = std[:, [SIGNALS.index(s) for s in MEASURED]] ** 2
    var = VARIABLE[model.name]
    input_var = np.empty((batch, am.m))
    for sig in INPUT_SIGNALS:
        input_var[:, model.inputs.index(var[sig])] = std[:, SIGNALS.index(sig)] ** 2
    if tun.governor_jitter:
        # held for input_hold_s, a sample's jitter and the jitter since (white at dt_s)
        # add up to (1 + dt_s/hold)·σ_j² in the input's integrated error
        input_var += valve_jitter_std(model, std, dt_s) ** 2 * (1.0 + dt_s / tun.input_hold_s)
    q_s = np.array([*tun.state_rw, *tun.disturbance_rw]) ** 2
    bounds = {r: instrument_ranges(r) for r in set(per_boiler)}
    lo = np.array([[bounds[r][s][0] for s in SIGNALS] for r in per_boiler])
    hi = np.array([[bounds[r][s][1] for s in SIGNALS] for r in per_boiler])
    return FilterParams(
        am, tun, gain, offset, R, input_var, q_s, input_var * tun.input_hold_s, lo, hi
    )


@dataclass(frozen=True)
class FilterState:
    """The estimate of every boiler at its own time.

    t_s (b,); s (b, ns) the mean and P (b, ns, ns) its covariance, in the coordinates of
    twin_core/twin/augmented.py; u (b, m) the held measured inputs; rejecting_since_s (b, k)
    when the current unbroken run of gated samples of each MEASURED signal began (NaN:
    none); last_accepted_s (b, k) when each was last accepted (NaN: never; None: not
    tracked, as in a state built before it existed: no transmitter then vetoes another's
    re-acquisition). ``rows`` and ``where`` select boilers with every field.
    """

    t_s: FloatArray
    s: FloatArray
    P: FloatArray
    u: FloatArray
    rejecting_since_s: FloatArray
    last_accepted_s: FloatArray | None = None

    def rows(self, idx: np.ndarray | slice) -> FilterState:
        """The boilers ``idx`` (an index array, a mask or a slice), every field."""
        la = None if self.last_accepted_s is None else self.last_accepted_s[idx]
        return FilterState(
            self.t_s[idx], self.s[idx], self.P[idx], self.u[idx], self.rejecting_since_s[idx], la
        )

    def with_rows(self, idx: np.ndarray, sub: FilterState) -> FilterState:
        """A new state: these boilers' fields from ``sub`` (its rows in the order of idx),
        every other boiler's from this one (which is left as it was)."""

        def put(x: FloatArray, y: FloatArray) -> FloatArray:
            out = x.copy()
            out[idx] = y
            return out

        return FilterState._combine(put, self, sub)

    @staticmethod
    def where(mask: np.ndarray, a: FilterState, b: FilterState) -> FilterState:
        """Boilers of ``a`` where mask (b,), of ``b`` elsewhere, every field."""

        def pick(x: FloatArray, y: FloatArray) -> FloatArray:
            out: FloatArray = np.where(np.asarray(mask).reshape((-1,) + (1,) * (x.ndim - 1)), x, y)
            return out

        return FilterState._combine(pick, a, b)

    @staticmethod
    def _combine(
        f: Callable[[FloatArray, FloatArray], FloatArray], a: FilterState, b: FilterState
    ) -> FilterState:
        """Field by field f(a's, b's); last_accepted_s None unless both have it."""
        la = (
            None
            if a.last_accepted_s is None or b.last_accepted_s is None
            else f(a.last_accepted_s, b.last_accepted_s)
        )
        return FilterState(
            f(a.t_s, b.t_s),
            f(a.s, b.s),
            f(a.P, b.P),
            f(a.u, b.u),
            f(a.rejecting_since_s, b.rejecting_since_s),
            la,
        )


@dataclass(frozen=True)
class Measurements:
    """One batch of samples in model units, by twin_core.model.rating.SIGNALS: (b, 7) each."""

    values: FloatArray
    present: np.ndarray

    @staticmethod
    def from_engineering(fp: FilterParams, values: FloatArray, present: np.ndarray) -> Measurements:
        """Convert gateway values (engineering units, SIGNALS order) to model units; a
        value outside its instrument's range (a wild or corrupt sample) counts as absent."""
        present = np.asarray(present, dtype=bool)
        if fp.valid_lo is not None and fp.valid_hi is not None:
            with np.errstate(invalid="ignore"):
                present = present & (values >= fp.valid_lo) & (values <= fp.valid_hi)
        return Measurements(fp.gain * values + fp.offset, present)


@dataclass(frozen=True)
class Innovations:
    """What each scalar update saw, for diagnostics: (b, len(MEASURED)) each.

    nu is NaN and accepted False where a signal was absent; nis = ν²/S before any
    re-acquisition; reacquired marks a rejected run ended by accepting the sample.
    """

    signals: tuple[str, ...]
    nu: FloatArray
    S: FloatArray
    nis: FloatArray
    present: np.ndarray
    accepted: np.ndarray
    reacquired: np.ndarray

    @staticmethod
    def scatter(batch: int, idx: np.ndarray, sub: Innovations) -> Innovations:
        """The innovations of a fleet of ``batch`` boilers of which only ``idx`` had
        samples (``sub``, in the order of idx): the others saw none."""

        def put(y: np.ndarray, fill: float | bool) -> np.ndarray:
            out = np.full((batch, *y.shape[1:]), fill, dtype=y.dtype)
            out[idx] = y
            return out

        return Innovations(
            sub.signals,
            put(sub.nu, np.nan),
            put(sub.S, np.nan),
            put(sub.nis, np.nan),
            put(sub.present, False),
            put(sub.accepted, False),
            put(sub.reacquired, False),
        )


def initial_state(
    fp: FilterParams,
    t_s: float | FloatArray,
    x0: FloatArray,
    u0: FloatArray,
    *,
    disturbances: FloatArray | None = None,
    P0: FloatArray | None = None,
) -> FilterState:
    """A first estimate at x0 (b, n) with held inputs u0 (b, m); P0 from the tuning's prior."""
    am, b = fp.am, fp.batch
    d = np.tile(NEUTRAL, (b, 1)) if disturbances is None else np.asarray(disturbances)
    s = np.concatenate([np.asarray(x0, dtype=np.float64), d], axis=1)
    if am.cz is not None:
        # z = x − J·u_eff
        s[:, : am.n] -= np.einsum(
            "bij,bj->bi", am.cz.J[:, :, : am.m], aug.effective_inputs(am, s, u0)
        )
    P = np.tile(np.diag(np.square(fp.tuning.prior_std)), (b, 1, 1)) if P0 is None else P0.copy()
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), (b,)).copy()
    since = np.full((b, len(MEASURED)), np.nan)
    u = np.asarray(u0, dtype=np.float64).copy()
    return FilterState(t, s, P, u, since, since.copy())


def predict(state: FilterState, fp: FilterParams, t_s: float | FloatArray) -> FilterState:
    """Advance every boiler to t_s (scalar or (b,)) with its held inputs."""
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), state.t_s.shape)
    dt = t - state.t_s
    if np.any(dt < 0):
        raise ValueError(f"predict: time runs backwards by {-float(dt.min()):.3g} s")
    s, F, G = aug.step(fp.am, state.s, state.u, dt)
    # P = F·P·Fᵀ + Q
    Q = aug.process_noise(F, G, dt, fp.q_s, fp.q_u)
    P = F @ state.P @ F.transpose(0, 2, 1) + Q
    return replace(state, t_s=t.copy(), s=s, P=0.5 * (P + P.transpose(0, 2, 1)))


def apply_inputs(state: FilterState, fp: FilterParams, meas: Measurements) -> FilterState:
    """Hold the valve samples present in ``meas`` as the inputs from now on: a value that
    is not finite is taken as absent, one beyond the valve's declared travel
    (``Model.ranges``, [0, 1]) as the end it is beyond."""
    model = fp.model
    var = VARIABLE[model.name]
    u = state.u.copy()
    for sig in INPUT_SIGNALS:
        k, j = SIGNALS.index(sig), model.inputs.index(var[sig])
        lo, hi = model.ranges.get(var[sig], (-np.inf, np.inf))
        use = meas.present[:, k] & np.isfinite(meas.values[:, k])
        u[:, j] = np.where(use, np.clip(meas.values[:, k], lo, hi), u[:, j])
    return replace(state, u=u)


def update(
    state: FilterState,
    fp: FilterParams,
    meas: Measurements,
    engine: Literal["numba", "numpy"] = "numba",
) -> tuple[FilterState, Innovations]:
    """Sequential scalar updates with the MEASURED signals present in ``meas``, gated.

    A value that is not finite counts as absent (``Innovations.present`` False). engine
    "numba" runs the updates in twin_core.twin.kernels.scalar_updates unless a boiler
    re-acquires a signal; "numpy" always here (the reference the tests hold it to).
    """
    cols = [SIGNALS.index(sig) for sig in MEASURED]
    y = meas.values[:, cols]
    present = meas.present[:, cols] & np.isfinite(y)  # NaN or inf: as if absent
    if engine == "numba":
        done = _update_compiled(state, fp, y, present)
        if done is not None:
            return done
    elif engine != "numpy":
        raise ValueError(f"unknown engine {engine!r}; known: numba, numpy")
    return _update_numpy(state, fp, y, present)


def _update_compiled(
    state: FilterState, fp: FilterParams, y: FloatArray, present: np.ndarray
) -> tuple[FilterState, Innovations] | None:
    """The updates through the compiled kernel; None where one boiler re-acquires."""
    am, tun = fp.am, fp.tuning
    b, k_all = fp.batch, len(MEASURED)
    h0, H0, D0 = aug.measure(am, state.s, state.u)
    r = fp.R + np.einsum("bkj,bj->bk", D0**2, fp.input_var)
    partners = np.full((k_all, 2), -1, dtype=np.int64)
    if tun.redundancy_veto:
        for k, js in enumerate(_PARTNERS[fp.model.name]):
            partners[k, : len(js)] = js
    last = np.full((b, k_all), np.nan) if state.last_accepted_s is None else state.last_accepted_s
    c = np.ascontiguousarray  # the kernel takes the boiler axis last
    s, P = c(state.s.T), c(state.P.transpose(1, 2, 0))
    since, last_t = c(state.rejecting_since_s.T), c(last.T)
    nu, S_out, nis_out = (np.empty((k_all, b)) for _ in range(3))
    accepted = np.empty((k_all, b), dtype=bool)
    done = kernels.scalar_updates(
        s, P, c(y.T), c(present.T), c(h0.T), c(H0.transpose(1, 2, 0)), c(r.T), c(state.t_s),
        since, last_t, partners, tun.gate_nis, tun.reacquire_s, nu, S_out, nis_out, accepted,
    )  # fmt: skip
    if not done:
        return None
    reacquired = np.zeros((b, k_all), dtype=bool)
    inn = Innovations(MEASURED, nu.T, S_out.T, nis_out.T, present.copy(), accepted.T, reacquired)
    return _finish(state, fp, s.T, P.transpose(2, 0, 1), since.T, last_t.T, inn)


def _finish(
    state: FilterState,
    fp: FilterParams,
    s: FloatArray,
    P: FloatArray,
    since: FloatArray,
    last: FloatArray,
    inn: Innovations,
) -> tuple[FilterState, Innovations]:
    """The updated state, a nonlinear mean kept in its states' ranges, the leak projected."""
    am = fp.am
    s = np.ascontiguousarray(s)
    if am.cz is None:
        # a nonlinear model's mean stays within its declared state ranges (x1 < 0 would
        # make the next step's x1^(9/8) NaN): an update that overshoots stops at the bound
        s[:, : am.n] = np.clip(s[:, : am.n], *am.state_bounds)
        # and its flow gains stay ≥ 0: a negative g_fuel would feed the model a negative
        # fuel flow, whose power (a Jacobian's v^(p − 1)) is NaN at the next step
        gains = [am.n + GAIN, am.n + FEED_GAIN]
        s[:, gains] = np.maximum(s[:, gains], 0.0)
    if fp.tuning.leak_nonnegative:
        s = _project_leak(am, s, P)
    since, last = np.ascontiguousarray(since), np.ascontiguousarray(last)
    P = np.ascontiguousarray(P)
    return replace(state, s=s, P=P, rejecting_since_s=since, last_accepted_s=last), inn


def _update_numpy(
    state: FilterState, fp: FilterParams, y: FloatArray, present: np.ndarray
) -> tuple[FilterState, Innovations]:
    am, tun = fp.am, fp.tuning
    b, ns, k_all = fp.batch, am.ns, len(MEASURED)
    s, P = state.s.copy(), state.P.copy()
    since = state.rejecting_since_s.copy()
    nu = np.full((b, k_all), np.nan)
    S_out = np.full((b, k_all), np.nan)
    nis_out = np.full((b, k_all), np.nan)
    accepted = np.zeros((b, k_all), dtype=bool)
    reacquired = np.zeros((b, k_all), dtype=bool)
    eye = np.eye(ns)
    h0, H0, D0 = aug.measure(am, s, state.u)
    s0 = s.copy()
    last = (
        np.full((b, k_all), np.nan)
        if state.last_accepted_s is None
        else state.last_accepted_s.copy()
    )
    for k in range(k_all):
        pres = present[:, k]
        if not pres.any():
            continue
        # redundancy_veto: a redundant transmitter of the same variable whose latest
        # sample was accepted, within reacquire_s, vetoes re-acquiring on this one (one of
        # two level transmitters out of its gate is a sensor fault, both a real change)
        vetoed = np.zeros(b, dtype=bool)
        for j in _PARTNERS[fp.model.name][k] if tun.redundancy_veto else ():
            vetoed |= np.isnan(since[:, j]) & (state.t_s - last[:, j] < tun.reacquire_s)
        H = H0[:, k]
        # h(s) = h(s0) + H·(s − s0): exact for a linear model; for a nonlinear one the
        # EKF's linearization at the predicted mean s0, once per sample time (relinearizing
        # after each scalar update cost 3x and changed the NEES by under 1 %)
        h = h0[:, k] + np.einsum("bi,bi->b", H, s - s0)
        r = fp.R[:, k] + np.einsum("bj,bj->b", D0[:, k] ** 2, fp.input_var)
        PH = np.einsum("bij,bj->bi", P, H)
        HPH = np.einsum("bi,bi->b", H, PH)
        S = HPH + r
        v = np.where(pres, y[:, k] - h, 0.0)
        nis = v**2 / S
        reject = pres & (nis > tun.gate_nis)
        stale = reject & ~vetoed & (state.t_s - since[:, k] >= tun.reacquire_s)
        if stale.any():
            # the plant changed when the rejections began, τ ago: the disturbances may have
            # jumped then, and the states have moved with them since. P += F_τ·P_ev·F_τᵀ,
            # with P_ev = diag(0, σ_event²) and F_τ = ∂s(t)/∂s(t − τ) over the run
            tau = np.where(stale, state.t_s - since[:, k], 0.0)
            _, F_tau, _ = aug.step(am, s, state.u, tau)
            Pev = np.zeros((ns, ns))
            if k < len(tun.event_std):
                Pev[am.n :, am.n :] = np.diag(np.square(tun.event_std[k]))
            P_jump = F_tau @ Pev @ F_tau.transpose(0, 2, 1)
            P = P + np.where(stale[:, None, None], P_jump, 0.0)
            PH = np.einsum("bij,bj->bi", P, H)
            HPH = np.einsum("bi,bi->b", H, PH)
        # and if that is not enough, inflate P along P·Hᵀ so that λ·HPHᵀ + R = ν²:
        # P ← P + (λ − 1)·(P·Hᵀ)(P·Hᵀ)ᵀ / HPHᵀ
        den = np.maximum(HPH, 1e-300)
        ratio = np.divide(v**2 - r, den, out=np.ones_like(den), where=stale)
        # at most MAX_INFLATION: a wild sample (1e6 bar) re-acquired must not overflow P
        lam = np.where(stale, np.clip(ratio, 1.0, MAX_INFLATION), 1.0)
        w = np.divide(lam - 1.0, den, out=np.zeros_like(den), where=stale)
        P = P + w[:, None, None] * (PH[:, :, None] * PH[:, None, :])
        PH, S_used = PH * lam[:, None], HPH * lam + r
        acc = pres & (~reject | stale)
        # K = P·Hᵀ / S, zero where not accepted
        K = np.where(acc[:, None], PH / S_used[:, None], 0.0)
        s = s + K * v[:, None]
        # P = (I − K·H)·P·(I − K·H)ᵀ + K·R·Kᵀ
        A = eye - K[:, :, None] * H[:, None, :]
        P = A @ P @ A.transpose(0, 2, 1) + r[:, None, None] * (K[:, :, None] * K[:, None, :])
        P = 0.5 * (P + P.transpose(0, 2, 1))
        since[:, k] = np.where(
            acc, np.nan, np.where(reject & np.isnan(since[:, k]), state.t_s, since[:, k])
        )
        nu[:, k] = np.where(pres, v, np.nan)
        S_out[:, k] = np.where(pres, S, np.nan)
        nis_out[:, k] = np.where(pres, nis, np.nan)
        accepted[:, k], reacquired[:, k] = acc, stale
        last[:, k] = np.where(acc, state.t_s, last[:, k])
    inn = Innovations(MEASURED, nu, S_out, nis_out, present.copy(), accepted, reacquired)
    return _finish(state, fp, s, P, since, last, inn)


def _redundant(model_name: str) -> tuple[tuple[int, ...], ...]:
    """For each MEASURED signal, the other MEASURED signals of the same model variable."""
    var = VARIABLE[model_name]
    return tuple(
        tuple(j for j, other in enumerate(MEASURED) if j != k and var[other] == var[sig])
        for k, sig in enumerate(MEASURED)
    )


_PARTNERS: Mapping[str, tuple[tuple[int, ...], ...]] = MappingProxyType(
    {name: _redundant(name) for name in VARIABLE}
)


def _project_leak(am: AugmentedModel, s: FloatArray, P: FloatArray) -> FloatArray:
    """Project the mean onto d_leak ≥ 0 in the P⁻¹ metric: condition on d_leak = 0."""
    i = am.n + LEAK
    neg = s[:, i] < 0.0
    if not neg.any():
        return s
    # s ← s − P[:, i] / P[i, i] · s_i   (the conditional mean given d_leak = 0)
    shift = P[:, :, i] / P[:, i, i][:, None] * s[:, i, None]
    out: FloatArray = np.where(neg[:, None], s - shift, s)
    out[neg, i] = 0.0
    return out


def step(
    state: FilterState, meas: Measurements, fp: FilterParams, t_s: float | FloatArray
) -> tuple[FilterState, Innovations]:
    """Predict to t_s, take in the valve samples present, update with the measurements."""
    state = apply_inputs(predict(state, fp, t_s), fp, meas)
    return update(state, fp, meas)


@dataclass(frozen=True)
class Estimate:
    """The estimate in model variables: states, outputs, then the disturbances."""

    names: tuple[str, ...]
    mean: FloatArray  # (b, k)
    cov: FloatArray  # (b, k, k)

    @property
    def std(self) -> FloatArray:
        out: FloatArray = np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2), 0.0))
        return out

    def __getitem__(self, name: str) -> tuple[FloatArray, FloatArray]:
        """(mean, std) of one variable over the boilers."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise KeyError(f"no variable {name!r}; variables: {list(self.names)}") from None
        return self.mean[:, i], self.std[:, i]


def estimate(state: FilterState, fp: FilterParams) -> Estimate:
    """States x (not z), outputs and disturbances with their covariance."""
    am = fp.am
    names = am.model.states + am.model.outputs
    v, d_s, d_u = aug.observe(am, state.s, state.u, names)
    b, k = v.shape
    T = np.zeros((b, k + len(DISTURBANCES), am.ns))
    T[:, :k] = d_s
    T[:, k:, am.n :] = np.eye(len(DISTURBANCES))
    Du = np.zeros((b, k + len(DISTURBANCES), am.m))
    Du[:, :k] = d_u
    # cov = T·P·Tᵀ + Du·Σu·Duᵀ
    cov = T @ state.P @ T.transpose(0, 2, 1) + np.einsum("bij,bj,bkj->bik", Du, fp.input_var, Du)
    mean = np.concatenate([v, state.s[:, am.n :]], axis=1)
    return Estimate(names + DISTURBANCES, mean, cov)
