"""``/boilers``: the boilers a twin serves now (from its liveliness token), and per
boiler the latest state, the latest forecast and a what-if forecast, each asked of the
twin over zenoh and passed on as the twin wrote it (after checking its schema)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated

from fastapi import APIRouter, Body, Query, Request
from fastapi.responses import Response

from api import examples
from api.contract import rules
from api.deps import BoilerDep, BusDep, SettingsDep
from api.errors import ApiError, limit_exceeded, responses
from api.schemas import BoilerInfo, BoilerList, WhatIfPlan
from services.bus.codec import encode
from services.bus.keys import BoilerId
from services.bus.schemas import Forecast, TwinState
from twin_core.twin.bounds import (
    MAX_FORECAST_HORIZON_S,
    MAX_FORECAST_POINTS,
    MAX_FORECAST_STEP_S,
    MIN_FORECAST_STEP_S,
    forecast_span_error,
)

router = APIRouter(prefix="/boilers", tags=["boilers"])

BUS_HORIZON_LIMIT_S = MAX_FORECAST_HORIZON_S
"""The longest horizon the bus schema (WhatIfRequest) carries."""

_LIVE = responses(404, 502, 503, 504)
_STATE = {**_LIVE, **examples.ok(examples.STATE, "the twin's latest state")}
_FORECAST = {**responses(404, 429, 502, 503, 504), **examples.ok(examples.FORECAST, "the forecast")}


def _json(raw: bytes) -> Response:
    return Response(raw, media_type="application/json")


def _info(
    boiler: BoilerId, alive: bool, since_unix_s: float | None, model: str | None = None
) -> BoilerInfo:
    return BoilerInfo(
        id=str(boiler),
        vessel=boiler.vessel,
        boiler=boiler.boiler,
        alive=alive,
        since=None if since_unix_s is None else datetime.fromtimestamp(since_unix_s, UTC),
        model=model,
    )


def _horizon_limit(settings: SettingsDep) -> float:
    return min(settings.max_horizon_s, BUS_HORIZON_LIMIT_S)


@router.get(
    "",
    summary="The boilers a twin serves now (with a fleet manifest: its boilers, alive or not)",
    responses=responses(),
)
async def list_boilers(bus: BusDep, request: Request) -> BoilerList:
    fleet = request.app.state.fleet
    if fleet is None:
        boilers = [_info(b, True, since) for b, since in bus.alive()]
    else:
        boilers = []
        for b, model in fleet.models.items():
            state, since = bus.liveness(b)
            boilers.append(_info(b, state == "alive", since, model))
    return BoilerList(boilers=boilers, count=len(boilers))


@router.get("/{vessel}/{boiler}", summary="One boiler's liveliness", responses=responses(404))
async def get_boiler(bus: BusDep, boiler: BoilerDep) -> BoilerInfo:
    state, since = bus.liveness(boiler)
    if state == "unknown":
        bus.require_alive(boiler)
    return _info(boiler, state == "alive", since)


@router.get(
    "/{vessel}/{boiler}/state",
    summary="The latest estimated state, with its uncertainty and quality",
    description="The twin's latest (its last publication on `.../twin/state` if that "
    "arrived within live_cache_s, else a zenoh get on its queryable): each state's mean "
    "and standard deviation, the joint covariance, the twin's status and the age of the "
    "inputs the estimate rests on.",
    response_model=TwinState,
    responses=_STATE,
)
async def get_boiler_state(bus: BusDep, settings: SettingsDep, boiler: BoilerDep) -> Response:
    bus.require_alive(boiler)
    raw = await bus.latest(
        bus.keys.state(boiler),
        TwinState,
        timeout_s=settings.query_timeout_s,
        max_age_s=settings.live_cache_s,
        what="state",
    )
    return _json(raw)


@router.get(
    "/{vessel}/{boiler}/forecast",
    summary="The latest forecast, with its bands and predicted limit crossings",
    description="Without parameters: the twin's latest (as for the state). With "
    "`horizon_s` or `step_s`: a fresh forecast the twin computes for them.",
    response_model=Forecast,
    responses=_FORECAST,
    openapi_extra=rules(
        f"horizon_s / step_s at most {MAX_FORECAST_POINTS} points (without horizon_s: over "
        f"the twin's horizon, up to {MAX_FORECAST_HORIZON_S:g} s)"
    ),
)
async def get_boiler_forecast(
    bus: BusDep,
    settings: SettingsDep,
    boiler: BoilerDep,
    horizon_s: Annotated[
        float | None,
        Query(
            ge=MIN_FORECAST_STEP_S,
            allow_inf_nan=False,
            description="how far ahead [s]; default: the twin's",
            examples=[600],
        ),
    ] = None,
    step_s: Annotated[
        float | None,
        Query(
            ge=MIN_FORECAST_STEP_S,
            le=MAX_FORECAST_STEP_S,
            allow_inf_nan=False,
            description="forecast step [s]; default: the twin's. At most "
            f"{MAX_FORECAST_POINTS} steps over the horizon.",
            examples=[5],
        ),
    ] = None,
) -> Response:
    params = []
    if horizon_s is not None:
        limit = _horizon_limit(settings)
        if horizon_s > limit:
            raise limit_exceeded(
                "max_horizon_s", limit, f"horizon_s = {horizon_s:g} s", field="query.horizon_s"
            )
        params.append(f"horizon_s={horizon_s!r}")
    if step_s is not None:
        # the core's bounds in points (twin_core.twin.bounds), here for a 422 rather than
        # the twin's refusal; without horizon_s, against the longest horizon a twin has
        span = MAX_FORECAST_HORIZON_S if horizon_s is None else horizon_s
        err = forecast_span_error(span, step_s)
        if err is not None:
            field, message = err
            if horizon_s is None:
                message += f" (horizon_s not given: the twin's, up to {span:g} s)"
            raise ApiError(422, "validation_error", f"query.{message}", field=f"query.{field}")
        params.append(f"step_s={step_s!r}")
    key = bus.keys.forecast(boiler)
    bus.require_alive(boiler)
    if not params:
        raw = await bus.latest(
            key,
            Forecast,
            timeout_s=settings.query_timeout_s,
            max_age_s=settings.live_cache_s,
            what="forecast",
        )
        return _json(raw)
    selector = f"{key}?{';'.join(params)}"  # zenoh separates parameters by ;
    raw = await bus.ask_shared(
        selector, Forecast, timeout_s=settings.query_timeout_s, what="forecast"
    )
    return _json(raw)


@router.post(
    "/{vessel}/{boiler}/forecast/what-if",
    summary="A what-if forecast from the current estimate under an input plan",
    description="Each valve given follows its plan (piecewise constant, % from each lead "
    "time); the others stay under their governors. Changes nothing: it needs the key "
    "only where reads are closed.",
    response_model=Forecast,
    responses=_FORECAST,
    openapi_extra=rules(
        f"horizon_s / step_s at most {MAX_FORECAST_POINTS} points",
        "each plan's times_s start at 0, increase, and lie before horizon_s; as many "
        "values as times",
    ),
)
async def forecast_what_if(
    bus: BusDep,
    settings: SettingsDep,
    boiler: BoilerDep,
    plan: Annotated[WhatIfPlan, Body()],
) -> Response:
    limit = _horizon_limit(settings)
    if plan.horizon_s > limit:
        raise limit_exceeded(
            "max_horizon_s", limit, f"horizon_s = {plan.horizon_s:g} s", field="body.horizon_s"
        )
    bus.require_alive(boiler)
    raw = await bus.ask_shared(
        bus.keys.forecast(boiler),
        Forecast,
        timeout_s=settings.what_if_timeout_s,
        payload=encode(plan.request()),
        what="what-if",
    )
    return _json(raw)
