"""Offline simulation of a scenario over a batch of boilers.

``simulate(scenario)`` returns a Trajectory. The seed model (linear) runs its closed
loop through the exact discretization, compiled (``engine="numba"``) or as plain numpy
steps (``engine="numpy"``, the reference the compiled loop is tested against). The
nonlinear bell_astrom model runs classic RK4 with inputs held over each step.

Governors sample the measured variable at the start of each step; a governor that
regulates a model output (bell_astrom's level y3) sees it computed with the previous
step's inputs, as a sampled controller would.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from twin_core.model import discretize, kernels
from twin_core.model.governors import PIDParams, PIDState, pid_params, pid_step
from twin_core.model.models import Model, get_model
from twin_core.model.scenario import Pid, Scenario, evaluate_schedule, measured_of
from twin_core.model.terms import FloatArray, descriptor, evaluate_rates

Progress = Callable[[float], None]


@dataclass(frozen=True)
class Trajectory:
    """Sampled time series of one run: ``values[t, boiler, column]`` by column name."""

    model: str
    scenario: str
    time_s: FloatArray  # (T,)
    names: tuple[str, ...]  # states, then inputs, then outputs
    values: FloatArray  # (T, b, len(names))

    def __getitem__(self, name: str) -> FloatArray:
        """One column over time and boilers, shape (T, b)."""
        try:
            i = self.names.index(name)
        except ValueError:
            raise KeyError(f"no column {name!r}; columns: {list(self.names)}") from None
        return self.values[:, :, i]

    def at(self, t_s: float, name: str, boiler: int = 0) -> float:
        """The sample nearest to time t_s."""
        k = int(np.argmin(np.abs(self.time_s - t_s)))
        return float(self[name][k, boiler])

    @property
    def n_boilers(self) -> int:
        return int(self.values.shape[1])


@dataclass(frozen=True)
class Plan:
    """A scenario compiled to arrays over the batch axis."""

    model: Model
    scenario: Scenario
    params: dict[str, FloatArray]  # name → (b,)
    x0: FloatArray  # (b, n)
    sched: FloatArray  # (T+1, m) scheduled inputs at every step time (NaN where governed)
    governed: np.ndarray  # (m,) bool
    measured: tuple[str, ...]  # per input: the variable its governor regulates ("" if none)
    pid: PIDParams  # fields (b, m); unused where not governed
    integral0: FloatArray  # (b, m)

    @property
    def u0(self) -> FloatArray:
        """Inputs at t = 0: the schedules, and each governor at its integral (zero error)."""
        u = np.broadcast_to(np.nan_to_num(self.sched[0]), self.integral0.shape).copy()
        g = self.governed
        u[:, g] = np.clip(self.integral0[:, g], self.pid.lo[:, g], self.pid.hi[:, g])
        return u

    @property
    def batch(self) -> int:
        return int(self.x0.shape[0])


def plan(
    scenario: Scenario, batch: int = 1, params: Mapping[str, FloatArray] | None = None
) -> Plan:
    """Compile a scenario; ``params`` may give per-boiler coefficient arrays of shape (b,)."""
    model = get_model(scenario.model)
    base = model.param_set(scenario.param_set).with_overrides(scenario.params, model.param_specs)
    p = base.arrays(batch)
    specs = {spec.name: spec for spec in model.param_specs}
    for k, v in (params or {}).items():
        if k not in p:
            raise ValueError(f"params.{k}: not a parameter of {model.name}")
        arr = np.asarray(v, dtype=float)
        if arr.ndim > 1 or (arr.ndim == 1 and arr.shape != (batch,)):
            raise ValueError(f"params.{k}: expected one number or {batch}, got shape {arr.shape}")
        p[k] = np.broadcast_to(arr, (batch,)).copy()
        for i, value in enumerate(p[k]):
            specs[k].check(float(value), "params" if batch == 1 else f"params[boiler {i}]")
    initial = {**model.default_initial, **scenario.initial}
    x0 = np.tile([initial[s] for s in model.states], (batch, 1)).astype(float)
    n_steps = scenario.n_steps
    t: FloatArray = np.arange(n_steps + 1, dtype=np.float64) * scenario.dt_s
    m = len(model.inputs)
    sched = np.full((n_steps + 1, m), np.nan)
    governed = np.zeros(m, dtype=bool)
    measured: list[str] = []
    fields: dict[str, FloatArray] = {
        f: np.zeros((batch, m))
        for f in ("setpoint", "kp", "ki", "kd", "tf_s", "lo", "hi", "rate_down", "rate_up")
    }
    fields["tf_s"][:] = 1.0
    fields["hi"][:] = 1.0
    fields["rate_down"][:] = np.inf
    fields["rate_up"][:] = np.inf
    integral0 = np.zeros((batch, m))
    for j, name in enumerate(model.inputs):
        spec = scenario.inputs[name]
        if isinstance(spec, Pid):
            governed[j] = True
            measured.append(measured_of(scenario, name))
            one = pid_params(
                (batch,),
                setpoint=spec.setpoint,
                kp=spec.kp,
                ki=spec.ki,
                kd=spec.kd,
                tf_s=spec.tf_s,
                limits=spec.limits,
                rate_limits=spec.rate_limits or (np.inf, np.inf),
            )
            for f in fields:
                fields[f][:, j] = getattr(one, f)
            integral0[:, j] = spec.integral
        else:
            measured.append("")
            sched[:, j] = evaluate_schedule(spec, t, scenario.dt_s)
    return Plan(
        model, scenario, p, x0, sched, governed, tuple(measured), PIDParams(**fields), integral0
    )


def _column_names(model: Model) -> tuple[str, ...]:
    return model.states + model.inputs + model.outputs


def simulate(
    scenario: Scenario,
    *,
    batch: int = 1,
    params: Mapping[str, FloatArray] | None = None,
    engine: str = "numba",
    progress: Progress | None = None,
) -> Trajectory:
    """Run a scenario over ``batch`` boilers and return its trajectory."""
    p = plan(scenario, batch, params)
    with np.errstate(all="ignore"):  # a diverging run is reported below, by name
        values = run_plan(p, engine=engine, progress=progress)
    stride = scenario.output_stride
    n_out = values.shape[0]
    time_s: FloatArray = np.arange(n_out, dtype=np.float64) * (stride * scenario.dt_s)
    names = _column_names(p.model)
    bad = ~np.isfinite(values)
    if bad.any():
        k, b, c = (int(i) for i in np.argwhere(bad)[0])
        raise SimulationError(
            f"the run diverged: {names[c]} is not finite at t = {time_s[k]:g} s"
            f"{f' (boiler {b})' if p.batch > 1 else ''}; check params, initial and inputs"
        )
    return Trajectory(p.model.name, scenario.name, time_s, names, values)


def run_plan(p: Plan, *, engine: str = "numba", progress: Progress | None = None) -> FloatArray:
    """The values (T, b, states + inputs + outputs) of a compiled plan, every output
    sample; not checked for divergence (``simulate`` does)."""
    if engine not in ("numba", "numpy"):
        raise ValueError(f"unknown engine {engine!r}; known: numba, numpy")
    if p.model.linear and engine == "numba":
        return _run_linear_compiled(p, progress)
    return _run_stepwise(p, progress)


class SimulationError(ValueError):
    """A run that cannot give a trajectory (it diverged); the message says where."""


def linear_z_model(p: Plan) -> discretize.DiscreteZ:
    """The exact one-step map of a linear plan in z coordinates."""
    d = descriptor(p.model.definition, p.params, p.batch)
    return discretize.discretize(discretize.to_z_form(d), p.scenario.dt_s)


CHUNK_STEPS = 4000


def _boiler_last(a: FloatArray) -> FloatArray:
    """(b, ...) → (..., b), contiguous: the kernels' layout."""
    return np.ascontiguousarray(np.moveaxis(a, 0, -1))


