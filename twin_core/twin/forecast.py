"""Forecasts of pressure, level and valves with uncertainty bands, from the estimate.

From the filter's estimate (mean s, covariance P) the forecast runs the closed loop ahead
on a coarse step (1 s by default: the plant step is exact for any dt), under one stated
assumption about the future:

(a) governors: the steam valve stays where it is, the leak and the other disturbances
    keep their estimated values, and the PI governors (given gains, given integral
    states) act on the predicted state;
(b) a plan: given valve positions over time for some inputs (a steam-demand profile, say)
    or for all of them (what-if); governors act on the inputs the plan leaves out.

The mean goes through the saturating closed loop (twin_core.model.governors.pid_step, the
governor law itself). The covariance goes through the closed loop's linearization along
the mean, over c = [s; governor integrals; governors' previous outputs]:

    u = clip(kp·(sp − y) + I)          ∂u/∂c = −kp·∂y/∂c + ∂I/∂c   linear
                                              0                      at a limit
                                              ∂u_prev/∂c             at a rate limit
    I' = I + ki·(sp − y)·h             ∂I'/∂c = ∂I/∂c − ki·h·∂y/∂c (0 while winding)
    s' = f(s, u)                       ∂s'/∂c = F·∂s/∂c + G·∂u/∂c
    P_c' = Φ·P_c·Φᵀ + Q                with Q the model error on the states (no sensor
                                       noise: it is the future; the disturbances' random
                                       walks only with disturbance_walk=True)

A derivative term (kd) acts in the mean but is left out of the linearization. An input
held at its last sample carries no error of its own here: the filter has fitted the state
and the disturbances to that sample already (the leak absorbs a steam-valve error), and
adding the sensor's σ again made the bell_astrom level bands hold 99-100 % instead of 90 %.
Bands are
mean ± z·std of the true value (z = 1.645 for 90 %). A limit's crossing time is where the
mean crosses; its band is where the band edges cross: P(X(t) beyond L) = 5 % when the near
edge touches L and 95 % when the far edge does, so the two times bound the crossing time
with 90 % (a first-passage time read from the marginals, exact for a monotone approach).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cache
from statistics import NormalDist
from typing import Literal

import numpy as np

from twin_core.model.governors import PIDParams, PIDState, pid_step
from twin_core.model.instruments import RULES
from twin_core.model.models import Model, get_model
from twin_core.model.rating import VARIABLE, Rating, to_engineering
from twin_core.model.scenario import Pid, builtin, measured_of
from twin_core.model.terms import FloatArray
from twin_core.twin import augmented as aug
from twin_core.twin import kernels
from twin_core.twin.augmented import MEASURED
from twin_core.twin.bounds import check_forecast_span
from twin_core.twin.estimation import DEFAULT_GOVERNOR_SCENARIO, FilterParams, FilterState


@dataclass(frozen=True)
class Governors:
    """The governors the forecast closes the loop with, all fields over (b, g).

    cov: joint covariance (b, nc, nc) of [s; integral; prev_output] with the estimate, or
    None for governor states known exactly (uncorrelated with s).
    noise_psd: (b, g) PSD [unit²·s] of the sensor noise on what each governor acts on
    (σ²·sample period, model units); the governors pass it to their valves over the
    horizon. None: governors acting on the true value.
    """

    inputs: tuple[str, ...]
    measured: tuple[str, ...]
    params: PIDParams
    state: PIDState
    cov: FloatArray | None = None
    noise_psd: FloatArray | None = None


def scenario_gains(
    model: Model, batch: int, scenario: str | None = None
) -> tuple[tuple[str, ...], tuple[str, ...], PIDParams]:
    """Governed inputs, what each regulates, and their gains and limits from a scenario."""
    names, measured, fields = _gains(model.name, scenario or DEFAULT_GOVERNOR_SCENARIO[model.name])
    params = PIDParams(
        **{f: np.tile(np.asarray(v, dtype=np.float64), (batch, 1)) for f, v in fields}
    )
    return names, measured, params


@cache
def _gains(
    model: str, scenario: str
) -> tuple[tuple[str, ...], tuple[str, ...], tuple[tuple[str, tuple[float, ...]], ...]]:
    """The governors of a built-in scenario, parsed once (immutable: it is shared)."""
    sc = builtin(scenario)
    if sc.model != model:
        raise ValueError(f"scenario {sc.name!r} is for {sc.model}, not {model}")
    names = tuple(n for n in get_model(model).inputs if isinstance(sc.inputs[n], Pid))
    fields: dict[str, list[float]] = {f: [] for f in PIDParams.__dataclass_fields__}
    for n in names:
        spec = sc.inputs[n]
        assert isinstance(spec, Pid)
        rates = spec.rate_limits or (np.inf, np.inf)
        for f, v in (
            ("setpoint", spec.setpoint),
            ("kp", spec.kp),
            ("ki", spec.ki),
            ("kd", spec.kd),
            ("tf_s", spec.tf_s),
            ("lo", spec.limits[0]),
            ("hi", spec.limits[1]),
            ("rate_down", rates[0]),
            ("rate_up", rates[1]),
        ):
            fields[f].append(v)
    measured = tuple(measured_of(sc, n) for n in names)
    return names, measured, tuple((f, tuple(v)) for f, v in fields.items())


def bumpless(
    est: FilterState,
    fp: FilterParams,
    inputs: tuple[str, ...],
    measured: tuple[str, ...],
    params: PIDParams,
) -> Governors:
    """Governor states that reproduce the current valves from the estimate.

    The twin does not see the onboard integrals; it takes I = u − kp·(sp − ŷ), so the first
    output is the measured valve u, and carries the uncertainty of ŷ and u into P_c.
    """
    am, b = fp.am, fp.batch
    g, ns = len(inputs), am.ns
    gidx = [am.model.inputs.index(n) for n in inputs]
    y, dy_ds, dy_du = aug.observe(am, est.s, est.u, measured)
    u = est.u[:, gidx]
    integral = u - params.kp * (params.setpoint - y)
    state = PIDState(integral, np.zeros((b, g)), y.copy(), u.copy())
    # c = [s; I; u_prev] as a function of (s, u): ∂I/∂s = kp·∂y/∂s, ∂I/∂u = 1 + kp·∂y/∂u
    C = np.zeros((b, ns + 2 * g, ns + g))
    C[:, :ns, :ns] = np.eye(ns)
    C[:, ns : ns + g, :ns] = params.kp[:, :, None] * dy_ds
    C[:, ns : ns + g, ns:] = np.eye(g) + params.kp[:, :, None] * dy_du[:, :, gidx]
    C[:, ns + g :, ns:] = np.eye(g)
    Pin = np.zeros((b, ns + g, ns + g))
    Pin[:, :ns, :ns] = est.P
    Pin[:, ns:, ns:] = np.einsum("bj,jk->bjk", fp.input_var[:, gidx], np.eye(g))
    cov = C @ Pin @ C.transpose(0, 2, 1)
    return Governors(inputs, measured, params, state, cov, measurement_psd(fp, measured))


def measurement_psd(fp: FilterParams, measured: tuple[str, ...]) -> FloatArray:
    """(b, g) PSD σ²·period of the sensor a governor of each measured variable reads aboard:
    the first signal of twin_core.model.rating.SIGNALS that measures it (level_a for the level,
    as twin_core.plant.onboard picks), its σ in the filter's R and its rate in the specs."""
    var = VARIABLE[fp.model.name]
    out = np.zeros((fp.batch, len(measured)))
    for j, name in enumerate(measured):
        signal = next((s for s in MEASURED if var[s] == name), None)
        if signal is not None:
            out[:, j] = fp.R[:, MEASURED.index(signal)] / RULES[signal].rate_hz
    return out


