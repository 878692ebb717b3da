"""A boiler model augmented with the disturbances a real boiler has and the model lacks.

The augmented state is ``s = [ξ (n); d_leak; d_p; g_fuel; g_feed]`` per boiler, where ξ is the
model's state x (nonlinear models) or its input-rate-free coordinates z = x − J·u_eff
(linear models with input-rate terms, twin_core/model/discretize.py). The inputs u are the
MEASURED valve positions; what the plant really receives is

    u_eff = u  with  u_eff[fuel] = g_fuel·u[fuel],  u_eff[feed] = g_feed·u[feed],
                     u_eff[steam] = u[steam] + d_leak

- d_leak ≥ 0, an unmeasured steam loss in steam-valve units: it acts in every balance
  the way the steam input does (rate terms included, through J), but the steam valve and
  flow sensors do not see it;
- d_p, an offset on the pressure balance in pressure units per second: alone it would
  change the pressure at d_p per second (and, in the seed model, the level through the
  swell term b2·dφK/dt);
- g_fuel, the fuel's effect, 1 when clean; fouling lowers it slowly, a flame failure at once;
- g_feed, the feed water's effect, 1 when healthy; a failing feed pump lowers it.

Each is a random walk. With u and the disturbances held over a step, the step is exact for
a linear model, ``z' = Ad·z + Bd·[u_eff; d_p]``, and its Jacobians are exact too:

    F = ∂s'/∂s = [Ad  Bd[:, steam]  Bd[:, d_p]  Bd[:, fuel]·u_fuel  Bd[:, feed]·u_feed]
                 [0   I                                                              ]
    G = ∂s'/∂u = Bd[:, :m]·diag(g_fuel, g_feed, 1 in their columns)

For a nonlinear model the mean is stepped by RK4 (as twin_core.plant.boiler does) and F, G come
from the analytic Jacobian of the term table: ``[F G; 0 I] = exp([A_s B_s; 0 0]·dt)``,
computed from the states' block alone (``e^(A·dt)`` and ``∫₀^dt e^(A·τ) dτ``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from twin_core.model import discretize
from twin_core.model.jacobians import expm, expm_phi1, output_jacobians, rate_jacobians
from twin_core.model.models import Model
from twin_core.model.rating import VARIABLE
from twin_core.model.terms import Descriptor, FloatArray, descriptor, evaluate_rates

DISTURBANCES: tuple[str, ...] = ("d_leak", "d_p", "g_fuel", "g_feed")
LEAK, OFFSET, GAIN, FEED_GAIN = range(4)
NEUTRAL: tuple[float, ...] = (0.0, 0.0, 1.0, 1.0)
"""The disturbances' values on a healthy boiler that matches its model."""

MEASURED: tuple[str, ...] = ("drum_pressure", "level_a", "level_b", "steam_flow")
"""Signals that update the estimate, in this order."""
INPUT_SIGNALS: tuple[str, ...] = ("fuel_valve", "feed_valve", "steam_valve")
"""Signals that are the filter's inputs (measured valve positions)."""


@dataclass(frozen=True)
class Roles:
    """Which input is fuel, feed and steam, and which state is the pressure."""

    fuel: int
    feed: int
    steam: int
    pressure: int


def roles(model: Model) -> Roles:
    var = VARIABLE[model.name]
    return Roles(
        fuel=model.inputs.index(var["fuel_valve"]),
        feed=model.inputs.index(var["feed_valve"]),
        steam=model.inputs.index(var["steam_valve"]),
        pressure=model.states.index(var["drum_pressure"]),
    )


@dataclass(frozen=True)
class AugmentedModel:
    """A model with per-boiler coefficients, its disturbance states and its cached step."""

    model: Model
    coeffs: Mapping[str, FloatArray]  # name → (b,)
    roles: Roles
    cz: discretize.ContinuousZ | None  # linear: z-form with d_p as input column m
    cached: discretize.DiscreteZ | None  # the exact step for dt_s
    dt_s: float
    max_substep_s: float = 1.0  # RK4 substep of a nonlinear model

    @cached_property
    def n(self) -> int:
        return len(self.model.states)

    @cached_property
    def m(self) -> int:
        return len(self.model.inputs)

    @cached_property
    def ns(self) -> int:
        return self.n + len(DISTURBANCES)

    @cached_property
    def batch(self) -> int:
        return int(next(iter(self.coeffs.values())).shape[0])

    @cached_property
    def state_bounds(self) -> tuple[FloatArray, FloatArray]:
        """The declared range of each of the model's states (unbounded where none is)."""
        ranges = [self.model.ranges.get(x, (-np.inf, np.inf)) for x in self.model.states]
        return np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])


