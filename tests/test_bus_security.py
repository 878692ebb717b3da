"""The secured bus (boiler-twin secure init), over real zenoh on 127.0.0.1: a Python
router in its own process with the generated router config (TLS only, usrpwd, access
control), ``boiler-twin sensors`` as ``gateway-aurora``, ``boiler-twin twin`` as
``twin-aurora`` and ``boiler-twin api`` as ``api``, each with its generated client config.

The security matrix: each identity x each operation, allowed or refused as the router's
rules say. An allowed cell is shown by its effect (the sample arrives, the twin or the
simulator answers); a refused one by its absence, while the allowed cells of the same
operation, through the same router, show the path works."""

from __future__ import annotations

import json
import os
import stat
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from services.bus import BoilerId, KeySpace, SensorSample, decode, encode
from services.bus.durable import declare_recovering_subscriber
from services.bus.schemas import (
    AlarmCommand,
    AlarmEvent,
    AlarmList,
    FaultCommand,
    FaultTruth,
    TwinState,
    VoyagePlan,
    WhatIfRequest,
)
from services.bus.security import SecureFleet, Shore, access_control, generate, identities
from services.bus.zenoh_config import JSON, OPEN_BUS_NOTICE, embedded_config, wait_for_connection
from tests.processes import BoilerTwin, free_port
from tests.test_api_support import AUTH, KEY, ApiServer, wait_for
from tests.zenoh_helpers import Child

pytestmark = pytest.mark.timeout(300)  # the module's fleet starts in the first test

QUIET = ("--status-every", "0")
LEVEL_B_LOW_ON_B2 = "bias:level_b,start=5,magnitude=-300,boiler=b2"
"""Boiler 2's transmitter B reads 300 mm low: its low-low alarm LALL_B stands."""
KEYS = KeySpace()
B1, B2 = BoilerId("aurora", "b1"), BoilerId("aurora", "b2")
UNSERVED = BoilerId("aurora", "b9")
"""A boiler of the vessel no twin serves: puts and queryables there reach no service."""
REFUSED_WAIT_S = 1.0
"""How long a refused operation is watched for an effect."""


@dataclass
class Bus:
    """The module's secured fleet: its files, processes and one session per identity."""

    fleet: SecureFleet
    endpoint: str
    twin: BoilerTwin
    sensors: BoilerTwin
    api: ApiServer
    sessions: dict[str, zenoh.Session] = field(default_factory=dict)

    def session(self, name: str) -> zenoh.Session:
        if name not in self.sessions:
            s = zenoh.open(zenoh.Config.from_file(self.fleet.clients[name]))
            assert wait_for_connection(s), name
            self.sessions[name] = s
        return self.sessions[name]


@pytest.fixture(scope="module")
def bus(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Bus]:
    where = tmp_path_factory.mktemp("secure")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    fleet = generate(
        where / "fleet", vessels=["aurora", "borealis"], listen=[endpoint], routers=[endpoint]
    )
    clients = fleet.clients
    journal = str(where / "journal.sqlite")
    with Child("router-file", str(fleet.router_config)) as router:
        router.expect("READY", 20.0)
        twin_args = ("--boilers", "2", "--horizon", "120", "--journal", journal, *QUIET)
        with BoilerTwin("twin", *twin_args, "--zenoh-config", str(clients["twin-aurora"])) as twin:
            twin.wait_for("twin: ready", 180.0)
            sensor_args = ("--boilers", "2", "--speed", "2", "--duration", "7200", *QUIET)
            with (
                BoilerTwin(
                    "sensors",
                    *sensor_args,
                    "--fault",
                    LEVEL_B_LOW_ON_B2,
                    "--zenoh-config",
                    str(clients["gateway-aurora"]),
                ) as sensors,
                ApiServer(
                    "--zenoh-config",
                    str(clients["api"]),
                    "--journal",
                    journal,
                    key=KEY,
                    key_owner="bridge",
                    query_timeout_s=5.0,
                ) as api,
            ):
                ok = wait_for(
                    lambda: api.client.get("/boilers/aurora/b1/state").status_code == 200,
                    timeout_s=45.0,
                )
                assert ok, f"{api.client.get('/boilers/aurora/b1/state').text}\n{twin.output()}"
                b = Bus(fleet, endpoint, twin, sensors, api)
                try:
                    yield b
                finally:
                    for s in b.sessions.values():
                        s.close()


