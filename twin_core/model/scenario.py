"""Scenario documents (contract.md): validated data, the same for files and REST bodies.

A scenario names a model, a duration and a time step, optional parameter overrides and
initial states, and one input specification per model input: a schedule (constant,
step, pulse, ramp, table) or a PID governor. Validation names the field at fault.
"""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from twin_core.model.fault_kinds import FaultError, FaultKind, canonical_target, check_magnitude
from twin_core.model.models import MODELS, Model, get_model
from twin_core.model.rating import SIGNALS
from twin_core.model.terms import FloatArray

MAX_STEPS = 20_000_000
"""Upper bound on duration_s / dt_s for one scenario."""

MAX_OUTPUT_SAMPLES = 1_000_000
"""Upper bound on the output samples of one run (raise output_dt_s for long runs)."""

NAME_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$"


def whole_steps(span_s: float, dt_s: float) -> int | None:
    """``span_s / dt_s`` if it is a whole number (to a relative 1e-9), else None."""
    ratio = span_s / dt_s
    n = round(ratio)
    return n if n >= 1 and abs(ratio - n) <= 1e-9 * max(1.0, ratio) else None


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


Pair = Annotated[tuple[float, float], Field(strict=False)]
"""Two numbers; a JSON list of two is accepted."""


class Constant(_Spec):
    kind: Literal["constant"]
    value: float


class Step(_Spec):
    kind: Literal["step"]
    at_s: float = Field(ge=0)
    before: float
    after: float


class Pulse(_Spec):
    kind: Literal["pulse"]
    start_s: float = Field(ge=0)
    end_s: float = Field(ge=0)
    amplitude: float
    base: float = 0.0

    @model_validator(mode="after")
    def _ordered(self) -> Pulse:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class Ramp(_Spec):
    model_config = ConfigDict(populate_by_name=True)
    kind: Literal["ramp"]
    start_s: float = Field(ge=0)
    end_s: float = Field(ge=0)
    from_: float = Field(alias="from")
    to: float

    @model_validator(mode="after")
    def _ordered(self) -> Ramp:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class Table(_Spec):
    kind: Literal["table"]
    times_s: list[float] = Field(min_length=1)
    values: list[float] = Field(min_length=1)
    interpolation: Literal["linear", "previous"] = "linear"

    @model_validator(mode="after")
    def _consistent(self) -> Table:
        if len(self.times_s) != len(self.values):
            raise ValueError(
                f"times_s has {len(self.times_s)} entries but values has {len(self.values)}"
            )
        if any(b <= a for a, b in zip(self.times_s, self.times_s[1:], strict=False)):
            raise ValueError("times_s must be strictly increasing")
        return self


class Pid(_Spec):
    kind: Literal["pid"]
    setpoint: float
    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tf_s: float = Field(default=1.0, gt=0, description="derivative filter time constant [s]")
    measured: str | None = Field(default=None, description="the state or output it regulates")
    limits: Pair = (0.0, 1.0)
    rate_limits: Pair | None = Field(
        default=None, description="maximum closing and opening rates [1/s], both positive"
    )
    integral: float = Field(default=0.0, description="initial value of the integral term")

    @model_validator(mode="after")
    def _limits(self) -> Pid:
        if not self.limits[0] < self.limits[1]:
            raise ValueError(f"limits: lower {self.limits[0]} must be below upper {self.limits[1]}")
        if self.rate_limits is not None and min(self.rate_limits) <= 0:
            raise ValueError(f"rate_limits must both be positive, got {list(self.rate_limits)}")
        return self


Schedule = Constant | Step | Pulse | Ramp | Table
InputSpec = Annotated[Constant | Step | Pulse | Ramp | Table | Pid, Field(discriminator="kind")]


class FaultSpec(_Spec):
    """A fault that the live simulator (``boiler-twin sensors``) injects; the offline run
    ignores it. Kinds, targets and magnitudes as in twin_core.plant.faults."""

    fault_id: str | None = Field(
        default=None, min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.\-]+$"
    )
    kind: FaultKind
    target: str | None = Field(default=None, description="a signal, or fuel / feed / steam")
    boilers: list[Annotated[int, Field(ge=1)]] | None = Field(
        default=None, min_length=1, description="boiler numbers, 1 = the first; None: all"
    )
    start_s: float = Field(ge=0)
    end_s: float | None = None
    magnitude: float = 0.0

    @model_validator(mode="after")
    def _consistent(self) -> FaultSpec:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        if self.boilers is not None and len(set(self.boilers)) != len(self.boilers):
            raise ValueError("boilers must not repeat")
        try:
            canonical_target(self.kind, self.target, SIGNALS)
            check_magnitude(self.kind, self.magnitude)
        except FaultError as err:
            raise ValueError(str(err)) from None
        return self


