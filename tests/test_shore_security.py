"""The vessel-to-shore link secured (``boiler-twin secure init --shore``), over real zenoh
on 127.0.0.1: a vessel router and a shore router, each a Python router in its own process
with its generated config, linked over mutual TLS through a TCP link the test can cut
(tests/link.py), the shore router authenticated aboard as ``shore-link``.

What crosses: states, forecasts and alarm events to shore (and a cut loses none of them),
queries of the shore's commanding identities to the vessel. What does not: a router
without the link's certificate and password (neither joins), the gateway's credentials
ashore, and any put from shore onto the vessel, even through a shore router that lets
anyone in. What the vessel cannot check, and trusts the shore router for: which shore
client a query came from (zenoh's access control sees the router that forwarded it)."""

from __future__ import annotations

import json
import stat
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from services.bus import BoilerId, KeySpace, SensorSample, decode, encode
from services.bus.router import RouterProcess
from services.bus.schemas import AlarmList, TwinState
from services.bus.security import (
    LINK_USER,
    SHORE_IDENTITIES,
    SecureFleet,
    Shore,
    ShoreFleet,
    generate,
)
from services.bus.zenoh_config import JSON, wait_for_connection
from tests.link import Link
from tests.processes import free_port
from tests.test_ship_to_shore import Topology, run_link_cut
from tests.zenoh_helpers import wait_until

pytestmark = pytest.mark.timeout(300)

KEYS = KeySpace()
UNSERVED = BoilerId("aurora", "b9")
"""A boiler no twin serves: what reaches its keys came from the test."""
REFUSED_WAIT_S = 1.5
"""How long a refused operation or connection is watched for an effect."""
CUT_S = 5.0
"""Wall seconds the secured link stays cut (the open one's test: 10 s; bench/shore.py: 60)."""


@dataclass
class Secured:
    """A generated fleet with a shore router, and the cuttable link between the routers."""

    fleet: SecureFleet
    shore: ShoreFleet
    link: Link
    vessel_endpoint: str  # where the vessel's clients connect
    link_endpoint: str  # the vessel router's link listener (mutual TLS), not through `link`
    shore_endpoint: str

    def password(self, user: str, *, ashore: bool = False) -> str:
        path = self.shore.credentials if ashore else self.fleet.credentials
        for line in path.read_text().splitlines():
            name, _, password = line.partition(":")
            if name == user:
                return password
        raise KeyError(user)

    def routers(self) -> tuple[RouterProcess, RouterProcess]:
        vessel = RouterProcess("--config", str(self.fleet.router_config))
        try:
            return vessel, RouterProcess("--config", str(self.shore.router_config))
        except BaseException:
            vessel.close()
            raise


def secure(where: Path) -> Secured:
    vessel_port, link_port, shore_port = free_port(), free_port(), free_port()
    link = Link(link_port)
    vessel = f"tls/127.0.0.1:{vessel_port}"
    shore = f"tls/127.0.0.1:{shore_port}"
    fleet = generate(
        where,
        vessels=["aurora"],
        listen=[vessel],
        routers=[vessel],
        shore=Shore(
            link_listen=[f"tls/127.0.0.1:{link_port}"],
            link=[f"tls/127.0.0.1:{link.port}"],  # through the cuttable link
            listen=[shore],
            routers=[shore],
        ),
    )
    assert fleet.shore is not None
    return Secured(fleet, fleet.shore, link, vessel, f"tls/127.0.0.1:{link_port}", shore)


def topology_of(s: Secured) -> Topology:
    """The routers of ``s`` started, and each service's generated client config: the
    twin, the gateway and a recorder aboard, a recorder and the API ashore."""
    vessel, shore = s.routers()
    clients, ashore = s.fleet.clients, s.shore.clients
    aboard = {"twin": "twin-aurora", "sensors": "gateway-aurora", "recorder": "recorder"}
    return Topology(
        vessel,
        shore,
        s.link,
        {role: clients[name] for role, name in aboard.items()},
        {"recorder": ashore["recorder"], "api": ashore["api"]},
    )


def secured_topology(where: Path) -> Topology:
    """A secured fleet generated in ``where`` and its routers started (bench/shore.py
    --secured)."""
    return topology_of(secure(where / "fleet"))


def _session(config: Path, *, connect: str | None = None) -> zenoh.Session:
    c = zenoh.Config.from_file(str(config))
    if connect is not None:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(c)


# -- the files ------------------------------------------------------------------------


def _doc(path: Path) -> dict:
    return json.loads(
        "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("//"))
    )