# -- the files ------------------------------------------------------------------------


def test_the_secret_files_are_0600_and_each_identity_has_a_config(bus: Bus) -> None:
    fleet = bus.fleet
    names = [i.name for i in identities(["aurora", "borealis"])]
    assert sorted(fleet.clients) == sorted(names)
    secret = [fleet.credentials, fleet.directory / "router-key.pem", *fleet.clients.values()]
    for path in secret:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    lines = fleet.credentials.read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(names)
    config = json.loads(fleet.router_config.read_text().split("\n", 2)[2])
    assert config["adminspace"]["enabled"] is False
    assert config["access_control"]["default_permission"] == "deny"
    assert config["transport"]["link"]["protocols"] == ["tls"]


def test_an_existing_fleet_is_kept_unless_forced(tmp_path: Path) -> None:
    generate(tmp_path, vessels=["aurora"])
    before = (tmp_path / "credentials.txt").read_text()
    with pytest.raises(ValueError, match="already holds a secured fleet"):
        generate(tmp_path, vessels=["aurora"])
    generate(tmp_path, vessels=["aurora"], force=True)
    assert (tmp_path / "credentials.txt").read_text() != before
    with pytest.raises(ValueError, match="not a tls/HOST:PORT"):
        generate(tmp_path / "x", vessels=["aurora"], listen=["tcp/127.0.0.1:7447"])
    with pytest.raises(ValueError, match="names a vessel twice"):
        generate(tmp_path / "x", vessels=["aurora", "aurora"])
    # a client dialling a host the certificate does not name would fail only at connect
    with pytest.raises(ValueError, match=r"'vessel.example'.*add it to --host"):
        generate(tmp_path / "y", vessels=["aurora"], routers=["tls/vessel.example:7447"])
    with pytest.raises(ValueError, match=r"shore routers.*'ashore'.*--shore-host"):
        generate(tmp_path / "y", vessels=["aurora"], shore=Shore(routers=["tls/ashore:7449"]))


def _granted(acl: dict, identity: str) -> set[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == [identity])
    return {k for rule in policy["rules"] for k in rules[rule]["key_exprs"]}


@pytest.mark.parametrize("simulator", [True, False])
def test_the_rules_stay_under_the_prefix_and_the_simulator_s_keys(simulator: bool) -> None:
    acl = access_control(["aurora", "borealis"], prefix="ship/net", simulator=simulator)
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    for rule in acl["rules"]:
        assert rule["permission"] == "allow" and len(rule["flows"]) == 1, rule
        assert all(k.startswith("ship/net/") for k in rule["key_exprs"]), rule
    gateway = _granted(acl, "gateway-aurora")
    assert all(k.startswith("ship/net/aurora/") for k in gateway)
    assert any("/sim/" in k for k in gateway) == simulator
    assert not any("/sim/" in k for k in _granted(acl, "api") | _granted(acl, "twin-aurora"))
    assert {"ship/net/*/*/sim/fault"} <= _granted(acl, "engineer")


# -- connect --------------------------------------------------------------------------


def _client(bus: Bus, endpoint: str, **auth: str) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    ca = str(bus.fleet.directory / "ca.pem")
    config.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(ca))
    for name, value in auth.items():
        config.insert_json5(f"transport/auth/usrpwd/{name}", json.dumps(value))
    return config


def _password(bus: Bus, user: str) -> str:
    for line in bus.fleet.credentials.read_text().splitlines():
        name, _, password = line.partition(":")
        if name == user:
            return password
    raise KeyError(user)