class Scenario(_Spec):
    """One offline run: model, time grid, coefficients, initial state and inputs."""

    name: str = Field(min_length=1, max_length=100, pattern=NAME_PATTERN)
    description: str = ""
    model: Literal["seed", "bell_astrom"]
    duration_s: float = Field(gt=0)
    dt_s: float = Field(gt=0)
    output_dt_s: float | None = Field(
        default=None, gt=0, description="spacing of the output samples (default: dt_s)"
    )
    param_set: str = "nominal"
    params: dict[str, float] = Field(default_factory=dict)
    initial: dict[str, float] = Field(default_factory=dict)
    inputs: dict[str, InputSpec]
    faults: list[FaultSpec] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _against_model(self) -> Scenario:
        m = get_model(self.model)
        ids = [f.fault_id for f in self.faults if f.fault_id is not None]
        if len(set(ids)) != len(ids):
            raise ValueError("faults: fault_id must not repeat")
        _check_time_grid(self)
        _check_names(self, m)
        rates = {f for eq in m.definition.equations for t in eq.terms for f, _ in t.factors}
        for name, spec in self.inputs.items():
            if isinstance(spec, Pid):
                _check_governor(self, m, name, spec, rates)
            else:
                _check_schedule(self, m, name, spec)
        for name, value in self.initial.items():
            lo, hi = m.ranges[name]
            if not lo <= value <= hi:
                raise ValueError(f"initial.{name} = {value:g}: must lie in [{lo:g}, {hi:g}]")
        return self

    @property
    def n_steps(self) -> int:
        """Number of steps of dt_s; the last sample lands on duration_s."""
        return round(self.duration_s / self.dt_s)

    @property
    def output_stride(self) -> int:
        """Steps between output samples."""
        if self.output_dt_s is None:
            return 1
        return max(1, round(self.output_dt_s / self.dt_s))


def schedule_values(spec: Constant | Step | Pulse | Ramp | Table) -> list[float]:
    """Every value a schedule can take (its extremes lie among them)."""
    if isinstance(spec, Constant):
        return [spec.value]
    if isinstance(spec, Step):
        return [spec.before, spec.after]
    if isinstance(spec, Pulse):
        return [spec.base, spec.base + spec.amplitude]
    if isinstance(spec, Ramp):
        return [spec.from_, spec.to]
    return list(spec.values)


def measured_of(s: Scenario, input_name: str) -> str:
    """The variable an input's governor regulates, with the model's default."""
    spec = s.inputs[input_name]
    assert isinstance(spec, Pid)
    return spec.measured or get_model(s.model).default_measured.get(input_name, "")


def _check_time_grid(s: Scenario) -> None:
    """dt_s and output_dt_s divide duration_s into whole steps, within MAX_STEPS and
    MAX_OUTPUT_SAMPLES."""
    if s.dt_s > s.duration_s:
        raise ValueError(f"dt_s ({s.dt_s}) must not exceed duration_s ({s.duration_s})")
    if s.duration_s / s.dt_s > MAX_STEPS:
        raise ValueError(
            f"duration_s / dt_s = {s.duration_s / s.dt_s:.0f} steps exceeds {MAX_STEPS}"
        )
    if whole_steps(s.duration_s, s.dt_s) is None:
        raise ValueError(
            f"duration_s ({s.duration_s}) must be a whole number of dt_s ({s.dt_s}) steps"
        )
    if s.output_dt_s is not None:
        stride = whole_steps(s.output_dt_s, s.dt_s)
        if stride is None or s.output_dt_s > s.duration_s:
            raise ValueError(
                f"output_dt_s ({s.output_dt_s}) must be a whole number of dt_s "
                f"({s.dt_s}) steps, at most duration_s"
            )
    if s.n_steps // s.output_stride + 1 > MAX_OUTPUT_SAMPLES:
        raise ValueError(
            f"output_dt_s: {s.n_steps // s.output_stride + 1} output samples exceed "
            f"{MAX_OUTPUT_SAMPLES}; sample less often"
        )


def _check_names(s: Scenario, m: Model) -> None:
    """The parameter set and overrides, the initial states and the inputs are the model's,
    and every input has a spec."""
    if s.param_set not in m.param_set_names():
        raise ValueError(f"param_set: unknown set {s.param_set!r}; known: {m.param_set_names()}")
    m.param_set(s.param_set).with_overrides(s.params, m.param_specs)
    for name in s.initial:
        if name not in m.states:
            raise ValueError(f"initial.{name}: not a state of {m.name}; states: {list(m.states)}")
    for name in s.inputs:
        if name not in m.inputs:
            raise ValueError(f"inputs.{name}: not an input of {m.name}; inputs: {list(m.inputs)}")
    for name in m.inputs:
        if name not in s.inputs:
            raise ValueError(f"inputs.{name}: missing; every input of {m.name} needs a spec")