def test_the_shore_router_s_files(tmp_path: Path) -> None:
    fleet = generate(tmp_path, vessels=["aurora"], shore=Shore())
    shore = fleet.shore
    assert shore is not None
    for path in [shore.router_config, shore.credentials, *shore.clients.values()]:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path  # the config holds a password
    assert sorted(shore.clients) == sorted(SHORE_IDENTITIES)
    users = [ln.split(":")[0] for ln in shore.credentials.read_text().splitlines()]
    assert sorted(users) == sorted(SHORE_IDENTITIES)  # no gateway, no twin ashore
    assert LINK_USER in fleet.credentials.read_text()
    vessel, ashore = _doc(fleet.router_config), _doc(shore.router_config)
    assert "tls/127.0.0.1:7448#enable_mtls=true" in vessel["listen"]["endpoints"]
    assert ashore["connect"]["endpoints"] == ["tls/localhost:7448#enable_mtls=true"]
    assert ashore["transport"]["auth"]["usrpwd"]["user"] == LINK_USER
    # aboard, the link may ask and subscribe, never put, serve or inject; no sensor crosses
    acl = vessel["access_control"]
    link_rules = [r for r in acl["rules"] if r["id"].startswith(f"{LINK_USER}:")]
    assert link_rules
    for rule in link_rules:
        assert not (rule["flows"] == ["ingress"] and set(rule["messages"]) & {"put", "delete"})
        assert "declare_queryable" not in rule["messages"] or rule["flows"] == ["egress"]
        assert not any("/sensor/" in k or "/sim/" in k for k in rule["key_exprs"]), rule
    # ashore, the vessel router may put its own vessel's keys only
    puts = [r for r in ashore["access_control"]["rules"] if r["id"] == "vessel-link:ingress:put"]
    assert puts and all(k.startswith("fleet/aurora/") for k in puts[0]["key_exprs"])
    with pytest.raises(ValueError, match="shore link"):
        generate(tmp_path / "x", vessels=["aurora"], shore=Shore(link=["tcp/localhost:7448"]))


# -- the voyage through the secured link ------------------------------------------------


def test_a_cut_secured_link_loses_nothing_and_an_operator_ashore_lists_the_vessel_s_alarms(
    tmp_path: Path,
) -> None:
    s = secure(tmp_path / "fleet")
    topology = topology_of(s)
    clients, ashore = s.fleet.clients, s.shore.clients

    def operator_ashore(_: Topology) -> None:
        with _session(ashore["operator"]) as operator:
            assert wait_for_connection(operator)
            replies = list(operator.get(KEYS.alarm_list(BoilerId("aurora", "b2")), timeout=10.0))
            ok = [r.ok for r in replies if r.ok is not None]
            assert ok, [r.err.payload.to_string() for r in replies if r.err is not None]
            decode(ok[0].payload.to_bytes(), AlarmList)
        # the gateway's credentials are the vessel's: the shore router does not know them
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _session(clients["gateway-aurora"], connect=s.shore_endpoint)

    figures = run_link_cut(tmp_path, CUT_S, topology=topology, after_heal=operator_ashore)
    print("\n" + ", ".join(f"{k} {v:.2f}" for k, v in figures.items()))


# -- who may join as a router -----------------------------------------------------------


@pytest.fixture(scope="module")
def linked(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secured]:
    s = secure(tmp_path_factory.mktemp("linked") / "fleet")
    vessel, shore = s.routers()
    try:
        assert wait_until(lambda: s.link.connections >= 1, 20.0), "the shore router never linked"
        yield s
    finally:
        shore.close()
        vessel.close()
        s.link.close()