def default_governors(est: FilterState, fp: FilterParams) -> Governors:
    """The default scenario's governors, started bumpless from the estimate."""
    return bumpless(est, fp, *scenario_gains(fp.model, fp.batch))


@dataclass(frozen=True)
class InputPlan:
    """Valve positions from given lead times on (held until the next): (T,) or (T, b)."""

    lead_s: FloatArray
    values: Mapping[str, FloatArray]

    def at(self, lead: float, batch: int) -> dict[str, FloatArray]:
        k = int(np.searchsorted(self.lead_s, lead + 1e-9, side="right")) - 1
        k = max(k, 0)
        return {
            n: np.broadcast_to(np.asarray(v, dtype=np.float64)[k], (batch,))
            for n, v in self.values.items()
        }


@dataclass(frozen=True)
class Limit:
    """An alarm limit on a model variable: crossed when the variable goes below/above value."""

    name: str
    variable: str
    value: float | FloatArray
    direction: Literal["below", "above"]


@dataclass(frozen=True)
class Crossing:
    """When a limit is first crossed, as lead times [s] per boiler (NaN: not in the horizon).

    mean_s where the mean crosses; early_s and late_s where the near and far band edges do.
    """

    limit: Limit
    mean_s: FloatArray
    early_s: FloatArray
    late_s: FloatArray
    horizon_s: float
    band: float

    def describe(self, boiler: int = 0) -> str:
        """ "low_low_level in 42 s, 90 % band 35–50 s"."""
        m, lo, hi = (float(a[boiler]) for a in (self.mean_s, self.early_s, self.late_s))
        pct = f"{100 * self.band:.0f} %"
        if np.isnan(lo):
            return f"{self.limit.name}: no crossing within {self.horizon_s:.0f} s"
        head = (
            f"{self.limit.name} in {m:.0f} s" if not np.isnan(m) else f"{self.limit.name} possible"
        )
        tail = f"{hi:.0f} s" if not np.isnan(hi) else f"beyond {self.horizon_s:.0f} s"
        return f"{head}, {pct} band {lo:.0f}–{tail}"


