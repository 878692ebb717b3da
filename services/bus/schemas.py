"""Versioned payload schemas of every zenoh message (pydantic v2).

Every message is a JSON object whose ``schema`` field names its schema and version,
``"boiler-twin/{name}/{version}"``, e.g. ``"boiler-twin/sensor-sample/1"``. The models
are strict (no coercion: ``"1.5"`` is not a float, ``1.0`` is not an int), forbid
unknown fields, reject NaN and ±Infinity, and are frozen.

Times are seconds of *sensor time* (``_s``), the clock the sensors stamp their
measurements with; all boilers of one run share it. Units are named by the ``Unit``
literal; ``"1"`` is dimensionless (e.g. the seed model's normalised states).

Extending a schema: a change that old readers would reject (a new field, a new
meaning) makes a new version: a new class with ``.../2``, registered here, and the
codec taught to read both. Never change the meaning of an existing version.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable
from typing import Annotated, ClassVar, Final, Literal, Self, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from services.bus.keys import validate_chunk
from twin_core.model.fault_kinds import PROCESS_FAULT_KINDS as _PROCESS_FAULT_KINDS
from twin_core.model.fault_kinds import SENSOR_FAULT_KINDS as _SENSOR_FAULT_KINDS
from twin_core.model.fault_kinds import FaultKind
from twin_core.twin.bounds import (
    MAX_FORECAST_HORIZON_S,
    MAX_FORECAST_STEP_S,
    MIN_FORECAST_STEP_S,
    forecast_span_error,
)

__all__ = [
    "ALARM_ACTIONS",
    "ALARM_PRIORITIES",
    "ALARM_STATES",
    "FAULT_KINDS",
    "MAX_PLAN_POINTS",
    "PROCESS_FAULT_KINDS",
    "QUALITY_FLAGS",
    "SCHEMAS",
    "SCHEMA_NAMESPACE",
    "SENSOR_FAULT_KINDS",
    "UNITS",
    "AlarmAction",
    "AlarmChatter",
    "AlarmCommand",
    "AlarmCount",
    "AlarmEvent",
    "AlarmFlood",
    "AlarmKind",
    "AlarmList",
    "AlarmPerformance",
    "AlarmPriority",
    "AlarmStale",
    "AlarmState",
    "AlarmStatus",
    "Band",
    "BusModel",
    "Covariance",
    "Estimate",
    "FaultCommand",
    "FaultKind",
    "FaultTruth",
    "Forecast",
    "LimitCrossing",
    "PlanSeries",
    "PlannedSignal",
    "QualityFlag",
    "Reading",
    "SensorBatch",
    "SensorSample",
    "TwinState",
    "TwinStatus",
    "Unit",
    "VoyagePlan",
    "WhatIfRequest",
    "split_schema",
]

SCHEMA_NAMESPACE: Final = "boiler-twin"

Unit = Literal[
    "1",  # dimensionless (normalised states, ratios)
    "%",
    "bar(g)",
    "kg/cm2",
    "MPa",
    "mm",
    "m",
    "t/h",
    "kg/s",
    "MW",
    "kg/m3",
    "degC",
    "s",
]
UNITS: Final[frozenset[str]] = frozenset(get_args(Unit))

QualityFlag = Literal[
    "suspect",  # plausible but doubtful (e.g. failed a rate-of-change check)
    "bad",  # known wrong (sensor fault reported by the device)
    "stale",  # not refreshed within its expected period
    "frozen",  # the value has not changed for longer than expected
    "out_of_range",  # outside the instrument's range; value clipped
    "substituted",  # not measured: a substitute (last good, manual entry)
    "simulated",  # produced by the simulator, not a real instrument
]
QUALITY_FLAGS: Final[frozenset[str]] = frozenset(get_args(QualityFlag))

AlarmState = Literal[
    "normal",  # condition clear, nothing to acknowledge
    "unack",  # active, not acknowledged
    "acked",  # active, acknowledged
    "rtn_unack",  # returned to normal before it was acknowledged
    "shelved",  # temporarily suppressed by an operator
    "suppressed",  # suppressed by design (state-based suppression)
    "out_of_service",  # removed from service (maintenance)
]
ALARM_STATES: Final[tuple[str, ...]] = get_args(AlarmState)

AlarmPriority = Literal["low", "medium", "high", "critical"]
ALARM_PRIORITIES: Final[tuple[str, ...]] = get_args(AlarmPriority)

TwinStatus = Literal["initializing", "ok", "degraded", "stale"]

# The fault kinds are the core's (twin_core/model/fault_kinds.py), the one list of the project:
# sensor faults (bias, drift, gain, noise, stuck, spike, dropout, nan) target a signal,
# process faults (actuator_stuck, actuator_bias, steam_leak, leak, feed_pump,
# flame_failure, fuel_loss, fouling) an actuator: fuel, feed or steam.
FAULT_KINDS: Final[frozenset[str]] = frozenset(get_args(FaultKind))
SENSOR_FAULT_KINDS: Final[frozenset[str]] = _SENSOR_FAULT_KINDS
PROCESS_FAULT_KINDS: Final[frozenset[str]] = _PROCESS_FAULT_KINDS

# Largest integer every JSON reader holds exactly (IEEE-754 doubles).
_MAX_SAFE_INT: Final = 2**53 - 1


def _chunk(value: str) -> str:
    return validate_chunk(value, "name")


Name = Annotated[str, AfterValidator(_chunk)]
"""A name usable as one zenoh key chunk (signal, alarm tag, state, parameter)."""

NonNegative = Annotated[float, Field(ge=0.0)]
Text = Annotated[str, Field(max_length=2000)]


class _Part(BaseModel):
    """Shared configuration of every payload model and its nested parts."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        frozen=True,
        allow_inf_nan=False,
        serialize_by_alias=True,
        validate_by_alias=True,
        validate_by_name=False,
    )


