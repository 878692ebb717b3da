"""Named API keys: who holds each, the role it gives, its secret kept only as a hash.

A key is an entry ``{id, owner, role, hash}`` of a keys file (TOML or JSON, the
``keys_file`` setting) or of ``BOILER_TWIN_API_KEYS`` (a JSON list). The secret a client
sends in ``X-API-Key`` is ``ID.RANDOM`` (``new_secret``: 32 random bytes, URL-safe
base64); the server keeps ``hash_secret``'s scrypt of it (stdlib ``hashlib.scrypt``,
n = 2^14, r = 8, p = 1, a 16-byte salt per key: 67 ms and 16 MiB per hash), finds the
entry by the id before the dot and compares the hashes in constant time. The id is not
secret (it is in logs, the journal and 403s); the owner is the person or system the
key stands for.

Roles are cumulative: ``viewer`` < ``operator`` < ``engineer`` < ``admin``, each may do
what the ones below it may. The single key of before (``api_key`` / ``key_file``, held in
plain by the settings) is one more key, id ``api_key``, role ``admin``, owner
``key_owner``.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import json
import os
import secrets
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, SecretStr, ValidationError, field_validator

Role = Literal["viewer", "operator", "engineer", "admin"]
ROLES: tuple[Role, ...] = get_args(Role)
"""Lowest first; each role may do what those before it may."""

KEY_ID = r"^[A-Za-z0-9_-]{1,64}$"
OWNER = r"^[A-Za-z0-9._-]{1,64}$"
LEGACY_ID = "api_key"
"""The id of the single key of the ``api_key`` setting."""

SCRYPT_N, SCRYPT_R, SCRYPT_P = 1 << 14, 8, 1
_MAX_N = 1 << 20
_SCHEME = "scrypt"


def rank(role: Role) -> int:
    return ROLES.index(role)


def new_secret(key_id: str) -> str:
    """A fresh secret for the key ``key_id``: ``ID.RANDOM``."""
    return f"{key_id}.{secrets.token_urlsafe(32)}"


def _b64(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _scrypt(secret: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(
        secret.encode(), salt=salt, n=n, r=r, p=p, maxmem=256 * n * r + (1 << 20), dklen=32
    )


def hash_secret(secret: str, salt: bytes | None = None) -> str:
    """``scrypt$N$R$P$SALT$HASH`` (salt and hash URL-safe base64)."""
    salt = os.urandom(16) if salt is None else salt
    digest = _scrypt(secret, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P)
    return f"{_SCHEME}${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(digest)}"


def _parse_hash(stored: str) -> tuple[int, int, int, bytes, bytes]:
    """The parts of a stored hash; ValueError saying what is wrong with it."""
    parts = stored.split("$")
    if len(parts) != 6 or parts[0] != _SCHEME:
        raise ValueError("not a hash of boiler-twin api-key new (scrypt$N$R$P$SALT$HASH)")
    try:
        n, r, p = (int(x) for x in parts[1:4])
        salt, digest = _unb64(parts[4]), _unb64(parts[5])
    except ValueError:
        raise ValueError("scrypt$N$R$P$SALT$HASH: N, R, P integers, SALT, HASH base64") from None
    if n < 2 or n > _MAX_N or n & (n - 1) or not 1 <= r <= 32 or not 1 <= p <= 16:
        raise ValueError(f"scrypt parameters N={n} R={r} P={p} out of range")
    if len(salt) < 16 or len(digest) != 32:
        raise ValueError("a salt of 16 bytes or more and a 32-byte hash are needed")
    return n, r, p, salt, digest


def verify(secret: str, stored: str) -> bool:
    """Whether ``secret`` is the one ``stored`` is the hash of (constant-time compare)."""
    n, r, p, salt, digest = _parse_hash(stored)
    return hmac.compare_digest(_scrypt(secret, salt, n, r, p), digest)


class KeyEntry(BaseModel):
    """One named key as a keys file or BOILER_TWIN_API_KEYS holds it."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    id: str = Field(pattern=KEY_ID, description="the key's name (letters, digits, _ -)")
    owner: str = Field(pattern=OWNER, description="the person or system that holds it")
    role: Role = Field(description="viewer < operator < engineer < admin (cumulative)")
    hash: str = Field(description="scrypt$N$R$P$SALT$HASH of the secret")

    @field_validator("hash")
    @classmethod
    def _hash(cls, v: str) -> str:
        _parse_hash(v)
        return v


def _error_line(exc: ValidationError, where: str) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(x) for x in first["loc"])
    msg = first["msg"].removeprefix("Value error, ")
    return f"{where}{'.' + loc if loc else ''}: {msg}"


