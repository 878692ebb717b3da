"""Scenario documents (contract.md): validated data, the same for files and REST bodies.

A scenario names a model, a duration and a time step, optional parameter overrides and
initial states, and one input specification per model input: a schedule (constant,
step, pulse, ramp, table) or a PID governor. Validation names the field at fault.
"""

from __future__ import annotations

import json
import math
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from twin_core.models import MODELS, get_model
from twin_core.terms import FloatArray

MAX_STEPS = 20_000_000
"""Upper bound on duration_s / dt_s for one scenario."""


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


class Scenario(_Spec):
    """One offline run: model, time grid, coefficients, initial state and inputs."""

    name: str = Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9_.\-]+$")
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

    @model_validator(mode="after")
    def _against_model(self) -> Scenario:
        m = get_model(self.model)
        if self.dt_s > self.duration_s:
            raise ValueError(f"dt_s ({self.dt_s}) must not exceed duration_s ({self.duration_s})")
        if self.duration_s / self.dt_s > MAX_STEPS:
            raise ValueError(
                f"duration_s / dt_s = {self.duration_s / self.dt_s:.0f} steps exceeds {MAX_STEPS}"
            )
        if self.output_dt_s is not None and self.output_dt_s < self.dt_s:
            raise ValueError(
                f"output_dt_s ({self.output_dt_s}) must be at least dt_s ({self.dt_s})"
            )
        if self.param_set not in m.param_set_names():
            raise ValueError(
                f"param_set: unknown set {self.param_set!r}; known: {m.param_set_names()}"
            )
        m.param_set(self.param_set).with_overrides(self.params, m.param_specs)
        for name in self.initial:
            if name not in m.states:
                raise ValueError(
                    f"initial.{name}: not a state of {m.name}; states: {list(m.states)}"
                )
        for name in self.inputs:
            if name not in m.inputs:
                raise ValueError(
                    f"inputs.{name}: not an input of {m.name}; inputs: {list(m.inputs)}"
                )
        for name in m.inputs:
            if name not in self.inputs:
                raise ValueError(f"inputs.{name}: missing; every input of {m.name} needs a spec")
        rates = {f for eq in m.definition.equations for t in eq.terms for f, _ in t.factors}
        for name, spec in self.inputs.items():
            if isinstance(spec, Pid):
                measured = measured_of(self, name)
                if measured not in m.states + m.outputs:
                    raise ValueError(
                        f"inputs.{name}.measured: {measured!r} is not a state or output of {m.name}"
                    )
                if f"d{name}_dt" in rates:
                    raise ValueError(
                        f"inputs.{name}: enters through its rate, so it must be scheduled"
                    )
            else:
                start = getattr(spec, "start_s", getattr(spec, "at_s", None))
                if start is not None and start > self.duration_s:
                    raise ValueError(f"inputs.{name}: starts at {start} s, after duration_s")
        return self

    @property
    def n_steps(self) -> int:
        """Number of steps of dt_s (the last sample lands on duration_s)."""
        return math.floor(self.duration_s / self.dt_s + 1e-9)

    @property
    def output_stride(self) -> int:
        if self.output_dt_s is None:
            return 1
        return max(1, round(self.output_dt_s / self.dt_s))


def measured_of(s: Scenario, input_name: str) -> str:
    """The variable an input's governor regulates, with the model's default."""
    spec = s.inputs[input_name]
    assert isinstance(spec, Pid)
    return spec.measured or get_model(s.model).default_measured.get(input_name, "")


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


def load_scenario_file(path: Path) -> Scenario:
    """Read and validate a scenario JSON file."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read: {err.strerror}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ScenarioError(f"{path}: not valid JSON: {err}") from None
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
    """A built-in name, or a path to a scenario file."""
    path = Path(name_or_file)
    if name_or_file.endswith(".json") or path.exists():
        return load_scenario_file(path)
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