class BusModel(_Part):
    """A top-level message; ``SCHEMA`` is the value of its ``schema`` field."""

    SCHEMA: ClassVar[str]
    OLDER: ClassVar[tuple[type[BusModel], ...]] = ()
    """Earlier versions this model reads, each with ``upgraded()`` to this model."""
    schema_id: str = Field(alias="schema", description="schema name and version")

    @classmethod
    def schema_name(cls) -> str:
        """``"boiler-twin/sensor-sample"`` for ``"boiler-twin/sensor-sample/1"``."""
        return split_schema(cls.SCHEMA)[0]

    @classmethod
    def schema_version(cls) -> int:
        return split_schema(cls.SCHEMA)[1]


def split_schema(schema: str) -> tuple[str, int]:
    """``"boiler-twin/sensor-sample/1"`` → ``("boiler-twin/sensor-sample", 1)``.

    Raises ValueError for anything not of the form ``namespace/name/version``.
    """
    parts = schema.split("/")
    if len(parts) != 3 or not all(parts[:2]) or not parts[2].isdigit() or not parts[2].isascii():
        raise ValueError(f"schema {schema!r} is not of the form namespace/name/version")
    return f"{parts[0]}/{parts[1]}", int(parts[2])


# -- sensors -------------------------------------------------------------------------


class Reading(_Part):
    """One measurement, the body of a SensorSample (and an item of a SensorBatch)."""

    signal: Name = Field(description="signal name, as in the key's last part")
    value: float = Field(description="measured value, in `unit`")
    unit: Unit
    t_s: float = Field(description="measurement time, seconds of sensor time")
    seq: int = Field(ge=0, le=_MAX_SAFE_INT, description="per-signal sequence number")
    quality: list[QualityFlag] = Field(
        default_factory=list, max_length=len(QUALITY_FLAGS), description="empty when good"
    )


GatewayName = Annotated[str, Field(max_length=128, pattern=r"^[!-~]*$")]
"""A gateway's name: printable ASCII without spaces, at most 128 characters."""

_SOURCE_DOC = "the sending gateway's name; empty (the default, left out): not given"
_EPOCH_DOC = "the gateway's boot id, new at each start; 0 (the default, left out): not given"


def _unset(value: object) -> bool:
    return value == "" or value == 0


