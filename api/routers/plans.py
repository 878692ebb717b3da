"""``/vessels/{vessel}/boilers/{boiler}/plan``: a boiler's voyage plan (the steam demand
its regular forecasts follow), set, read and cleared through the twin: a get on its
``.../plan/demand`` queryable, with the plan as payload to set it (an empty plan to
clear it), answered with the plan the twin then holds (services/twin/plans.py)."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Body
from fastapi.responses import Response

from api import examples
from api.contract import rules
from api.deps import BoilerDep, BusDep, OperatorDep, SettingsDep
from api.errors import ApiError, responses
from api.schemas import PlanBody
from services.bus.codec import encode
from services.bus.keys import BoilerId
from services.bus.schemas import VoyagePlan

router = APIRouter(prefix="/vessels", tags=["plans"])
log = logging.getLogger("boiler_twin.api")

_LIVE = responses(404, 502, 503, 504)


def _json(raw: bytes) -> Response:
    return Response(raw, media_type="application/json")


_PLAN = {**_LIVE, **examples.ok(examples.PLAN, "the voyage plan the twin holds now")}


def _refused(text: str) -> ApiError:
    return ApiError(422, "validation_error", f"body: the twin refused the plan: {text}")


async def _plan_query(
    bus: BusDep, settings: SettingsDep, boiler: BoilerId, plan: VoyagePlan | None, what: str
) -> tuple[VoyagePlan, bytes]:
    bus.require_alive(boiler)
    return await bus.ask(
        bus.keys.plan(boiler),
        VoyagePlan,
        timeout_s=settings.query_timeout_s,
        payload=None if plan is None else encode(plan),
        what=what,
        refused=_refused,
    )


@router.put(
    "/{vessel}/boilers/{boiler}/plan",
    summary="Set the boiler's voyage plan: the steam demand its forecasts follow",
    description="The twin keeps it (the latest per boiler, replacing any before) and its "
    "regular forecasts follow it over the part of the horizon it covers (assumption "
    "`voyage_plan`, naming the plan's source); the predictive alarms follow those "
    "forecasts, so a wrong plan moves them. Answered with the plan as the twin holds it.",
    response_model=VoyagePlan,
    responses=_PLAN,
    openapi_extra=rules(
        "as many steam_valve values as t_s; t_s strictly increasing; valid_until_t_s after t_s[0]"
    ),
)
async def put_boiler_plan(
    bus: BusDep,
    settings: SettingsDep,
    who: OperatorDep,
    boiler: BoilerDep,
    plan: Annotated[PlanBody, Body()],
) -> Response:
    log.info("plan of %s from %r set (key %s)", boiler, plan.source, who.key_id)
    _, raw = await _plan_query(bus, settings, boiler, plan.request(), "plan")
    return _json(raw)


@router.get(
    "/{vessel}/boilers/{boiler}/plan",
    summary="The boiler's voyage plan, as the twin holds it",
    response_model=VoyagePlan,
    responses=_PLAN,
)
async def get_boiler_plan(bus: BusDep, settings: SettingsDep, boiler: BoilerDep) -> Response:
    held, raw = await _plan_query(bus, settings, boiler, None, "plan")
    if held.clears:
        raise ApiError(404, "no_plan", f"the twin holds no voyage plan for {boiler}")
    return _json(raw)


@router.delete(
    "/{vessel}/boilers/{boiler}/plan",
    summary="Clear the boiler's voyage plan: its forecasts hold today's demand again",
    description="Answered with what the twin then holds: a plan without points.",
    response_model=VoyagePlan,
    responses={
        **_LIVE,
        **examples.ok(
            {**examples.PLAN, "t_s": [], "steam_valve": [], "valid_until_t_s": None}
            | {"source": "no plan held"},
            "the twin holds no plan now",
        ),
    },
)
async def delete_boiler_plan(
    bus: BusDep, settings: SettingsDep, who: OperatorDep, boiler: BoilerDep
) -> Response:
    log.info("plan of %s cleared (key %s)", boiler, who.key_id)
    source = f"cleared through the API (key {who.key_id})"
    _, raw = await _plan_query(bus, settings, boiler, VoyagePlan(source=source[:200]), "plan")
    return _json(raw)
