"""Settings of the sensor simulator (``boiler-twin sensors``), and the CLI's fault specs.

The zenoh side (endpoints, config file) is a ``zenoh.Config`` built apart
(services.bus.zenoh_config.service_config); these are the simulator's own settings. As a
pydantic-settings object they may also come from the environment
(``BOILER_TWIN_SENSORS_BOILERS=4``); what the command line gives wins.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from services.bus.hearing import DEAF_AFTER_S
from services.bus.keys import Prefix, Vessel
from services.manifest import DEFAULT_SCENARIO as MODEL_SCENARIO
from twin_core.model.fault_kinds import FAULT_KINDS, NO_MAGNITUDE
from twin_core.model.scenario import FaultSpec

DEFAULT_SCENARIO = "in_port"
"""The scenario when none is given: the seed model at steady state, demand from a voyage."""

Publish = Literal["samples", "batches", "both"]


class SensorSettings(BaseSettings):
    """What the simulator runs and how it publishes."""

    model_config = SettingsConfigDict(
        env_prefix="BOILER_TWIN_SENSORS_", extra="forbid", frozen=True, validate_default=True
    )

    boilers: int = Field(default=1, ge=1, le=100_000, description="boilers in the fleet")
    vessel: Vessel = Field(
        default="aurora", description="the vessel's name, a key chunk; with --manifest: the one fed"
    )
    manifest: Path | None = Field(
        default=None,
        description="fleet manifest (TOML/JSON): its boilers, not b1 … bN (docs/manifest.md)",
    )
    prefix: Prefix = Field(default="fleet", description="root of every key")
    speed: float = Field(default=1.0, gt=0, le=1e6, description="sensor time / wall time")
    seed: int = Field(default=0, ge=0, description="seeds coefficients, noise and voyage")
    model: Literal["seed", "bell_astrom"] | None = Field(
        default=None,
        description="the model without --scenario: its steady scenario (seed in_port, "
        "bell_astrom steam_valve_step) with the voyage's demand; default seed",
    )
    scenario: str | None = Field(default=None, description="built-in name or file")
    demand: Literal["scenario", "voyage"] | None = Field(
        default=None, description="steam demand; default: voyage without --scenario"
    )
    voyage_scale: float = Field(default=1.0, gt=0, description="shortens every voyage leg")
    duration_s: float | None = Field(default=None, gt=0, description="sensor time to run")
    dt_s: float = Field(default=0.1, gt=0, le=1.0, description="plant step [s]")
    spread: float = Field(default=0.05, ge=0, le=0.5, description="σ of log coefficients")
    faults: tuple[FaultSpec, ...] = Field(default=(), description="faults from the CLI")
    publish: Publish = "samples"
    history: int = Field(default=0, ge=0, le=10_000, description="samples cached per key")
    publish_plan: bool = Field(
        default=False,
        description="put the voyage's steam-valve schedule as each boiler's voyage plan "
        "(.../plan/demand), so that the twin's forecasts follow it",
    )
    status_every_s: float = Field(default=30.0, ge=0, description="wall s between status")
    deaf_after_s: float = Field(
        default=DEAF_AFTER_S,
        ge=0,
        description="wall s after start before sensors no subscriber matches warn (0: never)",
    )
    source: str | None = Field(
        default=None,
        max_length=128,
        pattern=r"^[!-~]+$",
        description="the gateway's name in every sample; default sensors@{host}",
    )
    store: Path | None = Field(
        default=None, description="keep the fault truths in this voyage store (docs/store.md)"
    )
    run_id: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9_.-]{1,64}$",
        description="the run's id in the store (default: a new one, its UTC start)",
    )

    @property
    def scenario_name(self) -> str:
        # with --model alone, the model's as a manifest's boiler has it
        return self.scenario or (MODEL_SCENARIO[self.model] if self.model else DEFAULT_SCENARIO)

    @property
    def demand_source(self) -> Literal["scenario", "voyage"]:
        if self.demand is not None:
            return self.demand
        return "voyage" if self.scenario is None else "scenario"

    def boiler_names(self) -> list[str]:
        """``b1`` … ``bN``: boiler number n (as in a scenario's ``faults.boilers``)."""
        return [f"b{n}" for n in range(1, self.boilers + 1)]


class FaultSpecError(ValueError):
    """A ``--fault`` spec that does not parse; the message names the part at fault."""


_KEYS = {"start": "start_s", "end": "end_s", "magnitude": "magnitude", "id": "fault_id"}


def parse_fault_spec(text: str) -> FaultSpec:
    """``KIND[:TARGET][,key=value…]`` → a scenario fault, e.g.
    ``stuck:level_a,start=30,end=90,boiler=b2`` or ``steam_leak,start=60,magnitude=0.1``.

    Keys: ``start`` (s, default 0), ``end`` (s), ``magnitude`` (required unless the kind
    uses none), ``boiler`` (``b2``, ``2`` or ``all``, the default; repeatable) and
    ``id``.
    """
    head, *pairs = [p.strip() for p in text.split(",")]
    kind, _, target = head.partition(":")
    if kind not in FAULT_KINDS:
        raise FaultSpecError(
            f"fault {text!r}: unknown kind {kind!r}; kinds: {', '.join(FAULT_KINDS)}"
        )
    doc: dict[str, object] = {"kind": kind, "start_s": 0.0}
    if target:
        doc["target"] = target
    boilers: list[int] = []
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not value:
            raise FaultSpecError(f"fault {text!r}: {pair!r} is not key=value")
        if key == "boiler":
            if value != "all":
                number = value.removeprefix("b")
                if not number.isdigit() or int(number) < 1:
                    raise FaultSpecError(f"fault {text!r}: boiler {value!r} is not b1, b2, …")
                boilers.append(int(number))
        elif key in ("start", "end", "magnitude"):
            try:
                number_value = float(value)
            except ValueError:
                raise FaultSpecError(f"fault {text!r}: {key} {value!r} is not a number") from None
            if not math.isfinite(number_value):
                raise FaultSpecError(f"fault {text!r}: {key} must be finite")
            doc[_KEYS[key]] = number_value
        elif key == "id":
            doc["fault_id"] = value
        else:
            raise FaultSpecError(
                f"fault {text!r}: unknown key {key!r}; keys: start, end, magnitude, boiler, id"
            )
    if boilers:
        doc["boilers"] = boilers
    if "magnitude" not in doc and kind not in NO_MAGNITUDE:
        raise FaultSpecError(f"fault {text!r}: {kind} needs magnitude=…")
    try:
        return FaultSpec.model_validate(doc)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(x) for x in first["loc"])
        msg = first["msg"].removeprefix("Value error, ")
        raise FaultSpecError(f"fault {text!r}: {loc + ': ' if loc else ''}{msg}") from None
