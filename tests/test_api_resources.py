"""The REST API as a real uvicorn process on loopback, over a stand-in twin on a real
zenoh session: every resource, and the limits on what a request may ask."""

from __future__ import annotations

import io
import json
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import httpx
import numpy as np
import pytest

from boiler_twin.cli import main as cli_main
from tests.conftest import scenario_doc
from tests.test_api_support import AUTH, ApiServer, FakeTwin, twin_state
from tests.test_api_support import wait_for as wait_until
from twin_core.model import scenario as catalogue
from twin_core.model.scenario import parse_scenario
from twin_core.model.simulate import simulate


def short_doc(**changes: Any) -> dict[str, Any]:
    doc = scenario_doc("paper")
    doc.update(name="short", duration_s=300.0, output_dt_s=1.0)
    doc.update(changes)
    return doc


def assert_error(r: httpx.Response, status: int, field: str | None = None, **extra: Any) -> dict:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) >= {"error", "message", "field", "limit"}
    if field is not None:
        assert body["field"] == field, body
        if status == 422:  # the message names the field too
            assert field.split(".", 1)[-1].split(".")[0].split("[")[0] in body["message"], body
    for k, v in extra.items():
        assert body[k] == v, body
    return dict(body)


def wait_run(api: httpx.Client, run_id: str, timeout_s: float = 120.0) -> list[dict[str, Any]]:
    """Poll a run until it is finished; every status seen. The deadline is for a run that
    never ends, not a speed limit: under a load of 5 a run's worker took 17 s to start and a
    6000-step run was 44 % done after 30 s."""
    seen: list[dict[str, Any]] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = api.get(f"/scenarios/runs/{run_id}").json()
        seen.append(status)
        if status["state"] not in ("queued", "running"):
            return seen
        time.sleep(0.05)
    raise AssertionError(f"run {run_id} did not finish: {seen[-1]}")


# -- models -------------------------------------------------------------------------------


def test_models_catalogue_parameters_and_units(api: httpx.Client) -> None:
    names = [m["name"] for m in api.get("/models").json()]
    assert names == ["bell_astrom", "seed"]
    seed = api.get("/models/seed").json()
    assert seed["states"] == ["phi_k", "phi_y"] and seed["inputs"] == ["mu_g", "mu_v", "mu_p"]
    params = {p["name"]: p for p in seed["parameters"]}
    assert {"ta1", "ta2", "k"} <= set(params)
    assert all(p["unit"] and p["description"] for p in params.values())
    variables = {v["name"]: v for v in seed["variables"]}
    assert variables["mu_g"]["lower"] == 0.0 and variables["mu_g"]["upper"] == 1.0
    listed = api.get("/models/bell_astrom/parameters").json()
    assert listed["param_set"] == "nominal" and len(listed["parameters"]) > 0
    assert_error(api.get("/models/nope"), 404, "path.name")
    r = api.get("/models/seed/parameters", params={"param_set": "nope"})
    assert_error(r, 404, "query.param_set")


@pytest.mark.parametrize("governors", [False, True])
def test_structure_is_what_the_cli_prints(
    api: httpx.Client, capsys: pytest.CaptureFixture[str], governors: bool
) -> None:
    argv = ["structure", "--model", "seed", "--json", *(["--governors"] if governors else [])]
    assert cli_main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    served = api.get("/models/seed/structure", params={"governors": governors}).json()
    assert served == printed


# -- scenarios and runs -------------------------------------------------------------------


def test_scenario_catalogue(api: httpx.Client) -> None:
    listed = api.get("/scenarios").json()
    assert [s["name"] for s in listed] == catalogue.builtin_names()
    paper = api.get("/scenarios/paper").json()
    assert parse_scenario(paper) == catalogue.builtin("paper")
    assert_error(api.get("/scenarios/nope"), 404, "path.name")


