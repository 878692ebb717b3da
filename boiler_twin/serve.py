"""The service commands: ``sensors``, ``inject``, ``twin``, ``api`` and ``demo``.

Each command model is its service's settings class with the command line's own
additions (zenoh endpoints, summary format); pydantic-settings builds the flags from the
fields (boiler_twin.cli). ``cli_cmd`` builds the service's settings from the flags that
were given, so the environment (``BOILER_TWIN_SENSORS_*``, ``BOILER_TWIN_TWIN_*``,
``BOILER_TWIN_API_*``) fills the rest and the command line wins, then runs the service.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import zenoh
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, SecretStr
from pydantic_settings import BaseSettings, CliPositionalArg, CliSuppress

from api.identities import KeyEntry
from api.settings import ApiSettings
from boiler_twin.errors import ExitStatus
from boiler_twin.settings import DemoSettings, check_port
from services.bus.keys import Prefix, Vessel
from services.bus.zenoh_config import Mode, service_config, validate_endpoint
from services.recorder.settings import RecorderSettings
from services.sensors.settings import SensorSettings
from services.twin.settings import TwinSettings
from twin_core.model.fault_kinds import FAULT_KINDS
from twin_core.model.scenario import FaultSpec

Endpoint = Annotated[str, AfterValidator(validate_endpoint)]
"""A zenoh locator, ``tcp/127.0.0.1:7447``."""

FAULT_SPEC = "KIND[:TARGET][,start=S][,end=S][,magnitude=M][,boiler=bN][,id=ID]"


def given(command: BaseModel, settings_cls: type[BaseSettings]) -> dict[str, Any]:
    """The settings of ``settings_cls`` the command line gave (not their defaults)."""
    names = command.model_fields_set & settings_cls.model_fields.keys()
    return {name: getattr(command, name) for name in names}


class ZenohFlags(BaseModel):
    """How a service alone joins zenoh: endpoints, or a config file with them as overrides."""

    connect: tuple[Endpoint, ...] = Field(
        default=(), description="zenoh endpoint to connect to (repeatable)"
    )
    listen: tuple[Endpoint, ...] = Field(
        default=(), description="zenoh endpoint to listen on (repeatable)"
    )
    zenoh_config: Path | None = Field(default=None, description="a zenoh config file (JSON5)")
    mode: Mode | None = Field(
        default=None,
        description="zenoh session mode: auto (the default: a client when it only "
        "--connect-s and a router answers there, else a peer), peer or client; with "
        "--zenoh-config, unset keeps the file's mode",
    )

    def zenoh(self) -> zenoh.Config:
        return service_config(
            connect=self.connect,
            listen=self.listen,
            config_file=self.zenoh_config,
            mode=self.mode,
        )


class SensorsCommand(SensorSettings, ZenohFlags):
    """A fleet of simulated boilers, governed on measured values, publishing their
    sensors on zenoh in sensor time (speed x wall time). Stops on SIGINT/SIGTERM or
    after --duration and prints a summary. Settings also from BOILER_TWIN_SENSORS_*."""

    faults: CliSuppress[tuple[FaultSpec, ...]] = ()
    fault: list[str] = Field(
        default_factory=list,
        description=f"{FAULT_SPEC} (repeatable); kinds: {', '.join(FAULT_KINDS)}",
    )
    batch: bool = Field(default=False, description="same as --publish batches")
    json_summary: bool = Field(default=False, description="print the summary as JSON")

    def cli_cmd(self) -> None:
        from services.sensors.groups import serve
        from services.sensors.service import print_summary
        from services.sensors.settings import parse_fault_spec

        values = given(self, SensorSettings)
        if self.fault:
            values["faults"] = tuple(parse_fault_spec(spec) for spec in self.fault)
        if self.batch and "publish" not in values:
            values["publish"] = "batches"
        summary = serve(self.zenoh(), SensorSettings(**values))
        print_summary(summary, as_json=self.json_summary)


class InjectCommand(ZenohFlags):
    """Sends a fault command to a running boiler-twin sensors and prints its answer per
    boiler; exit status 1 if any boiler refused it."""

    model_config = ConfigDict(extra="forbid")

    spec: CliPositionalArg[str] = Field(
        description=f"{FAULT_SPEC}, boiler= required; kinds: {', '.join(FAULT_KINDS)}"
    )
    vessel: Vessel = Field(default="aurora", description="the vessel's name")
    prefix: Prefix = Field(default="fleet", description="root of every key")
    timeout: float = Field(default=5.0, gt=0, description="seconds to wait for answers")

    def cli_cmd(self) -> None:
        from services.bus import KeySpace
        from services.sensors.inject import commands, main

        targets = commands(self.spec, self.vessel, KeySpace(self.prefix))
        status = main(self.zenoh(), targets, timeout_s=self.timeout)
        if status:
            raise ExitStatus(status)


class TwinCommand(TwinSettings, ZenohFlags):
    """Subscribes to the boilers' sensors on zenoh, estimates their state with its
    uncertainty in sensor time, publishes states and forecasts, answers queries for the
    latest and for what-if forecasts. Stops on SIGINT/SIGTERM, after --duration of sensor
    time or --idle-timeout without samples, and prints a summary. Settings also from
    BOILER_TWIN_TWIN_*."""

    json_summary: bool = Field(default=False, description="print the summary as JSON")

    def cli_cmd(self) -> None:
        from services.twin.service import main, print_summary

        summary = main(self.zenoh(), TwinSettings(**given(self, TwinSettings)))
        print_summary(summary, as_json=self.json_summary)


class RecorderCommand(RecorderSettings, ZenohFlags):
    """Keeps the twins' states, forecasts and alarm events of every vessel (or one) in
    NDJSON files under --out, recovering what a cut link held back once it heals, and
    the twins' liveliness (a vessel out of contact). Stops on SIGINT/SIGTERM or after
    --duration (wall s). Settings also from BOILER_TWIN_RECORDER_*."""

    json_summary: bool = Field(default=False, description="print the summary as JSON")

    def cli_cmd(self) -> None:
        from services.recorder.service import main, print_summary

        summary = main(self.zenoh(), RecorderSettings(**given(self, RecorderSettings)))
        print_summary(summary, as_json=self.json_summary)


class ApiCommand(ApiSettings):
    """The REST API on http://127.0.0.1:PORT (OpenAPI at /openapi.json, docs at /docs).
    Settings also from BOILER_TWIN_API_* in the environment; the key for writes from
    BOILER_TWIN_API_KEY (never a flag: a command line is visible to every user)."""

    api_key: CliSuppress[SecretStr | None] = None
    keys: CliSuppress[tuple[KeyEntry, ...]] = ()

    def cli_cmd(self) -> None:
        from api.main import run

        settings = ApiSettings(**given(self, ApiSettings))
        check_port(settings.host, settings.port)
        run(settings)


class DemoCommand(DemoSettings):
    """Simulated sensors -> zenoh -> twin -> REST API on http://127.0.0.1:PORT, and a
    rerun recording, on embedded defaults (nothing else to start). A steam leak is
    injected on the last boiler halfway through. Stops after --duration of sensor time
    or on Ctrl-C."""

    def cli_cmd(self) -> None:
        from boiler_twin.demo import main
        from services.twin.service import print_summary

        print_summary(main(DemoSettings(**self.model_dump())))