@pytest.mark.parametrize(
    "case", ["no credentials", "wrong password", "unknown user", "plain tcp", "wrong CA"]
)
def test_a_session_without_the_right_credentials_cannot_connect(bus: Bus, case: str) -> None:
    auth = {"user": "api", "password": _password(bus, "api")}
    endpoint = bus.endpoint
    if case == "no credentials":
        auth = {}
    elif case == "wrong password":
        auth["password"] = "not-" + auth["password"]
    elif case == "unknown user":
        auth["user"] = "mallory"
    elif case == "plain tcp":
        endpoint = endpoint.replace("tls/", "tcp/")
    config = _client(bus, endpoint, **auth)
    if case == "wrong CA":
        other = generate(bus.fleet.directory.parent / "other", vessels=["x"], force=True)
        ca = json.dumps(str(other.directory / "ca.pem"))
        config.insert_json5("transport/link/tls/root_ca_certificate", ca)
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        zenoh.open(config)
    # the same config with the right credentials does connect
    if case in ("no credentials", "wrong password", "unknown user"):
        right = {"user": "api", "password": _password(bus, "api")}
        with zenoh.open(_client(bus, bus.endpoint, **right)) as session:
            assert wait_for_connection(session)


# -- the matrix ------------------------------------------------------------------------

IDENTITIES = (
    "gateway-aurora",
    "gateway-borealis",
    "twin-aurora",
    "api",
    "operator",
    "engineer",
    "recorder",
)
READ_AND_COMMAND = {"api", "operator", "engineer"}
ALLOWED: dict[str, set[str]] = {
    "connect": set(IDENTITIES),
    "put sensors": {"gateway-aurora"},
    "get state": READ_AND_COMMAND,
    "recover states": READ_AND_COMMAND | {"recorder"},
    "what-if": READ_AND_COMMAND,
    "ack": READ_AND_COMMAND,
    "shelve": READ_AND_COMMAND,
    "inject": {"engineer"},
    "put plan": READ_AND_COMMAND,
    "put state": {"twin-aurora"},
    "serve twin queries": {"twin-aurora"},
}
CELLS = [(who, op) for op in ALLOWED for who in IDENTITIES]


def _replies(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> list:
    kwargs = {} if payload is None else {"payload": payload, "encoding": JSON}
    return list(session.get(key, timeout=timeout_s, **kwargs))


def _observing(bus: Bus, identity: str = "api") -> zenoh.Session:
    """A session of ``identity`` apart from the one under test, so that what it
    receives came through the router (a session delivers its own puts and queries to
    its own subscribers and queryables without asking the router)."""
    name = f"observer-{identity}"
    if name not in bus.sessions:
        bus.sessions[name] = zenoh.open(zenoh.Config.from_file(bus.fleet.clients[identity]))
    return bus.sessions[name]


def _observer(bus: Bus, key: str, identity: str = "api") -> tuple[list[zenoh.Sample], object]:
    """A subscriber on ``key`` in an observing session (``_observing``)."""
    session = _observing(bus, identity)
    got: list[zenoh.Sample] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append(sample)

    sub = session.declare_subscriber(key, on_sample)
    time.sleep(0.3)
    return got, sub


def _put_until(session: zenoh.Session, key: str, payload: bytes, got: list, wait_s: float) -> bool:
    """Put ``payload`` every 0.1 s until the observer has it or ``wait_s`` passes."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        session.put(key, payload, encoding=JSON)
        time.sleep(0.1)
        if any(s.payload.to_bytes() == payload for s in list(got)):
            return True
    return False


def _put_sensors(bus: Bus, who: str, session: zenoh.Session, allowed: bool) -> bool:
    key = KEYS.sensor(UNSERVED, "drum_level")
    got, sub = _observer(bus, key)
    try:
        sample = SensorSample(
            signal="drum_level", value=1.0, unit="mm", t_s=1.0, seq=0, source=f"sensors@{who}"
        )
        return _put_until(session, key, encode(sample), got, 10.0 if allowed else REFUSED_WAIT_S)
    finally:
        sub.undeclare()  # type: ignore[attr-defined]


def _put_state(bus: Bus, who: str, session: zenoh.Session, allowed: bool) -> bool:
    key = KEYS.state(UNSERVED)
    got, sub = _observer(bus, key)
    try:
        state = TwinState(t_s=1.0, model=f"forged-{who}", states={"x": {"mean": 0.0, "std": 0.0}})
        return _put_until(session, key, encode(state), got, 10.0 if allowed else REFUSED_WAIT_S)
    finally:
        sub.undeclare()  # type: ignore[attr-defined]


def _serve(bus: Bus, who: str, session: zenoh.Session, allowed: bool) -> bool:
    """``who`` declares a queryable on a twin key; does the api's query reach it?"""
    key = KEYS.alarm_list(UNSERVED)

    def answer(query: zenoh.Query) -> None:
        with query:
            query.reply(key, encode(AlarmList(t_s=0.0, alarms=[])), encoding=JSON)

    queryable = session.declare_queryable(key, answer)
    try:
        observer = _observing(bus)
        deadline = time.monotonic() + (10.0 if allowed else REFUSED_WAIT_S)
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in _replies(observer, key, None, 0.5)):
                return True
            time.sleep(0.1)
        return False
    finally:
        queryable.undeclare()


