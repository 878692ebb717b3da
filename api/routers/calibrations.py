"""``/calibrations``: the boilers' coefficients fitted to a voyage of the API's store
(docs/calibrate.md), in a worker process: ``POST`` which run, vessel and boilers, then
its status and, once it has succeeded, the result document (the file ``boiler-twin
calibrate`` writes: each boiler's ``params`` for a manifest's ``calibrated`` boiler)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Path, Response
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field

from api.deps import BaseDep, EngineerAccess, MetricsDep, RunsDep, SettingsDep
from api.errors import ApiError, responses
from api.routers.scenarios import utc_time
from api.runs import CalibrationJob, Run, RunState
from twin_core.model.calibrate import Options

router = APIRouter(prefix="/calibrations", tags=["calibrations"])

RunId = Annotated[str, Path(description="the id POST gave", max_length=64)]
_NAME = r"^[A-Za-z0-9_.\-]{1,64}$"
_COEFFICIENT = r"^[a-z][a-z0-9_]{0,31}$"


class CalibrationRequest(BaseModel):
    """What to calibrate: as ``boiler-twin calibrate STORE`` takes it."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        json_schema_extra={"example": {"vessel": "aurora", "boilers": ["b1"], "tolerance": 0.05}},
    )

    run: str | None = Field(
        default=None, pattern=_NAME, description="the store's run; default: its latest"
    )
    vessel: str | None = Field(
        default=None, pattern=_NAME, description="the vessel; default: the run's only one"
    )
    boilers: list[Annotated[str, Field(pattern=_NAME)]] = Field(
        default_factory=list, max_length=1000, description="the boilers; default: all"
    )
    tolerance: float = Field(
        default=Options.tolerance,
        gt=0.0,
        le=10.0,
        description="a coefficient is determined when its 95 % interval is within ± this "
        "fraction of its nominal value",
    )
    hold: list[Annotated[str, Field(pattern=_COEFFICIENT)]] = Field(
        default_factory=list, max_length=32, description="coefficients kept at nominal"
    )


class CalibrationLinks(BaseModel):
    model_config = ConfigDict(frozen=True)

    status: str
    result: str


_ID = "5c0ffee0d15ea5e0123456789abcdef0"
_STATUS_EXAMPLE: dict[str, Any] = {
    "run_id": _ID,
    "state": "succeeded",
    "request": {"run": None, "vessel": "aurora", "boilers": ["b1"], "tolerance": 0.05,
                "hold": []},
    "created_at": "2026-12-25T10:00:00Z",
    "started_at": "2026-12-25T10:00:00.3Z",
    "finished_at": "2026-12-25T10:00:41Z",
    "error": None,
    "determined": {"b1": ["a2", "b3", "k", "ta1"]},
    "notes": [],
    "total_s": 40.6,
    "links": {"status": f"/v1/calibrations/{_ID}", "result": f"/v1/calibrations/{_ID}/result"},
}  # fmt: skip


class CalibrationStatus(BaseModel):
    """Where a calibration stands; ``result`` is there once ``state`` is ``succeeded``;
    ``determined`` lists each boiler's determined coefficients then."""

    model_config = ConfigDict(frozen=True, json_schema_extra={"example": _STATUS_EXAMPLE})

    run_id: str
    state: RunState
    request: CalibrationRequest
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    error: str | None
    determined: dict[str, list[str]] | None = None
    notes: list[str] = Field(default_factory=list)
    total_s: float | None = None
    links: CalibrationLinks


class CalibrationList(BaseModel):
    model_config = ConfigDict(
        frozen=True, json_schema_extra={"example": {"calibrations": [_STATUS_EXAMPLE]}}
    )

    calibrations: list[CalibrationStatus]


