"""The REST API's own request and response schemas (pydantic), apart from the bus's.

Live data (twin state, forecasts, alarm events) goes out in the bus's own schemas
(``services.bus.schemas``) unchanged; scenario documents are ``twin_core.model.scenario``'s.
What is here is what only the API has: catalogues, run status and results, the
liveliness view of the fleet, a what-if plan as a client writes it, health. The alarm
schemas are in api/alarm_schemas.py.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.bus.schemas import (
    MAX_PLAN_POINTS,
    PlannedSignal,
    PlanSeries,
    VoyagePlan,
    WhatIfRequest,
)
from twin_core.twin.bounds import (
    MAX_FORECAST_POINTS,
    MAX_FORECAST_STEP_S,
    MIN_FORECAST_STEP_S,
    forecast_span_error,
)

# -- models -----------------------------------------------------------------------------


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class VariableInfo(_Out):
    """A state, input or output of a model, with its unit and declared range."""

    name: str
    kind: Literal["state", "input", "output"]
    unit: str
    description: str
    lower: float | None = Field(description="declared lower limit, if any")
    upper: float | None = Field(description="declared upper limit, if any")


class ParameterInfo(_Out):
    """A model coefficient: its unit, meaning, the open interval it must lie in, and
    its value in the set asked for."""

    name: str
    unit: str
    description: str
    lower: float | None = Field(description="exclusive lower bound (None: unbounded)")
    upper: float | None = Field(description="exclusive upper bound (None: unbounded)")
    value: float


class ModelSummary(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "name": "seed",
                "title": "System-dynamics drum boiler (relative variables)",
                "linear": True,
                "states": ["phi_k", "phi_y"],
                "inputs": ["mu_g", "mu_v", "mu_p"],
                "outputs": [],
                "param_sets": ["nominal"],
            }
        },
    )

    name: str
    title: str
    linear: bool
    states: list[str]
    inputs: list[str]
    outputs: list[str]
    param_sets: list[str]


class ModelDetail(ModelSummary):
    """A model with every variable and the nominal coefficients."""

    variables: list[VariableInfo]
    parameters: list[ParameterInfo]
    default_initial: dict[str, float]
    default_governors: dict[str, str] = Field(
        description="governed input → the variable its PID regulates by default"
    )


class ParameterList(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "model": "seed",
                "param_set": "nominal",
                "label": "assumption: no published values exist for this model's coefficients",
                "parameters": [
                    {
                        "name": "ta1",
                        "unit": "s",
                        "description": "time constant of the pressure balance",
                        "lower": 0.01,
                        "upper": None,
                        "value": 30.0,
                    }
                ],
            }
        },
    )

    model: str
    param_set: str
    label: str
    parameters: list[ParameterInfo]


class StructureNode(_Out):
    name: str
    kind: Literal["state", "rate", "input", "input_rate", "parameter", "output"]


class StructureLink(_Out):
    model_config = ConfigDict(frozen=True, populate_by_name=True, serialize_by_alias=True)

    from_: str = Field(alias="from")
    to: str
    sign: Literal["+", "-"]


class StructureLoop(_Out):
    nodes: list[str]
    polarity: Literal["+", "-"] = Field(description="+ reinforcing, - balancing")


class StructureDoc(_Out):
    """The causal structure, as ``boiler-twin structure --json`` prints it."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "model": "seed",
                "governors": {"mu_g": "phi_k"},
                "nodes": [
                    {"name": "phi_k", "kind": "state"},
                    {"name": "dphi_k_dt", "kind": "rate"},
                    {"name": "mu_g", "kind": "input"},
                ],
                "links": [
                    {"from": "mu_g", "to": "dphi_k_dt", "sign": "+"},
                    {"from": "dphi_k_dt", "to": "phi_k", "sign": "+"},
                    {"from": "phi_k", "to": "mu_g", "sign": "-"},
                ],
                "loops": [{"nodes": ["phi_k", "mu_g", "dphi_k_dt"], "polarity": "-"}],
            }
        },
    )

    model: str
    governors: dict[str, str]
    nodes: list[StructureNode]
    links: list[StructureLink]
    loops: list[StructureLoop]


# -- scenarios and runs -------------------------------------------------------------------


class ScenarioSummary(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "name": "paper",
                "model": "seed",
                "duration_s": 400.0,
                "dt_s": 0.01,
                "description": "steam valve pulse from 200 s to 250 s, both governors closed",
            }
        },
    )

    name: str
    model: str
    duration_s: float
    dt_s: float
    description: str


