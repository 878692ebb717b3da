"""``/scenarios``: the built-in catalogue, and runs: ``POST`` a scenario document (the
format of the scenario files) to start one in a worker process, then its status with
progress, its result as JSON columns or CSV, and its rerun recording."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any

from fastapi import APIRouter, Body, Path, Response
from fastapi.responses import FileResponse

from api import examples
from api.contract import RULES, rules
from api.deps import BaseDep, EngineerAccess, MetricsDep, RunsDep
from api.errors import ApiError, responses
from api.runs import Run
from api.schemas import RunLinks, RunList, RunResult, RunStatus, ScenarioSummary
from twin_core.model import scenario as catalogue
from twin_core.model.scenario import Scenario, ScenarioError

router = APIRouter(prefix="/scenarios", tags=["scenarios"])

RunId = Annotated[str, Path(description="the id POST gave", max_length=64)]
ScenarioName = Annotated[str, Path(description="a built-in scenario", examples=["paper"])]

_PAPER: dict[str, Any] = catalogue.builtin("paper").model_dump(
    mode="json", by_alias=True, exclude_none=True
)
_SHORT = {**_PAPER, "name": "short", "duration_s": 60.0, "output_dt_s": 0.1}
_SHORT["inputs"] = {
    **_PAPER["inputs"],
    "mu_p": {"kind": "step", "at_s": 10, "before": 0.5, "after": 0.7},
}
EXAMPLES = {
    "paper": {"summary": "the paper's scenario (400 s)", "value": _PAPER},
    "short": {"summary": "a 60 s steam demand step, sampled at 0.1 s", "value": _SHORT},
}


def utc_time(unix_s: float | None) -> datetime | None:
    """A Unix time as a UTC datetime (None stays None)."""
    return None if unix_s is None else datetime.fromtimestamp(unix_s, UTC)


def status_of(run: Run, prefix: str = "") -> RunStatus:
    """A run's status; its links under ``prefix`` (``/v1`` or the old paths')."""
    s = run.scenario
    if s is None:  # the manager's get() gives scenario runs only
        raise ApiError(404, "unknown_run", f"no run {run.run_id!r}")
    base = f"{prefix}/scenarios/runs/{run.run_id}"
    return RunStatus(
        run_id=run.run_id,
        scenario=s.name,
        model=s.model,
        state=run.state,
        progress=run.progress,
        created_at=datetime.fromtimestamp(run.created_unix_s, UTC),
        started_at=utc_time(run.started_unix_s),
        finished_at=utc_time(run.finished_unix_s),
        error=run.error,
        steps=s.n_steps,
        output_samples=s.n_steps // s.output_stride + 1,
        simulate_s=run.figures.get("simulate_s"),
        links=RunLinks(
            status=base,
            result=f"{base}/result",
            csv=f"{base}/result.csv",
            recording=f"{base}/recording",
        ),
    )


@router.get("", summary="The built-in scenarios", responses=responses())
async def list_scenarios() -> list[ScenarioSummary]:
    out = []
    for name in catalogue.builtin_names():
        s = catalogue.builtin(name)
        out.append(
            ScenarioSummary(
                name=name,
                model=s.model,
                duration_s=s.duration_s,
                dt_s=s.dt_s,
                description=s.description,
            )
        )
    return out


_RUN_LINKS = {
    name: {
        "operationId": op,
        "parameters": {"run_id": "$response.body#/run_id"},
        "description": f"the run's {what}",
    }
    for name, op, what in (
        ("status", "getRun", "status"),
        ("result", "getRunResult", "result"),
        ("csv", "getRunCsv", "result as CSV"),
        ("recording", "getRunRecording", "recording"),
        ("delete", "deleteRun", "cancellation or deletion"),
    )
}
_RUN_ERRORS = {
    **responses(401, 403, 429),
    202: {"description": "the run is queued: its status, at Location", "links": _RUN_LINKS},
}
_LIMIT_RULES = rules(
    "duration_s at most max_duration_s, duration_s / dt_s at most max_steps, the output "
    "samples (duration_s / output_dt_s) at most max_output_samples (the server's limits)",
)
_SCENARIO_RULES = rules(
    "the model's names: param_set, params, initial (within each state's range) and an "
    "input spec for every input of the model and none other",
    "dt_s at most duration_s and dividing it into whole steps; output_dt_s a whole "
    "number of dt_s, at most duration_s",
    "each input: end_s after start_s, times_s increasing, values within the input's "
    "range, starting within duration_s; a governor's limits lower below upper and within "
    "the input's range, measuring a state or output of the model",
    "faults: end_s after start_s, fault_id not repeated, boilers not repeated",
    *_LIMIT_RULES[RULES],
)


def _start(
    runs: RunsDep, metrics: MetricsDep, scenario: Scenario, response: Response, prefix: str
) -> RunStatus:
    run = runs.submit(scenario)
    metrics.runs_started.inc()
    response.headers["Location"] = f"{prefix}/scenarios/runs/{run.run_id}"
    return status_of(run, prefix)


@router.post(
    "/runs",
    status_code=202,
    summary="Start a run of a scenario document",
    description="The body is a scenario document, the format of the scenario files "
    "(docs/scenarios.md). The run goes to a worker process; poll its status (the "
    "Location header) until `state` is `succeeded`, then fetch the result.",
    responses=_RUN_ERRORS,
    dependencies=[EngineerAccess],
    openapi_extra=_SCENARIO_RULES,
)
async def start_run(
    runs: RunsDep,
    metrics: MetricsDep,
    scenario: Annotated[Scenario, Body(openapi_examples=EXAMPLES)],
    response: Response,
    prefix: BaseDep,
) -> RunStatus:
    return _start(runs, metrics, scenario, response, prefix)


@router.get("/runs", summary="Every run the server keeps", responses=responses())
async def list_runs(runs: RunsDep, prefix: BaseDep) -> RunList:
    return RunList(runs=[status_of(r, prefix) for r in runs.runs()])


@router.get("/runs/{run_id}", summary="A run's status and progress", responses=responses(404))
async def get_run(runs: RunsDep, run_id: RunId, prefix: BaseDep) -> RunStatus:
    return status_of(runs.get(run_id), prefix)


@router.delete(
    "/runs/{run_id}",
    summary="Cancel a run, or delete a finished one",
    description="An active run is asked to stop (it does at its next progress report) and "
    "ends `cancelled`; a finished run and its files are deleted.",
    responses=responses(401, 403, 404),
    dependencies=[EngineerAccess],
)
async def delete_run(runs: RunsDep, run_id: RunId, prefix: BaseDep) -> RunStatus:
    return status_of(runs.cancel_or_delete(run_id), prefix)


@router.get(
    "/runs/{run_id}/result",
    summary="A finished run's trajectory as columns of arrays",
    response_model=RunResult,
    responses=responses(404, 409),
)
async def get_run_result(runs: RunsDep, run_id: RunId) -> FileResponse:
    return FileResponse(runs.file(run_id, "result"), media_type="application/json")


def _download(media: str, schema: dict[str, str], what: str) -> dict[int | str, Any]:
    return {
        200: {"content": {media: {"schema": schema}}, "description": what},
        **responses(404, 409),
    }


@router.get(
    "/runs/{run_id}/result.csv",
    summary="A finished run's trajectory as CSV",
    description="`trajectory.csv` of contract.md: a header row, then `time_s`, every "
    "state, input and output, one row per output sample.",
    response_class=FileResponse,
    responses=_download("text/csv", {"type": "string"}, "the CSV"),
)
async def get_run_csv(runs: RunsDep, run_id: RunId) -> FileResponse:
    path = runs.file(run_id, "csv")
    return FileResponse(path, media_type="text/csv", filename=f"{run_id}.csv")


@router.get(
    "/runs/{run_id}/recording",
    summary="A finished run's rerun recording (.rrd)",
    description="Open it with `rerun FILE.rrd`.",
    response_class=FileResponse,
    responses=_download(
        "application/octet-stream", {"type": "string", "format": "binary"}, "the .rrd file"
    ),
)
async def get_run_recording(runs: RunsDep, run_id: RunId) -> FileResponse:
    path = runs.file(run_id, "recording")
    return FileResponse(path, media_type="application/octet-stream", filename=f"{run_id}.rrd")


@router.get(
    "/{name}",
    summary="A built-in scenario's document",
    response_model_exclude_none=True,
    responses={**responses(404), **examples.ok(_PAPER, "the scenario document")},
)
async def get_scenario(name: ScenarioName) -> Scenario:
    return _builtin(name)


@router.post(
    "/{name}/runs",
    status_code=202,
    summary="Start a run of a built-in scenario",
    responses={**_RUN_ERRORS, **responses(404)},
    dependencies=[EngineerAccess],
    openapi_extra=_LIMIT_RULES,
)
async def start_builtin_run(
    runs: RunsDep, metrics: MetricsDep, name: ScenarioName, response: Response, prefix: BaseDep
) -> RunStatus:
    return _start(runs, metrics, _builtin(name), response, prefix)


def _builtin(name: str) -> Scenario:
    if name not in catalogue.builtin_names():
        raise ApiError(
            404,
            "unknown_scenario",
            f"no built-in scenario {name!r}; built-in: {catalogue.builtin_names()}",
            field="path.name",
        )
    try:
        return catalogue.builtin(name)
    except ScenarioError as exc:  # a broken packaged file: not the client's fault
        raise ApiError(500, "internal_error", str(exc)) from None