class SensorSample(Reading, BusModel):
    """One raw measurement; key ``{prefix}/{vessel}/{boiler}/sensor/{signal}``.

    ``seq`` counts up by one per published sample of that signal, so a gap is a loss.
    ``source`` and ``epoch`` name the gateway and its start: a new epoch is a restarted
    gateway, whose ``seq`` and time may start again. Both are optional and left out of
    the JSON at their defaults, so a gateway that gives neither writes the payloads it
    always wrote (readers older than these fields reject payloads that carry them).
    """

    SCHEMA: ClassVar[str] = "boiler-twin/sensor-sample/1"
    schema_id: Literal["boiler-twin/sensor-sample/1"] = Field(
        default="boiler-twin/sensor-sample/1", alias="schema"
    )
    source: GatewayName = Field(default="", description=_SOURCE_DOC, exclude_if=_unset)
    epoch: int = Field(default=0, ge=0, le=_MAX_SAFE_INT, description=_EPOCH_DOC, exclude_if=_unset)

    def reading(self) -> Reading:
        return Reading.model_validate(self.model_dump(exclude={"schema_id", "source", "epoch"}))


class SensorBatch(BusModel):
    """Several measurements of one boiler in one message (fewer, larger puts);
    key ``{prefix}/{vessel}/{boiler}/batch/sensor``. ``source`` and ``epoch`` as in
    SensorSample, for every reading of the batch."""

    SCHEMA: ClassVar[str] = "boiler-twin/sensor-batch/1"
    schema_id: Literal["boiler-twin/sensor-batch/1"] = Field(
        default="boiler-twin/sensor-batch/1", alias="schema"
    )
    source: GatewayName = Field(default="", description=_SOURCE_DOC, exclude_if=_unset)
    epoch: int = Field(default=0, ge=0, le=_MAX_SAFE_INT, description=_EPOCH_DOC, exclude_if=_unset)
    samples: list[Reading] = Field(min_length=1, max_length=10_000)

    @classmethod
    def of(
        cls, samples: Iterable[SensorSample | Reading], *, source: str = "", epoch: int = 0
    ) -> SensorBatch:
        readings = [s.reading() if isinstance(s, SensorSample) else s for s in samples]
        return cls(samples=readings, source=source, epoch=epoch)

    def sensor_samples(self) -> list[SensorSample]:
        """The batch as individual SensorSample messages, in order."""
        return [
            SensorSample.model_validate(
                {**r.model_dump(), "source": self.source, "epoch": self.epoch}
            )
            for r in self.samples
        ]


# -- twin ----------------------------------------------------------------------------


class Estimate(_Part):
    """One state's estimate: mean and standard deviation, in `unit`."""

    mean: float
    std: NonNegative
    unit: Unit = "1"


class Covariance(_Part):
    """The joint covariance of the states in ``names`` (row-major, symmetric)."""

    names: list[Name] = Field(min_length=1, max_length=64)
    matrix: list[list[float]]

    @model_validator(mode="after")
    def _square_symmetric(self) -> Self:
        n = len(self.names)
        if len(set(self.names)) != n:
            raise ValueError("covariance.names must not repeat")
        if len(self.matrix) != n or any(len(row) != n for row in self.matrix):
            raise ValueError(f"covariance.matrix must be {n}x{n}, matching covariance.names")
        for i in range(n):
            if self.matrix[i][i] < 0.0:
                raise ValueError(f"covariance.matrix[{i}][{i}] (a variance) must be >= 0")
            for j in range(i):
                a, b = self.matrix[i][j], self.matrix[j][i]
                if not math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-12):
                    raise ValueError(f"covariance.matrix is not symmetric at [{i}][{j}]")
        return self