class RunLinks(_Out):
    status: str
    result: str
    csv: str
    recording: str


class RunStatus(_Out):
    """Where a run stands. ``progress`` runs from 0 to 1; the result, CSV and recording
    are there once ``state`` is ``succeeded``."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "run_id": "0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b",
                "scenario": "paper",
                "model": "seed",
                "state": "running",
                "progress": 0.42,
                "created_at": "2026-12-15T17:00:00Z",
                "started_at": "2026-12-15T17:00:00.2Z",
                "finished_at": None,
                "error": None,
                "steps": 40000,
                "output_samples": 40001,
                "simulate_s": None,
                "links": {
                    "status": "/scenarios/runs/0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b",
                    "result": "/scenarios/runs/0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b/result",
                    "csv": "/scenarios/runs/0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b/result.csv",
                    "recording": "/scenarios/runs/0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b/recording",
                },
            }
        },
    )

    run_id: str
    scenario: str
    model: str
    state: Literal["queued", "running", "succeeded", "failed", "cancelled"]
    progress: float = Field(ge=0, le=1)
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    error: str | None = Field(description="why it failed or stopped")
    steps: int
    output_samples: int
    simulate_s: float | None = Field(description="wall time of the simulation itself [s]")
    links: RunLinks


class RunList(_Out):
    model_config = ConfigDict(frozen=True, json_schema_extra={"example": {"runs": []}})

    runs: list[RunStatus]


class RunResult(_Out):
    """A run's trajectory as columns of arrays: ``data[column][i]`` is the value at
    ``data["time_s"][i]``; ``units`` gives each column's unit."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "run_id": "0f8a4c1e9b7d4e2a8c6b5a4d3e2f1a0b",
                "scenario": "paper",
                "model": "seed",
                "samples": 3,
                "columns": ["time_s", "phi_k", "phi_y", "mu_g", "mu_v", "mu_p"],
                "units": {"time_s": "s", "phi_k": "1", "phi_y": "1"},
                "data": {"time_s": [0.0, 0.01, 0.02], "phi_k": [0.0, 0.0, 1e-5]},
            }
        },
    )

    run_id: str
    scenario: str
    model: str
    samples: int
    columns: list[str]
    units: dict[str, str]
    data: dict[str, list[float]]


# -- boilers ---------------------------------------------------------------------------


class BoilerInfo(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "id": "aurora/aux1",
                "vessel": "aurora",
                "boiler": "aux1",
                "alive": True,
                "since": "2026-12-15T17:00:00Z",
            }
        },
    )

    id: str = Field(description="vessel/boiler")
    vessel: str
    boiler: str
    alive: bool = Field(description="a twin serves it now (its liveliness token is there)")
    since: datetime | None = Field(description="when its token last appeared or went")
    model: str | None = Field(
        default=None, description="its model, from the fleet manifest (none without one)"
    )


class BoilerList(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "boilers": [
                    {
                        "id": "aurora/b1",
                        "vessel": "aurora",
                        "boiler": "b1",
                        "alive": True,
                        "since": "2026-12-15T17:00:00Z",
                    }
                ],
                "count": 1,
            }
        },
    )

    boilers: list[BoilerInfo]
    count: int


class VesselInfo(_Out):
    """Whether the API hears a vessel now: in contact while a twin serves any of its
    boilers (the twins' liveliness tokens reach the API), out of contact since the last
    went (the link ashore cut, or the twins stopped). A link cut shows within zenoh's
    lease (10 s by default) when it goes silent, at once when it closes."""

    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "vessel": "aurora",
                "in_contact": False,
                "since": "2026-12-15T17:00:00Z",
                "boilers_alive": 0,
                "boilers_known": 3,
            }
        },
    )

    vessel: str
    in_contact: bool = Field(description="a twin serves one of its boilers now")
    since: datetime = Field(description="when the current spell (of contact or not) began")
    boilers_alive: int = Field(description="boilers a twin serves now")
    boilers_known: int = Field(description="boilers a twin has served since the API started")


class VesselList(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "vessels": [
                    {
                        "vessel": "aurora",
                        "in_contact": False,
                        "since": "2026-12-15T17:00:00Z",
                        "boilers_alive": 0,
                        "boilers_known": 3,
                    }
                ],
                "count": 1,
                "out_of_contact": 1,
            }
        },
    )

    vessels: list[VesselInfo]
    count: int
    out_of_contact: int = Field(description="vessels out of contact now")


