"""The OpenAPI document: complete (every response model, every error, examples), and
schemathesis against the live ``/openapi.json`` of a real server over a stand-in twin:
no server error, no status, content type or body that breaks the document."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    positive_data_acceptance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.conftest import scenario_doc
from tests.test_api_support import AUTH, ApiServer, FakeTwin, api_with_fake_twin

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[ApiServer, FakeTwin]]:
    # small limits keep the runs that generated scenarios may start cheap
    with api_with_fake_twin(max_duration_s=50, max_steps=5000, max_output_samples=5001) as pair:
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
    assert len(ops) >= 19
    for path, method, op in ops:
        where = f"{method.upper()} {path}"
        assert op.get("summary"), where
        ok = [s for s in op["responses"] if s.startswith("2")]
        assert ok, where
        content = op["responses"][ok[0]].get("content", {})
        assert content and all("schema" in c for c in content.values()), where
        if path in ("/health", "/metrics"):
            continue
        for status in ("401", "403", "413", "422"):
            err = op["responses"][status]["content"]["application/json"]
            assert err["schema"] == {"$ref": "#/components/schemas/ErrorBody"}, where
            assert err["example"]["error"], where
    live_ops = [op for p, _, op in ops if p.startswith("/boilers/{vessel}/{boiler}/")]
    for op in live_ops:
        assert {"404", "502", "503", "504"} <= set(op["responses"])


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
            json_content = answer.get("content", {}).get("application/json")
            if json_content is not None:
                assert _has_example(json_content, schemas), f"{method} {path} {status}"
    for name in ("ErrorBody", "RunStatus", "RunResult", "WhatIfPlan", "Health", "BoilerInfo"):
        assert "example" in schemas[name], name
    run = document["paths"]["/scenarios/runs"]["post"]
    examples = run["requestBody"]["content"]["application/json"]["examples"]
    assert {"paper", "short"} <= set(examples)
    scheme = document["components"]["securitySchemes"]["APIKeyHeader"]
    assert scheme == {**scheme, "type": "apiKey", "in": "header", "name": "X-API-Key"}


@pytest.fixture(scope="module")
def api_schema(live: tuple[ApiServer, FakeTwin]) -> Any:
    return schemathesis.openapi.from_url(f"{live[0].url}/openapi.json")


def test_the_live_api_keeps_its_own_document(api_schema: Any) -> None:
    """Every operation, a few generated requests each (valid and invalid), with the key,
    under schemathesis's default checks: no server error, no status, header, content
    type or body off the document, invalid data rejected, auth not ignored. (Schema-valid
    data that the scenario rules still reject is no fault: that check is left out.)"""
    failures: list[str] = []
    operations = [result.ok() for result in api_schema.get_all_operations()]
    assert len(operations) >= 19
    for operation in operations:

        @settings(
            max_examples=5,
            deadline=None,
            derandomize=True,
            database=None,
            suppress_health_check=list(HealthCheck),
        )
        @given(case=operation.as_strategy())
        def exercise(case: Any) -> None:
            case.call_and_validate(headers=AUTH, excluded_checks=[positive_data_acceptance])

        try:
            exercise()
        except Exception as exc:  # collect them all, report together
            failures.append(f"{operation.method.upper()} {operation.path}: {exc}")
    assert not failures, "\n\n".join(failures)


def _operation(api_schema: Any, method: str, path: str) -> Any:
    for result in api_schema.get_all_operations():
        op = result.ok()
        if op.method.upper() == method and op.path == path:
            return op
    raise AssertionError(f"no operation {method} {path}")


BOILER = "/boilers/{vessel}/{boiler}"
PLAN = {"horizon_s": 300, "inputs": {"fuel_valve": {"times_s": [0, 30], "values": [40, 60]}}}


B1 = {"vessel": "aurora", "boiler": "b1"}
ALARM = "/alarms/{vessel}/{boiler}/{alarm}"
NOTE = {"user": "c.engineer", "comment": "checked"}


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
        ("GET", "/alarms", {}, {"query": {"priority": ["high"]}}, 200),
        ("GET", "/alarms/history", {}, {"query": {"boiler": "aurora/b1", "limit": 5}}, 200),
        ("GET", "/alarms/performance", {}, {}, 200),
        ("POST", f"{ALARM}/acknowledge", {**B1, "alarm": "LAH-drum"}, {"body": NOTE}, 200),
        ("POST", f"{ALARM}/unshelve", {**B1, "alarm": "LAH-drum"}, {"body": NOTE}, 409),
        ("POST", f"{ALARM}/acknowledge", {**B1, "alarm": "NOPE"}, {"body": NOTE}, 404),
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
    checks = CHECKS if status < 500 else CHECKS[1:]
    response = case.call_and_validate(headers=AUTH, checks=checks)
    assert response.status_code == status, response.text


def test_a_run_and_its_files_keep_the_document(api_schema: Any, live: tuple[Any, Any]) -> None:
    doc = scenario_doc("paper")
    doc.update(name="tiny", duration_s=40.0, output_dt_s=0.1)
    doc["inputs"]["mu_p"] = {"kind": "step", "at_s": 10.0, "before": 0.5, "after": 0.6}
    start = _operation(api_schema, "POST", "/scenarios/runs").Case(body=doc)
    run_id = start.call_and_validate(headers=AUTH, checks=CHECKS).json()["run_id"]
    client: httpx.Client = live[0].client
    for _ in range(600):
        if client.get(f"/scenarios/runs/{run_id}").json()["state"] not in ("queued", "running"):
            break
        time.sleep(0.05)
    for path in ("", "/result", "/result.csv", "/recording"):
        op = _operation(api_schema, "GET", "/scenarios/runs/{run_id}" + path)
        response = op.Case(path_parameters={"run_id": run_id}).call_and_validate(
            headers=AUTH, checks=CHECKS
        )
        assert response.status_code == 200, (path, response.text)


def test_the_server_survived_the_fuzzing(live: tuple[ApiServer, FakeTwin]) -> None:
    client: httpx.Client = live[0].client
    assert client.get("/health").status_code == 200
    metrics = client.get("/metrics").text
    assert 'status="500"' not in metrics
