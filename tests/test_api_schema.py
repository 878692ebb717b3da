"""The OpenAPI document: complete (every response model, every error, examples, operation
ids, /v1 and its deprecated aliases), and schemathesis against the live ``/openapi.json``
of a real server over a stand-in twin: every check, every phase (examples, coverage,
fuzzing, stateful over the document's links), 0 failures.

The schemathesis run is the CLI's, so the figures it prints are those of the command
docs/api.md gives; ``python -m tests.test_api_schema [schemathesis options]`` runs it
alone and prints its report."""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.conftest import scenario_doc
from tests.test_api_support import AUTH, KEY, ApiServer, FakeTwin, api_with_fake_twin

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]
SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")
ACCEPTED = ["2xx", "3xx", "401", "403", "404", "409", "429", "5xx"]
"""schemathesis's default answers to schema-valid data (positive_data_acceptance)."""
GATEWAY = ["2xx", "3xx", "4xx", "502", "503", "504"]
"""Answers that are no server error: 502, 503 and 504 are the twin's failures passed on,
as documented; a 500 (or 501) is a bug."""


def live_settings() -> dict[str, object]:
    """Small limits keep the runs that generated scenarios may start cheap; schemathesis
    sends wrong keys on purpose (its ignored_auth check), all from 127.0.0.1, which the
    failure limit would soon answer with 429s (tests/test_api_identities.py checks it)."""
    return {
        "max_duration_s": 50,
        "max_steps": 5000,
        "max_output_samples": 5001,
        "auth_max_failures": 1_000_000,
    }


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[ApiServer, FakeTwin]]:
    with api_with_fake_twin(**live_settings()) as pair:
        yield pair


@pytest.fixture(scope="module")
def document(live: tuple[ApiServer, FakeTwin]) -> dict[str, Any]:
    doc: dict[str, Any] = live[0].client.get("/openapi.json").json()
    return doc