def _twin_answers(session: zenoh.Session, key: str, payload: bytes, timeout_s: float) -> list:
    """The replies that came from the twin (ok ones, or its refusals with a reason)."""
    out = []
    for reply in _replies(session, key, payload, timeout_s):
        if reply.ok is not None:
            out.append(("ok", reply.ok.payload.to_bytes()))
        else:  # the service's refusals are JSON objects; zenoh's own ("Timeout") are not
            text = reply.err.payload.to_bytes()
            try:
                if isinstance(json.loads(text), dict):
                    out.append(("err", text))
            except ValueError:
                pass
    return out


def _inject(bus: Bus, who: str, session: zenoh.Session, allowed: bool) -> bool:
    """A fault command both ways (a get, and a put that the simulator also takes): the
    query answered, and the truth of the put fault published."""
    fault_id = f"sec-{who}"
    truth_key = KEYS.truth(B1)
    got, sub = _observer(bus, truth_key, identity="engineer")
    try:
        asked = FaultCommand(
            fault_id=f"{fault_id}-get", kind="bias", target="level_a", start_s=0.0, magnitude=0.0
        )
        answered = _twin_answers(
            session, KEYS.fault(B1), encode(asked), 10.0 if allowed else REFUSED_WAIT_S
        )
        put = FaultCommand(
            fault_id=f"{fault_id}-put", kind="bias", target="level_a", start_s=0.0, magnitude=0.0
        )
        session.put(KEYS.fault(B1), encode(put), encoding=JSON)

        def truth_seen() -> bool:
            for s in list(got):
                truth = decode(s.payload.to_bytes(), FaultTruth)
                if truth.fault_id == put.fault_id:
                    return True
            return False

        truthful = wait_for(truth_seen, timeout_s=10.0 if allowed else REFUSED_WAIT_S)
        assert bool(answered) == truthful, (answered, truthful)
        return truthful
    finally:
        sub.undeclare()  # type: ignore[attr-defined]


def _put_plan(bus: Bus, who: str, session: zenoh.Session, allowed: bool) -> bool:
    """A voyage plan put on B1's plan key: does the twin hold it (asked by the api)? The
    plan expired long ago in sensor time, so no forecast of the module follows it."""
    plan = VoyagePlan(source=f"matrix-{who}", t_s=[0.0], steam_valve=[50.0], valid_until_t_s=1.0)
    observer = _observing(bus)
    deadline = time.monotonic() + (10.0 if allowed else REFUSED_WAIT_S)
    while time.monotonic() < deadline:
        session.put(KEYS.plan(B1), encode(plan), encoding=JSON)
        time.sleep(0.2)
        for kind, payload in _twin_answers(observer, KEYS.plan(B1), b"", 2.0):
            if kind == "ok" and decode(payload, VoyagePlan).source == plan.source:
                return True
    return False