class TwinState(BusModel):
    """The estimated state with its uncertainty; key ``.../twin/state``.

    ``input_age_s`` gives, per input signal, the sensor-time seconds since the last
    sample the estimator accepted: the staleness of what the estimate rests on.
    """

    SCHEMA: ClassVar[str] = "boiler-twin/twin-state/1"
    schema_id: Literal["boiler-twin/twin-state/1"] = Field(
        default="boiler-twin/twin-state/1", alias="schema"
    )
    t_s: float = Field(description="time of the estimate, seconds of sensor time")
    model: Name = Field(description="the model estimated, e.g. 'seed' or 'bell_astrom'")
    states: dict[Name, Estimate] = Field(min_length=1, max_length=64)
    covariance: Covariance | None = None
    status: TwinStatus = "ok"
    input_age_s: dict[Name, NonNegative] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _covariance_of_states(self) -> Self:
        if self.covariance is not None:
            unknown = [n for n in self.covariance.names if n not in self.states]
            if unknown:
                raise ValueError(f"covariance.names {unknown} are not among states")
        return self


class Band(_Part):
    """One signal's forecast: mean and lower/upper band, one value per forecast time."""

    unit: Unit
    mean: list[float]
    lower: list[float]
    upper: list[float]

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        if not len(self.mean) == len(self.lower) == len(self.upper):
            raise ValueError("band mean, lower and upper must have the same length")
        if any(map(operator.gt, self.lower, self.upper)):  # the loop in C; then which one
            i = next(
                i for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)) if lo > hi
            )
            raise ValueError(
                f"band lower[{i}] = {self.lower[i]} exceeds upper[{i}] = {self.upper[i]}"
            )
        return self


class LimitCrossing(_Part):
    """A predicted crossing of a limit (e.g. an alarm set point) by a signal."""

    signal: Name
    limit: Name = Field(description="the limit's tag, e.g. the alarm it would raise")
    threshold: float = Field(description="the limit value, in the signal's unit")
    direction: Literal["rising", "falling"]
    t_s: float = Field(description="expected crossing time (of the mean), sensor time")
    probability: float | None = Field(
        default=None, ge=0.0, le=1.0, description="chance it is crossed within the horizon"
    )
    earliest_t_s: float | None = Field(
        default=None, description="when the band's near edge crosses (start of the time band)"
    )
    latest_t_s: float | None = Field(
        default=None, description="when the band's far edge crosses; null: beyond the horizon"
    )
    text: Text | None = Field(
        default=None, description='e.g. "level_low_low in 42 s, 90 % band 35–50 s"'
    )


class _ForecastBody(BusModel):
    """What every version of the forecast has: times, bands, crossings."""

    issued_t_s: float
    horizon_s: float = Field(gt=0.0)
    t_s: list[float] = Field(min_length=1, max_length=100_000)
    coverage: float = Field(default=0.9, gt=0.0, lt=1.0)
    signals: dict[Name, Band] = Field(min_length=1, max_length=64)
    crossings: list[LimitCrossing] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        end = self.issued_t_s + self.horizon_s
        tol = 1e-9 * max(1.0, abs(end))
        if self.t_s[0] < self.issued_t_s - tol or self.t_s[-1] > end + tol:
            raise ValueError("t_s must lie within [issued_t_s, issued_t_s + horizon_s]")
        if any(map(operator.le, self.t_s[1:], self.t_s)):  # the loop in C; then where
            i = next(i for i in range(1, len(self.t_s)) if self.t_s[i] <= self.t_s[i - 1])
            raise ValueError(f"t_s must be strictly increasing (at t_s[{i}])")
        n = len(self.t_s)
        for name, band in self.signals.items():
            if len(band.mean) != n:
                raise ValueError(f"signals.{name} has {len(band.mean)} values for {n} times")
        for i, c in enumerate(self.crossings):
            if c.signal not in self.signals:
                raise ValueError(f"crossings[{i}].signal {c.signal!r} is not forecast")
            if not self.issued_t_s - tol <= c.t_s <= end + tol:
                raise ValueError(f"crossings[{i}].t_s lies outside the forecast horizon")
        return self


