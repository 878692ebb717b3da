"""zenoh configs and real sessions on loopback: two processes peer to peer, and clients
through a Python router standing in for zenohd. Everything binds to 127.0.0.1."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from services.bus import (
    BoilerId,
    DecodeError,
    KeySpace,
    Reason,
    RejectCounter,
    SensorSample,
    TwinState,
    encode,
)
from services.bus.schemas import Estimate
from services.bus.zenoh_config import (
    CLIENT_CONNECT_TIMEOUT_S,
    JSON,
    bound_endpoints,
    connect_endpoints,
    declare_json_publisher,
    declare_sensor_publisher,
    decode_sample,
    embedded_config,
    fleet_config,
    probe,
    publish,
    put_json,
    reply_json,
    router_config,
    service_config,
    session_mode,
    validate_endpoint,
    wait_for_connection,
    wait_for_subscribers,
)
from tests.processes import free_port
from tests.zenoh_helpers import PROBE_SIGNAL, Child, wait_until

KEYS = KeySpace()
BOILER = BoilerId("aurora", "aux1")
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


def get(config: zenoh.Config, path: str) -> Any:
    return json.loads(config.get_json(path))


def sample(signal: str, seq: int) -> SensorSample:
    return SensorSample(signal=signal, value=0.5 * seq, unit="mm", t_s=0.01 * seq, seq=seq)


def probe_until(publisher: zenoh.Publisher, received: Any, timeout_s: float = 5.0) -> None:
    """Put probe samples until the subscriber has one: then the route from this
    publisher to it exists (a known subscriber alone does not prove that, through a
    router under load), and no real sample will be put before it can arrive."""
    seq = 0

    def probed() -> bool:
        nonlocal seq
        if received():
            return True
        publish(publisher, sample(PROBE_SIGNAL, seq))
        seq += 1
        return False

    assert wait_until(probed, timeout_s, step_s=0.05), "no probe reached the subscriber"


# -- configs --------------------------------------------------------------------------


def test_embedded_config() -> None:
    config = embedded_config(listen=["tcp/127.0.0.1:7447"], connect=["tcp/127.0.0.1:7448"])
    assert get(config, "mode") == "peer"
    assert get(config, "scouting/multicast/enabled") is False
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7448"]
    assert get(config, "adminspace/enabled") is False


def test_embedded_peer_without_listen_listens_nowhere() -> None:
    # zenoh's own peer default would listen on tcp/[::]:0, every interface
    assert get(embedded_config(connect=["tcp/127.0.0.1:7447"]), "listen/endpoints") == []


def test_endpoints_are_validated() -> None:
    assert validate_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"
    for bad in ["127.0.0.1:7447", "tcp/", "http://x", "tcp/127.0.0.1: 7447", ""]:
        with pytest.raises(ValueError, match="bad zenoh endpoint"):
            validate_endpoint(bad)
    with pytest.raises(ValueError, match="bad zenoh endpoint"):
        embedded_config(listen=["localhost:7447"])
    with pytest.raises(TypeError):
        embedded_config(connect="tcp/127.0.0.1:7447")


def test_fleet_config_from_routers() -> None:
    config = fleet_config(["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"])
    assert get(config, "mode") == "client"
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"]
    assert get(config, "scouting/multicast/enabled") is False
    with pytest.raises(ValueError, match="router endpoints or a zenoh config file"):
        fleet_config([])


def test_fleet_config_from_file_with_overrides(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        """{
          // as an operator would write it
          mode: "client",
          connect: { endpoints: ["tcp/127.0.0.1:1"] },
          scouting: { multicast: { enabled: false } },
          timestamping: { enabled: { client: true } },
        }"""
    )
    config = fleet_config(config_file=path)
    assert get(config, "mode") == "client"
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:1"]
    config = fleet_config(
        ["tcp/127.0.0.1:7447"],
        config_file=path,
        mode="peer",
        overrides={"adminspace/enabled": True, "listen/endpoints": ["tcp/127.0.0.1:0"]},
    )
    assert get(config, "mode") == "peer"
    assert get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert get(config, "adminspace/enabled") is True
    assert get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(config, "timestamping/enabled") == {"client": True}
    with pytest.raises(ValueError, match="does not exist"):
        fleet_config(config_file=tmp_path / "missing.json5")
    broken = tmp_path / "broken.json5"
    broken.write_text("{ mode: ")
    with pytest.raises(ValueError, match=r"broken\.json5"):
        fleet_config(config_file=broken)
    with pytest.raises(ValueError, match="override 'no/such/key'"):
        fleet_config(["tcp/127.0.0.1:7447"], overrides={"no/such/key": 1})


def test_router_and_service_configs(tmp_path: Path) -> None:
    config = router_config()
    assert get(config, "mode") == "router"
    assert get(config, "listen/endpoints") == [LOOPBACK_ANY_PORT]
    assert get(config, "adminspace/enabled") is True
    with pytest.raises(ValueError, match="listen endpoint"):
        router_config(listen=[])
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] } }')
    client = service_config(config_file=path, connect=["tcp/127.0.0.1:9"], listen=[])
    assert get(client, "mode") == "client"
    assert get(client, "connect/endpoints") == ["tcp/127.0.0.1:9"]


def test_the_mode_auto_is_a_client_of_a_router_else_a_peer(tmp_path: Path) -> None:
    with zenoh.open(router_config()) as router:
        (ep,) = bound_endpoints(router)
        client = service_config(connect=[ep])
        assert probe([ep]) == "router"
    assert get(client, "mode") == "client" and session_mode(client) == "client"
    assert get(client, "connect/endpoints") == [ep] and connect_endpoints(client) == [ep]
    assert get(client, "listen/endpoints") == []
    assert get(client, "connect/timeout_ms")["client"] == CLIENT_CONNECT_TIMEOUT_S * 1000
    with zenoh.open(embedded_config(listen=[LOOPBACK_ANY_PORT], admin_space=True)) as peer:
        (ep,) = bound_endpoints(peer)
        assert probe([ep]) == "peer"
        assert get(service_config(connect=[ep]), "mode") == "peer"  # the embedded layout
    other = f"tcp/127.0.0.1:{free_port()}"
    assert probe([other], timeout_s=0.3) is None
    assert get(service_config(connect=[other]), "mode") == "peer"  # nothing answers (yet)
    assert get(service_config(connect=[other], mode="client"), "mode") == "client"
    peer = service_config(connect=[ep], listen=[other])
    assert get(peer, "mode") == "peer" and get(peer, "listen/endpoints") == [other]
    assert get(service_config(connect=[ep], mode="peer"), "mode") == "peer"
    lonely = service_config()
    assert get(lonely, "mode") == "peer" and get(lonely, "listen/endpoints") == []
    with pytest.raises(ValueError, match="cannot listen"):
        service_config(connect=[ep], listen=[other], mode="client")
    with pytest.raises(ValueError, match="needs a router or peer to connect to"):
        service_config(mode="client")
    with pytest.raises(ValueError, match="bad zenoh mode 'router'"):
        service_config(connect=[ep], mode="router")  # type: ignore[arg-type]
    # a config file keeps its own mode, unless one is given
    path = tmp_path / "zenoh.json5"
    path.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:0"] } }')
    assert get(service_config(config_file=path, connect=[ep]), "mode") == "peer"
    assert get(service_config(config_file=path, connect=[ep], mode="client"), "mode") == "client"
    assert get(service_config(config_file=path, connect=[ep], mode="auto"), "mode") == "peer"
    path.write_text('{ mode: "peer" }')
    assert get(service_config(config_file=path, connect=[ep], mode="auto"), "mode") == "client"


def test_a_client_waits_for_its_router_at_open() -> None:
    """A client whose router comes up within CLIENT_CONNECT_TIMEOUT_S opens once it is
    up (zenoh's own default for a client would fail at once)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    routers: list[zenoh.Session] = []
    later = threading.Timer(
        1.0, lambda: routers.append(zenoh.open(router_config(listen=[endpoint])))
    )
    later.start()
    started = time.monotonic()
    try:
        with zenoh.open(service_config(connect=[endpoint], mode="client")) as session:
            assert time.monotonic() - started >= 0.9
            assert session.info.routers_zid()
    finally:
        later.join()
        for router in routers:
            router.close()


def test_bound_endpoints_needs_the_admin_space() -> None:
    with zenoh.open(embedded_config(listen=[LOOPBACK_ANY_PORT], admin_space=True)) as session:
        (endpoint,) = bound_endpoints(session)
        assert endpoint.startswith("tcp/127.0.0.1:")
        assert int(endpoint.rsplit(":", 1)[1]) > 0
    with (
        zenoh.open(embedded_config(listen=[LOOPBACK_ANY_PORT])) as session,
        pytest.raises(RuntimeError, match="admin space"),
    ):
        bound_endpoints(session, timeout_s=0.3)


# -- two processes, peer to peer ------------------------------------------------------

SIGNALS = ("drum_level", "drum_pressure")
PER_SIGNAL = 1000


@pytest.mark.timeout(30)
def test_peer_to_peer_between_two_processes_loses_nothing() -> None:
    with Child("subscribe", LOOPBACK_ANY_PORT, str(PER_SIGNAL * len(SIGNALS)), "8") as child:
        endpoint = child.expect("READY", timeout_s=5.0)
        assert endpoint.startswith("tcp/127.0.0.1:")
        with zenoh.open(embedded_config(connect=[endpoint])) as session:
            assert wait_for_connection(session, timeout_s=5.0)
            publishers = {
                s: declare_sensor_publisher(session, KEYS.sensor(BOILER, s)) for s in SIGNALS
            }
            first = publishers[SIGNALS[0]]
            assert first.congestion_control == zenoh.CongestionControl.BLOCK
            assert first.encoding == JSON
            assert wait_for_subscribers(first, timeout_s=5.0)
            probe_until(first, lambda: child.has_line("PROBED"))

            # rejects first: one of each kind the subscriber must count
            key = KEYS.sensor(BOILER, SIGNALS[0])
            session.put(key, b"{", encoding=JSON)
            session.put(key, b"\xff\xfe", encoding=JSON)
            bad_unit = json.loads(encode(sample(SIGNALS[0], 0)))
            bad_unit["unit"] = "furlong"
            session.put(key, json.dumps(bad_unit).encode(), encoding=JSON)
            session.put(key, encode(sample(SIGNALS[0], 0)), encoding=zenoh.Encoding.TEXT_PLAIN)

            for seq in range(PER_SIGNAL):
                for signal in SIGNALS:
                    publish(publishers[signal], sample(signal, seq))
            result = json.loads(child.expect("RESULT", timeout_s=10.0))

    assert result["rejects"] == {
        "invalid_json": 1,
        "invalid_utf8": 1,
        "unknown_unit": 1,
        "wrong_encoding": 1,
    }
    assert result["mismatched"] == 0
    for signal in SIGNALS:  # every sample, in order, none lost
        assert result["received"][signal] == list(range(PER_SIGNAL))
    assert child.proc.returncode == 0


# -- clients through a router ---------------------------------------------------------


@pytest.mark.timeout(30)
def test_router_deployment_two_clients(tmp_path: Path) -> None:
    n = 500
    with Child("router", LOOPBACK_ANY_PORT) as router:
        endpoint = router.expect("READY", timeout_s=5.0)
        config_file = tmp_path / "client.json5"
        config_file.write_text(
            json.dumps(
                {
                    "mode": "client",
                    "connect": {"endpoints": [endpoint]},
                    "scouting": {"multicast": {"enabled": False}},
                }
            )
        )
        twin_config = fleet_config([endpoint])
        sensors_config = fleet_config(config_file=config_file)
        with zenoh.open(twin_config) as twin, zenoh.open(sensors_config) as sensors:
            assert twin.info.routers_zid() and sensors.info.routers_zid()
            assert not twin.info.peers_zid()  # clients meet only through the router

            # the twin: subscribes to sensors, serves its state, declares itself alive
            got: list[SensorSample] = []
            rejects = RejectCounter()
            probed, done = threading.Event(), threading.Event()
            state = TwinState(t_s=5.0, model="seed", states={"phi_k": Estimate(mean=0.2, std=0.01)})

            def on_sample(s: zenoh.Sample) -> None:
                try:
                    message = decode_sample(s, SensorSample)
                except DecodeError as exc:
                    rejects.record(exc)
                    return
                if message.signal == PROBE_SIGNAL:
                    probed.set()
                    return
                got.append(message)
                if len(got) == n:
                    done.set()

            def on_query(query: zenoh.Query) -> None:
                reply_json(query, KEYS.state(BOILER), state)

            with (
                twin.declare_subscriber(KEYS.sensors(), on_sample),
                twin.declare_queryable(KEYS.states(), on_query),
                twin.liveliness().declare_token(KEYS.alive(BOILER)),
            ):
                # the sensors: publish through the router
                publisher = declare_json_publisher(sensors, KEYS.sensor(BOILER, "drum_level"))
                assert wait_for_subscribers(publisher, timeout_s=5.0)
                probe_until(publisher, probed.is_set)
                for seq in range(n):
                    publish(publisher, sample("drum_level", seq))
                put_json(sensors, KEYS.sensor(BOILER, "drum_level"), state)  # wrong schema
                assert done.wait(5.0)
                assert [m.seq for m in got] == list(range(n))
                assert wait_until(lambda: rejects.total == 1, 2.0)
                assert rejects.snapshot() == {Reason.SCHEMA_MISMATCH.value: 1}

                # the latest state, queried through the router
                replies: list[TwinState] = []

                def query_state() -> bool:
                    for reply in sensors.get(KEYS.state(BOILER), timeout=0.5):
                        if reply.ok is not None:
                            replies.append(decode_sample(reply.ok, TwinState))
                    return bool(replies)

                assert wait_until(query_state, 5.0)
                assert replies[0] == state

                # the twin's liveliness token, seen through the router
                def alive() -> list[str]:
                    tokens = sensors.liveliness().get(KEYS.alives(), timeout=0.5)
                    return [str(r.ok.key_expr) for r in tokens if r.ok is not None]

                assert wait_until(lambda: alive() == [KEYS.alive(BOILER)], 5.0)