def _get_state(session: zenoh.Session, allowed: bool) -> bool:
    replies = _twin_answers(session, KEYS.state(B1), b"", 10.0 if allowed else REFUSED_WAIT_S)
    states = [decode(p, TwinState) for kind, p in replies if kind == "ok"]
    return bool(states)


def _what_if(session: zenoh.Session, allowed: bool) -> bool:
    plan = WhatIfRequest(
        horizon_s=60.0, inputs={"steam_valve": {"times_s": [0.0], "values": [70.0]}}
    )
    replies = _twin_answers(
        session, KEYS.forecast(B1), encode(plan), 15.0 if allowed else REFUSED_WAIT_S
    )
    return any(kind == "ok" for kind, _ in replies)


def _recover_states(session: zenoh.Session, allowed: bool) -> bool:
    """A late recovering subscriber (services.bus.durable, as the recorder ashore) gets
    the twin's last states from its cached publisher: sensor time much older than live
    samples alone could span since it subscribed (the sensors run at speed 2)."""
    got: list[float] = []
    first: list[float] = []  # the wall time of the first state received

    def take(sample: zenoh.Sample) -> None:
        first[:] = first or [time.monotonic()]
        got.append(decode(sample.payload.to_bytes(), TwinState).t_s)

    started = time.monotonic()
    sub = declare_recovering_subscriber(session, KEYS.states(B1), take)
    # polled, up to 10 s where allowed: the cache's replay may come late on a loaded
    # machine (it failed in full runs at 3 s and at 10 s, and passed alone); the span it
    # must exceed grows with the time since the first state came, so a live stream alone
    # (2 s of sensor time a second) still cannot pass, however late the replay comes
    deadline = 10.0 if allowed else REFUSED_WAIT_S
    recovered = False
    try:
        while not recovered:
            time.sleep(0.25)
            now = time.monotonic()
            recovered = bool(got) and max(got) - min(got) > 2.0 * (now - first[0]) + 5.0
            if now - started >= deadline:
                break
    finally:
        sub.undeclare()
    return recovered


def _alarm_command(session: zenoh.Session, who: str, action: str, allowed: bool) -> bool:
    """Allowed: a command on an alarm that does not exist, so the twin's refusal (naming
    it) shows it arrived and nothing changes. Refused: the real thing on LALL_B, which
    must not arrive (test_rest_... later finds LALL_B never acknowledged nor shelved)."""
    alarm = "NOPE" if allowed else "LALL_B"
    extra = {"comment": "from the matrix", "shelve_s": 28_800.0} if action == "shelve" else {}
    command = AlarmCommand(action=action, alarm=alarm, user=f"matrix-{who}", **extra)
    replies = _twin_answers(
        session, KEYS.alarm_list(B2), encode(command), 10.0 if allowed else REFUSED_WAIT_S
    )
    if allowed and replies:
        assert replies[0][0] == "err" and b"NOPE" in replies[0][1], replies
    return bool(replies)


def _attempt(bus: Bus, who: str, op: str, allowed: bool) -> bool:
    if op == "connect":
        with zenoh.open(zenoh.Config.from_file(bus.fleet.clients[who])) as session:
            return wait_for_connection(session)
    session = bus.session(who)
    if op == "put sensors":
        return _put_sensors(bus, who, session, allowed)
    if op == "get state":
        return _get_state(session, allowed)
    if op == "recover states":
        return _recover_states(session, allowed)
    if op == "what-if":
        return _what_if(session, allowed)
    if op in ("ack", "shelve"):
        return _alarm_command(session, who, op, allowed)
    if op == "inject":
        return _inject(bus, who, session, allowed)
    if op == "put state":
        return _put_state(bus, who, session, allowed)
    if op == "put plan":
        return _put_plan(bus, who, session, allowed)
    if op == "serve twin queries":
        return _serve(bus, who, session, allowed)
    raise AssertionError(op)