class ForecastV1(_ForecastBody):
    """The forecast as first published (``boiler-twin/forecast/1``), read from older twins
    and recordings and upgraded to ``Forecast`` (``upgraded``); nothing here writes it."""

    SCHEMA: ClassVar[str] = "boiler-twin/forecast/1"
    schema_id: Literal["boiler-twin/forecast/1"] = Field(
        default="boiler-twin/forecast/1", alias="schema"
    )
    assumption: Literal["governors", "plan", "plan+governors"] = "governors"

    def upgraded(self) -> Forecast:
        """The same forecast as a ``Forecast``: what version 1 did not say is null."""
        doc = self.model_dump(by_alias=True)
        return Forecast.model_validate(
            {**doc, "schema": Forecast.SCHEMA, "governor_step_s": None}, strict=False
        )


class Forecast(_ForecastBody):
    """The latest forecast; key ``.../twin/forecast``.

    ``t_s`` are absolute sensor times in ``[issued_t_s, issued_t_s + horizon_s]``,
    strictly increasing; every band has one value per time. ``coverage`` is the
    probability the band is meant to hold the true value (e.g. 0.9). Version 2 adds
    what the forecast assumes of the demand (``demand_std_1min_pct``, ``voyage_plan``
    and ``plan_source``) and its own step (``governor_step_s``); a ``forecast/1`` is
    read as a version 2 with those null (``ForecastV1.upgraded``).
    """

    SCHEMA: ClassVar[str] = "boiler-twin/forecast/2"
    OLDER: ClassVar[tuple[type[BusModel], ...]] = (ForecastV1,)
    schema_id: Literal["boiler-twin/forecast/2"] = Field(
        default="boiler-twin/forecast/2", alias="schema"
    )
    assumption: Literal["governors", "plan", "plan+governors", "voyage_plan"] = Field(
        default="governors",
        description=(
            "the future assumed: governors acting on the current demand, a what-if's plan"
            " (with the governors), or the boiler's voyage plan setting the steam demand"
            " with the governors acting on it (voyage_plan, plan_source names it)"
        ),
    )
    plan_source: Text | None = Field(
        default=None, description="the voyage plan's source, where assumption is voyage_plan"
    )
    demand_std_1min_pct: float | None = Field(
        default=None,
        ge=0.0,
        description=(
            "what the bands assume of the steam demand: the 1σ change of the steam valve over"
            " one minute [% of travel], a random walk learned from the boiler; null: held"
            " (or set by the plan)"
        ),
    )
    governor_step_s: float | None = Field(
        default=1.0,
        gt=0.0,
        description=(
            "the step the forecast's governors and plant run at [s]; null: not stated (a"
            " forecast/1, whose governors ran at its output step)"
        ),
    )


# -- alarms --------------------------------------------------------------------------


class AlarmEvent(BusModel):
    """An alarm's state change in the ISA-18.2 lifecycle; key ``.../alarm/{alarm}``.

    ``value`` is the process value at the change and ``limit`` the set point, both in
    the signal's unit, where they apply; ``user`` and ``comment`` record an operator
    action (acknowledge, shelve).
    """

    SCHEMA: ClassVar[str] = "boiler-twin/alarm-event/1"
    schema_id: Literal["boiler-twin/alarm-event/1"] = Field(
        default="boiler-twin/alarm-event/1", alias="schema"
    )
    alarm: Name = Field(description="alarm tag, as in the key's last part")
    state: AlarmState
    previous: AlarmState | None = None
    priority: AlarmPriority
    message: Text
    t_s: float = Field(description="time of the change, seconds of sensor time")
    value: float | None = None
    limit: float | None = None
    user: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    comment: Text | None = None


AlarmAction = Literal["ack", "shelve", "unshelve", "remove_from_service", "return_to_service"]
ALARM_ACTIONS: Final[tuple[str, ...]] = get_args(AlarmAction)
AlarmKind = Literal["process", "predictive", "sensor", "diagnostic", "system"]
User = Annotated[str, Field(min_length=1, max_length=200)]


