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
  states, forecasts and alarm events, declare its queryables (``.../twin/*``) and tokens.
* ``api``, ``operator``: subscribe to every state, forecast, alarm event and sensor of the
  fleet and its liveliness tokens; query the twins (latest, what-if, alarm lists and
  alarm commands).
* ``engineer``: what ``operator`` may, and inject faults (query or put ``sim/fault``).

Everything else is refused by the router: a session without credentials, or with a wrong
password, is not let in; a refused put or query is dropped there, unanswered.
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
        # a fleet-wide query (the API's alarm list, fleet/*/*/twin/alarms; a recorder's
        # of every vessel's caches) is wider than its vessel's keys: let it reach the
        # twin, which answers for its own boilers only
        r.allow("egress", ["query"], _fleet_wide(twin_keys + alarms + twin_adv, prefix, v))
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
        if identity.role == "engineer":
            r.ask(fault + truth)
            r.write(fault)
            r.read(truth)
    return r


def access_control(
    vessels: Sequence[str], *, prefix: str = DEFAULT_PREFIX, simulator: bool = True
) -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, one subject (its
    username) and one allow rule per (identity, flow, message)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for identity in identities(vessels):
        subjects.append({"id": identity.name, "usernames": [identity.name]})
        ids = []
        grants = _rules_of(identity, prefix, simulator).grants
        for (flow, message), keys in sorted(grants.items()):
            rule_id = f"{identity.name}:{flow}:{message}"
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
        policies.append({"id": identity.name, "rules": ids, "subjects": [identity.name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# -- certificates ---------------------------------------------------------------------


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _certificates(fleet: str, hosts: Sequence[str]) -> tuple[bytes, bytes, bytes]:
    """(CA certificate, router certificate, router private key), PEM."""
    now = datetime.datetime.now(datetime.UTC)
    until = now + datetime.timedelta(days=CERT_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"boiler-twin CA {fleet}")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(until)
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
    names: list[x509.GeneralName] = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, hosts[0])]))
        .issuer_name(ca_name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(until)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pem = serialization.Encoding.PEM
    return ca.public_bytes(pem), cert.public_bytes(pem), _key_pem(key)


# -- writing the fleet's files --------------------------------------------------------


@dataclass(frozen=True)
class SecureFleet:
    """What ``generate`` wrote: the directory, the router config, a client config per
    identity (by name)."""

    directory: Path
    router_config: Path
    clients: dict[str, Path]
    credentials: Path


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
    force: bool = False,
) -> SecureFleet:
    """Write the secured fleet's files into ``directory`` (see the module's doc).

    ``listen``: the router's TLS endpoints; ``routers``: the endpoints the clients
    connect to; ``hosts``: the names and addresses in the router's certificate (a client
    checks the host of its endpoint against them); ``mount_dir``: where the files will be
    at run time (in a container), written into the configs (default: ``directory``).
    ValueError naming what is wrong; an existing fleet is kept unless ``force``."""
    if isinstance(vessels, str) or not vessels:
        raise ValueError("vessels: give at least one vessel")
    for vessel in vessels:
        validate_chunk(vessel, "vessel")
    if len(set(vessels)) != len(vessels):
        raise ValueError(f"vessels: {list(vessels)} names a vessel twice")
    validate_prefix(prefix)
    listen_eps = _check_endpoints(listen, "listen")
    router_eps = _check_endpoints(routers, "routers")
    if isinstance(hosts, str) or not hosts:
        raise ValueError("hosts: give at least one name or address for the certificate")
    out = Path(directory)
    if (out / "router.json5").exists() and not force:
        raise ValueError(f"{out} already holds a secured fleet (router.json5): use --force")
    out.mkdir(parents=True, exist_ok=True)
    (out / "clients").mkdir(exist_ok=True)
    os.chmod(out / "clients", 0o700)
    at = Path(mount_dir) if mount_dir is not None else out.resolve()

    ca, cert, key = _certificates(",".join(vessels), hosts)
    _write(out / "ca.pem", ca, secret=False)
    _write(out / "router.pem", cert, secret=False)
    _write(out / "router-key.pem", key, secret=True)

    people = identities(vessels)
    passwords = {who.name: secrets.token_urlsafe(24) for who in people}
    _write(
        out / "credentials.txt",
        "".join(f"{name}:{password}\n" for name, password in passwords.items()),
        secret=True,
    )
    router = {
        "mode": "router",
        "listen": {"endpoints": listen_eps},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "adminspace": {"enabled": False},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "listen_certificate": str(at / "router.pem"),
                    "listen_private_key": str(at / "router-key.pem"),
                },
            },
            "auth": {"usrpwd": {"dictionary_file": str(at / "credentials.txt")}},
        },
        "access_control": access_control(vessels, prefix=prefix, simulator=simulator),
    }
    _write(
        out / "router.json5",
        _json5(
            "zenoh router of a secured Boiler Twin fleet (boiler-twin secure init):\n"
            "TLS only, usrpwd authentication, access control; see docs/zenoh.md#security",
            router,
        ),
        secret=False,
    )
    clients: dict[str, Path] = {}
    for who in people:
        path = out / "clients" / f"{who.name}.json5"
        config = {
            "mode": "client",
            "connect": {"endpoints": router_eps},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {"tls": {"root_ca_certificate": str(at / "ca.pem")}},
                "auth": {"usrpwd": {"user": who.name, "password": passwords[who.name]}},
            },
        }
        _write(
            path,
            _json5(
                f"zenoh client config of identity {who.name!r} ({who.role}); secret: "
                "it holds the password",
                config,
            ),
            secret=True,
        )
        clients[who.name] = path
    return SecureFleet(out, out / "router.json5", clients, out / "credentials.txt")
