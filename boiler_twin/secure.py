"""``boiler-twin secure init DIR``: the files of a secured fleet bus (services.bus.security).

A pydantic model per command, its flags built by pydantic-settings (boiler_twin.cli).
"""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliPositionalArg, CliSubCommand

from boiler_twin.errors import run_subcommand
from services.bus.keys import Prefix, Vessel


class SecureInit(BaseModel):
    """Writes, for a fleet, zenoh's own security: a router config (TLS with a CA and
    certificate made here, user/password authentication, access control) and one client
    config per identity (gateway-VESSEL, twin-VESSEL, api, operator, engineer) for the
    services' --zenoh-config. Secret files are 0600. See docs/zenoh.md#security."""

    model_config = ConfigDict(extra="forbid")

    directory: CliPositionalArg[Path] = Field(description="where to write (created)")
    vessel: list[Vessel] = Field(description="a vessel of the fleet (repeatable)")
    prefix: Prefix = Field(default="fleet", description="root of every key")
    listen: tuple[str, ...] = Field(
        default=("tls/127.0.0.1:7447",),
        description="the router's TLS endpoint (repeatable)",
    )
    router: tuple[str, ...] = Field(
        default=("tls/localhost:7447",),
        description="the router endpoint the clients connect to (repeatable)",
    )
    host: tuple[str, ...] = Field(
        default=("localhost", "127.0.0.1", "zenohd"),
        description="a name or address of the router, in its certificate (repeatable)",
    )
    mount_dir: Path | None = Field(
        default=None,
        description="where the files are at run time (a container's mount); default: DIRECTORY",
    )
    simulator: bool = Field(
        default=True,
        description="the gateways are the simulator, answering sim/fault and sim/truth "
        "(--no-simulator: real gateways, no rights there)",
    )
    force: bool = Field(default=False, description="replace a fleet already in DIRECTORY")

    def cli_cmd(self) -> None:
        from services.bus.security import generate

        fleet = generate(
            self.directory,
            vessels=self.vessel,
            prefix=self.prefix,
            listen=self.listen,
            routers=self.router,
            hosts=self.host,
            mount_dir=self.mount_dir,
            simulator=self.simulator,
            force=self.force,
        )
        print(f"router:      {fleet.router_config}")
        print(f"credentials: {fleet.credentials}  (secret)")
        for name, path in fleet.clients.items():
            print(f"client:      {path}  ({name}, secret)")


class SecureCommand(BaseModel):
    """A secured zenoh bus: authentication, TLS and access control for a fleet."""

    model_config = ConfigDict(extra="forbid")

    init: CliSubCommand[SecureInit] = Field(
        description="write a fleet's router config, certificates and client configs"
    )

    def cli_cmd(self) -> None:
        run_subcommand(self, "boiler-twin secure")
