"""The boilers as they run aboard: plant, governors acting on measured values, sensors
and faults, advanced together one step at a time.

Each boiler of the fleet has its own "true" coefficients, drawn around the scenario's
set with a seeded generator (no real boiler equals its model), its own governors, which
see only what the sensors report (a stuck level transmitter misleads the feed governor,
as it would aboard), and the scenario's scheduled inputs as its steam demand (or a
voyage profile put in their place). One step of ``dt_s`` at sensor time t:

    1. the sensors sample the true values at t (pressure, levels, valve positions,
       steam flow) under the active sensor faults → the samples due at t;
    2. each governor takes the newest good sample of the signal it regulates (else it
       keeps the last one) and sets its valve; the schedules set the others;
    3. actuator faults move the valves, process faults change what reaches the plant
       (``u_eff = gain·u_valve + offset``), and the plant advances to t + dt.

The valve position sensors read the valves; the steam flow meter reads the flow through
the steam valve at the true pressure: a leak, a failing feed pump or a flame failure
shows only in pressure and level, which is what the twin has to diagnose.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from twin_core.model.governors import PIDParams, PIDState, pid_params, pid_step
from twin_core.model.instruments import SensorSpec, default_rating, default_specs
from twin_core.model.models import Model, get_model
from twin_core.model.rating import VARIABLE, Rating, to_engineering, to_model
from twin_core.model.scenario import Pid, Scenario, Schedule, Table, evaluate_schedule, measured_of
from twin_core.model.terms import FloatArray
from twin_core.plant.boiler import Plant, PlantState, initial_state, make_plant, outputs, plant_step
from twin_core.plant.faults import (
    Fault,
    actuator_inputs,
    actuator_positions,
    input_faults,
    make_fault,
    sensor_effects,
)
from twin_core.plant.sensors import (
    Samples,
    SensorBank,
    SensorState,
    initial_sensor_state,
    make_bank,
    sample,
)

DEFAULT_DT_S = 0.1
DEFAULT_SPREAD = 0.05
"""Lognormal spread of the true coefficients around the set: σ of log(p), ≈ ±5 %."""


@dataclass(frozen=True)
class Fleet:
    """Everything fixed about a fleet run: plant, rating, sensors, governors, demand."""

    model: Model
    plant: Plant
    rating: Rating
    bank: SensorBank
    schedules: tuple[Schedule | None, ...]  # per input; None where a governor sets it
    governed: tuple[int, ...]  # input columns set by governors
    governor_signal: tuple[int, ...]  # per governor: the sensor column it measures
    pid: PIDParams  # fields (b, g)
    integral0: FloatArray  # (b, g)
    actuators: Mapping[str, int]  # fuel, feed, steam → input column
    x0: FloatArray  # (b, n)
    faults: tuple[Fault, ...]  # scheduled by the scenario
    t0_s: float = 0.0
    tables: tuple[tuple[FloatArray, FloatArray] | None, ...] = ()  # linear tables, as arrays

    def __post_init__(self) -> None:
        if not self.tables:
            object.__setattr__(self, "tables", tuple(_table_arrays(s) for s in self.schedules))

    @property
    def batch(self) -> int:
        return self.plant.batch

    @property
    def dt_s(self) -> float:
        return self.plant.dt_s

    @property
    def signals(self) -> tuple[str, ...]:
        return self.bank.signals


@dataclass(frozen=True)
class FleetState:
    """The fleet at step ``step`` (sensor time ``t0_s + step·dt_s``)."""

    step: int
    plant: PlantState
    pid: PIDState
    sensors: SensorState
    valve: FloatArray  # (b, m) valve positions held over the last step
    held_valve: FloatArray  # (b, m) positions of stuck valves (NaN: not stuck)
    measured: FloatArray  # (b, g) what each governor last measured, model units


def time_at(fleet: Fleet, step: int) -> float:
    """Sensor time of a step, without accumulating rounding errors."""
    return round(fleet.t0_s + step * fleet.dt_s, 9)


def draw_params(
    model: Model, scenario: Scenario, batch: int, rng: np.random.Generator, spread: float
) -> dict[str, FloatArray]:
    """Per-boiler coefficients (b,): the scenario's set times exp(spread·N(0, 1))."""
    if not (np.isfinite(spread) and spread >= 0):
        raise ValueError(f"spread must be a number >= 0, got {spread}")
    base = model.param_set(scenario.param_set).with_overrides(scenario.params, model.param_specs)
    out: dict[str, FloatArray] = {}
    for spec in model.param_specs:
        values = base.values[spec.name] * np.exp(spread * rng.standard_normal(batch))
        for v in values:
            spec.check(float(v), f"params[{model.name}] drawn with spread {spread}")
        out[spec.name] = values
    return out


