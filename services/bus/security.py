"""A secured fleet bus: zenoh's own authentication, TLS and access control, generated.

``generate(directory, vessels=...)`` writes, for one fleet:

* ``ca.pem``: a certificate authority made for this fleet (its private key is not kept:
  to rotate, generate again), ``router.pem`` / ``router-key.pem``: the router's TLS
  certificate, signed by it, for the names given (``hosts``);
* ``credentials.txt``: zenoh's usrpwd dictionary, one ``user:password`` line per
  identity (0600);
* ``router.json5``: the router's config: TLS listen endpoints only (``transport/link/
  protocols: ["tls"]``), usrpwd authentication against the dictionary, the admin space
  off, and ``access_control`` with ``default_permission: "deny"`` and one policy per
  identity;
* ``clients/<identity>.json5``: one client config per identity (user, password, the CA
  to verify the router), 0600, for a service's ``--zenoh-config``.

Identities (docs/zenoh.md#security) and what the router lets each do, ``P`` the prefix:

* ``gateway-<vessel>``: put ``P/<vessel>/*/sensor/*`` and ``.../batch/sensor``, declare
  its liveliness tokens ``.../sensor/alive``; as the simulator (``simulator=True``) also
  answer the vessel's ``sim/fault`` and ``sim/truth`` queries and put ``sim/truth``.
* ``twin-<vessel>``: subscribe to its vessel's sensors and gateways' tokens; put its
  states, forecasts and alarm events, declare its queryables (``.../twin/*``) and tokens;
  take its vessel's voyage plans (subscribe and answer ``.../plan/demand``), never put one.
* ``api``, ``operator``: subscribe to every state, forecast, alarm event and sensor of the
  fleet and its liveliness tokens; query the twins (latest, what-if, alarm lists and
  alarm commands); put, delete and query the boilers' voyage plans (``.../plan/demand``).
* ``engineer``: what ``operator`` may, and inject faults (query or put ``sim/fault``).

Everything else is refused by the router: a session without credentials, or with a wrong
password, is not let in; a refused put or query is dropped there, unanswered.

With ``shore=Shore(...)`` (``secure init --shore``), also a shore router in ``shore/``
(``router.json5``, 0600 as it holds the link's password; its certificate; its own
dictionary and client configs for ``SHORE_IDENTITIES``) that connects to the vessel
router's link endpoint over mutual TLS and authenticates there as ``LINK_USER``. Each
side's access control lets across only what should cross (``_link_aboard``,
``_link_ashore``): to shore the twins' states, forecasts, alarm events, caches and
tokens; to the vessel the shore clients' subscriptions and queries, no put. The vessel
router sees every query from shore as the link's, so it trusts the shore router's rules
for which shore client may command an alarm (docs/zenoh.md#ship-to-shore-secured).
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from services.bus.keys import DEFAULT_PREFIX, validate_chunk, validate_prefix

__all__ = [
    "READERS",
    "Identity",
    "SecureFleet",
    "access_control",
    "generate",
    "identities",
]

READERS = ("api", "operator", "engineer")
"""The identities that read the fleet and give alarm commands (engineer: faults too)."""

SHORE_IDENTITIES = ("api", "operator", "engineer", "recorder")
"""The identities a shore router lets in (its own passwords): no gateway, no twin."""
LINK_USER = "shore-link"
"""The usrpwd user the shore router presents to the vessel router."""
VESSEL_CN = "boiler-twin vessel router"
SHORE_CN = "boiler-twin shore router"
"""The routers' certificates' common names: what each side's access control knows the
other router by (the host names are in the certificates' alternative names)."""

Flow = Literal["ingress", "egress"]
CERT_DAYS = 825
"""How long the generated certificates are valid [days]."""


@dataclass(frozen=True)
class Identity:
    """One user of the secured bus: its name (the usrpwd user) and role."""

    name: str
    role: Literal["gateway", "twin", "reader", "engineer", "recorder"]
    vessel: str | None = None


def identities(vessels: Sequence[str]) -> list[Identity]:
    """Every identity of a fleet: a gateway and a twin per vessel, then the readers."""
    out: list[Identity] = []
    for vessel in vessels:
        out.append(Identity(f"gateway-{vessel}", "gateway", vessel))
        out.append(Identity(f"twin-{vessel}", "twin", vessel))
    out.append(Identity("api", "reader"))
    out.append(Identity("operator", "reader"))
    out.append(Identity("engineer", "engineer"))
    out.append(Identity("recorder", "recorder"))  # reads and recovers, commands nothing
    return out


# -- access control -------------------------------------------------------------------


@dataclass
class _Rules:
    """The allow rules of one identity, gathered as (flow, message) -> key expressions."""

    grants: dict[tuple[Flow, str], list[str]] = field(default_factory=dict)

    def allow(self, flow: Flow, messages: Iterable[str], keys: Iterable[str]) -> None:
        keys = list(keys)
        for message in messages:
            held = self.grants.setdefault((flow, message), [])
            held.extend(k for k in keys if k not in held)

    def read(self, keys: Sequence[str]) -> None:
        """Subscribe to ``keys`` and receive what is put there."""
        self.allow("ingress", ["declare_subscriber"], keys)
        self.allow("egress", ["put", "delete"], keys)

    def write(self, keys: Sequence[str]) -> None:
        """Put on ``keys`` (and learn who subscribes to them)."""
        self.allow("ingress", ["put", "delete"], keys)
        self.allow("egress", ["declare_subscriber"], keys)

    def ask(self, keys: Sequence[str]) -> None:
        """Query ``keys`` and receive the replies."""
        self.allow("ingress", ["query"], keys)
        self.allow("egress", ["reply", "declare_queryable"], keys)

    def answer(self, keys: Sequence[str]) -> None:
        """Declare queryables on ``keys``, receive their queries and reply."""
        self.allow("ingress", ["declare_queryable", "reply"], keys)
        self.allow("egress", ["query"], keys)

    def watch(self, keys: Sequence[str]) -> None:
        """Follow the liveliness tokens on ``keys`` (subscriber, history query)."""
        self.allow("ingress", ["declare_liveliness_subscriber", "liveliness_query"], keys)
        self.allow("egress", ["liveliness_token", "reply"], keys)

    def token(self, keys: Sequence[str]) -> None:
        """Declare liveliness tokens on ``keys``."""
        self.allow("ingress", ["liveliness_token"], keys)
        self.allow("egress", ["declare_liveliness_subscriber", "liveliness_query"], keys)


def _fleet_wide(keys: Sequence[str], prefix: str, vessel: str) -> list[str]:
    """``keys`` of one vessel (``P/V/…``) widened to every vessel (``P/*/…``): what a
    vessel's service must be told of (another's subscription or query as wide as the
    fleet's), never what it may put."""
    return [f"{prefix}/*/{k.removeprefix(f'{prefix}/{vessel}/')}" for k in keys]


def _rules_of(identity: Identity, prefix: str, simulator: bool) -> _Rules:
    v = identity.vessel or "*"
    sensors = [f"{prefix}/{v}/*/sensor/*", f"{prefix}/{v}/*/batch/sensor"]
    # an advanced publisher (sensors --history N) adds its cache and tokens below its key
    sensors_adv = [f"{k}/@adv/**" for k in sensors]
    gateway_tokens = [f"{prefix}/{v}/*/sensor/alive"]
    twin_out = [f"{prefix}/{v}/*/twin/state", f"{prefix}/{v}/*/twin/forecast"]
    alarms = [f"{prefix}/{v}/*/alarm/*"]
    twin_keys = [f"{prefix}/{v}/*/twin/*"]
    # the twin's cached publishers (services.bus.durable): their caches, heartbeats and
    # tokens below each key; a cache's replies carry the messages' own keys
    twin_adv = [f"{k}/@adv/**" for k in twin_out + alarms]
    twin_tokens = [f"{prefix}/{v}/*/twin/alive"]
    fault, truth = [f"{prefix}/{v}/*/sim/fault"], [f"{prefix}/{v}/*/sim/truth"]
    plans = [f"{prefix}/{v}/*/plan/demand"]
    r = _Rules()
    if identity.role == "gateway":
        r.write(sensors)
        r.token(gateway_tokens)
        r.write(sensors_adv)
        r.answer(sensors + sensors_adv)  # a cache's replies carry the samples' own keys
        r.token(sensors_adv)
        if simulator:
            r.read(fault)  # fault commands put by an engineer
            r.answer(fault + truth)
            r.write(truth)
    elif identity.role == "twin":
        r.read(sensors + sensors_adv)
        r.ask(sensors + sensors_adv)
        r.watch(gateway_tokens + sensors_adv)
        r.write(twin_out + alarms + twin_adv)
        r.answer(twin_keys + alarms + twin_adv)
        r.token(twin_tokens + twin_adv)
        r.watch(twin_tokens)  # its healthcheck asks for its own tokens (services.bus.probe)
        r.read(plans)  # the voyage plans put for its boilers
        r.answer(plans)  # and asked of it (REST's PUT and GET: a get with or without one)
        # a fleet-wide query (the API's alarm list, fleet/*/*/twin/alarms; a recorder's
        # of every vessel's caches) is wider than its vessel's keys: let it reach the
        # twin, which answers for its own boilers only
        r.allow("egress", ["query"], _fleet_wide(twin_keys + alarms + twin_adv + plans, prefix, v))
        # a fleet-wide subscription (a recorder of every vessel, the shore router's) too:
        # a zenoh publisher sends only where it knows of a subscriber, so a twin not told
        # of one wider than its keys would never send it a state
        r.allow(
            "egress", ["declare_subscriber"], _fleet_wide(twin_out + alarms + twin_adv, prefix, v)
        )
    elif identity.role == "recorder":
        r.read(twin_out + alarms + twin_adv)
        # it queries the caches only (no latest state, no what-if, no alarm commands);
        # the caches' replies carry the messages' own keys
        r.allow("ingress", ["query"], twin_adv)
        r.allow("egress", ["reply", "declare_queryable"], twin_out + alarms + twin_adv)
        r.watch(twin_tokens + twin_adv)
    else:
        r.read(sensors + twin_out + alarms + twin_adv)
        r.ask(twin_keys + alarms + twin_adv)
        r.watch(gateway_tokens + twin_tokens + twin_adv)
        r.write(plans)  # voyage plans: put, delete, or set and read through the twin
        r.ask(plans)
        if identity.role == "engineer":
            r.ask(fault + truth)
            r.write(fault)
            r.read(truth)
    return r


def _link_aboard(prefix: str) -> _Rules:
    """What the vessel router lets the shore router (the link) do. Everything a shore
    client asks for arrives as the link's (zenoh's access control sees the router that
    forwarded a message, never the client behind it): the union of what the shore's
    readers need, and nothing that writes. Ingress from shore: subscriptions to states,
    forecasts and alarm events, queries of the twins (latest, what-if, alarm lists and
    **alarm commands**), and of their caches, liveliness interest in the twins' tokens;
    never a put, a queryable, a token or a fault. Egress to shore: those puts, replies,
    queryables and tokens. No sensor sample crosses: what shore needs of a boiler is
    the twin's estimate of it, and raw samples would be most of the link's traffic."""
    twin_out = [f"{prefix}/*/*/twin/state", f"{prefix}/*/*/twin/forecast"]
    alarms = [f"{prefix}/*/*/alarm/*"]
    twin_adv = [f"{k}/@adv/**" for k in twin_out + alarms]
    r = _Rules()
    r.read(twin_out + alarms + twin_adv)
    r.ask([f"{prefix}/*/*/twin/*", *alarms, *twin_adv])
    r.watch([f"{prefix}/*/*/twin/alive", *twin_adv])
    return r


def _link_ashore(prefix: str, vessels: Sequence[str]) -> _Rules:
    """What the shore router lets the vessel router (the link) do: put the states,
    forecasts and alarm events of the fleet's vessels (``vessels``, and of no other),
    their caches' heartbeats, declare the twins' queryables and tokens, reply; and be
    passed the shore clients' subscriptions and queries, as wide as those are
    (``P/*/…``: a subscription to every vessel's states is forwarded as it is)."""
    mine = [f"{prefix}/{v}/*/twin/{kind}" for v in vessels for kind in ("state", "forecast")]
    alarms = [f"{prefix}/{v}/*/alarm/*" for v in vessels]
    adv = [f"{k}/@adv/**" for k in mine + alarms]
    twin_keys = [f"{prefix}/{v}/*/twin/*" for v in vessels]
    tokens = [f"{prefix}/{v}/*/twin/alive" for v in vessels]
    wide_out = [f"{prefix}/*/*/twin/state", f"{prefix}/*/*/twin/forecast"]
    wide_alarms = [f"{prefix}/*/*/alarm/*"]
    wide_adv = [f"{k}/@adv/**" for k in wide_out + wide_alarms]
    r = _Rules()
    r.allow("ingress", ["put", "delete"], mine + alarms + adv)
    r.allow("egress", ["declare_subscriber"], wide_out + wide_alarms + wide_adv)
    r.allow("ingress", ["declare_queryable", "reply"], twin_keys + alarms + adv)
    r.allow("egress", ["query"], [f"{prefix}/*/*/twin/*", *wide_alarms, *wide_adv])
    r.allow("ingress", ["liveliness_token"], tokens + adv)
    r.allow(
        "egress",
        ["declare_liveliness_subscriber", "liveliness_query"],
        [f"{prefix}/*/*/twin/alive", *wide_adv],
    )
    return r


def _policies(entries: Sequence[tuple[dict[str, Any], _Rules]]) -> dict[str, Any]:
    """An ``access_control`` section: deny by default, one allow rule per (subject,
    flow, message), one policy per subject."""
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for subject, allowed in entries:
        name = subject["id"]
        ids = []
        for (flow, message), keys in sorted(allowed.grants.items()):
            rule_id = f"{name}:{flow}:{message}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": [message],
                    "key_exprs": keys,
                }
            )
        policies.append({"id": name, "rules": ids, "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [subject for subject, _ in entries],
        "policies": policies,
    }


def access_control(
    vessels: Sequence[str],
    *,
    prefix: str = DEFAULT_PREFIX,
    simulator: bool = True,
    link: bool = False,
) -> dict[str, Any]:
    """The vessel router's ``access_control`` section: deny by default, one subject (its
    username) and one allow rule per (identity, flow, message); with ``link``, also the
    shore router's (``LINK_USER`` with the shore router's certificate, ``_link_aboard``)."""
    entries = [
        ({"id": who.name, "usernames": [who.name]}, _rules_of(who, prefix, simulator))
        for who in identities(vessels)
    ]
    if link:
        subject = {"id": LINK_USER, "usernames": [LINK_USER], "cert_common_names": [SHORE_CN]}
        entries.append((subject, _link_aboard(prefix)))
    return _policies(entries)


def shore_access_control(vessels: Sequence[str], *, prefix: str = DEFAULT_PREFIX) -> dict[str, Any]:
    """The shore router's ``access_control`` section: its clients (``SHORE_IDENTITIES``,
    by username, with the same rights as aboard) and the vessel router it connects to,
    known by its certificate's common name (``VESSEL_CN``: the side that opens a link
    learns no username of the other, only the certificate the other showed)."""
    people = [who for who in identities(vessels) if who.name in SHORE_IDENTITIES]
    entries = [
        ({"id": who.name, "usernames": [who.name]}, _rules_of(who, prefix, False)) for who in people
    ]
    entries.append(
        ({"id": "vessel-link", "cert_common_names": [VESSEL_CN]}, _link_ashore(prefix, vessels))
    )
    return _policies(entries)


# -- certificates ---------------------------------------------------------------------


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _authority(fleet: str) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """A certificate authority made for this fleet, and its key (kept in memory only)."""
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"boiler-twin CA {fleet}")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    return ca, ca_key