class AlarmCommand(BusModel):
    """An operator action on one alarm: the payload of a get on ``.../twin/alarms``.

    The twin answers with the AlarmEvent of the resulting change, journaled before it
    is published on ``.../alarm/{alarm}``; a refused command gets an error reply that
    names the field at fault. ``shelve`` needs ``comment`` and ``shelve_s``;
    ``remove_from_service`` needs ``comment``.
    """

    SCHEMA: ClassVar[str] = "boiler-twin/alarm-command/1"
    schema_id: Literal["boiler-twin/alarm-command/1"] = Field(
        default="boiler-twin/alarm-command/1", alias="schema"
    )
    action: AlarmAction
    alarm: Name = Field(description="alarm tag")
    user: User
    comment: Text | None = None
    shelve_s: float | None = Field(default=None, gt=0.0, description="shelving duration [s]")

    @model_validator(mode="after")
    def _needs(self) -> Self:
        if self.action == "shelve" and self.shelve_s is None:
            raise ValueError("shelve needs shelve_s")
        if self.action in ("shelve", "remove_from_service") and not (self.comment or "").strip():
            raise ValueError(f"{self.action} needs a comment (the reason)")
        return self


class AlarmStatus(_Part):
    """One alarm's current lifecycle state (an item of an AlarmList)."""

    alarm: Name
    state: AlarmState
    priority: AlarmPriority
    kind: AlarmKind
    message: Text
    since_s: float = Field(description="time of its last state change, sensor time")
    active: bool = Field(description="whether its condition is active now")
    first_out: bool = False
    value: float | None = None
    limit: float | None = None
    acked_by: User | None = None
    comment: Text | None = None
    shelved_until_s: float | None = None


class AlarmList(BusModel):
    """The alarms of one boiler not in normal (or all, on request): the reply to a get
    on ``.../twin/alarms``; highest priority first."""

    SCHEMA: ClassVar[str] = "boiler-twin/alarm-list/1"
    schema_id: Literal["boiler-twin/alarm-list/1"] = Field(
        default="boiler-twin/alarm-list/1", alias="schema"
    )
    t_s: float = Field(description="sensor time of the list")
    alarms: list[AlarmStatus] = Field(default_factory=list, max_length=10_000)


Source = Annotated[str, Field(min_length=1, max_length=400)]
"""An alarm tag, or ``vessel/boiler/tag`` in fleet-wide figures."""


class AlarmFlood(_Part):
    """A period of more than 10 activations within 10 minutes."""

    start_s: float
    end_s: float
    activations: int = Field(ge=0)


class AlarmCount(_Part):
    """How often one alarm activated in the window; ``share`` of all activations."""

    alarm: Source
    count: int = Field(ge=0)
    share: float = Field(ge=0.0, le=1.0)


class AlarmChatter(_Part):
    """An alarm that activated ``per_minute`` (≥ 3) times within one minute."""

    alarm: Source
    per_minute: int = Field(ge=0)


class AlarmStale(_Part):
    """An alarm active without a break since ``since_s`` (longer than the stale limit)."""

    alarm: Source
    since_s: float


class AlarmPerformance(BusModel):
    """Alarm-system figures over a window (ISA-18.2 / EEMUA 191): activations, the rate
    per 10 minutes (guideline: about 1), floods, chattering and stale alarms, the most
    frequent alarms. ``alarm`` names are tags, or ``vessel/boiler/tag`` over a fleet."""

    SCHEMA: ClassVar[str] = "boiler-twin/alarm-performance/1"
    schema_id: Literal["boiler-twin/alarm-performance/1"] = Field(
        default="boiler-twin/alarm-performance/1", alias="schema"
    )
    start_s: float
    end_s: float
    boiler: str | None = Field(default=None, description="vessel/boiler, or None: all")
    activations: int = Field(ge=0)
    rate_per_10min: float = Field(ge=0.0)
    peak_per_10min: int = Field(ge=0)
    floods: list[AlarmFlood] = Field(default_factory=list, max_length=10_000)
    time_in_flood_s: float = Field(default=0.0, ge=0.0)
    chattering: list[AlarmChatter] = Field(default_factory=list, max_length=10_000)
    stale: list[AlarmStale] = Field(default_factory=list, max_length=10_000)
    most_frequent: list[AlarmCount] = Field(default_factory=list, max_length=1000)

    @model_validator(mode="after")
    def _window(self) -> Self:
        if self.end_s < self.start_s:
            raise ValueError("end_s must not be before start_s")
        return self