def make_augmented(
    model: Model, coeffs: Mapping[str, FloatArray], dt_s: float, max_substep_s: float = 1.0
) -> AugmentedModel:
    """Build the augmented model; a linear one gets its exact step for ``dt_s`` cached."""
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in coeffs.items()}
    batch = next(iter(arrays.values())).shape[0]
    r = roles(model)
    cz = cached = None
    if model.linear:
        d = descriptor(model.definition, arrays, batch)
        # d_p enters the pressure row scaled so that alone it gives dx_p/dt = d_p:
        # E·ẋ = … + c·e_p·d_p with c = 1 / (E⁻¹)_pp
        c = 1.0 / np.linalg.inv(d.E)[:, r.pressure, r.pressure]
        col = np.zeros((batch, len(model.states), 1))
        col[:, r.pressure, 0] = c
        ext = Descriptor(
            d.E,
            d.A0,
            np.concatenate([d.B0, col], axis=2),
            np.concatenate([d.B1, np.zeros_like(col)], axis=2),
        )
        cz = discretize.to_z_form(ext)
        cached = discretize.discretize(cz, dt_s)
    return AugmentedModel(model, arrays, r, cz, cached, float(dt_s), max_substep_s)


def with_step(am: AugmentedModel, dt_s: float) -> AugmentedModel:
    """The same model with its exact step cached for ``dt_s`` instead."""
    if am.cz is None or dt_s == am.dt_s:
        return replace(am, dt_s=float(dt_s))
    return replace(am, cached=discretize.discretize(am.cz, dt_s), dt_s=float(dt_s))


def effective_inputs(am: AugmentedModel, s: FloatArray, u: FloatArray) -> FloatArray:
    """u_eff = u with the fuel scaled by g_fuel and the steam leak added, (b, m)."""
    r, n = am.roles, am.n
    u_eff = u.copy()
    u_eff[:, r.fuel] = s[:, n + GAIN] * u[:, r.fuel]
    u_eff[:, r.feed] = s[:, n + FEED_GAIN] * u[:, r.feed]
    u_eff[:, r.steam] = u[:, r.steam] + s[:, n + LEAK]
    return u_eff


