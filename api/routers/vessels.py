"""``/vessels``: the vessels whose twins the API has heard since it started, and whether
it hears them now (a vessel out of contact: its link ashore is cut, or its twins stopped)."""

from __future__ import annotations

from datetime import UTC, datetime

from fastapi import APIRouter

from api.deps import BusDep
from api.errors import responses
from api.schemas import VesselInfo, VesselList

router = APIRouter(prefix="/vessels", tags=["boilers"])


@router.get(
    "",
    summary="The vessels heard since the API started, in contact or not",
    responses=responses(),
)
async def list_vessels(bus: BusDep) -> VesselList:
    vessels = [
        VesselInfo(
            vessel=v.vessel,
            in_contact=v.in_contact,
            since=datetime.fromtimestamp(v.since_unix_s, UTC),
            boilers_alive=v.boilers_alive,
            boilers_known=v.boilers_known,
        )
        for v in bus.vessels()
    ]
    out = sum(not v.in_contact for v in vessels)
    return VesselList(vessels=vessels, count=len(vessels), out_of_contact=out)