def test_a_run_from_post_to_result_csv_and_recording(api: httpx.Client) -> None:
    doc = short_doc()
    r = api.post("/scenarios/runs", json=doc, headers=AUTH)
    assert r.status_code == 202, r.text
    run_id = r.json()["run_id"]
    assert r.headers["location"] == f"/scenarios/runs/{run_id}"
    seen = wait_run(api, run_id)
    progress = [s["progress"] for s in seen]
    assert progress == sorted(progress) and progress[-1] == 1.0
    final = seen[-1]
    assert final["state"] == "succeeded", final
    assert final["steps"] == 30_000 and final["output_samples"] == 301
    assert final["started_at"] is not None and final["finished_at"] >= final["started_at"]
    result = api.get(final["links"]["result"]).json()
    expected = simulate(parse_scenario(doc))
    assert result["columns"] == ["time_s", *expected.names]
    np.testing.assert_array_equal(result["data"]["time_s"], expected.time_s)
    for name in expected.names:
        np.testing.assert_array_equal(result["data"][name], expected[name][:, 0])
    csv = api.get(final["links"]["csv"])
    assert csv.headers["content-type"].startswith("text/csv")
    assert csv.text.splitlines()[0] == "time_s,phi_k,phi_y,mu_g,mu_v,mu_p"
    table = np.loadtxt(io.StringIO(csv.text), delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 1], result["data"]["phi_k"], rtol=1e-9, atol=1e-12)
    rrd = api.get(final["links"]["recording"])
    assert rrd.status_code == 200 and rrd.content[:4] == b"RRF2"
    assert run_id in [s["run_id"] for s in api.get("/scenarios/runs").json()["runs"]]
    gone = api.delete(f"/scenarios/runs/{run_id}", headers=AUTH)
    assert gone.status_code == 200
    assert_error(api.get(f"/scenarios/runs/{run_id}"), 404, "path.run_id")


def test_a_builtin_runs_by_name(api: httpx.Client) -> None:
    r = api.post("/scenarios/steam_valve_step/runs", headers=AUTH)
    assert r.status_code == 202, r.text
    assert wait_run(api, r.json()["run_id"])[-1]["state"] == "succeeded"
    assert_error(api.post("/scenarios/nope/runs", headers=AUTH), 404, "path.name")


def test_a_diverging_or_failing_run_ends_failed_with_the_reason(api: httpx.Client) -> None:
    doc = short_doc(params={"ta1": 1e-9})
    r = api.post("/scenarios/runs", json=doc, headers=AUTH)
    if r.status_code == 422:  # rejected up front is as good
        assert_error(r, 422)
        return
    final = wait_run(api, r.json()["run_id"])[-1]
    assert final["state"] == "failed" and final["error"]
    assert_error(api.get(final["links"]["result"]), 409)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"duration_s": -1}, "body.duration_s"),
        ({"dt_s": "fast"}, "body.dt_s"),
        ({"model": "steam"}, "body.model"),
        ({"colour": "red"}, "body.colour"),
        ({"initial": {"phi_k": 99.0}}, "body.initial.phi_k"),
        ({"inputs": {"mu_g": {"kind": "constant", "value": 0.5}}}, "body.inputs.mu_v"),
        ({"dt_s": 0.7}, "body.duration_s"),
    ],
)
def test_a_bad_scenario_is_a_422_naming_the_field(
    api: httpx.Client, change: dict[str, Any], field: str
) -> None:
    r = api.post("/scenarios/runs", json=short_doc(**change), headers=AUTH)
    body = assert_error(r, 422, field, error="validation_error")
    assert body["errors"] and body["errors"][0]["field"] == field


def test_not_json_is_a_422_naming_the_body(api: httpx.Client) -> None:
    r = api.post(
        "/scenarios/runs",
        content=b'{"name": ',
        headers={**AUTH, "Content-Type": "application/json"},
    )
    assert_error(r, 422, "body")
    r = api.post(
        "/scenarios/runs", content=b"[]", headers={**AUTH, "Content-Type": "application/json"}
    )
    assert_error(r, 422, "body")


@pytest.mark.parametrize(
    ("change", "limit", "field"),
    [
        ({"duration_s": 5000.0}, "max_duration_s", "body.duration_s"),
        ({"duration_s": 1000.0, "dt_s": 0.001}, "max_steps", "body.dt_s"),
        ({"duration_s": 600.0, "output_dt_s": None}, "max_output_samples", "body.output_dt_s"),
    ],
)
def test_a_run_beyond_a_limit_is_refused_naming_it(
    api: httpx.Client, change: dict[str, Any], limit: str, field: str
) -> None:
    doc = {k: v for k, v in short_doc(**change).items() if v is not None}
    r = api.post("/scenarios/runs", json=doc, headers=AUTH)
    body = assert_error(r, 422, field, error="limit_exceeded", limit=limit)
    assert limit in body["message"] and body["allowed"] is not None