def _router_certificate(
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    common_name: str,
    hosts: Sequence[str],
    *,
    client: bool = False,
) -> tuple[bytes, bytes]:
    """(certificate, private key), PEM, of a router signed by ``ca``: valid for ``hosts``
    (what a connecting side checks its endpoint's host against) and named
    ``common_name`` (what the other router's access control matches it by,
    ``cert_common_names``). ``client``: also usable to present when it connects
    (mutual TLS: the shore router connecting to the vessel's)."""
    now = datetime.datetime.now(datetime.UTC)
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    usages = [ExtendedKeyUsageOID.SERVER_AUTH]
    if client:
        usages.append(ExtendedKeyUsageOID.CLIENT_AUTH)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=CERT_DAYS))
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    return cert.public_bytes(serialization.Encoding.PEM), _key_pem(key)


# -- writing the fleet's files --------------------------------------------------------


@dataclass(frozen=True)
class Shore:
    """Where the shore router and its link to the vessel router are (``generate``'s
    ``shore``): ``link_listen``, the vessel router's endpoints for the link (mutual TLS:
    only a router with a certificate of this fleet's CA gets through the handshake);
    ``link``, what the shore router connects to to reach them (its host in ``hosts``);
    ``listen``, the shore router's own endpoints, for its clients; ``routers``, what
    those connect to; ``hosts``, the names and addresses in the shore router's
    certificate."""

    link_listen: Sequence[str] = ("tls/127.0.0.1:7448",)
    link: Sequence[str] = ("tls/localhost:7448",)
    listen: Sequence[str] = ("tls/127.0.0.1:7449",)
    routers: Sequence[str] = ("tls/localhost:7449",)
    hosts: Sequence[str] = ("localhost", "127.0.0.1")