def status_of(run: Run, prefix: str = "") -> CalibrationStatus:
    job = run.calibration
    if job is None:  # the manager's get() gives calibrations only
        raise ApiError(404, "unknown_calibration", f"no calibration {run.run_id!r}")
    base = f"{prefix}/calibrations/{run.run_id}"
    figures = run.figures
    return CalibrationStatus(
        run_id=run.run_id,
        state=run.state,
        request=CalibrationRequest(
            run=job.run,
            vessel=job.vessel,
            boilers=list(job.boilers),
            tolerance=job.tolerance,
            hold=list(job.hold),
        ),
        created_at=datetime.fromtimestamp(run.created_unix_s, UTC),
        started_at=utc_time(run.started_unix_s),
        finished_at=utc_time(run.finished_unix_s),
        error=run.error,
        determined=figures.get("boilers"),
        notes=figures.get("notes", []),
        total_s=figures.get("total_s"),
        links=CalibrationLinks(status=base, result=f"{base}/result"),
    )


@router.post(
    "",
    status_code=202,
    summary="Start a calibration of a voyage in the store",
    description="Fits each boiler's coefficients to a run of the API's voyage store "
    "(the `store` setting), in a worker process, as `boiler-twin calibrate` does; poll its "
    "status (the Location header) until `state` is `succeeded` (or `failed`, with the "
    "reason: no such run, vessel or boiler, a voyage that determines nothing), then fetch "
    "the result. 503 where no store is configured.",
    responses=responses(401, 403, 429, 503),
    dependencies=[EngineerAccess],
)
async def start_calibration(
    runs: RunsDep,
    metrics: MetricsDep,
    settings: SettingsDep,
    body: CalibrationRequest,
    response: Response,
    prefix: BaseDep,
) -> CalibrationStatus:
    store = settings.store
    if store is None or not store.is_dir():
        what = "no voyage store is configured (--store)" if store is None else f"no store {store}"
        raise ApiError(503, "store_unavailable", what)
    job = CalibrationJob(
        store, body.run, body.vessel, tuple(body.boilers), body.tolerance, tuple(body.hold)
    )
    run = runs.submit_calibration(job)
    metrics.runs_started.inc()
    response.headers["Location"] = f"{prefix}/calibrations/{run.run_id}"
    return status_of(run, prefix)


@router.get("", summary="Every calibration the server keeps", responses=responses())
async def list_calibrations(runs: RunsDep, prefix: BaseDep) -> CalibrationList:
    return CalibrationList(calibrations=[status_of(r, prefix) for r in runs.runs(True)])


@router.get("/{run_id}", summary="A calibration's status", responses=responses(404))
async def get_calibration(runs: RunsDep, run_id: RunId, prefix: BaseDep) -> CalibrationStatus:
    return status_of(runs.get(run_id, True), prefix)


@router.delete(
    "/{run_id}",
    summary="Cancel a queued calibration, or delete a finished one",
    description="A queued calibration does not start and ends `cancelled`; one running "
    "finishes its fit; a finished one and its result are deleted.",
    responses=responses(401, 403, 404),
    dependencies=[EngineerAccess],
)
async def delete_calibration(runs: RunsDep, run_id: RunId, prefix: BaseDep) -> CalibrationStatus:
    return status_of(runs.cancel_or_delete(run_id, True), prefix)


_RESULT: dict[int | str, Any] = {
    200: {
        "content": {
            "application/json": {
                "schema": {"type": "object"},
                "example": {
                    "schema": "boiler-twin/calibration/1",
                    "boilers": {
                        "b1": {"params": {"k": 0.5187, "a2": 0.747}, "undetermined": ["ta2"]}
                    },
                },
            }
        },
        "description": "the calibration's result document (docs/calibrate.md)",
    },
    **responses(404, 409),
}


@router.get(
    "/{run_id}/result",
    summary="A finished calibration's result document",
    response_class=FileResponse,
    responses=_RESULT,
)
async def get_calibration_result(runs: RunsDep, run_id: RunId) -> FileResponse:
    return FileResponse(runs.file(run_id, "calibration"), media_type="application/json")
