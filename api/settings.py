"""Settings of the REST API (``boiler-twin api``): where it listens, who may write, limits.

A pydantic-settings object: every field may come from the environment with the prefix
``BOILER_TWIN_API_`` (``BOILER_TWIN_API_PORT=8080``, ``BOILER_TWIN_API_READS_OPEN=false``,
``BOILER_TWIN_API_CORS_ORIGINS='["https://fleet.example"]'``), except the key, which is
``BOILER_TWIN_API_KEY`` as contract.md says. Keyword arguments win over the environment.

Who may do what: named keys (``keys_file``, ``BOILER_TWIN_API_KEYS``; api/identities.py),
each with an owner and a role, and the single key of before (``BOILER_TWIN_API_KEY`` or
``key_file``, owned by ``key_owner``), which is one more key with the admin role.

Limits are declared data: each is named in the 4xx answer of a request that breaks it
(``"limit": "max_duration_s"``), so a client knows which setting it ran into.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import (
    AliasChoices,
    Field,
    PrivateAttr,
    SecretStr,
    field_validator,
    model_validator,
)
from pydantic_settings import BaseSettings, SettingsConfigDict

from api.identities import KeyEntry, load_keys_file, unique
from services.bus.hearing import DEAF_AFTER_S
from services.bus.keys import KeySpace
from services.bus.zenoh_config import Mode, validate_endpoint

API_KEY_ENV = "BOILER_TWIN_API_KEY"
API_KEY_HEADER = "X-API-Key"

LIMIT_NAMES = (
    "max_body_bytes",
    "max_duration_s",
    "max_steps",
    "max_output_samples",
    "max_concurrent_runs",
    "max_horizon_s",
    "max_history_rows",
    "auth_max_failures",
)
"""The request limits, by their setting names (as they appear in error bodies)."""


class ApiSettings(BaseSettings):
    """How the API listens, who may read and write, and what a request may ask for."""

    model_config = SettingsConfigDict(
        env_prefix="BOILER_TWIN_API_",
        extra="forbid",
        frozen=True,
        validate_default=True,
        validate_by_name=True,
        validate_by_alias=True,
    )

    _file_keys: tuple[KeyEntry, ...] = PrivateAttr(default=())

    host: str = Field(default="127.0.0.1", description="interface to listen on")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port; 0: any free one")
    api_key: SecretStr | None = Field(
        default=None,
        validation_alias=AliasChoices(API_KEY_ENV),
        description=f"the key writes need in {API_KEY_HEADER}; unset: writes are refused",
    )
    key_file: Path | None = Field(
        default=None,
        description="a file holding the key (a compose or Kubernetes secret), read at start "
        "when the key itself is not given",
    )
    key_owner: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9._-]{1,64}$",
        description="who holds the key (letters, digits, . _ -); set: an operator action is "
        "recorded under this name (docs/api.md#who-acts)",
    )
    keys_file: Path | None = Field(
        default=None,
        description="named API keys, hashed (TOML, or JSON by its .json name; "
        "boiler-twin api-key new writes it), read at start",
    )
    keys: tuple[KeyEntry, ...] = Field(
        default=(),
        description="named API keys as a JSON list of {id, owner, role, hash} "
        "(BOILER_TWIN_API_KEYS), beside those of keys_file",
    )
    auth_max_failures: int = Field(
        default=10,
        ge=1,
        description="failed authentications from one address within auth_window_s before "
        "it is refused (429) until the oldest is that old",
    )
    auth_window_s: float = Field(
        default=60.0, gt=0, le=86_400, description="the window of auth_max_failures [s]"
    )
    auth_max_clients: int = Field(
        default=10_000,
        ge=1,
        description="client addresses whose failures are remembered at most (the least "
        "recently failing forgotten first)",
    )
    allow_open_writes: bool = Field(
        default=False,
        description="development only: accept writes without a key when none is configured",
    )
    public_url: str | None = Field(
        default=None,
        pattern=r"^https?://[^\s/?#]+(/[^\s?#]*)?$",
        description="the address clients reach the API at (a reverse proxy's), for the "
        "document's servers entry; unset: relative to where the document was fetched",
    )
    reads_open: bool = Field(default=True, description="reads need no key (False: they do)")
    cors_origins: tuple[str, ...] = Field(
        default=(), description="origins allowed by CORS; empty: no CORS headers"
    )

    max_body_bytes: int = Field(default=1 << 20, ge=1024, description="request body [bytes]")
    max_duration_s: float = Field(default=86_400.0, gt=0, description="a run's duration_s [s]")
    max_steps: int = Field(default=2_000_000, ge=1, description="a run's duration_s / dt_s")
    max_output_samples: int = Field(default=200_000, ge=2, description="a run's output rows")
    max_concurrent_runs: int = Field(default=2, ge=1, le=64, description="runs at once")
    max_horizon_s: float = Field(default=3_600.0, gt=0, description="a forecast's horizon [s]")
    max_run_wall_s: float = Field(default=600.0, gt=0, description="wall time of one run [s]")
    run_retention_s: float = Field(
        default=3_600.0, gt=0, description="how long a finished run's results are kept [s]"
    )
    max_kept_runs: int = Field(
        default=100, ge=1, description="finished runs kept; the oldest go first beyond it"
    )
    work_dir: Path | None = Field(
        default=None,
        description="where run outputs are written; unset: a temporary directory, removed "
        "at shutdown",
    )
    log_level: str = Field(default="info", description="uvicorn's log level")

    journal: Path | None = Field(
        default=None, description="the twin's alarm journal (SQLite), read for history"
    )
    store: Path | None = Field(
        default=None,
        description="the voyage store (the twin's --store directory), read for history "
        "and for streams resumed from before the API heard them (docs/store.md)",
    )
    max_history_rows: int = Field(
        default=100_000, ge=1, description="rows in one page of history (its limit)"
    )
    stream_queue: int = Field(
        default=1000,
        ge=1,
        description="events waiting for one stream client at most; beyond it the client is "
        "dropped with a reason event",
    )
    stream_heartbeat_s: float = Field(
        default=15.0, gt=0, le=300, description="a comment line on an idle stream every [s]"
    )
    stream_replay_s: float = Field(
        default=300.0,
        ge=0,
        description="wall s of recent events kept for streams resumed with Last-Event-ID, "
        "before the store has them",
    )
    manifest: Path | None = Field(
        default=None,
        description="fleet manifest (TOML/JSON): the boilers paths may name (docs/manifest.md)",
    )
    vessel: str | None = Field(default=None, description="with manifest: this vessel only")
    zenoh_connect: tuple[str, ...] = Field(
        default=(), description="zenoh endpoints to connect to (``--connect``)"
    )
    zenoh_listen: tuple[str, ...] = Field(
        default=(), description="zenoh endpoints to listen on (``--listen``)"
    )
    zenoh_config: Path | None = Field(
        default=None, description="a zenoh config file (JSON5, ``--zenoh-config``)"
    )
    zenoh_mode: Mode | None = Field(
        default=None,
        description="zenoh session mode (``--mode``): auto (the default: a client when it "
        "only connects and a router answers there, else a peer), peer or client; unset "
        "with a config file: the file's",
    )
    zenoh_prefix: str = Field(default="fleet", description="root of every zenoh key")
    deaf_after_s: float = Field(
        default=DEAF_AFTER_S,
        ge=0,
        description="wall s after start before an API that heard no twin warns (0: never)",
    )
    query_timeout_s: float = Field(
        default=2.0, gt=0, le=60, description="how long the twin has to answer a query [s]"
    )
    live_cache_s: float = Field(
        default=2.0,
        ge=0,
        le=60,
        description="answer latest state / forecast from the twin's last publication if it "
        "is at most this old [s]; 0: always ask the twin's queryable",
    )
    what_if_timeout_s: float = Field(
        default=10.0, gt=0, le=120, description="how long the twin has for a what-if [s]"
    )

    @field_validator("zenoh_connect", "zenoh_listen")
    @classmethod
    def _endpoints(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        for endpoint in v:
            validate_endpoint(endpoint)
        return v

    @field_validator("zenoh_prefix")
    @classmethod
    def _prefix(cls, v: str) -> str:
        KeySpace(v)
        return v

    @field_validator("api_key")
    @classmethod
    def _blank_is_none(cls, v: SecretStr | None) -> SecretStr | None:
        return v if v is not None and v.get_secret_value().strip() else None

    @model_validator(mode="after")
    def _key_from_file(self) -> ApiSettings:
        """The key from ``key_file`` when it is not given itself; a file that cannot be
        read or is empty is an error naming it (not an API that refuses every write)."""
        if self.api_key is not None or self.key_file is None:
            return self
        try:
            text = self.key_file.read_text().strip()
        except OSError as exc:
            raise ValueError(f"key_file {str(self.key_file)!r}: {exc.strerror}") from None
        if not text:
            raise ValueError(f"key_file {str(self.key_file)!r} is empty")
        object.__setattr__(self, "api_key", SecretStr(text))  # frozen: set once, here
        return self

    @model_validator(mode="after")
    def _named_keys(self) -> ApiSettings:
        """The entries of ``keys_file`` read, beside ``keys``: a file that cannot be read
        or parsed, an entry that is not valid, an id given twice are errors naming them."""
        extra = load_keys_file(self.keys_file) if self.keys_file is not None else ()
        unique([*self.keys, *extra], "keys_file and BOILER_TWIN_API_KEYS")
        self._file_keys = extra
        return self

    @property
    def named_keys(self) -> tuple[KeyEntry, ...]:
        """Every named key: ``keys`` and those of ``keys_file``."""
        return (*self.keys, *self._file_keys)

    @property
    def keyed(self) -> bool:
        """Whether any key is configured (named, or the single api_key)."""
        return self.api_key is not None or bool(self.named_keys)

    @property
    def ownerless_writes(self) -> bool:
        """Whether a write may come with no owner to act for (the single key without
        ``key_owner``, or no key at all): then an alarm command's body names its user."""
        return (self.api_key is not None and self.key_owner is None) or not self.keyed

    @property
    def writes_enabled(self) -> bool:
        """Whether any write can succeed: a key is configured, or open writes are allowed."""
        return self.keyed or self.allow_open_writes
