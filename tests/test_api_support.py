"""What the API tests share (no tests here): the API as a real process, and a stand-in
twin on a real zenoh peer session.

``ApiServer`` runs ``python -m boiler_twin api --port P --connect E`` with its settings
in the environment and waits for ``/health``; leaving it sends SIGINT (uvicorn's clean
stop, which runs the lifespan's shutdown). ``FakeTwin`` is a zenoh peer listening on a
free loopback port: it declares the liveliness tokens of its boilers and answers
``twin/state``, ``twin/forecast`` (latest, ``horizon_s``, what-if payloads) and
``twin/alarms`` with valid messages, or misbehaves on purpose for some boilers:

* ``aurora/b1``, ``aurora/b2``: well behaved;
* ``aurora/slow``: alive, its queryables never answer (the API times out: 504);
* ``aurora/mute``: alive, but its queries are dropped unanswered, as where no queryable
  serves the key (503);
* ``aurora/garbage``: alive, answers with invalid payloads (502);
* ``aurora/leaving``: well behaved until a test drops its token (then 503).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import httpx
import zenoh

from services.bus import BoilerId, KeySpace
from services.bus.codec import DecodeError, decode
from services.bus.schemas import (
    AlarmCommand,
    AlarmEvent,
    AlarmList,
    Forecast,
    TwinState,
    WhatIfRequest,
)
from services.bus.zenoh_config import (
    JSON,
    bound_endpoints,
    embedded_config,
    put_json,
    reply_json,
)
from services.journal.store import Journal
from services.twin.plans import Plans
from services.twin.publishing import to_event
from twin_core.twin.alarms import Transition

REPO = Path(__file__).resolve().parents[1]
KEY = "test-key-0123456789"
AUTH = {"X-API-Key": KEY}
"""The header of a request that writes."""
KEYS = KeySpace()
GOOD = ("b1", "b2")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def child_env(**settings: object) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    for name in list(env):
        if name.startswith("BOILER_TWIN_API_"):
            del env[name]
    for name, value in settings.items():
        text = json.dumps(value) if isinstance(value, list | tuple | bool) else str(value)
        env[f"BOILER_TWIN_API_{name.upper()}"] = text
    return env


class ApiServer:
    """``boiler-twin api`` as a child process on 127.0.0.1; ``client`` talks to it."""

    def __init__(self, *args: str, **settings: object) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = tempfile.NamedTemporaryFile(  # noqa: SIM115 - closed in stop()
            prefix="api-", suffix=".log", delete=False
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "boiler_twin", "api", "--port", str(self.port), *args],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env=child_env(**settings),
        )
        self.client = httpx.Client(base_url=self.url, timeout=10.0)
        self._wait_healthy(90.0)  # a loaded machine starts it slowly

    def output(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def _wait_healthy(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                break
            with contextlib.suppress(httpx.HTTPError):
                if self.client.get("/health").status_code == 200:
                    return
            time.sleep(0.1)
        output = self.output()
        self.stop()
        raise AssertionError(f"the API did not come up; its output:\n{output}")

    def stop(self) -> int:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()
        os.unlink(self.log.name)
        return int(self.proc.returncode)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def twin_state(t_s: float = 120.0) -> TwinState:
    return TwinState.model_validate(
        {
            "schema": "boiler-twin/twin-state/1",
            "t_s": t_s,
            "model": "seed",
            "states": {
                "phi_k": {"mean": 0.012, "std": 0.003, "unit": "1"},
                "phi_y": {"mean": 0.9991, "std": 0.0004, "unit": "1"},
            },
            "covariance": {"names": ["phi_k", "phi_y"], "matrix": [[9e-6, 1e-7], [1e-7, 1.6e-7]]},
            "status": "ok",
            "input_age_s": {"drum_level": 0.05, "drum_pressure": 0.05},
        }
    )


def alarm_list(name: str, include_normal: bool = False) -> AlarmList:
    """b1: a high alarm unacknowledged and a medium one acknowledged (and one in normal,
    listed with ``include_normal``); b2: one shelved; the others: none."""
    items: dict[str, list[dict[str, Any]]] = {
        "b1": [
            {"alarm": "LAH-drum", "state": "unack", "priority": "high", "kind": "process",
             "message": "Drum level high", "since_s": 100.0, "active": True, "first_out": True,
             "value": 84.0, "limit": 80.0},
            {"alarm": "PAL-steam", "state": "acked", "priority": "medium", "kind": "process",
             "message": "Steam pressure low", "since_s": 110.0, "active": True,
             "acked_by": "c.engineer"},
        ],
        "b2": [
            {"alarm": "LAL-drum", "state": "shelved", "priority": "medium",
             "kind": "predictive", "message": "Drum level low in 40 s", "since_s": 90.0,
             "active": False, "shelved_until_s": 1900.0, "comment": "transmitter serviced"},
        ],
    }  # fmt: skip
    listed = items.get(name, [])
    if include_normal and name == "b1":
        normal = {"alarm": "PAH-drum", "state": "normal", "priority": "high", "kind": "process",
                  "message": "Drum pressure high", "since_s": 0.0, "active": False}  # fmt: skip
        listed = [*listed, normal]
    return AlarmList.model_validate(
        {"schema": "boiler-twin/alarm-list/1", "t_s": 120.0, "alarms": listed}
    )


def journal_with_history(path: Path) -> Path:
    """An alarm journal in which b1's drum level went high, was acknowledged and
    returned, five times, and b2's steam pressure went low once."""
    with Journal(path, to_event=to_event) as journal:
        for k in range(5):
            t0 = 100.0 + 60.0 * k
            steps = [
                ("unack", "normal", "condition", None, t0),
                ("acked", "unack", "ack", "c.engineer", t0 + 10.0),
                ("normal", "acked", "condition", None, t0 + 30.0),
            ]
            for state, previous, cause, user, t_s in steps:
                journal.record(
                    "aurora/b1",
                    Transition(
                        boiler=0, alarm="LAH-drum", state=state, previous=previous,
                        priority="high", kind="process", message="Drum level high", t_s=t_s,
                        cause=cause, value=84.0, limit=80.0, user=user,
                    ),
                )  # fmt: skip
        journal.record(
            "aurora/b2",
            Transition(
                boiler=0, alarm="PAL-steam", state="unack", previous="normal",
                priority="medium", kind="process", message="Steam pressure low", t_s=250.0,
                cause="condition",
            ),
        )  # fmt: skip
    return path