def _governor_signal(model: Model, bank: SensorBank, variable: str, where: str) -> int:
    measures = VARIABLE[model.name]
    for j, signal in enumerate(bank.signals):
        if measures.get(signal) == variable:
            return j
    raise ValueError(
        f"{where}: no sensor measures {variable!r}, and a governor aboard acts on measured "
        f"values; measured variables: {sorted(set(measures.values()))}"
    )


def scenario_faults(scenario: Scenario, batch: int, signals: Sequence[str]) -> tuple[Fault, ...]:
    """The scenario's faults, one per boiler they name (all boilers by default)."""
    out: list[Fault] = []
    for i, spec in enumerate(scenario.faults):
        numbers = spec.boilers if spec.boilers is not None else list(range(1, batch + 1))
        for n in numbers:
            if n > batch:
                raise ValueError(f"faults.{i}.boilers: no boiler {n} in a fleet of {batch}")
            out.append(
                make_fault(
                    spec.fault_id or f"{spec.kind}-{i + 1}",
                    spec.kind,
                    spec.target,
                    n - 1,
                    spec.start_s,
                    spec.end_s,
                    spec.magnitude,
                    signals=signals,
                    batch=batch,
                )
            )
    return tuple(out)


def build_fleet(
    scenario: Scenario,
    batch: int,
    rng: np.random.Generator,
    *,
    spread: float = DEFAULT_SPREAD,
    dt_s: float = DEFAULT_DT_S,
    rating: Rating | None = None,
    specs: Sequence[SensorSpec] | None = None,
    steam: Schedule | None = None,
    t0_s: float = 0.0,
) -> Fleet:
    """A fleet of ``batch`` boilers running ``scenario`` aboard.

    ``rng`` draws the true coefficients; ``steam`` replaces the scenario's steam-valve
    schedule (e.g. a voyage profile). The scenario's time step and duration do not apply:
    the fleet steps by ``dt_s`` for as long as it is stepped, and schedules hold their
    last value beyond their end.
    """
    if batch < 1:
        raise ValueError(f"boilers: need at least one, got {batch}")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a positive number, got {dt_s}")
    model = get_model(scenario.model)
    rating = rating or default_rating(model.name)
    bank = make_bank(specs if specs is not None else default_specs(rating))
    for sensor in bank.specs:
        if sensor.period_s < dt_s - 1e-12:
            raise ValueError(
                f"sensor {sensor.signal}: {sensor.rate_hz:g} Hz is faster than the plant step "
                f"({dt_s:g} s); use a step of at most {sensor.period_s:g} s"
            )
    params = draw_params(model, scenario, batch, rng, spread)
    plant = make_plant(model, params, dt_s)
    actuators = actuator_inputs(model.name, model.inputs)
    steam_input = model.inputs[actuators["steam"]]
    schedules: list[Schedule | None] = []
    governed: list[int] = []
    signal_cols: list[int] = []
    pids = []
    integral0 = []
    for j, name in enumerate(model.inputs):
        spec = scenario.inputs[name]
        if name == steam_input and steam is not None:
            schedules.append(steam)
        elif isinstance(spec, Pid):
            if name == steam_input:
                raise ValueError(f"inputs.{name}: the steam demand must be scheduled, not governed")
            variable = measured_of(scenario, name)
            signal_cols.append(_governor_signal(model, bank, variable, f"inputs.{name}.measured"))
            governed.append(j)
            schedules.append(None)
            pids.append(
                pid_params(
                    (batch,),
                    setpoint=spec.setpoint,
                    kp=spec.kp,
                    ki=spec.ki,
                    kd=spec.kd,
                    tf_s=spec.tf_s,
                    limits=spec.limits,
                    rate_limits=spec.rate_limits or (np.inf, np.inf),
                )
            )
            integral0.append(np.full(batch, spec.integral))
        else:
            schedules.append(spec)
    fields = PIDParams.__dataclass_fields__
    pid = PIDParams(
        **{
            f: np.stack([getattr(p, f) for p in pids], axis=-1) if pids else np.zeros((batch, 0))
            for f in fields
        }
    )
    initial = {**model.default_initial, **scenario.initial}
    x0 = np.tile([initial[s] for s in model.states], (batch, 1)).astype(float)
    faults = scenario_faults(scenario, batch, bank.signals)
    return Fleet(
        model=model,
        plant=plant,
        rating=rating,
        bank=bank,
        schedules=tuple(schedules),
        governed=tuple(governed),
        governor_signal=tuple(signal_cols),
        pid=pid,
        integral0=np.stack(integral0, axis=-1) if integral0 else np.zeros((batch, 0)),
        actuators=actuators,
        x0=x0,
        faults=faults,
        t0_s=t0_s,
    )