@dataclass(frozen=True)
class ShoreFleet:
    """What ``generate`` wrote for the shore router, under ``DIR/shore``."""

    router_config: Path
    clients: dict[str, Path]
    credentials: Path


@dataclass(frozen=True)
class SecureFleet:
    """What ``generate`` wrote: the directory, the (vessel) router config, a client
    config per identity (by name), and the shore router's files if asked for."""

    directory: Path
    router_config: Path
    clients: dict[str, Path]
    credentials: Path
    shore: ShoreFleet | None = None


def _write(path: Path, text: str | bytes, *, secret: bool) -> None:
    """Write a file; a secret one is created 0600 (never readable by others, not even
    for a moment)."""
    data = text.encode() if isinstance(text, str) else text
    mode = 0o600 if secret else 0o644
    if path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    with os.fdopen(fd, "wb") as out:
        out.write(data)
    os.chmod(path, mode)


def _json5(comment: str, value: dict[str, Any]) -> str:
    lines = "".join(f"// {line}\n" for line in comment.splitlines())
    return lines + json.dumps(value, indent=2) + "\n"


def _check_endpoints(endpoints: Sequence[str], what: str) -> list[str]:
    if isinstance(endpoints, str) or not endpoints:
        raise ValueError(f"{what}: give at least one tls/HOST:PORT endpoint")
    for endpoint in endpoints:
        if not isinstance(endpoint, str) or not endpoint.startswith("tls/"):
            raise ValueError(f"{what}: {endpoint!r} is not a tls/HOST:PORT endpoint")
    return list(endpoints)