@pytest.mark.parametrize(("who", "op"), CELLS, ids=[f"{w}-{o}" for w, o in CELLS])
def test_the_security_matrix(bus: Bus, who: str, op: str) -> None:
    allowed = who in ALLOWED[op]
    done = _attempt(bus, who, op, allowed)
    verdict = "refused" if allowed else "allowed"
    assert done == allowed, f"{who} {op}: {verdict}, not as configured\n{bus.twin.output()[-3000:]}"


# -- the REST key's owner --------------------------------------------------------------


def test_the_fleet_wide_alarm_list_reaches_the_twin_through_the_rules(bus: Bus) -> None:
    """``GET /alarms`` asks ``fleet/*/*/twin/alarms``, wider than the twin's vessel: the
    rules let it through, and LALL_B of b2 (transmitter B reads 300 mm low) is listed."""
    got = bus.api.client.get("/alarms", headers=AUTH)
    assert got.status_code == 200, got.text
    body = got.json()
    assert not body.get("unanswered"), body
    assert any(a["alarm"] == "LALL_B" for a in body["alarms"]), body


def test_rest_actions_are_recorded_under_the_key_owner(bus: Bus) -> None:
    client = bus.api.client
    b2 = {"boiler": "aurora/b2"}

    def low_low() -> dict[str, object] | None:
        standing = client.get("/alarms", params=b2).json().get("alarms", [])
        return next((a for a in standing if a["alarm"] == "LALL_B"), None)

    assert wait_for(lambda: low_low() is not None, 45.0), client.get("/alarms", params=b2).text
    # no refused command of the matrix reached it: never acknowledged, never shelved
    assert low_low()["state"] == "unack", low_low()  # type: ignore[index]
    note = {"user": "c.engineer", "comment": "transmitter B checked"}
    r = client.post("/alarms/aurora/b2/LALL_B/acknowledge", json=note, headers=AUTH)
    assert r.status_code == 200, r.text
    event = decode(r.content, AlarmEvent)
    assert event.user == "c.engineer via bridge" and event.previous == "unack"
    shelve = {"comment": "B being recalibrated", "shelve_s": 600}
    r = client.post("/alarms/aurora/b2/LALL_B/shelve", json=shelve, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["user"] == "bridge" and r.json()["state"] == "shelved"
    r = client.post("/alarms/aurora/b2/LALL_B/unshelve", json={"user": "bridge"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["user"] == "bridge", r.text
    journal = client.get("/alarms/history", params={**b2, "alarm": "LALL_B"})
    if journal.status_code == 200:
        users = {e.get("user") for e in journal.json()["entries"]}
        assert {"c.engineer via bridge", "bridge"} <= users, users
    long = {"user": "x" * 200, "comment": "too long with the owner"}
    r = client.post("/alarms/aurora/b2/LALL_B/acknowledge", json=long, headers=AUTH)
    assert r.status_code == 422 and r.json()["field"] == "body.user", r.text


def test_secured_services_do_not_announce_an_open_bus(bus: Bus) -> None:
    assert OPEN_BUS_NOTICE not in bus.twin.output()
    assert OPEN_BUS_NOTICE not in bus.sensors.output()
    assert OPEN_BUS_NOTICE not in bus.api.output()


# -- the open default ------------------------------------------------------------------


def test_the_embedded_default_is_open_on_loopback_only_and_says_so() -> None:
    for outside in ["tcp/0.0.0.0:7447", "tcp/[::]:7447", "tcp/10.1.2.3:7447", "tcp/zenohd:7447"]:
        with pytest.raises(ValueError, match="loopback only"):
            embedded_config(listen=[outside])
    for loopback in ["tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447"]:
        embedded_config(listen=[loopback])
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ("--boilers", "1", "--listen", ep, "--duration", "2", "--speed", "20", *QUIET)
    with BoilerTwin("sensors", *args) as sensors:
        assert sensors.wait(60.0) == 0, sensors.output()
    assert sensors.stderr.count(OPEN_BUS_NOTICE) == 1, sensors.output()
    with BoilerTwin("sensors", "--boilers", "1", "--listen", "tcp/0.0.0.0:7447") as refused:
        assert refused.wait(60.0) == 2
    assert "loopback only" in refused.output() and "Traceback" not in refused.output()


def test_secure_init_on_the_command_line(tmp_path: Path) -> None:
    where = tmp_path / "fleet"
    with BoilerTwin("secure", "init", str(where), "--vessel", "aurora") as ok:
        assert ok.wait(60.0) == 0, ok.output()
    assert (where / "clients" / "gateway-aurora.json5").is_file()
    assert stat.S_IMODE(os.stat(where / "clients").st_mode) == 0o700
    with BoilerTwin("secure", "init", str(where), "--vessel", "aurora") as again:
        assert again.wait(60.0) == 2
    assert "--force" in again.output() and "Traceback" not in again.output()


def test_a_gateway_s_cache_reaches_the_twin_through_the_rules(bus: Bus) -> None:
    """``sensors --history N``: zenoh.ext's advanced publisher keeps a cache under
    ``KEY/@adv/...`` that a late advanced subscriber queries; the replies carry the
    samples' own keys, which the rules let through from the gateway to the twin."""
    key = KEYS.sensor(UNSERVED, "drum_level")
    pub = zenoh.ext.declare_advanced_publisher(
        bus.session("gateway-aurora"),
        key,
        cache=zenoh.ext.CacheConfig(10),
        sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
        publisher_detection=True,
    )
    try:
        time.sleep(0.3)
        for i in range(5):
            pub.put(str(i))
        got: list[str] = []
        sub = zenoh.ext.declare_advanced_subscriber(
            bus.session("twin-aurora"),
            key,
            lambda s: got.append(s.payload.to_string()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        )
        try:
            assert wait_for(lambda: len(got) >= 5, timeout_s=10.0), got
            assert got[:5] == ["0", "1", "2", "3", "4"]
        finally:
            sub.undeclare()
    finally:
        pub.undeclare()


@pytest.mark.parametrize("who", ["engineer", "gateway-aurora", "api"])
def test_boiler_twin_inject_is_answered_for_the_engineer_only(bus: Bus, who: str) -> None:
    spec = f"bias:level_a,start=0,magnitude=0,boiler=b1,id=cli-{who}"
    config = str(bus.fleet.clients[who])
    with BoilerTwin("inject", spec, "--zenoh-config", config, "--timeout", "3") as inject:
        status = inject.wait(60.0)
    if who == "engineer":
        assert status == 0 and "accepted" in inject.output(), inject.output()
    else:
        assert status == 1 and "accepted" not in inject.output(), inject.output()


def test_who_an_alarm_command_acts_for() -> None:
    from api.errors import ApiError
    from api.identities import Identity
    from api.routers.alarms import acting_user

    nobody = Identity(None, None, "admin")  # open writes
    single = Identity("api_key", "bridge", "admin")  # the single key with key_owner
    named = Identity("bridge-1", "bridge", "operator")
    assert acting_user(nobody, "c.engineer") == "c.engineer"  # no owner: as before
    assert acting_user(Identity("api_key", None, "admin"), "c.engineer") == "c.engineer"
    assert acting_user(single, None) == "bridge"
    assert acting_user(single, "bridge") == "bridge"
    assert acting_user(single, "c.engineer") == "c.engineer via bridge"
    assert acting_user(named, None) == "bridge (key bridge-1)"
    assert acting_user(named, "c.engineer") == "c.engineer via bridge (key bridge-1)"
    for who, user in [(nobody, None), (single, "x" * 200), (named, "x" * 180)]:
        with pytest.raises(ApiError) as refused:
            acting_user(who, user)
        assert refused.value.status == 422 and refused.value.body.field == "body.user"