def input_jacobians(
    am: AugmentedModel, s: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """∂u_eff/∂s (b, m, ns) and ∂u_eff/∂u (b, m, m)."""
    r, n, b = am.roles, am.n, s.shape[0]
    ds = np.zeros((b, am.m, am.ns))
    ds[:, r.fuel, n + GAIN] = u[:, r.fuel]
    ds[:, r.feed, n + FEED_GAIN] = u[:, r.feed]
    ds[:, r.steam, n + LEAK] = 1.0
    du = np.broadcast_to(np.eye(am.m), (b, am.m, am.m)).copy()
    du[:, r.fuel, r.fuel] = s[:, n + GAIN]
    du[:, r.feed, r.feed] = s[:, n + FEED_GAIN]
    return ds, du


def _discrete(am: AugmentedModel, dt: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Ad (b, n, n) and Bd (b, n, m+1) for per-boiler steps dt (b,).

    The usual steps cost no exponential: the cached step (up to clock rounding) and a
    step of zero (a boiler a filter round leaves where it is: Ad = I, Bd = 0).
    """
    assert am.cz is not None and am.cached is not None
    cached = np.abs(dt - am.dt_s) <= 1e-9 * am.dt_s
    if cached.all():
        return am.cached.Ad, am.cached.Bd
    A, B = am.cz.A, am.cz.B
    b, n, m1 = B.shape
    Ad = np.broadcast_to(np.eye(n), (b, n, n)).copy()
    Bd = np.zeros((b, n, m1))
    Ad[cached], Bd[cached] = am.cached.Ad[cached], am.cached.Bd[cached]
    other = np.flatnonzero(~cached & (dt != 0.0))
    if len(other):
        M = np.zeros((len(other), n + m1, n + m1))
        M[:, :n, :n] = A[other] * dt[other, None, None]
        M[:, :n, n:] = B[other] * dt[other, None, None]
        # boilers that share coefficients and dt share one exponential
        flat, inverse = np.unique(M.reshape(len(other), -1), axis=0, return_inverse=True)
        Phi = expm(flat.reshape(-1, n + m1, n + m1))[inverse.reshape(-1)]
        Ad[other], Bd[other] = Phi[:, :n, :n], Phi[:, :n, n:]
    return Ad, Bd


def _in_domain(
    am: AugmentedModel, x: FloatArray, u_eff: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """x within the states' declared ranges and u_eff ≥ 0 (a flow), where the rates and
    their Jacobians are evaluated: an RK4 stage that overshoots, or a mean part-way through
    a wild re-acquisition, must not take x1^(9/8) of a negative x1 or u^(p − 1) of u < 0."""
    return np.clip(x, *am.state_bounds), np.maximum(u_eff, 0.0)


def _rates(am: AugmentedModel, x: FloatArray, u_eff: FloatArray, d_p: FloatArray) -> FloatArray:
    """The state's rates, evaluated in the model's domain (_in_domain)."""
    f = evaluate_rates(am.model.definition, *_in_domain(am, x, u_eff), am.coeffs)
    f[:, am.roles.pressure] += d_p
    return f


def step(
    am: AugmentedModel, s: FloatArray, u: FloatArray, dt: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Advance by dt (b,) with u and the disturbances held: (s', F = ∂s'/∂s, G = ∂s'/∂u)."""
    n, m, ns, r = am.n, am.m, am.ns, am.roles
    b = s.shape[0]
    u_eff = effective_inputs(am, s, u)
    ds, du = input_jacobians(am, s, u)
    s_new = s.copy()
    F = np.zeros((b, ns, ns))
    F[:, n:, n:] = np.eye(ns - n)
    G = np.zeros((b, ns, m))
    if am.cz is not None:
        Ad, Bd = _discrete(am, dt)
        # z' = Ad·z + Bd·[u_eff; d_p]
        v = np.concatenate([u_eff, s[:, n + OFFSET, None]], axis=1)
        s_new[:, :n] = np.einsum("bij,bj->bi", Ad, s[:, :n]) + np.einsum("bij,bj->bi", Bd, v)
        F[:, :n, :n] = Ad
        # ∂z'/∂d = Bd[:, :m]·∂u_eff/∂d + Bd[:, m]·∂d_p/∂d
        F[:, :n, n:] = Bd[:, :, :m] @ ds[:, :, n:]
        F[:, :n, n + OFFSET] += Bd[:, :, m]
        G[:, :n, :] = Bd[:, :, :m] @ du
        return s_new, F, G
    # nonlinear: RK4 substeps with inputs held, as twin_core.plant.boiler steps the truth
    d_p = s[:, n + OFFSET]
    k_sub = max(1, int(np.ceil(float(np.max(dt, initial=0.0)) / am.max_substep_s - 1e-9)))
    h = (dt / k_sub)[:, None]
    x = s[:, :n]
    for _ in range(k_sub):
        k1 = _rates(am, x, u_eff, d_p)
        k2 = _rates(am, x + 0.5 * h * k1, u_eff, d_p)
        k3 = _rates(am, x + 0.5 * h * k2, u_eff, d_p)
        k4 = _rates(am, x + h * k3, u_eff, d_p)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    s_new[:, :n] = np.clip(x, *am.state_bounds)
    # [F G; 0 I] = exp([A C; 0 0]·dt) with A = ∂f/∂x (n, n) and C = ∂f/∂[d; u] at the
    # start: F_x = e^(A·dt) and [F_d G] = W·C with W = ∫₀^dt e^(A·τ) dτ = dt·φ₁(A·dt)
    dfdx, dfdu = rate_jacobians(am.model.definition, *_in_domain(am, s[:, :n], u_eff), am.coeffs)
    C = np.zeros((b, n, ns - n + m))
    C[:, :, : ns - n] = dfdu @ ds[:, :, n:]
    C[:, r.pressure, OFFSET] += 1.0
    C[:, :, ns - n :] = dfdu @ du
    E, phi1 = expm_phi1(dfdx * dt[:, None, None])
    F[:, :n, :n] = E
    WC = (phi1 * dt[:, None, None]) @ C
    F[:, :n, n:] = WC[:, :, : ns - n]
    G[:, :n, :] = WC[:, :, ns - n :]
    return s_new, F, G


def physical(
    am: AugmentedModel, s: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The model's state x (b, n), ∂x/∂s (b, n, ns) and ∂x/∂u (b, n, m)."""
    n, b = am.n, s.shape[0]
    dx_ds = np.zeros((b, n, am.ns))
    dx_ds[:, :, :n] = np.eye(n)
    if am.cz is None:
        return s[:, :n].copy(), dx_ds, np.zeros((b, n, am.m))
    J = am.cz.J[:, :, : am.m]
    ds, du = input_jacobians(am, s, u)
    # x = z + J·u_eff
    x = s[:, :n] + np.einsum("bij,bj->bi", J, effective_inputs(am, s, u))
    dx_ds[:, :, n:] = J @ ds[:, :, n:]
    return x, dx_ds, J @ du


def observe(
    am: AugmentedModel, s: FloatArray, u: FloatArray, names: tuple[str, ...]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Named model variables (states, outputs, inputs) (b, k) with ∂/∂s (b, k, ns), ∂/∂u.

    An input's value is the valve position u itself (what its sensor reads), not u_eff.
    """
    model, b = am.model, s.shape[0]
    x, dx_ds, dx_du = physical(am, s, u)
    need_y = any(nm in model.outputs for nm in names)
    if need_y:
        u_eff = effective_inputs(am, s, u)
        ds, du = input_jacobians(am, s, u)
        y, dydx, dydu = output_jacobians(model, x, u_eff)
        dy_ds = dydx @ dx_ds + dydu @ ds
        dy_du = dydx @ dx_du + dydu @ du
    v = np.empty((b, len(names)))
    d_s = np.zeros((b, len(names), am.ns))
    d_u = np.zeros((b, len(names), am.m))
    for k, nm in enumerate(names):
        if nm in model.states:
            i = model.states.index(nm)
            v[:, k], d_s[:, k], d_u[:, k] = x[:, i], dx_ds[:, i], dx_du[:, i]
        elif nm in model.outputs:
            i = model.outputs.index(nm)
            v[:, k], d_s[:, k], d_u[:, k] = y[:, i], dy_ds[:, i], dy_du[:, i]
        elif nm in model.inputs:
            i = model.inputs.index(nm)
            v[:, k] = u[:, i]
            d_u[:, k, i] = 1.0
        else:
            raise ValueError(f"{model.name}: no variable {nm!r}")
    return v, d_s, d_u


def measure(
    am: AugmentedModel, s: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Predicted MEASURED signals h (b, k) in model units, H = ∂h/∂s, D = ∂h/∂u.

    Steam flow sees the steam valve, not the leak. In the seed model it measures μP; in
    bell_astrom it is the drum's steam outflow (c_v·u2 − r_0)·x1 [kg/s] of the density
    balance, the formula twin_core/model/rating.py converts to t/h.
    """
    var = VARIABLE[am.model.name]
    names = tuple(var[sig] for sig in MEASURED)
    h, H, D = observe(am, s, u, names)
    if am.model.name == "bell_astrom":
        k, r = MEASURED.index("steam_flow"), am.roles
        x1, u2 = s[:, r.pressure], u[:, r.steam]
        c_v, r_0 = am.coeffs["c_v"], am.coeffs["r_0"]
        # q_s = (c_v·u2 − r_0)·x1
        h[:, k] = (c_v * u2 - r_0) * x1
        H[:, k] = 0.0
        H[:, k, r.pressure] = c_v * u2 - r_0
        D[:, k] = 0.0
        D[:, k, r.steam] = c_v * x1
    return h, H, D


def process_noise(
    F: FloatArray,
    G: FloatArray,
    dt: FloatArray,
    q_s: FloatArray,
    q_u: FloatArray | None,
) -> FloatArray:
    """Discrete process noise over a step, (b, ns, ns).

    Qd = ½(F·Qc·Fᵀ + Qc)·dt        (trapezoid, second order in dt) for the white noise of
                                   PSD q_s (ns,) or per boiler (b, ns) on the augmented
                                   state's rates, and
       + G·diag(q_u/dt)·Gᵀ          for white input noise of PSD q_u (b, m): held over a
                                   step, its average has variance q_u/dt.
    """
    q = np.broadcast_to(q_s, (F.shape[0], F.shape[1]))
    # Qc is diagonal: F·Qc·Fᵀ = (F·√q_s)·(F·√q_s)ᵀ over the states it is nonzero on
    nz = np.flatnonzero(q.any(axis=0))
    Fq = F[:, :, nz] * np.sqrt(q[:, None, nz])
    FQF = Fq @ Fq.transpose(0, 2, 1)
    Qc = q[:, :, None] * np.eye(q.shape[1])
    Q = 0.5 * (FQF + Qc) * dt[:, None, None]
    if q_u is not None:
        w = np.where(dt > 0, 1.0 / np.where(dt > 0, dt, 1.0), 0.0)
        Q = Q + (G * (q_u * w[:, None])[:, None, :]) @ G.transpose(0, 2, 1)
    out: FloatArray = 0.5 * (Q + Q.transpose(0, 2, 1))
    return out