def _check_hosts(hosts: Sequence[str], what: str) -> list[str]:
    if isinstance(hosts, str) or not hosts:
        raise ValueError(f"{what}: give at least one name or address for the certificate")
    return list(hosts)


def _check_dialled(endpoints: Sequence[str], hosts: Sequence[str], what: str, flag: str) -> None:
    """Every host a session will dial is in the certificate it will check (else TLS
    fails at connect time with zenoh's bare "Unable to connect"): ValueError naming it."""
    for endpoint in endpoints:
        host = endpoint.removeprefix("tls/").split("#", 1)[0].rsplit(":", 1)[0].strip("[]")
        if host not in hosts:
            raise ValueError(
                f"{what}: {endpoint!r} dials {host!r}, which the router's certificate does not "
                f"name ({flag}: {', '.join(hosts)}); add it to {flag}"
            )


def _mutual(endpoint: str) -> str:
    """``endpoint`` with mutual TLS on (zenoh's per-endpoint config, after ``#``): the
    link's listener asks the connecting router for its certificate, and the shore
    router presents its own there, while the routers' other endpoints stay plain TLS
    for their clients (who have no certificate)."""
    return f"{endpoint};enable_mtls=true" if "#" in endpoint else f"{endpoint}#enable_mtls=true"


def _secrets_file(path: Path, passwords: dict[str, str]) -> None:
    """zenoh's usrpwd dictionary: one ``user:password`` line each, 0600."""
    _write(path, "".join(f"{n}:{p}\n" for n, p in passwords.items()), secret=True)