def test_concurrent_runs_beyond_the_limit_get_429_and_runs_can_be_cancelled(
    api: httpx.Client,
) -> None:
    long = short_doc(name="long", duration_s=1000.0, dt_s=0.005, output_dt_s=1.0)
    ids = []
    for _ in range(2):
        r = api.post("/scenarios/runs", json=long, headers=AUTH)
        assert r.status_code == 202, r.text
        ids.append(r.json()["run_id"])
    r = api.post("/scenarios/runs", json=short_doc(), headers=AUTH)
    body = assert_error(r, 429, None, error="limit_exceeded", limit="max_concurrent_runs")
    assert body["allowed"] == 2 and "retry-after" in r.headers
    assert_error(api.get(f"/scenarios/runs/{ids[0]}/result"), 409, error="run_not_finished")
    for run_id in ids:
        assert api.delete(f"/scenarios/runs/{run_id}", headers=AUTH).status_code == 200
    for run_id in ids:
        final = wait_run(api, run_id)[-1]
        assert final["state"] == "cancelled", final
    r = api.post("/scenarios/runs", json=short_doc(), headers=AUTH)
    assert r.status_code == 202, r.text
    wait_run(api, r.json()["run_id"])


def test_a_body_beyond_max_body_bytes_is_413(api: httpx.Client) -> None:
    doc = short_doc(description="x" * 70_000)
    r = api.post("/scenarios/runs", json=doc, headers=AUTH)
    assert_error(r, 413, "body", error="body_too_large", limit="max_body_bytes")
    raw = json.dumps(doc).encode()

    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer
        for i in range(0, len(raw), 8192):
            yield raw[i : i + 8192]

    r = api.post(
        "/scenarios/runs", content=chunks(), headers={**AUTH, "Content-Type": "application/json"}
    )
    assert_error(r, 413, "body", limit="max_body_bytes")


def test_unknown_runs_and_routes_are_404_with_the_error_body(api: httpx.Client) -> None:
    assert_error(api.get("/scenarios/runs/0123"), 404, "path.run_id")
    assert_error(api.get("/nowhere"), 404, error="not_found")
    assert_error(api.put("/models"), 405, error="method_not_allowed")


# -- boilers ------------------------------------------------------------------------------


def test_the_boilers_alive(api: httpx.Client) -> None:
    listed = api.get("/boilers").json()
    ids = {b["id"] for b in listed["boilers"]}
    assert {"aurora/b1", "aurora/b2", "aurora/slow", "aurora/mute", "aurora/garbage"} <= ids
    assert all(b["alive"] for b in listed["boilers"])
    assert api.get("/boilers/aurora/b1").json()["alive"] is True
    assert_error(api.get("/boilers/aurora/b9"), 404, "path.boiler", error="unknown_boiler")


def test_latest_state_is_the_twins(api: httpx.Client) -> None:
    r = api.get("/boilers/aurora/b1/state")
    assert r.status_code == 200, r.text
    assert r.json() == twin_state().model_dump(mode="json", by_alias=True)


def test_latest_state_comes_from_the_twins_publications_while_fresh(
    live: tuple[ApiServer, FakeTwin],
) -> None:
    server, twin = live
    assert server.client.get("/boilers/aurora/b2/state").json()["t_s"] == 120.0  # a get

    def published() -> bool:
        twin.publish_state("b2", 777.0)  # the API follows the key once asked for it
        return server.client.get("/boilers/aurora/b2/state").json()["t_s"] == 777.0

    assert wait_until(published)
    # older than live_cache_s (1 s): asked of the queryable again
    assert wait_until(lambda: server.client.get("/boilers/aurora/b2/state").json()["t_s"] == 120.0)
    text = server.client.get("/metrics").text
    assert 'boiler_twin_api_zenoh_queries_total{outcome="cached",what="state"}' in text


def test_latest_forecast_with_and_without_horizon(api: httpx.Client) -> None:
    default = api.get("/boilers/aurora/b1/forecast").json()
    assert default["horizon_s"] == 600.0 and default["schema"] == "boiler-twin/forecast/2"
    short = api.get("/boilers/aurora/b2/forecast", params={"horizon_s": 300}).json()
    assert short["horizon_s"] == 300.0 and len(short["t_s"]) == 60
    both = api.get("/boilers/aurora/b2/forecast", params={"horizon_s": 300, "step_s": 60}).json()
    assert both["horizon_s"] == 300.0 and len(both["t_s"]) == 5
    r = api.get("/boilers/aurora/b1/forecast", params={"horizon_s": 5000})
    assert_error(r, 422, "query.horizon_s", error="limit_exceeded", limit="max_horizon_s")
    assert_error(
        api.get("/boilers/aurora/b1/forecast", params={"horizon_s": -1}), 422, "query.horizon_s"
    )
    assert_error(
        api.get("/boilers/aurora/b1/forecast", params={"horizon_s": "x"}), 422, "query.horizon_s"
    )


