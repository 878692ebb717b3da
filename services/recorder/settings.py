"""Settings of ``boiler-twin recorder``: what it keeps, where, and how often it says so."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.bus.keys import Prefix, Vessel

Kind = Literal["states", "forecasts", "alarms"]
KINDS: tuple[Kind, ...] = ("states", "forecasts", "alarms")


class RecorderSettings(BaseSettings):
    """Every field has a default; ``BOILER_TWIN_RECORDER_<FIELD>`` in the environment too."""

    model_config = SettingsConfigDict(
        env_prefix="BOILER_TWIN_RECORDER_", extra="forbid", frozen=True, validate_default=True
    )

    out: Path = Field(default=Path("out/shore"), description="directory of the record")
    vessel: Vessel | None = Field(default=None, description="one vessel (default: all)")
    prefix: Prefix = Field(default="fleet", description="root of every key")
    kinds: list[str] = Field(
        default=list(KINDS), min_length=1, description=f"what to keep: {', '.join(KINDS)}"
    )
    duration_s: float | None = Field(default=None, gt=0, description="stop after (wall s)")
    flush_every_s: float = Field(default=0.5, gt=0, le=60, description="wall s between writes")
    max_buffered: int = Field(
        default=100_000, ge=1, description="lines held while the disk refuses them"
    )
    status_every_s: float = Field(default=30.0, ge=0, description="wall s between status")
    store: Path | None = Field(
        default=None,
        description="also keep them in this voyage store (Parquet per vessel, boiler and "
        "day; docs/store.md)",
    )

    @field_validator("kinds")
    @classmethod
    def _kinds(cls, v: list[str]) -> list[str]:
        unknown = [k for k in v if k not in KINDS]
        if unknown:
            raise ValueError(f"unknown kind {unknown[0]!r}; kinds: {', '.join(KINDS)}")
        return list(dict.fromkeys(v))