def forecast(horizon_s: float = 600.0, step_s: float = 5.0, plan: bool = False) -> Forecast:
    issued = 120.0
    n = int(horizon_s // step_s)
    times = [issued + step_s * (i + 1) for i in range(n)] or [issued + horizon_s]
    mean = [1.0 + 0.001 * i for i in range(len(times))]
    return Forecast.model_validate(
        {
            "schema": "boiler-twin/forecast/2",
            "issued_t_s": issued,
            "horizon_s": horizon_s,
            "t_s": times,
            "coverage": 0.9,
            "assumption": "plan+governors" if plan else "governors",
            "signals": {
                "drum_pressure": {
                    "unit": "bar(g)",
                    "mean": mean,
                    "lower": [m - 0.1 for m in mean],
                    "upper": [m + 0.1 for m in mean],
                }
            },
        }
    )


class FakeTwin:
    """A stand-in twin on a real zenoh peer session (see the module docstring)."""

    def __init__(self) -> None:
        self.session = zenoh.open(embedded_config(listen=["tcp/127.0.0.1:0"], admin_space=True))
        self.endpoint = bound_endpoints(self.session)[0]
        self.what_ifs: list[WhatIfRequest] = []
        self.lock = threading.Lock()
        self.tokens: dict[str, Any] = {}
        self.held: list[zenoh.Query] = []  # queries "slow" never answers
        names = (*GOOD, "slow", "mute", "garbage", "leaving")
        for name in names:
            self.tokens[name] = self.session.liveliness().declare_token(
                KEYS.alive(BoilerId("aurora", name))
            )
        self.queryables = [
            self.session.declare_queryable(KEYS.states(vessel="aurora"), self._on_state),
            self.session.declare_queryable(KEYS.forecasts(vessel="aurora"), self._on_forecast),
            self.session.declare_queryable("fleet/aurora/*/twin/alarms", self._on_alarms),
            self.session.declare_queryable(KEYS.plans(vessel="aurora"), self._on_plan),
        ]
        # voyage plans: the twin's own holder of them (services/twin/plans.py)
        self.plans = Plans(KEYS, [BoilerId("aurora", n) for n in GOOD], io.StringIO())
        self.commands: list[AlarmCommand] = []

    @staticmethod
    def _boiler(query: zenoh.Query) -> str:
        return str(query.key_expr).split("/")[2]

    def _hold(self, query: zenoh.Query) -> None:
        with self.lock:  # kept, never answered: the query stays open until it times out
            self.held = [*self.held[-50:], query]

    def _on_state(self, query: zenoh.Query) -> None:
        name = self._boiler(query)
        if name in ("slow", "mute"):
            if name == "slow":
                self._hold(query)
            return
        key = KEYS.state(BoilerId("aurora", name))
        if name == "garbage":
            query.reply(
                key, b'{"schema": "boiler-twin/twin-state/1", "t_s": "soon"}', encoding=JSON
            )
            return
        reply_json(query, key, twin_state())

    def _on_forecast(self, query: zenoh.Query) -> None:
        name = self._boiler(query)
        if name in ("slow", "mute"):
            if name == "slow":
                self._hold(query)
            return
        key = KEYS.forecast(BoilerId("aurora", name))
        if name == "garbage":
            query.reply(key, b"not json", encoding=JSON)
            return
        payload = query.payload
        if payload is not None:
            try:
                request = decode(payload.to_bytes(), WhatIfRequest)
            except DecodeError as exc:
                query.reply_err(str(exc).encode())
                return
            with self.lock:
                self.what_ifs.append(request)
            reply_json(query, key, forecast(request.horizon_s, request.step_s or 5.0, plan=True))
            return
        horizon, step = query.parameters.get("horizon_s"), query.parameters.get("step_s")
        reply_json(
            query,
            key,
            forecast(float(horizon) if horizon else 600.0, float(step) if step else 5.0),
        )

    def _on_plan(self, query: zenoh.Query) -> None:
        with query:
            hit = self.plans.index.get(str(query.key_expr))
            if hit is not None:
                self.plans.answer(query, [hit])

    def _on_alarms(self, query: zenoh.Query) -> None:
        name = self._boiler(query)
        if name == "*":  # the fleet's list: every boiler that answers, one reply each
            for other in [n for n in self.tokens if n not in ("slow", "mute")]:
                key = f"fleet/aurora/{other}/twin/alarms"
                if other == "garbage":
                    query.reply(key, b"[]", encoding=JSON)
                else:
                    reply_json(query, key, alarm_list(other))
            return
        if name in ("slow", "mute"):
            if name == "slow":
                self._hold(query)
            return
        key = f"fleet/aurora/{name}/twin/alarms"
        if name == "garbage":
            query.reply(key, b'{"schema": "boiler-twin/alarm-list/1"}', encoding=JSON)
            return
        payload = query.payload
        if payload is None:
            listed = alarm_list(name, include_normal=query.parameters.get("all") == "true")
            reply_json(query, key, listed)
            return
        try:
            command = decode(payload.to_bytes(), AlarmCommand)
        except DecodeError as exc:
            query.reply_err(json.dumps({"error": str(exc)}).encode(), encoding=JSON)
            return
        with self.lock:
            self.commands.append(command)
        current = {a.alarm: a for a in alarm_list(name).alarms}
        if command.alarm not in current:  # the twin's AlarmError texts: "field: message"
            error = {"error": f"alarm: no alarm {command.alarm!r}; alarms: {sorted(current)}"}
            query.reply_err(json.dumps(error).encode(), encoding=JSON)
            return
        status = current[command.alarm]
        if command.shelve_s is not None and command.shelve_s > 28_800:
            error = {"error": f"shelve_s: must be in (0, 28800] s, got {command.shelve_s:g}"}
            query.reply_err(json.dumps(error).encode(), encoding=JSON)
            return
        after = {"ack": "acked", "shelve": "shelved", "unshelve": "unack"}
        if command.action == "unshelve" and status.state != "shelved":
            error = {
                "error": f"action: unshelve {command.alarm}: not shelved (it is {status.state})"
            }
            query.reply_err(json.dumps(error).encode(), encoding=JSON)
            return
        event = AlarmEvent(
            alarm=command.alarm,
            state=after.get(command.action, "out_of_service"),  # type: ignore[arg-type]
            previous=status.state,
            priority=status.priority,
            message=status.message,
            t_s=130.0,
            user=command.user,
            comment=command.comment,
        )
        reply_json(query, key, event)

    def publish_state(self, name: str, t_s: float) -> None:
        """Put a state on the boiler's key, as the twin publishes after each update."""
        put_json(self.session, KEYS.state(BoilerId("aurora", name)), twin_state(t_s))

    def drop(self, name: str) -> None:
        """Undeclare one boiler's liveliness token (its twin goes away)."""
        self.tokens.pop(name).undeclare()

    def close(self) -> None:
        self.held.clear()
        for q in self.queryables:
            q.undeclare()
        for token in self.tokens.values():
            token.undeclare()
        self.session.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def wait_for(predicate: Any, timeout_s: float = 10.0, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(step_s)
    return True


@contextlib.contextmanager
def api_with_fake_twin(**settings: object) -> Iterator[tuple[ApiServer, FakeTwin]]:
    """A fake twin, and the API connected to it with the test settings and a journal."""
    with FakeTwin() as twin, tempfile.TemporaryDirectory() as tmp:
        base: dict[str, object] = {
            "key": KEY,
            "max_duration_s": 1000,
            "max_steps": 200_000,
            "max_output_samples": 50_000,
            "max_concurrent_runs": 2,
            "max_body_bytes": 65_536,
            "max_horizon_s": 1200,
            "query_timeout_s": 0.5,
            "what_if_timeout_s": 1.0,
            "live_cache_s": 1.0,
            "journal": journal_with_history(Path(tmp) / "journal.sqlite"),
        }
        base.update(settings)
        with ApiServer("--connect", twin.endpoint, **base) as server:
            ok = wait_for(  # with the key: where reads are closed, they need it
                lambda: server.client.get("/boilers", headers=AUTH).json()["count"] >= 6
            )
            assert ok, f"the API never saw the fake twin's boilers:\n{server.output()}"
            yield server, twin