def test_what_if_sends_the_plan_and_returns_the_forecast(live: tuple[ApiServer, FakeTwin]) -> None:
    server, twin = live
    plan = {
        "horizon_s": 300,
        "inputs": {"steam_valve": {"times_s": [0, 60], "values": [70, 90]}},
    }
    r = server.client.post("/boilers/aurora/b1/forecast/what-if", json=plan)
    assert r.status_code == 200, r.text
    assert r.json()["assumption"] == "plan+governors" and r.json()["horizon_s"] == 300.0
    sent = twin.what_ifs[-1]
    assert sent.horizon_s == 300.0
    assert sent.inputs["steam_valve"].times_s == [0.0, 60.0]
    assert sent.inputs["steam_valve"].values == [70.0, 90.0]


@pytest.mark.parametrize(
    ("plan", "field"),
    [
        (
            {"horizon_s": 300, "inputs": {"steam_valve": {"times_s": [5], "values": [70]}}},
            "body.inputs.steam_valve",
        ),
        (
            {"horizon_s": 300, "inputs": {"steam_valve": {"times_s": [0], "values": [170]}}},
            "body.inputs.steam_valve.values[0]",
        ),
        (
            {"horizon_s": 300, "inputs": {"rudder": {"times_s": [0], "values": [1]}}},
            "body.inputs.rudder",
        ),
        (
            {"horizon_s": 300, "inputs": {"fuel_valve": {"times_s": [0, 400], "values": [1, 2]}}},
            "body.inputs.fuel_valve.times_s",
        ),
        ({"horizon_s": 0}, "body.horizon_s"),
    ],
)
def test_a_bad_what_if_is_a_422_naming_the_field(
    api: httpx.Client, plan: dict[str, Any], field: str
) -> None:
    assert_error(api.post("/boilers/aurora/b1/forecast/what-if", json=plan), 422, field)


def test_a_what_if_beyond_the_horizon_limit(api: httpx.Client) -> None:
    r = api.post("/boilers/aurora/b1/forecast/what-if", json={"horizon_s": 3000})
    assert_error(r, 422, "body.horizon_s", limit="max_horizon_s")


def test_twins_that_do_not_answer_properly(api: httpx.Client) -> None:
    assert_error(api.get("/boilers/aurora/slow/state"), 504, error="twin_timeout")
    assert_error(api.get("/boilers/aurora/mute/forecast"), 503, error="twin_unavailable")
    assert_error(api.get("/boilers/aurora/garbage/state"), 502, error="twin_bad_reply")
    assert_error(api.get("/boilers/aurora/garbage/forecast"), 502, error="twin_bad_reply")
    assert_error(api.get("/boilers/aurora/b9/state"), 404, "path.boiler")
    assert_error(api.get("/boilers/a%20b/b1/state"), 422, "path.vessel")


def test_identical_what_ifs_in_flight_share_one_question(
    live: tuple[ApiServer, FakeTwin],
) -> None:
    """Five identical what-ifs at once to a twin that holds its queries: it is asked once,
    and all five hear the same timeout."""
    server, twin = live
    plan = {"horizon_s": 200, "inputs": {"feed_valve": {"times_s": [0], "values": [33]}}}
    held = len(twin.held)

    def ask(_: int) -> int:
        with httpx.Client(base_url=server.url, timeout=10.0) as c:
            return c.post("/boilers/aurora/slow/forecast/what-if", json=plan).status_code

    with ThreadPoolExecutor(5) as pool:
        statuses = list(pool.map(ask, range(5)))
    assert statuses == [504] * 5
    assert len(twin.held) - held == 1
    text = server.client.get("/metrics").text
    assert 'boiler_twin_api_zenoh_queries_total{outcome="shared",what="what-if"}' in text


def test_a_boiler_whose_twin_left_is_503(live: tuple[ApiServer, FakeTwin]) -> None:
    server, twin = live
    assert server.client.get("/boilers/aurora/leaving/state").status_code == 200
    twin.drop("leaving")
    assert wait_until(
        lambda: (
            "aurora/leaving"
            not in {b["id"] for b in server.client.get("/boilers").json()["boilers"]}
        )
    )
    assert_error(server.client.get("/boilers/aurora/leaving/state"), 503, error="twin_unavailable")
    assert server.client.get("/boilers/aurora/leaving").json()["alive"] is False


# -- health and metrics -------------------------------------------------------------------


def test_health_and_metrics(api: httpx.Client) -> None:
    health = api.get("/health").json()
    assert health["status"] == "ok" and health["zenoh"]["peers"] >= 1
    assert health["boilers_alive"] >= 5
    api.get("/boilers/aurora/b1/state")
    text = api.get("/metrics").text
    assert 'route="/boilers/{vessel}/{boiler}/state"' in text
    assert "boiler_twin_api_zenoh_queries_total" in text
    assert "boiler_twin_api_boilers_alive" in text
    assert "boiler_twin_api_runs_started_total" in text