def entries_of(data: Any, where: str) -> tuple[KeyEntry, ...]:
    """The entries of a document ``{"keys": [...]}``; ValueError naming ``where``."""
    if not isinstance(data, dict) or set(data) - {"keys"}:
        raise ValueError(f"{where}: a table `keys` of entries is all it may hold")
    items = data.get("keys", [])
    if not isinstance(items, list):
        raise ValueError(f"{where}: keys must be a list of entries ([[keys]] in TOML)")
    out: list[KeyEntry] = []
    for i, item in enumerate(items):
        try:
            out.append(KeyEntry.model_validate(item))
        except ValidationError as exc:
            raise ValueError(_error_line(exc, f"{where}: keys[{i}]")) from None
    unique(out, where)
    return tuple(out)


def unique(entries: list[KeyEntry], where: str) -> None:
    seen: set[str] = set()
    for e in entries:
        if e.id in seen or e.id == LEGACY_ID:
            why = "reserved for the api_key setting" if e.id == LEGACY_ID else "given twice"
            raise ValueError(f"{where}: key id {e.id!r} is {why}")
        seen.add(e.id)


def load_keys_file(path: Path) -> tuple[KeyEntry, ...]:
    """A keys file's entries (TOML unless its name ends in .json); ValueError naming the
    file and what is wrong in it."""
    where = f"keys_file {str(path)!r}"
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"{where}: {exc.strerror}") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        form = "JSON" if path.suffix == ".json" else "TOML"
        raise ValueError(f"{where}: not valid {form}: {exc}") from None
    return entries_of(data, where)


def entry_toml(entry: KeyEntry) -> str:
    """The ``[[keys]]`` table of one entry (json.dumps gives valid TOML basic strings for
    these ASCII values)."""
    lines = ["[[keys]]", *(f"{k} = {json.dumps(v)}" for k, v in entry.model_dump().items())]
    return "\n".join(lines) + "\n"


def add_to_file(path: Path, entry: KeyEntry) -> None:
    """Add ``entry`` to the keys file ``path`` (created 0600 if absent); ValueError if the
    file is not a valid keys file or already has the id."""
    existing = load_keys_file(path) if path.exists() else ()
    if any(e.id == entry.id for e in existing):
        raise ValueError(f"keys_file {str(path)!r}: key id {entry.id!r} is there already")
    if path.suffix == ".json":
        data = {"keys": [*(e.model_dump() for e in existing), entry.model_dump()]}
        text = json.dumps(data, indent=2) + "\n"
        mode = "w"
    else:
        text = ("\n" if existing else "") + entry_toml(entry)
        mode = "a"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    with os.fdopen(fd, mode) as f:
        if mode == "w":
            f.truncate()
        f.write(text)


@dataclass(frozen=True)
class Identity:
    """Who a request comes from: the key's id and owner (None: no key, open writes) and
    the role it has."""

    key_id: str | None
    owner: str | None
    role: Role

    def may(self, role: Role) -> bool:
        return rank(self.role) >= rank(role)


class KeyRing:
    """Every key the server accepts. ``authenticate`` is slow (a scrypt) for a secret
    not seen before; the secrets that matched are remembered as an HMAC under a key of
    this process (one per key at most), so that ``known``, fast, finds them again and a
    key in use costs a hash, not a scrypt. The plain ``api_key`` is compared as it is."""

    def __init__(
        self, entries: tuple[KeyEntry, ...], legacy: SecretStr | None, legacy_owner: str | None
    ) -> None:
        self.entries = {e.id: e for e in entries}
        self.legacy = legacy
        self.legacy_owner = legacy_owner
        self._pepper = os.urandom(32)
        self._known: dict[str, bytes] = {}

    def __bool__(self) -> bool:
        return bool(self.entries) or self.legacy is not None

    def _mac(self, secret: str) -> bytes:
        return hmac.new(self._pepper, secret.encode(), hashlib.sha256).digest()

    def known(self, secret: str) -> Identity | None:
        """The identity of the single key, or of a secret that matched before (fast: a
        constant-time compare, or an HMAC; no scrypt)."""
        if self.legacy is not None and hmac.compare_digest(
            secret.encode(), self.legacy.get_secret_value().encode()
        ):
            return self._identity(LEGACY_ID)
        key_id = secret.partition(".")[0]
        mac = self._known.get(key_id)
        if mac is None or not hmac.compare_digest(mac, self._mac(secret)):
            return None
        return self._identity(key_id)

    def _identity(self, key_id: str) -> Identity:
        if key_id == LEGACY_ID:
            return Identity(LEGACY_ID, self.legacy_owner, "admin")
        e = self.entries[key_id]
        return Identity(e.id, e.owner, e.role)

    def authenticate(self, secret: str) -> Identity | str:
        """The identity ``secret`` proves, or why it proves none: ``unknown_key`` (no
        key has that id) or ``wrong_secret``."""
        known = self.known(secret)
        if known is not None:
            return known
        key_id, dot, _ = secret.partition(".")
        entry = self.entries.get(key_id) if dot else None
        if entry is None:
            return "unknown_key"
        if not verify(secret, entry.hash):
            return "wrong_secret"
        self._known[key_id] = self._mac(secret)
        return self._identity(key_id)