def _clients(
    where: Path, people: Sequence[Identity], passwords: dict[str, str], routers: list[str], ca: Path
) -> dict[str, Path]:
    """One client config per identity in ``where``, 0600 (it holds the password)."""
    where.mkdir(exist_ok=True)
    os.chmod(where, 0o700)
    clients: dict[str, Path] = {}
    for who in people:
        path = where / f"{who.name}.json5"
        config = {
            "mode": "client",
            "connect": {"endpoints": routers},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {"tls": {"root_ca_certificate": str(ca)}},
                "auth": {"usrpwd": {"user": who.name, "password": passwords[who.name]}},
            },
        }
        comment = (
            f"zenoh client config of identity {who.name!r} ({who.role}); secret: it holds "
            "the password"
        )
        _write(path, _json5(comment, config), secret=True)
        clients[who.name] = path
    return clients


def _router(
    listen: list[str], connect: list[str], tls: dict[str, str], auth: dict[str, str]
) -> dict[str, Any]:
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": False}},
        "adminspace": {"enabled": False},
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls},
            "auth": {"usrpwd": auth},
        },
    }


@dataclass(frozen=True)
class _Plan:
    """What ``generate`` was asked for, checked."""

    out: Path
    at: Path
    vessels: list[str]
    prefix: str
    listen: list[str]
    routers: list[str]
    hosts: list[str]
    simulator: bool
    shore: Shore | None