def _router_config(
    s: Secured, endpoint: str, *, cert: Path | None, user: str | None, password: str | None
) -> zenoh.Config:
    """A router session of the test's, listening nowhere, that connects to ``endpoint``
    with the given certificate (the key beside it) and usrpwd credentials, trusting the
    fleet's CA (public: ``ca.pem``)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5(
        "transport/link/tls/root_ca_certificate", json.dumps(str(s.fleet.directory / "ca.pem"))
    )
    if cert is not None:
        endpoint += "#enable_mtls=true"
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(cert)))
        key = cert.with_name("router-key.pem")
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(key)))
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if user is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(password or ""))
    return c


JOINS = {
    "the link's certificate and password": ("link", "shore", LINK_USER, "right", True),
    "no certificate": ("link", None, LINK_USER, "right", False),
    "another fleet's certificate": ("link", "other", LINK_USER, "right", False),
    "no password": ("link", "shore", None, None, False),
    "a wrong password": ("link", "shore", LINK_USER, "wrong", False),
    "nothing, at the vessel's client endpoint": ("vessel", None, None, None, False),
    "the link's password, at the shore router": ("shore", None, LINK_USER, "right", False),
    # zenoh checks who connects, not in which mode: a client's password (with a
    # certificate of the fleet, at the link) joins as a router with that client's rights
    # (the access control's subject is the username's), not the link's
    "a client's password, at the link": ("link", "shore", "api", "api", True),
}
"""case: (where it connects, whose certificate, usrpwd user, whose password, joins)."""


@pytest.mark.parametrize("case", list(JOINS))
def test_only_the_link_s_certificate_and_password_join_as_the_link(
    linked: Secured, case: str
) -> None:
    where, cert_of, user, password_of, joins = JOINS[case]
    endpoints = {
        "link": linked.link_endpoint,
        "vessel": linked.vessel_endpoint,
        "shore": linked.shore_endpoint,
    }
    cert = None
    if cert_of == "shore":
        cert = linked.shore.router_config.with_name("router.pem")
    elif cert_of == "other":
        other = generate(
            linked.fleet.directory.parent / "other", vessels=["x"], shore=Shore(), force=True
        )
        assert other.shore is not None
        cert = other.shore.router_config.with_name("router.pem")
    password = {
        "right": linked.password(LINK_USER),
        "wrong": "not-" + linked.password(LINK_USER),
        "api": linked.password("api"),
        None: None,
    }[password_of]
    config = _router_config(linked, endpoints[where], cert=cert, user=user, password=password)
    with zenoh.open(config) as router:
        joined = wait_until(
            lambda: bool(router.info.routers_zid()), 10.0 if joins else REFUSED_WAIT_S
        )
    assert joined == joins, case


# -- what the vessel does not take from shore, whatever the shore router lets in ---------------


@pytest.fixture(scope="module")
def open_shore(linked: Secured, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A second shore router with the link's certificate and password but no access
    control, and one password for all (a shore router misconfigured or taken over): the
    endpoint of its plain TCP listener. (A router that has a usrpwd user of its own
    refuses sessions without credentials: ``_anyone`` gives the one it knows.)"""
    where = tmp_path_factory.mktemp("open-shore")
    (where / "anyone.txt").write_text("anyone:anything\n")
    doc = _doc(linked.shore.router_config)
    del doc["access_control"]
    doc["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(where / "anyone.txt")
    doc["transport"]["link"]["protocols"] = ["tls", "tcp"]
    doc["listen"]["endpoints"] = [f"tcp/127.0.0.1:{free_port()}"]
    doc["connect"]["endpoints"] = [linked.link_endpoint + "#enable_mtls=true"]
    path = where / "router.json5"
    path.write_text(json.dumps(doc))
    with RouterProcess("--config", str(path)) as router:
        yield router.endpoint


def _anyone(endpoint: str) -> zenoh.Session:
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/auth/usrpwd/user", '"anyone"')
    c.insert_json5("transport/auth/usrpwd/password", '"anything"')
    session = zenoh.open(c)
    assert wait_for_connection(session)
    return session


def _arrives(
    observer: zenoh.Session, key: str, put: zenoh.Session, payload: bytes, wait_s: float
) -> bool:
    """Does ``payload``, put on ``key`` by ``put`` every 0.1 s, reach a subscriber of
    ``observer`` within ``wait_s``?"""
    got: list[bytes] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append(sample.payload.to_bytes())

    sub = observer.declare_subscriber(key, on_sample)
    try:
        time.sleep(0.3)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            put.put(key, payload, encoding=JSON)
            time.sleep(0.1)
            with lock:
                if payload in got:
                    return True
        return False
    finally:
        sub.undeclare()  # type: ignore[attr-defined]


def test_nothing_put_ashore_reaches_the_vessel_even_through_an_open_shore_router(
    linked: Secured, open_shore: str
) -> None:
    clients = linked.fleet.clients
    with (
        _session(clients["twin-aurora"]) as twin,
        _session(clients["gateway-aurora"]) as gateway,
        _session(clients["api"]) as api,
        _anyone(open_shore) as anyone,
    ):
        key = KEYS.sensor(UNSERVED, "drum_level")
        sample = SensorSample(
            signal="drum_level", value=1.0, unit="mm", t_s=1.0, seq=0, source="ashore"
        )
        # the path works aboard: the gateway's sample reaches the twin ...
        assert _arrives(twin, key, gateway, encode(sample), 10.0)
        # ... and none put ashore does, nor a forged state
        assert not _arrives(twin, key, anyone, encode(sample), REFUSED_WAIT_S)
        state = TwinState(t_s=1.0, model="forged", states={"x": {"mean": 0.0, "std": 0.0}})
        assert not _arrives(api, KEYS.state(UNSERVED), anyone, encode(state), REFUSED_WAIT_S)


def test_the_vessel_trusts_the_shore_router_for_who_may_command_its_alarms(
    linked: Secured, open_shore: str
) -> None:
    """The vessel sees every query from shore as the link's: through a shore router that
    checks nobody, anyone ashore reaches the twin's alarm commands (docs/zenoh.md, the
    trust boundary). The fault injection stays aboard."""
    clients = linked.fleet.clients
    alarms, fault = KEYS.alarm_list(UNSERVED), KEYS.fault(UNSERVED)
    reply = encode(AlarmList(t_s=0.0, alarms=[]))
    with (
        _session(clients["twin-aurora"]) as twin,
        _session(clients["gateway-aurora"]) as simulator,
        _anyone(open_shore) as anyone,
    ):
        served = twin.declare_queryable(alarms, lambda q: q.reply(alarms, reply, encoding=JSON))
        faults = simulator.declare_queryable(fault, lambda q: q.reply(fault, b"{}", encoding=JSON))
        try:

            def answered(key: str) -> bool:
                return any(r.ok is not None for r in anyone.get(key, timeout=0.5))

            assert wait_until(lambda: answered(alarms), 10.0, step_s=0.1)
            assert not wait_until(lambda: answered(fault), REFUSED_WAIT_S, step_s=0.1)
        finally:
            served.undeclare()
            faults.undeclare()
