"""Fault commands to a running simulator: through a router (the fleet deployment, a Python
zenoh router standing in for zenohd, every session a client of it), accepted ones
answered and acted on, bad ones of every kind rejected with their reason in the reply and
counted; and, without a network, the intake's whole path under Hypothesis."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from services.bus import (
    BoilerId,
    DecodeError,
    FaultCommand,
    FaultTruth,
    KeySpace,
    Reason,
    encode,
)
from services.bus.zenoh_config import JSON, decode_sample, fleet_config
from services.sensors.commands import FaultIntake
from services.sensors.inject import cli as inject_cli
from tests.test_sensors_service import REPO, Collector, Service, client_file
from tests.zenoh_helpers import Child, wait_until
from twin_core.model.rating import SIGNALS

KEYS = KeySpace()
B1, B2 = BoilerId("aurora", "b1"), BoilerId("aurora", "b2")
STUCK = FaultCommand(fault_id="lt1", kind="stuck", target="level_a", start_s=0.0)
GOOD = json.loads(encode(STUCK))


def doc(**changes: Any) -> bytes:
    """The good command's JSON with fields changed (None removes one)."""
    out = {k: v for k, v in {**GOOD, **changes}.items() if v is not None}
    return json.dumps(out).encode()


NESTED: Any = 0
for _ in range(20):
    NESTED = [NESTED]

# (what, key, payload, encoding, reason, field): one of every way a command can be wrong
BAD: list[tuple[str, BoilerId, bytes | None, zenoh.Encoding | None, Reason, str | None]] = [
    ("not JSON", B1, b"{not json", JSON, Reason.INVALID_JSON, None),
    ("not UTF-8", B1, b"\xff\xfe{}", JSON, Reason.INVALID_UTF8, None),
    ("text/plain", B1, encode(STUCK), zenoh.Encoding.TEXT_PLAIN, Reason.WRONG_ENCODING,
     "encoding"),
    ("no payload", B1, None, None, Reason.MISSING_FIELD, None),
    ("an array", B1, b"[]", JSON, Reason.NOT_AN_OBJECT, None),
    ("field twice", B1, b'{"schema": "a", "schema": "b"}', JSON, Reason.DUPLICATE_FIELD,
     "schema"),
    ("nested", B1, doc(extra=NESTED), JSON, Reason.TOO_DEEP, None),
    ("NaN", B1, encode(STUCK).replace(b'"magnitude":0.0', b'"magnitude":NaN'), JSON,
     Reason.NON_FINITE, "magnitude"),
    ("no kind", B1, doc(kind=None), JSON, Reason.MISSING_FIELD, "kind"),
    ("string magnitude", B1, doc(magnitude="big"), JSON, Reason.WRONG_TYPE, "magnitude"),
    ("extra field", B1, doc(colour="red"), JSON, Reason.UNKNOWN_FIELD, "colour"),
    ("version 2", B1, doc(schema="boiler-twin/fault-command/2"), JSON,
     Reason.UNKNOWN_SCHEMA_VERSION, "schema"),
    ("a sample", B1, doc(schema="boiler-twin/sensor-sample/1"), JSON, Reason.SCHEMA_MISMATCH,
     "schema"),
    ("unknown schema", B1, doc(schema="acme/thing/1"), JSON, Reason.UNKNOWN_SCHEMA, "schema"),
    ("unknown kind", B1, doc(kind="teleport"), JSON, Reason.INVALID_VALUE, "kind"),
    ("end before start", B1, doc(start_s=5.0, end_s=1.0), JSON, Reason.INVALID_VALUE, None),
    ("no such signal", B1, doc(target="level_z"), JSON, Reason.INVALID_VALUE, "target"),
    ("pump beyond 1", B1, doc(kind="feed_pump", target="feed", magnitude=3.0), JSON,
     Reason.INVALID_VALUE, "magnitude"),
    ("no such boiler", BoilerId("aurora", "b9"), encode(STUCK), JSON, Reason.INVALID_VALUE,
     "key"),
]  # fmt: skip


def ask(session: zenoh.Session, boiler: BoilerId, payload: bytes | None, encoding: Any) -> Any:
    """One get on the boiler's fault key; its only reply."""
    kwargs: dict[str, Any] = {"timeout": 10.0}
    if payload is not None:
        kwargs.update(payload=payload, encoding=encoding)
    replies = list(session.get(KEYS.fault(boiler), **kwargs))
    shown = [(r.ok or r.err).payload.to_string() for r in replies]
    assert len(replies) == 1, f"{len(replies)} replies, not one: {shown}"
    return replies[0]