def _shore_files(
    plan: _Plan,
    shore: Shore,
    ca: x509.Certificate,
    ca_key: ec.EllipticCurvePrivateKey,
    link_password: str,
) -> ShoreFleet:
    """The shore router's files under ``DIR/shore``: its certificate (also presented when
    it connects to the vessel router), its own dictionary and clients, and its config,
    which holds the link's password (so it is secret, 0600)."""
    out, at = plan.out / "shore", plan.at / "shore"
    out.mkdir(exist_ok=True)
    cert, key = _router_certificate(ca, ca_key, SHORE_CN, list(shore.hosts), client=True)
    _write(out / "router.pem", cert, secret=False)
    _write(out / "router-key.pem", key, secret=True)
    people = [who for who in identities(plan.vessels) if who.name in SHORE_IDENTITIES]
    passwords = {who.name: secrets.token_urlsafe(24) for who in people}
    _secrets_file(out / "credentials.txt", passwords)
    tls = {
        "listen_certificate": str(at / "router.pem"),
        "listen_private_key": str(at / "router-key.pem"),
        "connect_certificate": str(at / "router.pem"),
        "connect_private_key": str(at / "router-key.pem"),
        "root_ca_certificate": str(plan.at / "ca.pem"),
    }
    auth = {
        "user": LINK_USER,
        "password": link_password,
        "dictionary_file": str(at / "credentials.txt"),
    }
    config = _router(list(shore.listen), [_mutual(e) for e in shore.link], tls, auth)
    config["access_control"] = shore_access_control(plan.vessels, prefix=plan.prefix)
    comment = (
        "zenoh shore router of a secured Boiler Twin fleet (boiler-twin secure init --shore):\n"
        f"connects to the vessel router over mutual TLS as {LINK_USER!r}; secret: it holds\n"
        "the link's password; see docs/zenoh.md#ship-to-shore-secured"
    )
    _write(out / "router.json5", _json5(comment, config), secret=True)
    clients = _clients(out / "clients", people, passwords, list(shore.routers), plan.at / "ca.pem")
    return ShoreFleet(out / "router.json5", clients, out / "credentials.txt")