@dataclass(frozen=True)
class Forecast:
    """Mean and std (T+1, b, k) of the model's variables at lead times lead_s (T+1,)."""

    model: str
    assumption: str
    t0_s: FloatArray  # (b,)
    lead_s: FloatArray
    names: tuple[str, ...]
    mean: FloatArray
    std: FloatArray
    band: float
    crossings: tuple[Crossing, ...]

    def __getitem__(self, name: str) -> tuple[FloatArray, FloatArray]:
        """(mean, std) of one variable, each (T+1, b)."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise KeyError(f"no variable {name!r}; variables: {list(self.names)}") from None
        return self.mean[:, :, i], self.std[:, :, i]

    @property
    def z(self) -> float:
        return NormalDist().inv_cdf(0.5 + self.band / 2.0)


def _first_crossing(lead: FloatArray, v: FloatArray, limit: FloatArray, below: bool) -> FloatArray:
    """First lead time (b,) at which v (T+1, b) reaches the limit, interpolated; NaN if never."""
    hit = v <= limit if below else v >= limit
    k = np.argmax(hit, axis=0)
    cols = np.arange(v.shape[1])
    km = np.maximum(k - 1, 0)
    v0, v1 = v[km, cols], v[k, cols]
    frac = np.where(v1 != v0, (limit - v0) / np.where(v1 != v0, v1 - v0, 1.0), 0.0)
    t = np.where(k == 0, lead[0], lead[km] + np.clip(frac, 0.0, 1.0) * (lead[k] - lead[km]))
    out: FloatArray = np.where(hit.any(axis=0), t, np.nan)
    return out


def crossing(fc: Forecast, limit: Limit) -> Crossing:
    """The crossing times of one limit in a forecast."""
    mean, std = fc[limit.variable]
    L = np.broadcast_to(np.asarray(limit.value, dtype=np.float64), mean.shape[1:])
    below = limit.direction == "below"
    near = mean - fc.z * std if below else mean + fc.z * std
    far = mean + fc.z * std if below else mean - fc.z * std
    return Crossing(
        limit,
        _first_crossing(fc.lead_s, mean, L, below),
        _first_crossing(fc.lead_s, near, L, below),
        _first_crossing(fc.lead_s, far, L, below),
        float(fc.lead_s[-1]),
        fc.band,
    )


CHUNK = 64
"""Boilers the compiled forecast takes through the horizon at a time: its working set,
about 2.5 kB a boiler for the seed model, then stays in the cache."""


def forecast(
    est: FilterState,
    fp: FilterParams,
    governors: Governors | None = None,
    *,
    horizon_s: float = 600.0,
    step_s: float = 1.0,
    plan: InputPlan | None = None,
    limits: Sequence[Limit] = (),
    band: float = 0.90,
    disturbance_walk: bool = False,
    engine: Literal["numba", "numpy"] = "numba",
) -> Forecast:
    """Forecast every boiler from its estimate; see the module docstring for the maths.

    governors: who acts on the inputs no plan fixes (default_governors(est, fp) for the
    onboard governors started bumpless; None: every unplanned input held where it is).
    disturbance_walk: let the disturbances keep random-walking over the horizon at the
    filter's rates (wider bands) instead of holding them at their estimates.
    engine: "numba" runs a linear model without outputs whose governors measure states
    (the seed model) in the compiled loop twin_core.twin.kernels.linear_forecast, anything else
    in numpy; "numpy" always in numpy (the reference the tests hold the kernel to).
    """
    check_forecast_span(horizon_s, step_s)  # bounded in points, before any allocation
    if not 0 < band < 1:
        raise ValueError(f"band must be in (0, 1), got {band}")
    if engine not in ("numba", "numpy"):
        raise ValueError(f"unknown engine {engine!r}; known: numba, numpy")
    am, model = aug.with_step(fp.am, step_s), fp.model
    ns = am.ns
    planned = set(plan.values) if plan is not None else set()
    unknown = sorted(planned - set(model.inputs))
    if unknown:
        raise ValueError(f"plan: {unknown[0]!r} is not an input of {model.name}")
    gov = _keep_unplanned(governors, planned, ns) if governors is not None else None
    loop = _Loop.setup(est, fp, am, gov, horizon_s, step_s, plan, disturbance_walk)
    run = _run_compiled if engine == "numba" and loop.compilable() else _run_numpy
    mean, var = run(loop)
    assumption = "plan" if plan is not None else "governors"
    if plan is not None and gov is not None:
        assumption = "plan+governors"
    fc = Forecast(
        model.name,
        assumption,
        est.t_s.copy(),
        loop.lead,
        loop.names,
        mean,
        np.sqrt(np.maximum(var, 0.0)),
        band,
        (),
    )
    return replace(fc, crossings=tuple(crossing(fc, lim) for lim in limits))


@dataclass(frozen=True)
class _Loop:
    """What both forms of the forecast loop start from.

    c is ordered [x; integrals; previous outputs; disturbances]: the disturbances' rows of
    Φ are the identity, so only the first n + 2g rows of P_c need propagating.
    """

    est: FilterState
    am: aug.AugmentedModel
    gov: Governors | None
    plan: InputPlan | None
    step_s: float
    n_steps: int
    lead: FloatArray
    names: tuple[str, ...]
    gidx: list[int]
    Pc: FloatArray  # (b, nc, nc) at lead 0
    q_s: FloatArray  # (ns,)
    nvar: FloatArray | None  # (b, g) variance of the governors' sensor noise over a step

    @staticmethod
    def setup(
        est: FilterState,
        fp: FilterParams,
        am: aug.AugmentedModel,
        gov: Governors | None,
        horizon_s: float,
        step_s: float,
        plan: InputPlan | None,
        disturbance_walk: bool,
    ) -> _Loop:
        model, ns, n = fp.model, am.ns, am.n
        g = len(gov.inputs) if gov is not None else 0
        n_steps = round(horizon_s / step_s)
        lead: FloatArray = np.arange(n_steps + 1, dtype=np.float64) * np.float64(step_s)
        orig = [*range(n), *range(ns, ns + 2 * g), *range(n, ns)]  # c index → [s; I; u]
        P0 = np.zeros((fp.batch, ns + 2 * g, ns + 2 * g))
        if gov is not None and gov.cov is not None:
            P0[:] = gov.cov
        else:
            P0[:, :ns, :ns] = est.P
        q_s = fp.q_s.copy()
        if not disturbance_walk:
            q_s[n:] = 0.0  # the disturbances keep their estimated values (and uncertainty)
        # held over a forecast step, white noise of PSD q has variance q/step_s
        nvar = None if gov is None or gov.noise_psd is None else gov.noise_psd / step_s
        return _Loop(
            est,
            am,
            gov,
            plan,
            float(step_s),
            n_steps,
            lead,
            model.states + model.outputs + model.inputs,
            [model.inputs.index(nm) for nm in gov.inputs] if gov is not None else [],
            P0[:, orig][:, :, orig],
            q_s,
            nvar,
        )

    def compilable(self) -> bool:
        """Whether twin_core.twin.kernels.linear_forecast computes this forecast."""
        model = self.am.model
        measured_states = self.gov is None or all(v in model.states for v in self.gov.measured)
        return self.am.cz is not None and not model.outputs and measured_states


def _run_compiled(loop: _Loop) -> tuple[FloatArray, FloatArray]:
    """Mean and variance (T+1, b, k) from the compiled loop (a linear model, no outputs),
    CHUNK boilers at a time so that the kernel's working set stays in the cache."""
    am, gov, est = loop.am, loop.gov, loop.est
    assert am.cached is not None and am.cz is not None
    b, m, g = am.batch, am.m, len(loop.gidx)
    if gov is not None:
        p, st = gov.params, gov.state
        pid = np.stack([getattr(p, f) for f in PIDParams.__dataclass_fields__], axis=1)
        pstate = np.stack([getattr(st, f) for f in PIDState.__dataclass_fields__], axis=1)
        gmeas = np.array([am.model.states.index(v) for v in gov.measured], dtype=np.int64)
    else:
        pid, pstate, gmeas = np.zeros((b, 9, 0)), np.zeros((b, 4, 0)), np.zeros(0, np.int64)
    if loop.plan is not None:
        lead_p = np.asarray(loop.plan.lead_s, dtype=np.float64)
        pidx = np.array([am.model.inputs.index(nm) for nm in loop.plan.values], dtype=np.int64)
        tp = len(lead_p)
        vals = [
            np.broadcast_to(np.asarray(v, dtype=np.float64).reshape(tp, -1), (tp, b)).T
            for v in loop.plan.values.values()
        ]
        pval = np.stack(vals, axis=2)  # (b, Tp, p)
    else:
        lead_p, pidx, pval = np.zeros(1), np.zeros(0, np.int64), np.zeros((b, 1, 0))
    # per-boiler inputs, boiler axis first; the kernel takes each chunk boiler-last
    rows = (
        am.cached.Ad,
        am.cached.Bd,
        am.cz.J[:, :, :m],
        est.s,
        est.u,
        loop.Pc,
        pid,
        pstate,
        loop.nvar if loop.nvar is not None else np.zeros((b, g)),
        pval,
    )
    roles = np.array([am.roles.fuel, am.roles.feed, am.roles.steam], dtype=np.int64)
    gidx = np.array(loop.gidx, dtype=np.int64)
    q_s = np.ascontiguousarray(loop.q_s, dtype=np.float64)
    k = len(loop.names)
    mean = np.empty((loop.n_steps + 1, b, k))
    var = np.empty_like(mean)
    for i0 in range(0, b, CHUNK):
        i1 = min(i0 + CHUNK, b)
        Ad, Bd, J, s, u, Pc, pid_c, pst, nvar, pv = (
            np.ascontiguousarray(np.moveaxis(a[i0:i1], 0, -1)) for a in rows
        )
        mc = np.empty((loop.n_steps + 1, k, i1 - i0))
        vc = np.empty_like(mc)
        kernels.linear_forecast(
            Ad, Bd, J, s, u, Pc, roles, gidx, gmeas, pid_c, pst, loop.nvar is not None, nvar,
            q_s, lead_p, pidx, pv,
            loop.step_s, loop.n_steps, mc, vc,
        )  # fmt: skip
        mean[:, i0:i1] = mc.transpose(0, 2, 1)
        var[:, i0:i1] = vc.transpose(0, 2, 1)
    return mean, var