# -- what-if ---------------------------------------------------------------------------

PlannedSignal = Literal["fuel_valve", "feed_valve", "steam_valve"]


class PlanSeries(_Part):
    """A valve's planned position, piecewise constant: ``values[i]`` from lead ``times_s[i]``."""

    times_s: list[Annotated[float, Field(ge=0.0)]] = Field(
        min_length=1, max_length=10_000, description="lead times from now [s], from 0, increasing"
    )
    values: list[Annotated[float, Field(ge=0.0, le=100.0)]] = Field(
        min_length=1, max_length=10_000, description="valve position [%] from each lead time on"
    )

    @model_validator(mode="after")
    def _aligned(self) -> Self:
        if len(self.times_s) != len(self.values):
            raise ValueError("times_s and values must have the same length")
        if self.times_s[0] != 0.0:
            raise ValueError("times_s must start at 0 (the plan starts now)")
        for i in range(1, len(self.times_s)):
            if self.times_s[i] <= self.times_s[i - 1]:
                raise ValueError(f"times_s must be strictly increasing (at times_s[{i}])")
        return self


class WhatIfRequest(BusModel):
    """A what-if forecast: the payload of a get on ``.../twin/forecast``.

    The forecast starts from the twin's current estimate; the valves in ``inputs`` follow
    their plan, the others stay under their governors.
    """

    SCHEMA: ClassVar[str] = "boiler-twin/what-if/1"
    schema_id: Literal["boiler-twin/what-if/1"] = Field(
        default="boiler-twin/what-if/1", alias="schema"
    )
    horizon_s: float = Field(default=600.0, ge=MIN_FORECAST_STEP_S, le=MAX_FORECAST_HORIZON_S)
    step_s: float | None = Field(default=None, ge=MIN_FORECAST_STEP_S, le=MAX_FORECAST_STEP_S)
    inputs: dict[PlannedSignal, PlanSeries] = Field(default_factory=dict)

    @field_validator("step_s")
    @classmethod
    def _bounded(cls, step_s: float | None, info: ValidationInfo) -> float | None:
        # at most MAX_FORECAST_POINTS steps over the horizon (twin_core.twin.bounds)
        horizon_s = info.data.get("horizon_s")
        if step_s is not None and horizon_s is not None:
            err = forecast_span_error(horizon_s, step_s)
            if err is not None:
                raise ValueError(err[1])
        return step_s


# -- voyage plans -----------------------------------------------------------------------

MAX_PLAN_POINTS: Final = 10_000
"""Points a voyage plan holds at most."""


class VoyagePlan(BusModel):
    """The expected steam demand of one boiler: a load programme or passage plan; key
    ``.../plan/demand``, kept by the twin (the latest per boiler), its regular forecasts
    following it.

    The demand is the steam valve's position [%], piecewise constant: ``steam_valve[i]``
    from ``t_s[i]`` (sensor time) until ``t_s[i + 1]``, the last from its time on. Before
    ``t_s[0]`` the forecast holds the steam valve where it is; past the last point it
    holds the last value. From ``valid_until_t_s`` on the plan no longer applies: a
    forecast issued then is made as without one. ``timing_s`` > 0 says the times may be
    off by that much: each change is then spread over ± ``timing_s`` (a ramp, the expected
    position under a uniform error), and the bands keep the demand's learned movement.
    No points (``t_s`` empty) clears the boiler's plan, as does a delete of the key.
    """

    SCHEMA: ClassVar[str] = "boiler-twin/plan/1"
    schema_id: Literal["boiler-twin/plan/1"] = Field(default="boiler-twin/plan/1", alias="schema")
    source: Annotated[str, Field(min_length=1, max_length=200)] = Field(
        description='who made the plan, e.g. "bridge: passage plan 2026-12-25"'
    )
    t_s: list[float] = Field(
        default_factory=list,
        max_length=MAX_PLAN_POINTS,
        description="sensor times [s] from which each value holds, strictly increasing",
    )
    steam_valve: list[Annotated[float, Field(ge=0.0, le=100.0)]] = Field(
        default_factory=list,
        max_length=MAX_PLAN_POINTS,
        description="the steam valve's expected position [%] from each time on",
    )
    valid_until_t_s: float | None = Field(
        default=None, description="sensor time from which the plan no longer applies"
    )
    timing_s: float = Field(
        default=0.0,
        ge=0.0,
        le=3600.0,
        description="how far the plan's times may be off [s]: the forecast spreads each change"
        " over ± this (the expected demand under a uniform error) and its bands keep the"
        " demand's learned movement; 0: the times are kept",
    )

    @model_validator(mode="after")
    def _aligned(self) -> Self:
        if len(self.t_s) != len(self.steam_valve):
            raise ValueError(
                f"t_s has {len(self.t_s)} times and steam_valve {len(self.steam_valve)} values"
            )
        if any(map(operator.le, self.t_s[1:], self.t_s)):
            i = next(i for i in range(1, len(self.t_s)) if self.t_s[i] <= self.t_s[i - 1])
            raise ValueError(f"t_s must be strictly increasing (at t_s[{i}])")
        if self.t_s and self.valid_until_t_s is not None and self.valid_until_t_s <= self.t_s[0]:
            raise ValueError("valid_until_t_s must be after t_s[0]")
        return self

    @property
    def clears(self) -> bool:
        """Whether this plan clears the boiler's (it has no points)."""
        return not self.t_s


