"""Settings of ``boiler-twin twin``: whom it serves, how it treats time, what it publishes."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.bus.hearing import DEAF_AFTER_S
from services.bus.keys import Prefix, Vessel
from twin_core.model.models import MODELS


class TwinSettings(BaseSettings):
    """Every field has a default; ``BOILER_TWIN_TWIN_<FIELD>`` in the environment too."""

    model_config = SettingsConfigDict(
        env_prefix="BOILER_TWIN_TWIN_", extra="forbid", frozen=True, validate_default=True
    )

    boilers: int = Field(default=1, ge=1, le=100_000, description="boilers served: b1 … bN")
    vessel: Vessel = Field(
        default="aurora",
        description="the vessel's name, a key chunk; with --manifest: the one served",
    )
    manifest: Path | None = Field(
        default=None,
        description="fleet manifest (TOML/JSON): its boilers, not b1 … bN (docs/manifest.md)",
    )
    prefix: Prefix = Field(default="fleet", description="root of every key")
    model: str = Field(default="seed", description="the model the twin runs")
    lateness_s: float = Field(
        default=0.2, ge=0, le=60, description="sensor-time wait for late samples"
    )
    stale_after_s: float = Field(default=2.0, gt=0, description="a signal older is stale")
    max_future_s: float = Field(default=60.0, gt=0, description="a sample further ahead is bad")
    horizon_s: float = Field(default=600.0, gt=0, le=3600, description="forecast horizon")
    forecast_step_s: float = Field(
        default=5.0,
        gt=0,
        le=60,
        description="step of the published forecasts' times (their governors act every 1 s)",
    )
    forecast_every_s: float = Field(
        default=1.0, gt=0, description="sensor-time seconds between published forecasts"
    )
    state_every_s: float = Field(
        default=0.0, ge=0, description="sensor-time seconds between states (0: every update)"
    )
    duration_s: float | None = Field(
        default=None, gt=0, description="stop after this much sensor time"
    )
    idle_timeout_s: float | None = Field(
        default=None, gt=0, description="stop when no sample came for this long (wall s)"
    )
    rrd: Path | None = Field(default=None, description="write the rerun recording here")
    store: Path | None = Field(
        default=None,
        description="keep samples, states, forecasts and alarms in this voyage store "
        "(Parquet per vessel, boiler and day; docs/store.md)",
    )
    store_forecast_every_s: float = Field(
        default=10.0,
        ge=0,
        description="sensor-time s between a boiler's forecasts kept in the store (0: all)",
    )
    run_id: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9_.-]{1,64}$",
        description="the run's id in the store (default: a new one, its UTC start)",
    )
    journal: Path | None = Field(
        default=Path("out/twin/journal.sqlite"),
        description="the alarm journal (SQLite, WAL); None: alarms are not journaled",
    )
    resume: bool = Field(
        default=True,
        description="continue the journal's last run: its alarm states and what it learned "
        "(a restarted twin); --no-resume starts a new twin, the old alarms kept as history",
    )
    viewer: str | None = Field(
        default=None,
        description="also stream the recording to this rerun gRPC server "
        "(rerun+http://127.0.0.1:PORT/proxy; boiler-twin view --live)",
    )
    record_boilers: int = Field(default=16, ge=0, description="boilers logged to the recording")
    status_every_s: float = Field(default=30.0, ge=0, description="wall s between status lines")
    max_waiting_forecasts: int = Field(
        default=256, ge=1, le=100_000, description="fresh and what-if forecasts that may wait"
    )
    watch_every_s: float = Field(
        default=0.25, gt=0, le=10, description="wall s between feed and journal watches"
    )
    deaf_after_s: float = Field(
        default=DEAF_AFTER_S,
        ge=0,
        description="wall s after start before a twin that heard no gateway warns (0: never)",
    )
    snapshot_every_s: float = Field(
        default=5.0, gt=0, le=3600, description="wall s between snapshots of what the twin learned"
    )
    resume_max_gap_s: float = Field(
        default=120.0, ge=0, description="sensor s after a snapshot a boiler may resume from it"
    )
    restart_warmup_s: float = Field(
        default=60.0, ge=0, description="sensor s a boiler started afresh at a restart warms up"
    )
    feed_grace_s: float = Field(
        default=10.0, ge=0, description="wall s after start before a boiler never heard is lost"
    )
    history_states: int = Field(
        default=600,
        ge=0,
        le=100_000,
        description="states each boiler's publisher keeps for subscribers cut off (0: none)",
    )
    history_forecasts: int = Field(
        default=10, ge=0, le=10_000, description="forecasts kept likewise per boiler"
    )
    history_alarms: int = Field(
        default=100, ge=0, le=10_000, description="alarm events kept likewise per alarm"
    )

    @field_validator("model")
    @classmethod
    def _model(cls, v: str) -> str:
        if v not in MODELS:
            raise ValueError(f"unknown model {v!r}; models: {', '.join(sorted(MODELS))}")
        return v

    def boiler_names(self) -> list[str]:
        return [f"b{n}" for n in range(1, self.boilers + 1)]
