"""zenoh sessions for the two deployments, and put/declare helpers with the project's
encoding and QoS.

Deployments (see docs/zenoh.md):

* **embedded** (``embedded_config``): peer sessions on one machine, multicast scouting
  off, each listening and/or connecting on explicit loopback endpoints. Nothing else to
  start. A peer given no ``listen`` endpoint listens nowhere (zenoh's own default would
  be every interface).
* **fleet** (``fleet_config``): client sessions of one or more zenoh routers
  (``zenohd``), from explicit router endpoints or a zenoh config file, plus targeted
  overrides. ``router_config`` makes a Python session act as a router, standing in for
  ``zenohd`` in tests.

Every payload goes out as ``application/json``; data whose loss matters (sensor samples,
alarms, fault commands and truth) with congestion control BLOCK, which is the default
of every helper here.
"""

from __future__ import annotations

import ipaddress
import json
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final, Literal, TypeVar

import zenoh

from services.bus.codec import DecodeError, Reason, decode, encode
from services.bus.schemas import BusModel

__all__ = [
    "CLIENT_CONNECT_TIMEOUT_S",
    "JSON",
    "MODES",
    "OPEN_BUS_NOTICE",
    "PROBE_TIMEOUT_S",
    "Mode",
    "announce_if_open",
    "bound_endpoints",
    "check_encoding",
    "connect_endpoints",
    "declare_json_publisher",
    "declare_sensor_publisher",
    "decode_sample",
    "embedded_config",
    "fleet_config",
    "probe",
    "publish",
    "put_json",
    "reply_json",
    "resolve_mode",
    "router_config",
    "service_config",
    "session_mode",
    "validate_endpoint",
    "wait_for_connection",
    "wait_for_subscribers",
]

JSON: Final = zenoh.Encoding.APPLICATION_JSON
"""The encoding of every payload of the project."""

T = TypeVar("T", bound=BusModel)

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|vsock|serial)/[^\s]+$")


def validate_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a zenoh locator (``tcp/127.0.0.1:7447``),
    else raise ValueError naming it."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise ValueError(
            f"bad zenoh endpoint {endpoint!r}: expected PROTOCOL/ADDRESS such as tcp/127.0.0.1:7447"
        )
    return endpoint


def _endpoints(endpoints: Sequence[str], what: str) -> list[str]:
    if isinstance(endpoints, str):
        raise TypeError(f"{what} must be a sequence of endpoints, not one string")
    return [validate_endpoint(e) for e in endpoints]


OPEN_BUS_NOTICE: Final = "zenoh: open bus, no authentication, loopback only"
"""The line a service writes on stderr, once per process, when its session is open."""
_noticed = False


def announce_if_open(config: zenoh.Config) -> bool:
    """Say on stderr (once per process) if ``config`` is open: no usrpwd user, so
    nothing authenticates it. An embedded peer says ``OPEN_BUS_NOTICE``; another open
    session (a client of a router without credentials) names where it connects. Call it
    once the session is open, so a session that fails to open leaves only its error
    line. True if open."""
    global _noticed
    if json.loads(config.get_json("transport/auth/usrpwd/user")) is not None:
        return False
    if not _noticed:
        _noticed = True
        mode = json.loads(config.get_json("mode"))
        connect = json.loads(config.get_json("connect/endpoints"))
        if mode == "peer":
            line = OPEN_BUS_NOTICE
        else:
            where = ", ".join(connect) if isinstance(connect, list) else json.dumps(connect)
            line = f"zenoh: open bus, no authentication, {mode} of {where or 'no endpoint'}"
        print(line, file=sys.stderr, flush=True)
    return True


def _loopback_only(endpoints: list[str]) -> list[str]:
    """``endpoints`` if each listens on a loopback address (127.x, ::1, localhost), else
    ValueError: an open bus, without authentication, must not be reachable from outside
    (a secured one comes from ``--zenoh-config``, see docs/zenoh.md#security)."""
    for endpoint in endpoints:
        host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
        try:
            loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ValueError(
                f"listen endpoint {endpoint!r}: an open bus (no authentication) listens on "
                "loopback only; give a secured --zenoh-config (boiler-twin secure init) to "
                "listen elsewhere"
            )
    return endpoints