# -- simulator faults ----------------------------------------------------------------


class _FaultSpec(BusModel):
    fault_id: Name = Field(description="identifies the fault; reusing it replaces it")
    kind: FaultKind
    target: Name = Field(description="a signal (sensor faults) or fuel / feed / steam")
    start_s: float = Field(description="sensor time the fault begins")
    end_s: float | None = Field(default=None, description="sensor time it ends; None: never")
    magnitude: float = Field(default=0.0, description="meaning per kind, see FaultKind")

    @model_validator(mode="after")
    def _ends_after_start(self) -> Self:
        if self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self

    @property
    def target_kind(self) -> Literal["signal", "process"]:
        return "signal" if self.kind in SENSOR_FAULT_KINDS else "process"


class FaultCommand(_FaultSpec):
    """Injects a fault into the running simulator; key ``.../sim/fault``.

    A command whose ``fault_id`` is already known replaces that fault (send one with
    ``end_s`` set to end a fault early).
    """

    SCHEMA: ClassVar[str] = "boiler-twin/fault-command/1"
    schema_id: Literal["boiler-twin/fault-command/1"] = Field(
        default="boiler-twin/fault-command/1", alias="schema"
    )


class FaultTruth(_FaultSpec):
    """Ground truth of an injected fault, as the simulator applies it; key
    ``.../sim/truth``. Published when a fault starts, changes and ends."""

    SCHEMA: ClassVar[str] = "boiler-twin/fault-truth/1"
    schema_id: Literal["boiler-twin/fault-truth/1"] = Field(
        default="boiler-twin/fault-truth/1", alias="schema"
    )
    t_s: float = Field(description="sensor time of this report")
    active: bool = Field(description="whether the fault acts at t_s")


# -- registry ------------------------------------------------------------------------


def _registry(*models: type[BusModel]) -> dict[str, type[BusModel]]:
    out: dict[str, type[BusModel]] = {}
    for model in models:
        default = model.model_fields["schema_id"].default
        if default != model.SCHEMA or model.SCHEMA in out:
            raise RuntimeError(f"{model.__name__}: schema field and SCHEMA disagree")
        split_schema(model.SCHEMA)
        out[model.SCHEMA] = model
    return out


SCHEMAS: Final[dict[str, type[BusModel]]] = _registry(
    SensorSample,
    SensorBatch,
    TwinState,
    ForecastV1,
    Forecast,
    AlarmEvent,
    AlarmCommand,
    AlarmList,
    AlarmPerformance,
    FaultCommand,
    FaultTruth,
    WhatIfRequest,
    VoyagePlan,
)
"""Every schema id this code reads and writes, and its model."""