def _fleet_files(plan: _Plan) -> SecureFleet:
    out, at = plan.out, plan.at
    ca, ca_key = _authority(",".join(plan.vessels))
    cert, key = _router_certificate(ca, ca_key, VESSEL_CN, plan.hosts)
    _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), secret=False)
    _write(out / "router.pem", cert, secret=False)
    _write(out / "router-key.pem", key, secret=True)
    people = identities(plan.vessels)
    passwords = {who.name: secrets.token_urlsafe(24) for who in people}
    link_password = secrets.token_urlsafe(24)
    _secrets_file(
        out / "credentials.txt",
        {**passwords, LINK_USER: link_password} if plan.shore else passwords,
    )
    tls = {
        "listen_certificate": str(at / "router.pem"),
        "listen_private_key": str(at / "router-key.pem"),
    }
    listen = list(plan.listen)
    if plan.shore is not None:
        tls["root_ca_certificate"] = str(at / "ca.pem")  # to verify the shore router's
        listen += [_mutual(e) for e in plan.shore.link_listen]
    router = _router(listen, [], tls, {"dictionary_file": str(at / "credentials.txt")})
    router["access_control"] = access_control(
        plan.vessels, prefix=plan.prefix, simulator=plan.simulator, link=plan.shore is not None
    )
    comment = (
        "zenoh router of a secured Boiler Twin fleet (boiler-twin secure init):\n"
        "TLS only, usrpwd authentication, access control; see docs/zenoh.md#security"
    )
    _write(out / "router.json5", _json5(comment, router), secret=False)
    clients = _clients(out / "clients", people, passwords, plan.routers, at / "ca.pem")
    shore = None
    if plan.shore is not None:
        shore = _shore_files(plan, plan.shore, ca, ca_key, link_password)
    return SecureFleet(out, out / "router.json5", clients, out / "credentials.txt", shore)


def generate(
    directory: str | Path,
    *,
    vessels: Sequence[str],
    prefix: str = DEFAULT_PREFIX,
    listen: Sequence[str] = ("tls/127.0.0.1:7447",),
    routers: Sequence[str] = ("tls/localhost:7447",),
    hosts: Sequence[str] = ("localhost", "127.0.0.1", "zenohd"),
    mount_dir: str | Path | None = None,
    simulator: bool = True,
    shore: Shore | None = None,
    force: bool = False,
) -> SecureFleet:
    """Write the secured fleet's files into ``directory`` (see the module's doc).

    ``listen``: the router's TLS endpoints; ``routers``: the endpoints the clients
    connect to; ``hosts``: the names and addresses in the router's certificate (a client
    checks the host of its endpoint against them); ``mount_dir``: where the files will be
    at run time (in a container), written into the configs (default: ``directory``);
    ``shore``: also a shore router linked to this (vessel) router, under ``DIR/shore``.
    ValueError naming what is wrong; an existing fleet is kept unless ``force``."""
    if isinstance(vessels, str) or not vessels:
        raise ValueError("vessels: give at least one vessel")
    for vessel in vessels:
        validate_chunk(vessel, "vessel")
    if len(set(vessels)) != len(vessels):
        raise ValueError(f"vessels: {list(vessels)} names a vessel twice")
    validate_prefix(prefix)
    if shore is not None:
        for what in ("link_listen", "link", "listen", "routers"):
            _check_endpoints(getattr(shore, what), f"shore {what}")
        _check_hosts(shore.hosts, "shore hosts")
    out = Path(directory)
    plan = _Plan(
        out=out,
        at=Path(mount_dir) if mount_dir is not None else out.resolve(),
        vessels=list(vessels),
        prefix=prefix,
        listen=_check_endpoints(listen, "listen"),
        routers=_check_endpoints(routers, "routers"),
        hosts=_check_hosts(hosts, "hosts"),
        simulator=simulator,
        shore=shore,
    )
    _check_dialled(plan.routers, plan.hosts, "routers", "--host")
    if shore is not None:
        _check_dialled(shore.link, plan.hosts, "shore link", "--host")
        _check_dialled(shore.routers, shore.hosts, "shore routers", "--shore-host")
    if (out / "router.json5").exists() and not force:
        raise ValueError(f"{out} already holds a secured fleet (router.json5): use --force")
    out.mkdir(parents=True, exist_ok=True)
    return _fleet_files(plan)