class WhatIfPlan(BaseModel):
    """A what-if: the forecast from the twin's current estimate if these valves follow
    these plans (piecewise constant: ``values[i]`` % from ``times_s[i]`` s ahead, the
    first at 0); a valve left out stays under its governor."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "example": {
                "horizon_s": 600,
                "inputs": {
                    "steam_valve": {"times_s": [0, 120], "values": [60, 85]},
                    "fuel_valve": {"times_s": [0], "values": [55]},
                },
            }
        },
    )

    horizon_s: float = Field(default=600.0, ge=MIN_FORECAST_STEP_S, description="how far ahead [s]")
    step_s: float | None = Field(
        default=None,
        ge=MIN_FORECAST_STEP_S,
        le=MAX_FORECAST_STEP_S,
        description="forecast step [s]; null: the twin's. At most "
        f"{MAX_FORECAST_POINTS} steps over the horizon.",
    )
    inputs: dict[PlannedSignal, PlanSeries] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _within_horizon(self) -> WhatIfPlan:
        # the core's bounds (twin_core.twin.bounds); the message starts with the field
        err = forecast_span_error(self.horizon_s, self.step_s)
        if err is not None:
            raise ValueError(err[1])
        for name, plan in self.inputs.items():
            if plan.times_s[-1] >= self.horizon_s:
                raise ValueError(
                    f"inputs.{name}.times_s: {plan.times_s[-1]:g} s lies beyond "
                    f"horizon_s = {self.horizon_s:g} s"
                )
        return self

    def request(self) -> WhatIfRequest:
        """The bus message that asks the twin."""
        return WhatIfRequest(horizon_s=self.horizon_s, step_s=self.step_s, inputs=self.inputs)


class PlanBody(VoyagePlan):
    """A boiler's voyage plan, as the bus carries it (``schema`` may be left out): the
    steam valve's expected position [%] from each sensor time on (piecewise constant;
    before the first time the valve holds where it is, after the last it holds the last
    value), until ``valid_until_t_s`` if given; at least one point (DELETE clears)."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "source": "bridge: passage plan, manoeuvring 14:00, full away 14:30",
                "t_s": [50_400, 52_200],
                "steam_valve": [35, 80],
                "valid_until_t_s": 57_600,
                "timing_s": 60,
            }
        },
    )

    t_s: list[float] = Field(
        min_length=1,
        max_length=MAX_PLAN_POINTS,
        description="sensor times [s] from which each value holds, strictly increasing",
    )

    def request(self) -> VoyagePlan:
        """The bus message the twin takes."""
        return VoyagePlan.model_validate(self.model_dump(by_alias=True))


# -- health ------------------------------------------------------------------------------


class ZenohHealth(_Out):
    zid: str
    mode: str = Field(description="the session's mode: client, peer or router")
    peers: int
    routers: int
    warnings: list[str] = Field(
        default_factory=list,
        description="the session's deafness warning, if it heard no twin within "
        "deaf_after_s of start, and the line that it heard one later (docs/zenoh.md)",
    )


class Health(_Out):
    model_config = ConfigDict(
        frozen=True,
        json_schema_extra={
            "example": {
                "status": "ok",
                "version": "0.1.0",
                "uptime_s": 12.5,
                "zenoh": {
                    "zid": "6f2e0c8d4a1b3c5d",
                    "mode": "client",
                    "peers": 1,
                    "routers": 0,
                    "warnings": [],
                },
                "boilers_alive": 2,
                "runs_active": 0,
            }
        },
    )

    status: Literal["ok", "degraded"] = Field(
        description="degraded: the zenoh session has no peer or router"
    )
    version: str
    uptime_s: float
    zenoh: ZenohHealth
    boilers_alive: int
    runs_active: int


class HistoryPage(_Out):
    """One page of a boiler's history: ``data[column][i]`` is row ``i``'s value; the
    columns are the store's (docs/store.md), aggregated ones with ``rows``, the rows each
    summarises. ``next_cursor`` (null on the last page) asks for the next page, ``next``
    is its address."""

    kind: str = Field(description="states, samples, forecasts or alarms")
    vessel: str
    boiler: str
    resolution: str = Field(description="raw, or the interval, e.g. 60s")
    agg: str | None = Field(description="per interval: mean, min, max or last; raw: null")
    columns: list[str]
    rows: int
    data: dict[str, list[Any]]
    next_cursor: str | None
    next: str | None