def _set(config: zenoh.Config, key: str, value: object) -> None:
    # JSON is valid JSON5, which is what insert_json5 takes.
    config.insert_json5(key, json.dumps(value))


def embedded_config(
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    admin_space: bool = False,
) -> zenoh.Config:
    """A peer session of the embedded deployment: no router, no multicast scouting.

    Give one side ``listen`` (e.g. ``tcp/127.0.0.1:7447``, or port 0 for any free port:
    then ``bound_endpoints`` tells which, given ``admin_space``) and the others
    ``connect`` to it. Gossip scouting stays on, so peers connected to a common peer
    find each other. Open: no authentication, so it listens on loopback only (ValueError
    otherwise); a service says so once its session is open (``announce_if_open``).
    """
    listen_eps = _loopback_only(_endpoints(listen, "listen"))
    connect_eps = _endpoints(connect, "connect")
    config = zenoh.Config()
    _set(config, "mode", "peer")
    _set(config, "scouting/multicast/enabled", False)
    _set(config, "listen/endpoints", listen_eps)
    _set(config, "connect/endpoints", connect_eps)
    _set(config, "adminspace/enabled", admin_space)
    return config


def fleet_config(
    routers: Sequence[str] = (),
    *,
    config_file: str | Path | None = None,
    mode: Literal["client", "peer"] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> zenoh.Config:
    """A session of the fleet deployment: a client of the zenoh routers.

    Without ``config_file``: client mode (unless ``mode`` says otherwise), connecting to
    ``routers``, multicast scouting off. With ``config_file`` (zenoh's JSON5 format):
    that file as it is, with ``routers`` (if given) replacing its connect endpoints and
    ``mode`` (if given) its mode. ``overrides`` then sets any other config paths, e.g.
    ``{"adminspace/enabled": True}``; values are JSON-able Python values.
    """
    router_eps = _endpoints(routers, "routers")
    if config_file is None:
        if not router_eps:
            raise ValueError("a fleet config needs router endpoints or a zenoh config file")
        config = zenoh.Config()
        _set(config, "mode", mode or "client")
        _set(config, "scouting/multicast/enabled", False)
        _set(config, "listen/endpoints", [])
    else:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config file {str(path)!r} does not exist")
        try:
            config = zenoh.Config.from_file(path)
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config file {str(path)!r}: {exc}") from None
        if mode is not None:
            _set(config, "mode", mode)
    if router_eps:
        _set(config, "connect/endpoints", router_eps)
    for key, value in (overrides or {}).items():
        try:
            _set(config, key, value)
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh config override {key!r}: {exc}") from None
    return config


def router_config(
    *,
    listen: Sequence[str] = ("tcp/127.0.0.1:0",),
    connect: Sequence[str] = (),
    admin_space: bool = True,
) -> zenoh.Config:
    """A Python session in router mode, standing in for ``zenohd`` (tests, demos).

    It routes between its clients and peers but has no plugins (no REST, no storage).
    Listens on loopback only unless told otherwise; the admin space is on by default,
    so ``bound_endpoints`` can tell the port when listening on port 0.
    """
    listen_eps = _endpoints(listen, "listen")
    if not listen_eps:
        raise ValueError("a router needs at least one listen endpoint")
    config = zenoh.Config()
    _set(config, "mode", "router")
    _set(config, "scouting/multicast/enabled", False)
    _set(config, "listen/endpoints", listen_eps)
    _set(config, "connect/endpoints", _endpoints(connect, "connect"))
    _set(config, "adminspace/enabled", admin_space)
    return config


Mode = Literal["auto", "peer", "client"]
"""How a service joins zenoh (``--mode``): ``client`` of a router (or of a peer that
listens), ``peer``, or ``auto``: a client of a router it only connects to, else a peer."""
MODES: Final = ("auto", "peer", "client")
CLIENT_CONNECT_TIMEOUT_S: Final = 10.0
"""How long a client session made here waits, at open, for a router (or listening peer)
to answer; then ``zenoh.open`` fails with zenoh's ``Unable to connect … Timeout!``."""
PROBE_TIMEOUT_S: Final = 2.0
"""How long ``auto`` waits for something to answer at the ``connect`` endpoints."""


def _client_config(connect: Sequence[str], timeout_s: float) -> zenoh.Config:
    return fleet_config(
        connect,
        mode="client",
        overrides={"connect/timeout_ms": {"client": int(timeout_s * 1000)}},
    )


def probe(connect: Sequence[str], *, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """What answers at the ``connect`` endpoints: ``router`` or ``peer`` (from a short
    client session), or None when nothing does within ``timeout_s``."""
    try:
        with zenoh.open(_client_config(connect, timeout_s)) as session:
            return "router" if session.info.routers_zid() else "peer"
    except zenoh.ZError:
        return None


def resolve_mode(mode: Mode | None, *, connect: Sequence[str], listen: Sequence[str]) -> str:
    """``peer`` or ``client`` for ``mode`` (None: ``auto``) and the endpoints given:
    ``auto`` is a client when the service only connects (no ``listen``) and what answers
    there is a router (``probe``), else a peer (a listening peer answers, or nothing
    does within PROBE_TIMEOUT_S: the embedded layout, as before ``--mode`` existed).
    ValueError for a mode not in MODES, a client that would listen or connect nowhere."""
    mode = mode or "auto"
    if mode not in MODES:
        raise ValueError(f"bad zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
    if mode == "auto":
        return "client" if connect and not listen and probe(connect) == "router" else "peer"
    if mode == "client" and listen:
        raise ValueError("a zenoh client cannot listen: drop --listen or use --mode peer")
    if mode == "client" and not connect:
        raise ValueError("a zenoh client needs a router or peer to connect to (--connect)")
    return mode


def _configured(config: zenoh.Config, key: str) -> list[str]:
    """The endpoints at ``key`` (``listen/endpoints``) a config sets for every mode (a
    list, not zenoh's per-mode defaults), else []."""
    try:
        value = json.loads(config.get_json(key))
    except (zenoh.ZError, ValueError):
        return []
    return [str(e) for e in value] if isinstance(value, list) else []


def service_config(
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    mode: Mode | None = None,
) -> zenoh.Config:
    """The config for a service started alone (``--connect``, ``--listen``,
    ``--zenoh-config``, ``--mode`` of the CLI).

    Without a file: ``mode`` (None: ``auto``, see ``resolve_mode``: it may open a short
    session to see what answers) decides: a client of the ``connect`` endpoints
    (``fleet_config``; it waits up to CLIENT_CONNECT_TIMEOUT_S at open for one to
    answer), or an embedded peer on the endpoints given. With a file:
    the file with the endpoints given as overrides, keeping the file's own mode unless
    ``mode`` is given (``auto`` then resolves from the listen endpoints given or the
    file's)."""
    if config_file is None:
        if resolve_mode(mode, connect=connect, listen=listen) == "peer":
            return embedded_config(listen=listen, connect=connect)
        return _client_config(connect, CLIENT_CONNECT_TIMEOUT_S)
    overrides: dict[str, object] = {}
    if listen:
        overrides["listen/endpoints"] = _endpoints(listen, "listen")
    config = fleet_config(connect, config_file=config_file, overrides=overrides)
    if mode is not None:
        if mode not in MODES:
            raise ValueError(f"bad zenoh mode {mode!r}: expected one of {', '.join(MODES)}")
        listens = list(listen) or _configured(config, "listen/endpoints")
        _set(config, "mode", ("peer" if listens else "client") if mode == "auto" else mode)
    return config


def connect_endpoints(config: zenoh.Config) -> list[str]:
    """The endpoints a config connects to (for every mode), else []."""
    return _configured(config, "connect/endpoints")


def session_mode(config: zenoh.Config) -> str:
    """The mode a config asks for (``peer``, ``client``, ``router``)."""
    try:
        return str(json.loads(config.get_json("mode")))
    except (zenoh.ZError, ValueError):
        return "peer"  # zenoh's default


# -- finding out about a session ------------------------------------------------------


def bound_endpoints(session: zenoh.Session, *, timeout_s: float = 2.0) -> list[str]:
    """The endpoints this session actually listens on (resolving port 0).

    Needs the session's admin space enabled (``admin_space=True``); raises RuntimeError
    if it does not answer.
    """
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        sample = reply.ok
        if sample is None:
            continue
        try:
            info = json.loads(sample.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict) and isinstance(info.get("locators"), list):
            return [str(loc) for loc in info["locators"]]
    raise RuntimeError("the session's admin space did not answer: open it with admin_space=True")


def wait_for_connection(session: zenoh.Session, *, timeout_s: float = 5.0) -> bool:
    """Wait until the session is connected to at least one peer or router."""
    deadline = time.monotonic() + timeout_s
    while True:
        info = session.info
        if info.peers_zid() or info.routers_zid():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)


def wait_for_subscribers(publisher: zenoh.Publisher, *, timeout_s: float = 5.0) -> bool:
    """Wait until a subscriber matching the publisher's key is known, so that the first
    samples are not put before anyone can receive them.

    Through a router under CPU load, samples put right after this returned True were
    still seen lost here (the subscriber is known before the route to it is complete):
    where the very first samples matter, confirm delivery (the tests put probe samples
    until one arrives) or use zenoh.ext's advanced publisher and subscriber."""
    deadline = time.monotonic() + timeout_s
    while not publisher.matching_status:
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


# -- putting and declaring ------------------------------------------------------------


def declare_json_publisher(
    session: zenoh.Session,
    key: str,
    *,
    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    priority: zenoh.Priority = zenoh.Priority.DATA,
) -> zenoh.Publisher:
    """A publisher of JSON messages on ``key`` (BLOCK unless told otherwise)."""
    return session.declare_publisher(
        key, encoding=JSON, congestion_control=congestion_control, priority=priority
    )


def declare_sensor_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for sensor data: JSON, congestion control BLOCK, so none is dropped."""
    return declare_json_publisher(session, key, congestion_control=zenoh.CongestionControl.BLOCK)


def publish(publisher: zenoh.Publisher, message: BusModel) -> None:
    """Put one message through a publisher declared here."""
    publisher.put(encode(message), encoding=JSON)


def put_json(
    session: zenoh.Session,
    key: str,
    message: BusModel,
    *,
    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    priority: zenoh.Priority = zenoh.Priority.DATA,
) -> None:
    """Put one message on ``key`` without declaring a publisher."""
    session.put(
        key,
        encode(message),
        encoding=JSON,
        congestion_control=congestion_control,
        priority=priority,
    )


def reply_json(query: zenoh.Query, key: str, message: BusModel) -> None:
    """Answer a query with one message (e.g. the latest twin state)."""
    query.reply(key, encode(message), encoding=JSON)


def check_encoding(encoding: zenoh.Encoding | str | None) -> None:
    """DecodeError (``wrong_encoding``) unless the encoding is application/json (a schema
    suffix such as ``application/json;x`` is allowed). None, as a get without an
    encoding carries, counts as zenoh's default ``zenoh/bytes``: wrong."""
    text = "zenoh/bytes" if encoding is None else str(encoding)
    if text.split(";", 1)[0] != str(JSON):
        raise DecodeError(Reason.WRONG_ENCODING, f"encoding {text!r} is not {JSON!s}", "encoding")


def decode_sample(sample: zenoh.Sample, expected_type: type[T]) -> T:
    """Decode a received sample: its encoding must be application/json
    (``check_encoding``), then ``codec.decode`` applies."""
    check_encoding(sample.encoding)
    return decode(sample.payload.to_bytes(), expected_type)