def _run_numpy(loop: _Loop) -> tuple[FloatArray, FloatArray]:
    """Mean and variance (T+1, b, k) from the loop in numpy, for any model."""
    am, gov, est, plan, step_s = loop.am, loop.gov, loop.est, loop.plan, loop.step_s
    model, b, n, names, gidx = am.model, am.batch, am.n, loop.names, loop.gidx
    g = len(gidx)
    nc = am.ns + 2 * g
    X, GI, GU = slice(0, n), slice(n, n + g), slice(n + g, n + 2 * g)
    D, npg = slice(n + 2 * g, nc), n + 2 * g
    h = np.full(b, step_s)
    mean = np.empty((loop.n_steps + 1, b, len(names)))
    var = np.empty_like(mean)
    Pc = loop.Pc.copy()
    eye_I = np.zeros((g, nc))
    eye_I[:, GI] = np.eye(g)
    eye_u = np.zeros((g, nc))
    eye_u[:, GU] = np.eye(g)
    s, gs, nvar = est.s.copy(), gov.state if gov is not None else None, loop.nvar
    du_dn = dI_dn = np.zeros((b, g))
    L = np.zeros((b, len(names), nc))
    M = np.zeros((b, g, nc))
    Phi = np.zeros((b, npg, nc))  # the rows of Φ for [x; I; u]
    for k in range(loop.n_steps + 1):
        u = est.u.copy()
        if plan is not None:
            for nm, val in plan.at(float(loop.lead[k]), b).items():
                u[:, model.inputs.index(nm)] = val
        du_dc = np.zeros((b, g, nc))
        if gov is not None and gs is not None:
            prev = np.where(np.isnan(gs.prev_output), est.u[:, gidx], gs.prev_output)
            u[:, gidx] = prev
            y, dy_ds, dy_du = aug.observe(am, s, u, gov.measured)
            M[:, :, X], M[:, :, D] = dy_ds[:, :, :n], dy_ds[:, :, n:]
            M[:, :, GU] = dy_du[:, :, gidx]
            p = gov.params
            gs_new, u_gov = pid_step(gs, y, p, step_s)
            e = p.setpoint - y
            v = p.kp * e + gs.integral + gs_new.deriv
            lim = np.clip(v, p.lo, p.hi)
            rate = ~np.isnan(gs.prev_measured) & (u_gov != lim)
            linear = ~rate & (lim == v)
            winding = (u_gov != v) & (np.sign(p.ki * e) == np.sign(v - u_gov))
            du_dc = np.where(linear[:, :, None], eye_I - p.kp[:, :, None] * M, 0.0)
            du_dc = np.where(rate[:, :, None], eye_u, du_dc)
            dI_dc = eye_I - np.where(winding, 0.0, p.ki * step_s)[:, :, None] * M
            # the sensor noise n the governors act on: ∂u/∂n = −kp (linear), ∂I'/∂n = −ki·h
            du_dn = np.where(linear, -p.kp, 0.0)
            dI_dn = np.where(winding, 0.0, -p.ki * step_s)
            u[:, gidx] = u_gov
        v_rec, d_s, d_u = aug.observe(am, s, u, names)
        L[:, :, X], L[:, :, n:npg], L[:, :, D] = d_s[:, :, :n], 0.0, d_s[:, :, n:]
        if g:
            L += d_u[:, :, gidx] @ du_dc
        mean[k] = v_rec
        var[k] = np.einsum("bki,bki->bk", L @ Pc, L)
        if nvar is not None:
            var[k] += np.einsum("bkg,bg->bk", (d_u[:, :, gidx] * du_dn[:, None, :]) ** 2, nvar)
        if k == loop.n_steps:
            break
        s, F, G = aug.step(am, s, u, h)
        Phi[:, X, X], Phi[:, X, D] = F[:, :n, :n], F[:, :n, n:]
        Phi[:, X, n:npg] = 0.0
        if g:
            Phi[:, X, :] += G[:, :n, gidx] @ du_dc
            Phi[:, GI, :] = dI_dc
            Phi[:, GU, :] = du_dc
            gs = gs_new
        Qs = aug.process_noise(F, G, h, loop.q_s, None)
        # P_c = Φ·P_c·Φᵀ + Q, by blocks: T = Φ_p·P_c; P_pp = T·Φ_pᵀ, P_pd = T_d, P_dd kept
        T = Phi @ Pc
        Pc[:, :npg, :npg] = T @ Phi.transpose(0, 2, 1)
        Pc[:, :npg, D] = T[:, :, D]
        Pc[:, D, :npg] = T[:, :, D].transpose(0, 2, 1)
        Pc[:, X, X] += Qs[:, :n, :n]
        Pc[:, X, D] += Qs[:, :n, n:]
        Pc[:, D, X] += Qs[:, n:, :n]
        Pc[:, D, D] += Qs[:, n:, n:]
        if nvar is not None:
            # P_pp += Γ·diag(σ_n²)·Γᵀ, Γ = ∂[x; I; u]'/∂n
            Gam = np.zeros((b, npg, g))
            Gam[:, X] = G[:, :n, gidx] * du_dn[:, None, :]
            Gam[:, GI] = np.einsum("bg,gh->bgh", dI_dn, np.eye(g))
            Gam[:, GU] = np.einsum("bg,gh->bgh", du_dn, np.eye(g))
            Pc[:, :npg, :npg] += (Gam * nvar[:, None, :]) @ Gam.transpose(0, 2, 1)
    return mean, var


