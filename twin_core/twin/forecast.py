"""Forecasts of pressure, level and valves with uncertainty bands, from the estimate.

From the filter's estimate (mean s, covariance P) the forecast runs the closed loop ahead
at the governors' own step (GOVERNOR_STEP_S, 1 s; the plant step is exact for any dt),
whatever step the forecast is reported at, under one stated assumption about the future:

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


GOVERNOR_STEP_S = 1.0
"""The step [s] at which the forecast samples its governors and steps the plant,
whatever step its output is asked at (the output step only chooses the times reported).
Aboard the governors sample every 0.1 s (twin_core.plant.onboard); bench/forecast_step.py
measures what the coarser 1 s costs against it."""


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
    # what the bands assume of the steam demand: the PSD (b,) [valve fraction²/s] of its
    # random walk (twin_core.twin.demand), None: held (or planned); and the closed loop's step
    demand_psd: FloatArray | None = None
    governor_step_s: float = GOVERNOR_STEP_S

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
    demand_psd: FloatArray | None = None,
    governor_step_s: float = GOVERNOR_STEP_S,
    engine: Literal["numba", "numpy"] = "numba",
    walk_planned: bool = False,
) -> Forecast:
    """Forecast every boiler from its estimate; see the module docstring for the maths.

    governors: who acts on the inputs no plan fixes (default_governors(est, fp) for the
    onboard governors started bumpless; None: every unplanned input held where it is).
    step_s: the step of the reported times 0, step_s, 2·step_s, … (within the horizon).
    The closed loop runs at ``governor_step_s`` whatever step_s is, so forecasts asked at
    different steps agree where their times coincide; a time between two governor samples
    is the plant advanced from the earlier one with its valves held (exact for the plant).
    A plan's change takes effect at the first governor sample at or after it.
    disturbance_walk: let the disturbances keep random-walking over the horizon at the
    filter's rates (wider bands) instead of holding them at their estimates.
    demand_psd: (b,) PSD [valve fraction²/s] of the steam demand's movement over the
    horizon, a random walk on the effective steam valve (through d_leak, which adds to
    it) that widens the bands, not the mean (twin_core.twin.demand learns it from each
    boiler's steam valve); not where a plan sets the steam valve, unless ``walk_planned``
    (the plan's own uncertainty: the demand moves about the plan as it would about a held
    valve). None: the demand holds.
    engine: "numba" runs a linear model without outputs whose governors measure states
    (the seed model), reported on the governors' sampling grid, in the compiled loop
    twin_core.twin.kernels.linear_forecast, anything else in numpy; "numpy" always in
    numpy (the reference the tests hold the kernel to).
    """
    check_forecast_span(horizon_s, step_s)  # bounded in points, before any allocation
    if not 0 < band < 1:
        raise ValueError(f"band must be in (0, 1), got {band}")
    if not (np.isfinite(governor_step_s) and governor_step_s > 0):
        raise ValueError(f"governor_step_s must be a positive step, got {governor_step_s!r}")
    if engine not in ("numba", "numpy"):
        raise ValueError(f"unknown engine {engine!r}; known: numba, numpy")
    am, model = aug.with_step(fp.am, governor_step_s), fp.model
    ns = am.ns
    planned = set(plan.values) if plan is not None else set()
    unknown = sorted(planned - set(model.inputs))
    if unknown:
        raise ValueError(f"plan: {unknown[0]!r} is not an input of {model.name}")
    gov = _keep_unplanned(governors, planned, ns) if governors is not None else None
    fine = bool(limits)  # a limit's crossing is sought at every governor sample
    q_s = np.tile(fp.q_s, (fp.batch, 1))
    if not disturbance_walk:
        q_s[:, am.n :] = 0.0  # the disturbances keep their estimated values (and uncertainty)
    walk = None
    if demand_psd is not None and (walk_planned or model.inputs[am.roles.steam] not in planned):
        walk = np.broadcast_to(np.asarray(demand_psd, dtype=np.float64), fp.batch).copy()
        q_s[:, am.n + aug.LEAK] += walk
    loop = _Loop.setup(est, fp, am, gov, horizon_s, step_s, plan, q_s, fine)
    run = _run_compiled if engine == "numba" and loop.compilable() else _run_numpy
    mean, var = run(loop)
    assumption = "plan" if plan is not None else "governors"
    if plan is not None and gov is not None:
        assumption = "plan+governors"
    every = Forecast(
        model.name,
        assumption,
        est.t_s.copy(),
        loop.times,
        loop.names,
        mean,
        np.sqrt(np.maximum(var, 0.0)),
        band,
        (),
        walk,
        float(governor_step_s),
    )
    crossings = tuple(crossing(every, lim) for lim in limits)
    rows = loop.out_rows
    return replace(
        every, lead_s=every.lead_s[rows], mean=mean[rows], std=every.std[rows], crossings=crossings
    )


@dataclass(frozen=True)
class _Loop:
    """What both forms of the forecast loop start from.

    c is ordered [x; integrals; previous outputs; disturbances]: the disturbances' rows of
    Φ are the identity, so only the first n + 2g rows of P_c need propagating. The loop
    takes n_steps steps of h (the governors' step) and computes the variables at ``times``:
    record[k] is the row of step k's time (-1: none), between[k] the (row, time past step k)
    of the times after step k and before step k + 1; out_rows are the reported times' rows.
    """

    est: FilterState
    am: aug.AugmentedModel
    gov: Governors | None
    plan: InputPlan | None
    h: float
    n_steps: int
    times: FloatArray
    out_rows: np.ndarray
    record: np.ndarray  # (n_steps + 1,) int
    between: Mapping[int, tuple[tuple[int, float], ...]]
    names: tuple[str, ...]
    gidx: list[int]
    Pc: FloatArray  # (b, nc, nc) at lead 0
    q_s: FloatArray  # (b, ns)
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
        q_s: FloatArray,
        fine: bool,
    ) -> _Loop:
        model, ns, n = fp.model, am.ns, am.n
        g = len(gov.inputs) if gov is not None else 0
        h = float(am.dt_s)
        lead: FloatArray = np.arange(round(horizon_s / step_s) + 1, dtype=np.float64) * step_s
        times, out_rows = _times(lead, h, fine)
        record, between = _output_grid(times, h)
        orig = [*range(n), *range(ns, ns + 2 * g), *range(n, ns)]  # c index → [s; I; u]
        P0 = np.zeros((fp.batch, ns + 2 * g, ns + 2 * g))
        if gov is not None and gov.cov is not None:
            P0[:] = gov.cov
        else:
            P0[:, :ns, :ns] = est.P
        # held over a governor's step, white noise of PSD q has variance q/h
        nvar = None if gov is None or gov.noise_psd is None else gov.noise_psd / h
        return _Loop(
            est,
            am,
            gov,
            plan,
            h,
            len(record) - 1,
            times,
            out_rows,
            record,
            between,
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
        on_grid = not self.between
        return self.am.cz is not None and not model.outputs and measured_states and on_grid


def _times(lead: FloatArray, h: float, fine: bool) -> tuple[FloatArray, np.ndarray]:
    """The times the loop computes: the reported ``lead`` times, with (``fine``) every
    governor sample k·h within them; and the rows of the reported ones among them."""
    if not fine:
        return lead, np.arange(len(lead))
    grid = np.arange(int(np.floor(lead[-1] / h + 1e-9)) + 1, dtype=np.float64) * h
    # a reported time within 1e-9·h of a sample is that sample
    near = np.abs(lead / h - np.round(lead / h)) <= 1e-9
    times = np.union1d(grid, lead[~near])
    rows = np.searchsorted(times, np.where(near, np.round(lead / h) * h, lead))
    return times, rows


def _output_grid(
    lead: FloatArray, h: float
) -> tuple[np.ndarray, dict[int, tuple[tuple[int, float], ...]]]:
    """Where each output time falls on the governors' grid k·h: record[k] = the output row
    at k·h (-1: none), and between[k] = (row, time past k·h) of those inside (k·h, k·h + h).
    A time within 1e-9·h of a grid point is that grid point."""
    pos = lead / h
    k = np.floor(pos + 1e-9).astype(np.int64)
    rem = (pos - k) * h
    on = np.abs(rem) <= 1e-9 * h
    record = np.full(int(k[-1]) + 1, -1, dtype=np.int64)
    record[k[on]] = np.flatnonzero(on)
    between: dict[int, list[tuple[int, float]]] = {}
    for row in np.flatnonzero(~on):
        between.setdefault(int(k[row]), []).append((int(row), float(rem[row])))
    return record, {key: tuple(v) for key, v in between.items()}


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
        loop.q_s,
    )
    roles = np.array([am.roles.fuel, am.roles.feed, am.roles.steam], dtype=np.int64)
    gidx = np.array(loop.gidx, dtype=np.int64)
    k, t_out = len(loop.names), len(loop.times)
    mean = np.empty((t_out, b, k))
    var = np.empty_like(mean)
    for i0 in range(0, b, CHUNK):
        i1 = min(i0 + CHUNK, b)
        Ad, Bd, J, s, u, Pc, pid_c, pst, nvar, pv, q_s = (
            np.ascontiguousarray(np.moveaxis(a[i0:i1], 0, -1)) for a in rows
        )
        mc = np.empty((t_out, k, i1 - i0))
        vc = np.empty_like(mc)
        kernels.linear_forecast(
            Ad, Bd, J, s, u, Pc, roles, gidx, gmeas, pid_c, pst, loop.nvar is not None, nvar,
            q_s, lead_p, pidx, pv,
            loop.h, loop.record, mc, vc,
        )  # fmt: skip
        mean[:, i0:i1] = mc.transpose(0, 2, 1)
        var[:, i0:i1] = vc.transpose(0, 2, 1)
    return mean, var


@dataclass
class _Sample:
    """One governor sample of the numpy loop: the valves and how they depend on c and on
    the governors' sensor noise n."""

    u: FloatArray  # (b, m)
    du_dc: FloatArray  # (b, g, nc)
    di_dc: FloatArray  # (b, g, nc): ∂I'/∂c
    du_dn: FloatArray  # (b, g)
    di_dn: FloatArray  # (b, g): ∂I'/∂n
    gs: PIDState | None  # the governors' states after it


def _sample(loop: _Loop, s: FloatArray, gs: PIDState | None, lead: float) -> _Sample:
    """The valves at one step: held, planned, or the governors' outputs on the state s,
    with the linearization of the governor law (see the module docstring)."""
    am, gov, est, plan, h, gidx = loop.am, loop.gov, loop.est, loop.plan, loop.h, loop.gidx
    model, b, n, g = am.model, am.batch, am.n, len(gidx)
    nc = am.ns + 2 * g
    X, GI, GU, D = slice(0, n), slice(n, n + g), slice(n + g, n + 2 * g), slice(n + 2 * g, nc)
    u = est.u.copy()
    if plan is not None:
        for nm, val in plan.at(lead, b).items():
            u[:, model.inputs.index(nm)] = val
    zero = np.zeros((b, g))
    if gov is None or gs is None:
        return _Sample(u, np.zeros((b, g, nc)), np.zeros((b, g, nc)), zero, zero, gs)
    prev = np.where(np.isnan(gs.prev_output), est.u[:, gidx], gs.prev_output)
    u[:, gidx] = prev
    y, dy_ds, dy_du = aug.observe(am, s, u, gov.measured)
    M = np.zeros((b, g, nc))
    M[:, :, X], M[:, :, D], M[:, :, GU] = dy_ds[:, :, :n], dy_ds[:, :, n:], dy_du[:, :, gidx]
    eye_I, eye_u = np.zeros((g, nc)), np.zeros((g, nc))
    eye_I[:, GI], eye_u[:, GU] = np.eye(g), np.eye(g)
    p = gov.params
    gs_new, u_gov = pid_step(gs, y, p, h)
    e = p.setpoint - y
    v = p.kp * e + gs.integral + gs_new.deriv
    lim = np.clip(v, p.lo, p.hi)
    rate = ~np.isnan(gs.prev_measured) & (u_gov != lim)
    linear = ~rate & (lim == v)
    winding = (u_gov != v) & (np.sign(p.ki * e) == np.sign(v - u_gov))
    du_dc = np.where(linear[:, :, None], eye_I - p.kp[:, :, None] * M, 0.0)
    du_dc = np.where(rate[:, :, None], eye_u, du_dc)
    dI_dc = eye_I - np.where(winding, 0.0, p.ki * h)[:, :, None] * M
    # the sensor noise n the governors act on: ∂u/∂n = −kp (linear), ∂I'/∂n = −ki·h
    du_dn = np.where(linear, -p.kp, 0.0)
    dI_dn = np.where(winding, 0.0, -p.ki * h)
    u[:, gidx] = u_gov
    return _Sample(u, du_dc, dI_dc, du_dn, dI_dn, gs_new)


def _observed(
    loop: _Loop,
    s: FloatArray,
    smp: _Sample,
    Pc: FloatArray,
    ds_dc: FloatArray,
    ds_dn: FloatArray | None = None,
    Q: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The reported variables (b, k) at state s under the sample's valves and their
    variance: L·P_c·Lᵀ with L = ∂v/∂c of the sample's step (ds_dc = ∂s/∂c), plus the
    governors' sensor noise (ds_dn = ∂s/∂n; None: s does not depend on this sample's),
    plus the process noise Q (b, ns, ns) s took on since the sample (None: none)."""
    am, gidx = loop.am, loop.gidx
    v, d_s, d_u = aug.observe(am, s, smp.u, loop.names)
    L = d_s @ ds_dc
    if gidx:
        L += d_u[:, :, gidx] @ smp.du_dc
    var = np.einsum("bki,bki->bk", L @ Pc, L)
    if gidx and loop.nvar is not None:
        dv_dn = d_u[:, :, gidx] * smp.du_dn[:, None, :]
        if ds_dn is not None:
            dv_dn = dv_dn + d_s @ ds_dn
        var += np.einsum("bkg,bg->bk", dv_dn**2, loop.nvar)
    if Q is not None:
        var += np.einsum("bki,bki->bk", d_s @ Q, d_s)
    return v, var


def _s_of_c(am: aug.AugmentedModel, g: int, F: FloatArray | None) -> FloatArray:
    """∂s/∂c (b, ns, nc) of the state s = [x; d] in c = [x; I; u; d], before the valves'
    part: the identity on x and d (F None), or F's blocks for s advanced by a step."""
    b, n, ns = am.batch, am.n, am.ns
    out = np.zeros((b, ns, ns + 2 * g))
    if F is None:
        out[:, :n, :n] = np.eye(n)
    else:
        out[:, :n, :n], out[:, :n, n + 2 * g :] = F[:, :n, :n], F[:, :n, n:]
    out[:, n:, n + 2 * g :] = np.eye(ns - n)
    return out


def _between(
    loop: _Loop, am_r: aug.AugmentedModel, s: FloatArray, smp: _Sample, Pc: FloatArray, r: float
) -> tuple[FloatArray, FloatArray]:
    """Mean and variance (b, k) at time r past a governor sample (0 < r < h; am_r the
    model with its step cached for r): the plant advanced by r with the sample's valves
    held, P_c propagated with it, the loop not fed."""
    gidx = loop.gidx
    dt = np.full(am_r.batch, r)
    s_r, F, G = aug.step(am_r, s, smp.u, dt)
    ds_dc = _s_of_c(am_r, len(gidx), F)
    ds_dn = None
    if gidx:
        ds_dc += G[:, :, gidx] @ smp.du_dc
        ds_dn = G[:, :, gidx] * smp.du_dn[:, None, :]
    Q = aug.process_noise(F, G, dt, loop.q_s, None)
    return _observed(loop, s_r, smp, Pc, ds_dc, ds_dn, Q)


def _run_numpy(loop: _Loop) -> tuple[FloatArray, FloatArray]:
    """Mean and variance (T+1, b, k) from the loop in numpy, for any model."""
    am, gov, est, h = loop.am, loop.gov, loop.est, loop.h
    b, g = am.batch, len(loop.gidx)
    mean = np.empty((len(loop.times), b, len(loop.names)))
    var = np.empty_like(mean)
    Pc = loop.Pc.copy()
    s, gs = est.s.copy(), gov.state if gov is not None else None
    at_sample = _s_of_c(am, g, None)
    # the model with its step cached for each time past a sample an output falls at
    partial = {r: aug.with_step(am, r) for rs in loop.between.values() for _, r in rs}
    for k in range(loop.n_steps + 1):
        smp = _sample(loop, s, gs, k * h)
        row = int(loop.record[k])
        if row >= 0:
            mean[row], var[row] = _observed(loop, s, smp, Pc, at_sample)
        for row_r, r in loop.between.get(k, ()):
            mean[row_r], var[row_r] = _between(loop, partial[r], s, smp, Pc, r)
        if k == loop.n_steps:
            break
        s, Pc = _advance(loop, s, smp, Pc)
        gs = smp.gs
    return mean, var


def _advance(
    loop: _Loop, s: FloatArray, smp: _Sample, Pc: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """One governor step: the state and P_c = Φ·P_c·Φᵀ + Q, by blocks (T = Φ_p·P_c;
    P_pp = T·Φ_pᵀ, P_pd = T_d, P_dd kept), with the governors' noise through Γ."""
    am, gidx = loop.am, loop.gidx
    b, n, g = am.batch, am.n, len(gidx)
    nc = am.ns + 2 * g
    X, GI, GU, D, npg = (
        slice(0, n),
        slice(n, n + g),
        slice(n + g, n + 2 * g),
        slice(n + 2 * g, nc),
        n + 2 * g,
    )
    dt = np.full(b, loop.h)
    s, F, G = aug.step(am, s, smp.u, dt)
    Phi = np.zeros((b, npg, nc))  # the rows of Φ for [x; I; u]
    Phi[:, X, X], Phi[:, X, D] = F[:, :n, :n], F[:, :n, n:]
    if g:
        Phi[:, X, :] += G[:, :n, gidx] @ smp.du_dc
        Phi[:, GI, :] = smp.di_dc
        Phi[:, GU, :] = smp.du_dc
    Qs = aug.process_noise(F, G, dt, loop.q_s, None)
    T = Phi @ Pc  # P_c is the loop's own copy: updated in place
    Pc[:, :npg, :npg] = T @ Phi.transpose(0, 2, 1)
    Pc[:, :npg, D] = T[:, :, D]
    Pc[:, D, :npg] = T[:, :, D].transpose(0, 2, 1)
    Pc[:, X, X] += Qs[:, :n, :n]
    Pc[:, X, D] += Qs[:, :n, n:]
    Pc[:, D, X] += Qs[:, n:, :n]
    Pc[:, D, D] += Qs[:, n:, n:]
    if g and loop.nvar is not None:
        # P_pp += Γ·diag(σ_n²)·Γᵀ, Γ = ∂[x; I; u]'/∂n
        Gam = np.zeros((b, npg, g))
        Gam[:, X] = G[:, :n, gidx] * smp.du_dn[:, None, :]
        Gam[:, GI] = np.einsum("bg,gh->bgh", smp.di_dn, np.eye(g))
        Gam[:, GU] = np.einsum("bg,gh->bgh", smp.du_dn, np.eye(g))
        Pc[:, :npg, :npg] += (Gam * loop.nvar[:, None, :]) @ Gam.transpose(0, 2, 1)
    return s, Pc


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