def _table_arrays(spec: Schedule | None) -> tuple[FloatArray, FloatArray] | None:
    if isinstance(spec, Table) and spec.interpolation == "linear":
        return np.asarray(spec.times_s, dtype=np.float64), np.asarray(spec.values, dtype=np.float64)
    return None


def scheduled_inputs(fleet: Fleet, t_s: float) -> FloatArray:
    """The inputs (b, m) the schedules give at ``t_s``; governed columns hold 0."""
    row = np.zeros(len(fleet.schedules))
    for j, (spec, table) in enumerate(zip(fleet.schedules, fleet.tables, strict=True)):
        if table is not None:  # as evaluate_schedule, without converting lists each step
            row[j] = np.interp(t_s, table[0], table[1])
        elif spec is not None:
            row[j] = evaluate_schedule(spec, np.array([t_s]), fleet.dt_s)[0]
    return np.broadcast_to(row, (fleet.batch, row.size)).copy()


def true_values(fleet: Fleet, plant_state: PlantState, valve: FloatArray) -> FloatArray:
    """What perfect sensors would read (b, s), in engineering units, from the plant's
    state and the valve positions."""
    model = fleet.model
    values: dict[str, FloatArray] = {}
    for i, name in enumerate(model.states):
        values[name] = plant_state.x[:, i]
    for j, name in enumerate(model.inputs):
        values[name] = valve[:, j]
    y = outputs(fleet.plant, plant_state)
    for k, name in enumerate(model.outputs):
        values[name] = y[:, k]
    eng = to_engineering(model, fleet.rating, values)
    return np.stack([eng[s] for s in fleet.bank.signals], axis=-1)


def _to_model(fleet: Fleet, col: int, value: FloatArray) -> FloatArray:
    return to_model(fleet.model, fleet.rating, fleet.bank.signals[col], value)


def initial_fleet_state(fleet: Fleet) -> FleetState:
    """Every boiler at the scenario's initial state, governors at their initial integral
    (bumpless where the scenario sets it), every sensor due at once."""
    u0 = scheduled_inputs(fleet, fleet.t0_s)
    if fleet.governed:
        lo = fleet.pid.lo
        hi = fleet.pid.hi
        u0[:, list(fleet.governed)] = np.clip(fleet.integral0, lo, hi)
    plant_state = initial_state(fleet.plant, fleet.x0, u0, fleet.t0_s)
    true = true_values(fleet, plant_state, u0)
    measured = (
        np.stack([_to_model(fleet, c, true[:, c]) for c in fleet.governor_signal], axis=-1)
        if fleet.governed
        else np.zeros((fleet.batch, 0))
    )
    g = len(fleet.governed)
    return FleetState(
        step=0,
        plant=plant_state,
        pid=PIDState.initial((fleet.batch, g), fleet.integral0),
        sensors=initial_sensor_state(fleet.bank, fleet.batch, fleet.t0_s),
        valve=u0,
        held_valve=np.full(u0.shape, np.nan),
        measured=measured,
    )


def fleet_step(
    fleet: Fleet, state: FleetState, rng: np.random.Generator, faults: Sequence[Fault] = ()
) -> tuple[FleetState, Samples]:
    """One step of every boiler: the samples taken at the step's time, and the state
    one step later. ``faults`` are every fault known (scenario and injected); each
    acts while its time window holds."""
    t = time_at(fleet, state.step)
    b = fleet.batch
    true = true_values(fleet, state.plant, state.valve)
    effects = sensor_effects(faults, t, fleet.bank, b)
    sensors, samples = sample(fleet.bank, state.sensors, true, t, rng, effects)
    # governors act on what they measured: the newest good sample, else the last one
    measured = state.measured.copy()
    for k, col in enumerate(fleet.governor_signal):
        good = samples.emitted[:, col] & np.isfinite(samples.value[:, col])
        if good.any():
            value = _to_model(fleet, col, np.where(good, samples.value[:, col], 0.0))
            measured[:, k] = np.where(good, value, measured[:, k])
    pid, u_gov = pid_step(state.pid, measured, fleet.pid, fleet.dt_s)
    u_cmd = scheduled_inputs(fleet, t)
    if fleet.governed:
        u_cmd[:, list(fleet.governed)] = u_gov
    valve, held = actuator_positions(
        faults, t, u_cmd, state.valve, state.held_valve, fleet.actuators
    )
    plant = plant_step(
        fleet.plant, state.plant, valve, input_faults(faults, t, valve, fleet.actuators)
    )
    new_state = FleetState(state.step + 1, plant, pid, sensors, valve, held, measured)
    return new_state, samples