def _run_linear_compiled(p: Plan, progress: Progress | None) -> FloatArray:
    dz = linear_z_model(p)
    n, m = len(p.model.states), len(p.model.inputs)
    if np.any(dz.J[:, :, p.governed] != 0.0):
        raise ValueError("a governed input enters through its rate; it must be scheduled")
    z = _boiler_last(discretize.x_to_z(dz, p.x0, p.u0))
    fields = ("setpoint", "kp", "ki", "kd", "tf_s", "lo", "hi", "rate_down", "rate_up")
    pid = np.ascontiguousarray(np.stack([getattr(p.pid, f).T for f in fields]))  # (9, m, b)
    pstate = np.zeros((4, m, p.batch))
    pstate[kernels.INTEG] = p.integral0.T
    meas = np.array([p.model.states.index(v) if v else 0 for v in p.measured], dtype=np.int64)
    n_steps, stride = p.scenario.n_steps, p.scenario.output_stride
    out = np.empty((n_steps // stride + 1, n + m, p.batch))
    sched = np.ascontiguousarray(np.nan_to_num(p.sched))
    Ad, Bd, J = _boiler_last(dz.Ad), _boiler_last(dz.Bd), _boiler_last(dz.J)
    for first in range(0, n_steps + 1, CHUNK_STEPS):
        last = min(first + CHUNK_STEPS, n_steps + 1)
        kernels.linear_closed_loop(
            Ad,
            Bd,
            J,
            z,
            sched,
            p.governed,
            meas,
            pid,
            pstate,
            first > 0,
            p.scenario.dt_s,
            first,
            last,
            n_steps,
            stride,
            out,
        )
        if progress is not None:
            progress(last / (n_steps + 1))
    return np.ascontiguousarray(out.transpose(0, 2, 1))


def rk4_step(
    model: Model, x: FloatArray, u: FloatArray, prm: Mapping[str, FloatArray], dt: float
) -> FloatArray:
    """One classic RK4 step of a model without rate terms, inputs held over the step."""
    f = model.definition
    k1 = evaluate_rates(f, x, u, prm)
    k2 = evaluate_rates(f, x + 0.5 * dt * k1, u, prm)
    k3 = evaluate_rates(f, x + 0.5 * dt * k2, u, prm)
    k4 = evaluate_rates(f, x + dt * k3, u, prm)
    out: FloatArray = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return out


def _run_stepwise(p: Plan, progress: Progress | None) -> FloatArray:
    """Step by step in numpy: exact z-steps for a linear model, RK4 for a nonlinear one."""
    model, dt = p.model, p.scenario.dt_s
    n_steps, stride = p.scenario.n_steps, p.scenario.output_stride
    names = _column_names(model)
    out = np.empty((n_steps // stride + 1, p.batch, len(names)))
    dz = linear_z_model(p) if model.linear else None
    gov = np.flatnonzero(p.governed)
    sub = PIDParams(**{f: getattr(p.pid, f)[:, gov] for f in PIDParams.__dataclass_fields__})
    state = PIDState.initial((p.batch, len(gov)), p.integral0[:, gov])
    u = p.u0
    x = p.x0.copy()
    z = discretize.x_to_z(dz, x, u) if dz is not None else x
    report_every = max(1, (n_steps + 1) // 50)
    for step in range(n_steps + 1):
        u[:, ~p.governed] = p.sched[step, ~p.governed]
        if dz is not None:
            x = discretize.z_to_x(dz, z, u)
        y_prev = model.output_fn(x, u)  # outputs with the inputs of the previous step
        measured = (
            np.stack(
                [_variable(model, name, x, y_prev) for name in (p.measured[j] for j in gov)],
                axis=-1,
            )
            if len(gov)
            else np.zeros((p.batch, 0))
        )
        state, u_gov = pid_step(state, measured, sub, dt)
        u[:, gov] = u_gov
        if step % stride == 0:
            out[step // stride] = np.concatenate([x, u, model.output_fn(x, u)], axis=-1)
        if step < n_steps:
            if dz is not None:
                z = discretize.step(dz, z, u)
            else:
                x = rk4_step(model, x, u, p.params, dt)
        if progress is not None and (step % report_every == 0 or step == n_steps):
            progress((step + 1) / (n_steps + 1))
    return out


def _variable(model: Model, name: str, x: FloatArray, y: FloatArray) -> FloatArray:
    if name in model.states:
        return x[:, model.states.index(name)]
    return y[:, model.outputs.index(name)]