def _check_governor(s: Scenario, m: Model, name: str, spec: Pid, rates: set[str]) -> None:
    """A governed input regulates a state or output, does not enter through its rate
    (``rates``: the rate factors of the model's terms), and its limits lie in its range."""
    measured = measured_of(s, name)
    if measured not in m.states + m.outputs:
        raise ValueError(
            f"inputs.{name}.measured: {measured!r} is not a state or output of {m.name}"
        )
    if f"d{name}_dt" in rates:
        raise ValueError(f"inputs.{name}: enters through its rate, so it must be scheduled")
    lo, hi = m.ranges[name]
    if spec.limits[0] < lo or spec.limits[1] > hi:
        raise ValueError(f"inputs.{name}.limits must lie within [{lo:g}, {hi:g}]")


def _check_schedule(s: Scenario, m: Model, name: str, spec: Schedule) -> None:
    """A scheduled input starts within the run and its values lie in the input's range."""
    start = getattr(spec, "start_s", getattr(spec, "at_s", None))
    if start is not None and start > s.duration_s:
        raise ValueError(f"inputs.{name}: starts at {start} s, after duration_s")
    lo, hi = m.ranges[name]
    values = schedule_values(spec)
    if min(values) < lo or max(values) > hi:
        raise ValueError(
            f"inputs.{name}: values must lie in [{lo:g}, {hi:g}], "
            f"got {min(values):g} … {max(values):g}"
        )


class ScenarioError(ValueError):
    """A scenario document is invalid; the message names the field."""


def _loc_part(x: object) -> str:
    text = str(x)
    return text if re.fullmatch(r"[A-Za-z0-9_\-]+", text) else repr(text)


def _format(err: ValidationError) -> str:
    parts = []
    for e in err.errors()[:3]:
        loc = ".".join(_loc_part(x) for x in e["loc"] if not str(x).startswith("function-"))
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown field"
        parts.append(f"{loc}: {msg}" if loc else msg)
    more = len(err.errors()) - 3
    return "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


def parse_scenario(doc: Any) -> Scenario:
    """Validate a decoded document; ScenarioError naming the field otherwise."""
    try:
        return Scenario.model_validate(doc)
    except ValidationError as err:
        raise ScenarioError(_format(err)) from None
    except RecursionError:
        raise ScenarioError("document nested too deeply") from None


def load_scenario_file(path: Path) -> Scenario:
    """Read and validate a scenario JSON file."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ScenarioError(f"{path}: not valid JSON: {err}") from None
    except RecursionError:
        raise ScenarioError(f"{path}: not valid JSON: nested too deeply") from None
    try:
        return parse_scenario(doc)
    except ScenarioError as err:
        raise ScenarioError(f"{path}: {err}") from None


def builtin_names() -> list[str]:
    folder = resources.files("twin_core").joinpath("data/scenarios")
    return sorted(
        p.name.removesuffix(".json") for p in folder.iterdir() if p.name.endswith(".json")
    )


def builtin(name: str) -> Scenario:
    """A scenario of the built-in catalogue."""
    if name not in builtin_names():
        raise ScenarioError(f"unknown scenario {name!r}; built-in: {builtin_names()}")
    text = resources.files("twin_core").joinpath(f"data/scenarios/{name}.json").read_text()
    return parse_scenario(json.loads(text))


def resolve(name_or_file: str) -> Scenario:
    """A built-in name, or a path to a scenario file (``.json`` or containing a ``/``)."""
    if name_or_file in builtin_names():
        return builtin(name_or_file)
    if name_or_file.endswith(".json") or "/" in name_or_file or Path(name_or_file).is_file():
        return load_scenario_file(Path(name_or_file))
    return builtin(name_or_file)


def evaluate_schedule(spec: Schedule, t: FloatArray, dt_s: float) -> FloatArray:
    """An input schedule sampled at times t. Events snap to the step grid (tolerance dt·1e-6)."""
    eps = 1e-6 * dt_s
    if isinstance(spec, Constant):
        return np.full(t.shape, spec.value)
    if isinstance(spec, Step):
        return np.where(t >= spec.at_s - eps, spec.after, spec.before)
    if isinstance(spec, Pulse):
        on = (t >= spec.start_s - eps) & (t < spec.end_s - eps)
        return np.where(on, spec.base + spec.amplitude, spec.base)
    if isinstance(spec, Ramp):
        frac = np.clip((t - spec.start_s) / (spec.end_s - spec.start_s), 0.0, 1.0)
        return spec.from_ + frac * (spec.to - spec.from_)
    times, values = np.asarray(spec.times_s), np.asarray(spec.values)
    if spec.interpolation == "linear":
        return np.interp(t, times, values)
    idx = np.searchsorted(times, t + eps, side="right") - 1
    return np.asarray(values[np.clip(idx, 0, None)], dtype=np.float64)


def known_models() -> list[str]:
    return sorted(MODELS)