def _operations(doc: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in doc["paths"].items():
        for method, op in item.items():
            yield path, method, op


def test_every_operation_documents_its_success_and_its_errors(document: dict[str, Any]) -> None:
    ops = list(_operations(document))
    assert len(ops) >= 2 * 30
    for path, method, op in ops:
        where = f"{method.upper()} {path}"
        assert op.get("summary"), where
        ok = [s for s in op["responses"] if s.startswith("2")]
        assert ok, where
        content = op["responses"][ok[0]].get("content", {})
        assert content and all("schema" in c for c in content.values()), where
        if path.removeprefix("/v1") in ("/health", "/metrics"):
            continue
        for status in ("401", "403", "413", "422", *(["400"] if "requestBody" in op else [])):
            answer = op["responses"][status]
            assert set(answer["content"]) == {"application/problem+json"}, where
            err = answer["content"]["application/problem+json"]
            assert err["schema"] == {"$ref": "#/components/schemas/ErrorBody"}, where
            assert err["example"]["status"] == int(status), where
            assert err["example"]["type"].endswith("/" + err["example"]["error"]), where
    live_ops = [op for p, _, op in ops if p.startswith("/v1/boilers/{vessel}/{boiler}/")]
    assert len(live_ops) == 3
    for op in live_ops:
        assert {"404", "502", "503", "504"} <= set(op["responses"])


def test_every_path_is_under_v1_and_the_old_ones_are_deprecated_aliases(
    document: dict[str, Any],
) -> None:
    paths = document["paths"]
    ids = [op["operationId"] for _, _, op in _operations(document)]
    assert len(ids) == len(set(ids))
    for path, method, op in _operations(document):
        if path.startswith("/v1/"):
            assert not op.get("deprecated"), path
            assert re.fullmatch(r"[a-z]+(?:[A-Z][a-z0-9]*)+", op["operationId"]), op
            old = path.removeprefix("/v1")
            alias = paths[old][method]
            assert alias["operationId"] == op["operationId"] + "Unversioned"
            assert alias.get("deprecated") is (old not in ("/health", "/metrics")) or (
                old in ("/health", "/metrics") and "deprecated" not in alias
            ), old
        else:
            assert f"/v1{path}" in paths, path
    named = {op["operationId"]: (m, p) for p, m, op in _operations(document)}
    assert named["getBoilerState"] == ("get", "/v1/boilers/{vessel}/{boiler}/state")
    assert named["listAlarms"] == ("get", "/v1/alarms")
    assert named["startRun"] == ("post", "/v1/scenarios/runs")
    assert document["servers"] == [
        {"url": "/", "description": "this server (where the document was fetched)"}
    ]


def test_rules_beyond_the_schema_are_listed_with_their_422(document: dict[str, Any]) -> None:
    ruled = {op["operationId"]: op for _, _, op in _operations(document) if op.get("x-rules")}
    for name in ("listAlarms", "listAlarmHistory", "getAlarmPerformance"):
        assert ruled[name]["x-rules"] == ["since_s at most until_s"]
    for name in ("getBoilerForecast", "forecastWhatIf", "startRun", "startBuiltinRun"):
        op = ruled[name]
        for rule in op["x-rules"]:
            assert rule in op["description"] and rule in op["responses"]["422"]["description"]
    horizon = next(p for p in ruled["getBoilerForecast"]["parameters"] if p["name"] == "horizon_s")
    assert horizon["schema"]["anyOf"][0]["maximum"] == 1200  # the server's max_horizon_s
    note = document["components"]["schemas"]["OperatorNote"]
    assert "user" in note["required"]  # the key has no owner here: the server needs it


def _has_example(content: dict[str, Any], schemas: dict[str, Any]) -> bool:
    if "example" in content or "examples" in content:
        return True
    schema = content.get("schema", {})
    schema = schema.get("items", schema) if schema.get("type") == "array" else schema
    ref = schema.get("$ref", "")
    return bool(ref) and "example" in schemas[ref.rsplit("/", 1)[-1]]


def test_the_document_carries_examples_and_the_key_scheme(document: dict[str, Any]) -> None:
    schemas = document["components"]["schemas"]
    for path, method, op in _operations(document):
        for status, answer in op["responses"].items():
            for media in ("application/json", "application/problem+json"):
                json_content = answer.get("content", {}).get(media)
                if json_content is not None:
                    assert _has_example(json_content, schemas), f"{method} {path} {status}"
    for name in ("ErrorBody", "RunStatus", "RunResult", "WhatIfPlan", "Health", "BoilerInfo"):
        assert "example" in schemas[name], name
    run = document["paths"]["/v1/scenarios/runs"]["post"]
    examples = run["requestBody"]["content"]["application/json"]["examples"]
    assert {"paper", "short"} <= set(examples)
    assert set(run["responses"]["202"]["links"]) == {
        "status",
        "result",
        "csv",
        "recording",
        "delete",
    }
    scheme = document["components"]["securitySchemes"]["APIKeyHeader"]
    assert scheme == {**scheme, "type": "apiKey", "in": "header", "name": "X-API-Key"}


def schemathesis_config(doc: dict[str, Any]) -> str:
    """schemathesis's configuration, from the document: an operation with rules beyond
    its schema (``x-rules``) may answer schema-valid data with 422; the twin's failures
    (502, 503, 504) are no server error; a body over max_body_bytes may be refused with
    413 before it is validated; the live operations are asked about boiler aurora/b1 of
    the stand-in twin (as well as the names the fuzzer makes up)."""
    ruled = [op["operationId"] for _, _, op in _operations(doc) if op.get("x-rules")]
    endless = [  # an endless stream has no response to check: tests/test_api_stream.py
        op["operationId"]
        for _, _, op in _operations(doc)
        if "text/event-stream" in op["responses"].get("200", {}).get("content", {})
    ]
    return "\n".join(
        [
            "[checks]",
            f"not_a_server_error.expected-statuses = {GATEWAY!r}",
            "negative_data_rejection.expected-statuses = "
            '["400", "401", "403", "404", "405", "406", "409", "413", "415", "422", '
            '"428", "429", "5xx"]',
            "",
            "[[operations]]",
            f"include-operation-id = {ruled!r}",
            f"checks.positive_data_acceptance.expected-statuses = {[*ACCEPTED, '422']!r}",
            "",
            "[[operations]]",
            "include-path-regex = '^/v1/(boilers|alarms)/[{]vessel[}]/'",
            'parameters = { vessel = "aurora", boiler = "b1" }',
            "",
            "[[operations]]",
            "include-path-regex = '^/v1/vessels/[{]vessel[}]/boilers/[{]boiler[}]/plan$'",
            'parameters = { vessel = "aurora", boiler = "b1" }',
            "",
            "[[operations]]",
            f"include-operation-id = {endless!r}",
            "enabled = false",
            "",
        ]
    )


def run_schemathesis(url: str, doc: dict[str, Any], *options: str) -> tuple[int, str]:
    """``schemathesis run`` on the live document, every check, the deprecated aliases
    left out (the same handlers as /v1; tested below); its exit status and output."""
    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as cfg:
        cfg.write(schemathesis_config(doc))
    try:
        proc = subprocess.run(
            [
                str(SCHEMATHESIS),
                "--config-file",
                cfg.name,
                "run",
                f"{url}/openapi.json",
                "--checks",
                "all",
                "--exclude-deprecated",
                "--header",
                f"X-API-Key: {KEY}",
                "--workers",
                "1",
                "--suppress-health-check",
                "all",
                "--no-color",
                *options,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        Path(cfg.name).unlink()
    return proc.returncode, proc.stdout + proc.stderr


def test_schemathesis_finds_no_failure_of_any_check(live: tuple[ApiServer, FakeTwin]) -> None:
    """Every check (conformance of status, headers, content type and body; invalid data
    rejected, valid data accepted, auth not ignored, Allow on 405, …), every phase,
    stateful sequences over the links: 0 failures."""
    server = live[0]
    doc = server.client.get("/openapi.json").json()
    code, out = run_schemathesis(server.url, doc, "--max-examples", "10", "--seed", "1")
    cases = re.search(r"(\d+) generated, (\d+) passed", out)
    assert code == 0 and cases is not None, out[-6000:]
    assert "Failures:" not in out and "failed" not in out, out[-6000:]
    assert int(cases[1]) >= 1000 and "✅ Stateful" in out, out[-3000:]


@pytest.fixture(scope="module")
def api_schema(live: tuple[ApiServer, FakeTwin]) -> Any:
    return schemathesis.openapi.from_url(f"{live[0].url}/openapi.json")


def _operation(api_schema: Any, method: str, path: str) -> Any:
    for result in api_schema.get_all_operations():
        op = result.ok()
        if op.method.upper() == method and op.path == path:
            return op
    raise AssertionError(f"no operation {method} {path}")


BOILER = "/v1/boilers/{vessel}/{boiler}"
PLAN = {"horizon_s": 300, "inputs": {"fuel_valve": {"times_s": [0, 30], "values": [40, 60]}}}


B1 = {"vessel": "aurora", "boiler": "b1"}
ALARM = "/v1/alarms/{vessel}/{boiler}/{alarm}"
NOTE = {"user": "c.engineer", "comment": "checked"}
VOYAGE_PLAN = "/v1/vessels/{vessel}/boilers/{boiler}/plan"


@pytest.mark.parametrize(
    ("method", "path", "params", "extra", "status"),
    [
        ("GET", BOILER, B1, {}, 200),
        ("GET", f"{BOILER}/state", B1, {}, 200),
        ("GET", f"{BOILER}/forecast", {**B1, "boiler": "b2"}, {"query": {"horizon_s": 300}}, 200),
        ("POST", f"{BOILER}/forecast/what-if", B1, {"body": PLAN}, 200),
        ("GET", f"{BOILER}/state", {**B1, "boiler": "slow"}, {}, 504),
        ("GET", f"{BOILER}/forecast", {**B1, "boiler": "mute"}, {}, 503),
        ("POST", f"{BOILER}/forecast/what-if", {**B1, "boiler": "garbage"}, {"body": PLAN}, 502),
        ("GET", "/v1/alarms", {}, {"query": {"priority": ["high"]}}, 200),
        ("GET", "/v1/alarms/history", {}, {"query": {"boiler": "aurora/b1", "limit": 5}}, 200),
        ("GET", "/v1/alarms/performance", {}, {}, 200),
        ("POST", f"{ALARM}/acknowledge", {**B1, "alarm": "LAH-drum"}, {"body": NOTE}, 200),
        ("POST", f"{ALARM}/unshelve", {**B1, "alarm": "LAH-drum"}, {"body": NOTE}, 409),
        ("POST", f"{ALARM}/acknowledge", {**B1, "alarm": "NOPE"}, {"body": NOTE}, 404),
        ("PUT", VOYAGE_PLAN, B1, {"body": {"source": "s", "t_s": [1], "steam_valve": [5]}}, 200),
        ("GET", VOYAGE_PLAN, B1, {}, 200),
        ("DELETE", VOYAGE_PLAN, B1, {}, 200),
        ("GET", VOYAGE_PLAN, B1, {}, 404),
    ],
)
def test_live_answers_keep_the_document(
    api_schema: Any,
    method: str,
    path: str,
    params: dict[str, str],
    extra: dict[str, Any],
    status: int,
) -> None:
    """The answers fuzzing cannot reach (boilers and alarms it cannot guess), the
    twin's failures among them, validated against the document."""
    case = _operation(api_schema, method, path).Case(path_parameters=params, **extra)
    checks = CHECKS if status < 500 else CHECKS[1:]  # the twin's failures, as documented
    response = case.call_and_validate(headers=AUTH, checks=checks)
    assert response.status_code == status, response.text


def test_a_run_and_its_files_keep_the_document(api_schema: Any, live: tuple[Any, Any]) -> None:
    doc = scenario_doc("paper")
    doc.update(name="tiny", duration_s=40.0, output_dt_s=0.1)
    doc["inputs"]["mu_p"] = {"kind": "step", "at_s": 10.0, "before": 0.5, "after": 0.6}
    start = _operation(api_schema, "POST", "/v1/scenarios/runs").Case(body=doc)
    run_id = start.call_and_validate(headers=AUTH, checks=CHECKS).json()["run_id"]
    client: httpx.Client = live[0].client
    for _ in range(600):
        if client.get(f"/v1/scenarios/runs/{run_id}").json()["state"] not in ("queued", "running"):
            break
        time.sleep(0.05)
    for path in ("", "/result", "/result.csv", "/recording"):
        op = _operation(api_schema, "GET", "/v1/scenarios/runs/{run_id}" + path)
        response = op.Case(path_parameters={"run_id": run_id}).call_and_validate(
            headers=AUTH, checks=CHECKS
        )
        assert response.status_code == 200, (path, response.text)


CONTRACT_READS = [
    "/health",
    "/models",
    "/models/seed",
    "/models/seed/parameters",
    "/models/seed/structure",
    "/scenarios",
    "/scenarios/paper",
    "/boilers",
    "/boilers/aurora/b1",
    "/vessels",
    "/alarms/history?limit=2",
    "/alarms/performance",
]
"""Reads of contract.md's REST paths whose answers do not change from one ask to the next."""


@pytest.mark.parametrize("path", CONTRACT_READS)
def test_the_old_paths_answer_as_v1_does(live: tuple[ApiServer, FakeTwin], path: str) -> None:
    client: httpx.Client = live[0].client
    old, new = client.get(path), client.get(f"/v1{path}")
    assert old.status_code == new.status_code == 200, (old.text, new.text)
    if path != "/health":  # uptime moves
        assert old.json() == new.json()


def test_a_run_started_on_an_old_path_links_to_old_paths(live: tuple[ApiServer, FakeTwin]) -> None:
    client: httpx.Client = live[0].client
    for prefix in ("", "/v1"):
        r = client.post(f"{prefix}/scenarios/nope/runs", headers=AUTH)
        assert r.status_code == 404 and r.json()["instance"] == f"{prefix}/scenarios/nope/runs"
        doc = scenario_doc("paper")
        doc.update(name="tiny", duration_s=4.0)
        doc["inputs"]["mu_p"] = {"kind": "constant", "value": 0.5}
        r = client.post(f"{prefix}/scenarios/runs", json=doc, headers=AUTH)
        assert r.status_code == 202, r.text
        run_id = r.json()["run_id"]
        assert r.headers["location"] == f"{prefix}/scenarios/runs/{run_id}"
        assert r.json()["links"]["result"] == f"{prefix}/scenarios/runs/{run_id}/result"


def test_errors_are_problem_json_with_the_old_fields(live: tuple[ApiServer, FakeTwin]) -> None:
    client: httpx.Client = live[0].client
    r = client.get("/v1/boilers/aurora/b1/forecast", params={"horizon_s": 7200})
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    body = r.json()
    assert body == {
        **body,
        "type": "tag:boiler-twin,2026:problem/limit_exceeded",
        "title": "Limit exceeded",
        "status": 422,
        "detail": body["message"],
        "instance": "/v1/boilers/aurora/b1/forecast",
        "error": "limit_exceeded",
        "field": "query.horizon_s",
        "limit": "max_horizon_s",
        "allowed": 1200.0,
    }
    r = client.get("/v1/alarms/history", params={"since_s": 5, "until_s": 1})
    assert r.status_code == 422 and r.json()["field"] == "query.until_s"


def test_a_body_that_cannot_be_parsed_is_a_documented_400(
    live: tuple[ApiServer, FakeTwin],
) -> None:
    client: httpx.Client = live[0].client
    r = client.post(
        "/v1/scenarios/runs",
        content=b'{"name": "\xff\xfe"}',
        headers={**AUTH, "Content-Type": "application/json"},
    )
    assert r.status_code == 400, r.text
    assert r.headers["content-type"] == "application/problem+json"
    assert r.json()["error"] == "bad_request" and r.json()["field"] == "body"


@pytest.mark.parametrize(
    ("method", "path", "allow"),
    [
        ("OPTIONS", "/v1/scenarios/runs", "GET, POST"),
        ("PUT", "/v1/scenarios/runs/abc", "DELETE, GET"),
        ("DELETE", "/scenarios/runs", "GET, POST"),
        ("GET", "/v1/alarms/aurora/b1/LAH/shelve", "POST"),
    ],
)
def test_405_names_every_method_of_the_path(
    live: tuple[ApiServer, FakeTwin], method: str, path: str, allow: str
) -> None:
    r = live[0].client.request(method, path, headers=AUTH)
    assert r.status_code == 405, r.text
    assert r.headers["allow"] == allow
    assert r.json()["error"] == "method_not_allowed" and allow in r.json()["detail"]


def test_the_server_survived_the_fuzzing(live: tuple[ApiServer, FakeTwin]) -> None:
    client: httpx.Client = live[0].client
    assert client.get("/health").status_code == 200
    metrics = client.get("/metrics").text
    assert 'status="500"' not in metrics


if __name__ == "__main__":  # python -m tests.test_api_schema [schemathesis options]
    with api_with_fake_twin(**live_settings()) as (server, _twin):
        document = server.client.get("/openapi.json").json()
        code, out = run_schemathesis(server.url, document, *sys.argv[1:])
        print(out)
    sys.exit(code)