def _keep_unplanned(gov: Governors, planned: set[str], ns: int) -> Governors | None:
    """Governors without the inputs a plan fixes (and the matching rows of their cov)."""
    keep = [j for j, n in enumerate(gov.inputs) if n not in planned]
    if len(keep) == len(gov.inputs):
        return gov
    if not keep:
        return None
    g = len(gov.inputs)

    def sub(a: FloatArray) -> FloatArray:
        return a[:, keep]

    params = PIDParams(**{f: sub(getattr(gov.params, f)) for f in PIDParams.__dataclass_fields__})
    state = PIDState(*(sub(getattr(gov.state, f)) for f in PIDState.__dataclass_fields__))
    cov = None
    if gov.cov is not None:
        rows = list(range(ns)) + [ns + j for j in keep] + [ns + g + j for j in keep]
        cov = gov.cov[:, rows][:, :, rows]
    return Governors(
        tuple(gov.inputs[j] for j in keep),
        tuple(gov.measured[j] for j in keep),
        params,
        state,
        cov,
        None if gov.noise_psd is None else gov.noise_psd[:, keep],
    )


def engineering_bands(
    fc: Forecast, model: Model, rating: Rating
) -> dict[str, tuple[FloatArray, FloatArray, FloatArray]]:
    """Every signal as (mean, lower, upper) in engineering units, through twin_core.model.rating.

    The conversion is affine per signal except bell_astrom's steam flow, whose band edges
    combine the edges of x1 and u2 (a bound, not a quantile).
    """
    cols = {n: i for i, n in enumerate(fc.names)}

    def at(sign: float) -> dict[str, FloatArray]:
        return to_engineering(
            model,
            rating,
            {n: fc.mean[:, :, i] + sign * fc.z * fc.std[:, :, i] for n, i in cols.items()},
        )

    mid, lo, hi = at(0.0), at(-1.0), at(1.0)
    return {
        sig: (mid[sig], np.minimum(lo[sig], hi[sig]), np.maximum(lo[sig], hi[sig])) for sig in mid
    }