@pytest.mark.timeout(60)
def test_through_a_router_commands_are_answered_acted_on_or_rejected_with_their_reason(
    tmp_path: Path,
) -> None:
    with Child("router", "tcp/127.0.0.1:0") as router:
        endpoint = router.expect("READY", 10.0)
        collector = Collector()
        truths: list[FaultTruth] = []
        lock = threading.Lock()

        def on_truth(sample: zenoh.Sample) -> None:
            with lock:
                truths.append(decode_sample(sample, FaultTruth))

        with zenoh.open(fleet_config([endpoint])) as session:
            assert session.info.routers_zid() and not session.info.peers_zid()
            session.declare_subscriber(KEYS.sensors(), collector.on_sample)
            session.declare_subscriber(KEYS.truths(), on_truth)
            service = Service("--boilers", "2", "--speed", "10", "--json-summary",
                              "--fault", "bias:level_b,magnitude=50,boiler=b1,id=cli",
                              "--zenoh-config", str(client_file(tmp_path, endpoint)))  # fmt: skip
            try:
                service.ready()

                def queried_truths() -> list[FaultTruth]:
                    got = session.get(KEYS.truths(), timeout=2.0)
                    return [decode_sample(r.ok, FaultTruth) for r in got if r.ok is not None]

                # the service's queryables are reachable through the router
                assert wait_until(lambda: bool(queried_truths()), 10.0)
                level_a = "fleet/aurora/b2/sensor/level_a"
                assert wait_until(lambda: len(collector.snapshot().get(level_a, [])) > 5, 10.0)

                # a good command: answered with itself, its truth published, it acts
                reply = ask(session, B2, encode(STUCK), JSON)
                assert reply.ok is not None and decode_sample(reply.ok, FaultCommand) == STUCK
                assert wait_until(lambda: any(t.fault_id == "lt1" for t in truths), 5.0)
                onset = next(t.t_s for t in truths if t.fault_id == "lt1")
                n = len(collector.snapshot()[level_a])
                assert wait_until(lambda: len(collector.snapshot()[level_a]) > n + 30, 10.0)
                stuck = [m.value for m in collector.snapshot()[level_a] if m.t_s > onset]
                assert len(stuck) > 20 and len(set(stuck)) == 1

                # the same fault_id with an end replaces it: the fault ends
                end = STUCK.model_copy(update={"end_s": onset + 1.0})
                assert ask(session, B2, encode(end), JSON).ok is not None
                assert wait_until(
                    lambda: any(t.fault_id == "lt1" and not t.active for t in truths), 5.0
                )
                late = {t.fault_id: t for t in queried_truths()}
                assert late["lt1"].active is False and late["lt1"].end_s == onset + 1.0
                assert late["cli"].active is True and late["cli"].magnitude == 50.0

                # from the command line, at runtime: accepted, then rejected
                inject = [sys.executable, "-m", "services.sensors.inject", "--zenoh-config",
                          str(client_file(tmp_path, endpoint))]  # fmt: skip
                done = subprocess.run(
                    [*inject, "drift:level_b,magnitude=1,boiler=b2,id=cli-drift"],
                    capture_output=True, text=True, timeout=30, cwd=REPO,
                )  # fmt: skip
                assert done.returncode == 0, done.stderr
                assert done.stdout.strip() == (
                    "fleet/aurora/b2/sim/fault: drift level_b cli-drift: accepted"
                )
                assert wait_until(lambda: any(t.fault_id == "cli-drift" for t in truths), 5.0)
                done = subprocess.run(
                    [*inject, "feed_pump,magnitude=0.5,boiler=b9"],
                    capture_output=True, text=True, timeout=30, cwd=REPO,
                )  # fmt: skip
                assert done.returncode == 1
                assert "rejected: invalid_value (key)" in done.stdout and "no boiler" in done.stdout

                # bad ones: each answered with its reason and field
                for what, boiler, payload, encoding, reason, field in BAD:
                    reply = ask(session, boiler, payload, encoding)
                    assert reply.err is not None, what
                    body = json.loads(reply.err.payload.to_bytes())
                    assert (body["reason"], body["field"]) == (reason.value, field), what
                    assert body["message"], what
                # a bad put has nobody to answer: it is counted
                session.put(KEYS.fault(B1), b"{", encoding=JSON)
                # the simulator still runs
                n = len(collector.snapshot()["fleet/aurora/b1/sensor/level_b"])
                assert wait_until(
                    lambda: len(collector.snapshot()["fleet/aurora/b1/sensor/level_b"]) > n + 20,
                    10.0,
                )
                rc = service.stop(signal.SIGTERM)
            finally:
                service.kill()
    assert rc == 0, service.stderr
    assert collector.rejects.total == 0 and collector.mismatched == 0
    summary = service.summary()
    assert summary["stopped_by"] == "SIGTERM"
    assert summary["commands_accepted"] == 3
    expected = Counter(reason.value for *_, reason, _ in BAD)
    expected[Reason.INVALID_JSON.value] += 1
    expected[Reason.INVALID_VALUE.value] += 1  # the injection from the command line
    assert summary["commands_rejected"] == dict(expected)
    assert sum("rejected fault command" in line for line in service.stderr) == len(BAD) + 2


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("stuck:level_a", "name the boiler"),
        ("stuck,boiler=b1", "needs a signal as target"),
        ("teleport:level_a,boiler=b1", "unknown kind"),
        ("bias:level_a,boiler=b1", "needs magnitude"),
    ],
)
def test_the_injection_command_names_bad_input_in_one_line(
    spec: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert inject_cli([spec, "--connect", "tcp/127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


# -- the intake alone, under Hypothesis -----------------------------------------------

INTAKE_BOILERS = (B1, B2)
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12,
)  # fmt: skip


def submitted(
    key: str, encoding: str | None, payload: bytes | None
) -> tuple[FaultIntake, FaultCommand | DecodeError]:
    intake = FaultIntake(KEYS, INTAKE_BOILERS, SIGNALS)
    return intake, intake.submit(key, encoding, payload)


def check_outcome(intake: FaultIntake, result: FaultCommand | DecodeError) -> None:
    """A command is accepted (one fault queued, nothing counted) or rejected with a
    payload's reason (counted once, nothing queued), never an internal error."""
    if isinstance(result, DecodeError):
        assert result.reason is not Reason.INTERNAL, result
        assert intake.rejects.snapshot() == {result.reason.value: 1}
        assert intake.drain() == [] and intake.accepted == 0
    else:
        assert isinstance(result, FaultCommand)
        (fault,) = intake.drain()
        assert (fault.fault_id, fault.kind, fault.start_s) == (
            result.fault_id,
            result.kind,
            result.start_s,
        )
        assert intake.rejects.total == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.sampled_from([str(JSON), "text/plain", None]))
def test_any_bytes_are_accepted_or_rejected_with_a_reason(
    payload: bytes, encoding: str | None
) -> None:
    intake, result = submitted(KEYS.fault(B1), encoding, payload)
    check_outcome(intake, result)
    if encoding != str(JSON):
        assert isinstance(result, DecodeError) and result.reason is Reason.WRONG_ENCODING


@settings(max_examples=300, deadline=None)
@given(
    field=st.sampled_from(["schema", *sorted(GOOD), "extra"]),
    value=json_values,
    boiler=st.sampled_from(["b1", "b2", "b3", "x"]),
)
def test_any_field_of_a_command_changed_is_accepted_or_rejected_with_a_reason(
    field: str, value: Any, boiler: str
) -> None:
    payload = json.dumps({**GOOD, field: value}, allow_nan=True).encode()
    intake, result = submitted(f"fleet/aurora/{boiler}/sim/fault", str(JSON), payload)
    check_outcome(intake, result)
    if boiler not in ("b1", "b2") and isinstance(result, DecodeError):
        assert result.reason is not Reason.INTERNAL


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["stuck", "drift", "steam_leak", "feed_pump", "fouling", "nan"]),
    target=st.sampled_from([*SIGNALS, "fuel", "feed", "steam", "nowhere"]),
    start_s=st.floats(-1e6, 1e6),
    magnitude=st.floats(-10.0, 10.0),
)
def test_a_well_formed_command_is_accepted_iff_the_core_can_apply_it(
    kind: str, target: str, start_s: float, magnitude: float
) -> None:
    payload = doc(kind=kind, target=target, start_s=start_s, magnitude=magnitude)
    intake, result = submitted(KEYS.fault(B2), str(JSON), payload)
    check_outcome(intake, result)
    sensor = kind in ("stuck", "drift", "nan")
    fits_target = target in SIGNALS if sensor else target in ("steam", "feed", "fuel")
    fixed = {"steam_leak": "steam", "feed_pump": "feed", "fouling": "fuel"}.get(kind)
    if fixed is not None:
        fits_target = target == fixed
    fits_magnitude = {
        "feed_pump": 0.0 <= magnitude <= 1.0,
        "steam_leak": magnitude >= 0.0,
        "fouling": magnitude >= 0.0,
    }.get(kind, True)
    assert isinstance(result, FaultCommand) == (fits_target and fits_magnitude)
    if isinstance(result, DecodeError):
        assert result.reason is Reason.INVALID_VALUE
        assert result.field == ("target" if not fits_target else "magnitude")
