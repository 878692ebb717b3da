"""A client generated from the live ``/openapi.json`` by openapi-python-client, as a
fleet's software would make one, calling every operation of the document (the /v1 ones
and their deprecated aliases) against a real server over the stand-in twin and a real
voyage store, with a named key (role admin) in ``X-API-Key``.

Each call must answer the status expected, a status the document gives (the client
raises on any other) and, for JSON, a body the generated model parses and writes back
as the server sent it. The two streams end never, so the client (which reads a body
whole) is pointed at a vessel and a boiler no twin serves: their documented 404, parsed
as the problem it is. Generation takes about 5 s (``generate_s`` in the output)."""

from __future__ import annotations

import importlib
import json
import os
import pkgutil
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from api.identities import KeyEntry, hash_secret, new_secret
from tests.conftest import scenario_doc
from tests.test_api_history import write_store
from tests.test_api_support import ApiServer, FakeTwin, api_with_fake_twin

PACKAGE = "boiler_twin_api_client"
GENERATOR = Path(sys.executable).with_name("openapi-python-client")


class Generated:
    """The generated package, the clients on it and the server it talks to."""

    def __init__(self, server: ApiServer, twin: FakeTwin, package: ModuleType, secret: str):
        self.server, self.twin, self.package = server, twin, package
        client_mod = importlib.import_module(f"{PACKAGE}.client")
        self.client = client_mod.AuthenticatedClient(
            base_url=server.url,
            token=secret,
            prefix="",
            auth_header_name="X-API-Key",
            raise_on_unexpected_status=True,
            timeout=30.0,
        )
        self.models = importlib.import_module(f"{PACKAGE}.models")
        api = importlib.import_module(f"{PACKAGE}.api")
        self.operations = {
            info.name: importlib.import_module(f"{PACKAGE}.api.{tag.name}.{info.name}")
            for tag in pkgutil.iter_modules(api.__path__)
            for info in pkgutil.iter_modules(
                importlib.import_module(f"{PACKAGE}.api.{tag.name}").__path__
            )
        }
        self.called: dict[str, int] = {}
        self.alias_parsed: Any = None

    def model(self, name: str, data: dict[str, Any]) -> Any:
        return getattr(self.models, name).from_dict(data)

    def enum(self, name: str, value: str) -> Any:
        return getattr(self.models, name)(value)

    def call(self, op: str, status: int, *args: Any, **kwargs: Any) -> Any:
        """``op`` and its deprecated alias, each answering ``status``; the /v1 one's
        parsed body."""
        parsed = None
        for name in (op, f"{op}_unversioned"):
            if name not in self.operations:
                continue
            r = self.operations[name].sync_detailed(*args, client=self.client, **kwargs)
            assert r.status_code == status, (name, r.status_code, r.content[:500])
            self.called[name] = r.status_code
            check_round_trip(name, r)
            if name == op:
                parsed = r.parsed
            else:
                self.alias_parsed = r.parsed
        return parsed


_UTC = re.compile(r"^\d{4}-\d\d-\d\dT[\d:.]+Z$")


def _same_instants(data: Any) -> Any:
    """``…Z`` as ``…+00:00`` (the server writes Z, the client's datetime isoformat)."""
    if isinstance(data, dict):
        return {k: _same_instants(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_same_instants(v) for v in data]
    if isinstance(data, str) and _UTC.match(data):
        return data[:-1] + "+00:00"
    return data


def check_round_trip(name: str, r: Any) -> None:
    """A JSON body parsed into its generated model, and written back the same."""
    media = r.headers.get("content-type", "")
    if not ("json" in media and r.content):
        assert isinstance(r.parsed, str | bytes) or r.parsed is not None, name
        return
    sent = _same_instants(json.loads(r.content))
    if int(r.status_code) >= 400:
        assert type(r.parsed).__name__ == "ErrorBody", name
    if isinstance(r.parsed, list):  # a list of models
        assert [item.to_dict() for item in r.parsed] == sent, name
        return
    assert hasattr(r.parsed, "to_dict"), (name, type(r.parsed))
    assert r.parsed.to_dict() == sent, name


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Generated]:
    tmp = tmp_path_factory.mktemp("client")
    write_store(tmp / "store")
    secret = new_secret("fleet-sw")
    entry = KeyEntry(id="fleet-sw", owner="fleet.sw", role="admin", hash=hash_secret(secret))
    settings = {"keys": [entry.model_dump()], "store": tmp / "store", "max_concurrent_runs": 4}
    with api_with_fake_twin(**settings) as (server, twin):
        env = {**os.environ, "PATH": f"{GENERATOR.parent}{os.pathsep}{os.environ['PATH']}"}
        start = time.perf_counter()
        done = subprocess.run(
            [str(GENERATOR), "generate", "--url", f"{server.url}/openapi.json", "--meta",
             "none", "--output-path", str(tmp / PACKAGE)],
            capture_output=True, text=True, env=env, timeout=120, cwd=tmp,
        )  # fmt: skip
        took = time.perf_counter() - start
        print(f"generate_s = {took:.1f}")
        assert done.returncode == 0, done.stdout + done.stderr
        assert "Warning" not in done.stdout + done.stderr, done.stdout + done.stderr
        sys.path.insert(0, str(tmp))
        try:
            yield Generated(server, twin, importlib.import_module(PACKAGE), secret)
        finally:
            sys.path.remove(str(tmp))
            for name in [m for m in sys.modules if m.split(".")[0] == PACKAGE]:
                del sys.modules[name]


def _snake(operation_id: str) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", operation_id).lower()


def test_every_operation_round_trips(generated: Generated) -> None:
    g = generated
    doc = g.server.client.get("/openapi.json").json()
    ids = {_snake(op["operationId"]) for item in doc["paths"].values() for op in item.values()}
    assert ids == set(g.operations), ids ^ set(g.operations)

    g.call("get_health", 200)
    assert "boiler_twin_api_auth_failures_total" in g.call("get_metrics", 200)
    g.call("list_models", 200)
    g.call("get_model", 200, "seed")
    g.call("get_model_parameters", 200, "seed")
    g.call("get_model_structure", 200, "seed")
    g.call("list_scenarios", 200)
    g.call("get_scenario", 200, "paper")

    # runs: a document's and a built-in's, followed to their files, then deleted
    doc_run = g.model("Scenario", scenario_doc("paper"))
    run = g.call("start_run", 202, body=doc_run)
    alias_run = g.alias_parsed
    builtin = g.call("start_builtin_run", 202, "paper")
    others = [builtin.run_id, g.alias_parsed.run_id]
    g.call("list_runs", 200)
    deadline = time.monotonic() + 60.0
    while g.call("get_run", 200, run.run_id).state != "succeeded":
        assert time.monotonic() < deadline, "the run did not succeed in 60 s"
        time.sleep(0.2)
    g.call("get_run_result", 200, run.run_id)
    assert g.call("get_run_csv", 200, run.run_id).startswith("time_s,")
    g.call("get_run_recording", 200, run.run_id)
    for op, run_id in [("delete_run", run.run_id), ("delete_run_unversioned", alias_run.run_id)]:
        r = g.operations[op].sync_detailed(run_id, client=g.client)  # each a run of its own
        assert r.status_code == 200, r.content
        check_round_trip(op, r)
        g.called[op] = r.status_code
    for run_id in others:
        assert g.operations["delete_run"].sync_detailed(run_id, client=g.client).status_code == 200

    # calibrations of the store (its two signals determine nothing): followed to their
    # failure, the result a 409, then deleted
    cal = g.call("start_calibration", 202, body=g.model("CalibrationRequest", {}))
    alias_cal = g.alias_parsed
    g.call("list_calibrations", 200)
    deadline = time.monotonic() + 120.0
    for run_id in (cal.run_id, alias_cal.run_id):
        while g.call("get_calibration", 200, run_id).state in ("queued", "running"):
            assert time.monotonic() < deadline, "the calibrations did not end in 120 s"
            time.sleep(0.2)
    assert g.call("get_calibration", 200, cal.run_id).state == "failed"
    g.call("get_calibration_result", 409, cal.run_id)
    for op, run_id in [
        ("delete_calibration", cal.run_id),
        ("delete_calibration_unversioned", alias_cal.run_id),
    ]:
        r = g.operations[op].sync_detailed(run_id, client=g.client)
        assert r.status_code == 200, r.content
        check_round_trip(op, r)
        g.called[op] = r.status_code

    # the live boilers, from the stand-in twin
    g.call("list_boilers", 200)
    g.call("get_boiler", 200, "aurora", "b1")
    g.call("list_vessels", 200)
    g.call("get_boiler_state", 200, "aurora", "b1")
    g.call("get_boiler_forecast", 200, "aurora", "b1", horizon_s=60.0, step_s=20.0)
    plan = {"horizon_s": 60, "inputs": {"steam_valve": {"times_s": [0, 30], "values": [40, 80]}}}
    g.call("forecast_what_if", 200, "aurora", "b1", body=g.model("WhatIfPlan", plan))

    # a voyage plan: put, read back, cleared (the stand-in twin holds it as the twin does)
    voyage = {"source": "bridge: passage plan", "t_s": [0.0, 600.0], "steam_valve": [40.0, 70.0]}
    g.call("put_boiler_plan", 200, "aurora", "b1", body=g.model("VoyagePlan", voyage))
    g.call("get_boiler_plan", 200, "aurora", "b1")
    g.call("delete_boiler_plan", 200, "aurora", "b1")

    # alarms: the twin's lists, the journal, and every action
    g.call("list_alarms", 200, boiler="aurora/b1")
    g.call("list_alarm_history", 200, boiler="aurora/b1", limit=5)
    g.call("get_alarm_performance", 200)
    note = g.model("OperatorNote", {"user": "c.engineer", "comment": "seen"})
    event = g.call("acknowledge_alarm", 200, "aurora", "b1", "LAH-drum", body=note)
    assert event.user == "c.engineer via fleet.sw (key fleet-sw)"
    shelve = {"user": "c.engineer", "comment": "transmitter serviced", "shelve_s": 600.0}
    g.call("shelve_alarm", 200, "aurora", "b1", "LAH-drum", body=g.model("ShelveRequest", shelve))
    g.call("unshelve_alarm", 200, "aurora", "b2", "LAL-drum", body=note)
    reason = g.model("ReasonedNote", {"user": "c.engineer", "comment": "transmitter out"})
    g.call("remove_alarm_from_service", 200, "aurora", "b1", "LAH-drum", body=reason)
    g.call("return_alarm_to_service", 200, "aurora", "b1", "LAH-drum", body=note)

    # history out of the store
    states = g.enum("GetBoilerHistoryKind", "states")
    page = g.call("get_boiler_history", 200, "aurora", "b1", states, interval_s=60.0, limit=3)
    assert page.rows == 3

    # the streams: their documented 404, parsed (a 200 would never end; see the docstring)
    g.call("stream_boiler", 404, "aurora", "nowhere")
    g.call("stream_vessel", 404, "nowhere")

    assert set(g.called) == set(g.operations), set(g.operations) - set(g.called)


def test_without_a_key_the_client_gets_the_documented_401(generated: Generated) -> None:
    """The generated client parses the refusal as the problem the document gives."""
    g = generated
    assert (
        g.operations["acknowledge_alarm"]
        .sync_detailed(
            "aurora",
            "b1",
            "LAH-drum",
            client=g.client,
            body=g.model("OperatorNote", {"user": "fleet.sw"}),
        )
        .parsed.user.endswith("(key fleet-sw)")
    )
    client_mod = importlib.import_module(f"{PACKAGE}.client")
    anonymous = client_mod.Client(base_url=g.server.url, raise_on_unexpected_status=True)
    r = g.operations["delete_run"].sync_detailed("0123abcd", client=anonymous)
    assert r.status_code == 401 and r.parsed.error == "unauthorized"
