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
    config per identity (gateway-VESSEL, twin-VESSEL, api, operator, engineer, recorder)
    for the services' --zenoh-config; with --shore, also a shore router linked to that
    (vessel) router over mutual TLS with its own password, access control on both sides
    of the link, and the shore's clients (api, operator, engineer, recorder) in
    DIRECTORY/shore. Secret files are 0600. See docs/zenoh.md#security."""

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
    shore: bool = Field(
        default=False,
        description="also a shore router linked to the vessel router (DIRECTORY/shore)",
    )
    link_listen: tuple[str, ...] = Field(
        default=("tls/127.0.0.1:7448",),
        description="with --shore: the vessel router's endpoint for the link, mutual TLS "
        "(repeatable)",
    )
    link: tuple[str, ...] = Field(
        default=("tls/localhost:7448",),
        description="with --shore: where the shore router connects to reach it (its host in "
        "--host) (repeatable)",
    )
    shore_listen: tuple[str, ...] = Field(
        default=("tls/127.0.0.1:7449",),
        description="with --shore: the shore router's TLS endpoint for its clients (repeatable)",
    )
    shore_router: tuple[str, ...] = Field(
        default=("tls/localhost:7449",),
        description="with --shore: the endpoint the shore's clients connect to (repeatable)",
    )
    shore_host: tuple[str, ...] = Field(
        default=("localhost", "127.0.0.1"),
        description="with --shore: a name or address of the shore router, in its certificate "
        "(repeatable)",
    )
    force: bool = Field(default=False, description="replace a fleet already in DIRECTORY")

    def cli_cmd(self) -> None:
        from services.bus.security import Shore, generate

        shore = None
        if self.shore:
            shore = Shore(
                link_listen=self.link_listen,
                link=self.link,
                listen=self.shore_listen,
                routers=self.shore_router,
                hosts=self.shore_host,
            )
        fleet = generate(
            self.directory,
            vessels=self.vessel,
            prefix=self.prefix,
            listen=self.listen,
            routers=self.router,
            hosts=self.host,
            mount_dir=self.mount_dir,
            simulator=self.simulator,
            shore=shore,
            force=self.force,
        )
        print(f"router:      {fleet.router_config}")
        print(f"credentials: {fleet.credentials}  (secret)")
        for name, path in fleet.clients.items():
            print(f"client:      {path}  ({name}, secret)")
        if fleet.shore is not None:
            print(f"shore:       {fleet.shore.router_config}  (secret: the link's password)")
            for name, path in fleet.shore.clients.items():
                print(f"ashore:      {path}  ({name}, secret)")


class SecureCommand(BaseModel):
    """A secured zenoh bus: authentication, TLS and access control for a fleet."""

    model_config = ConfigDict(extra="forbid")

    init: CliSubCommand[SecureInit] = Field(
        description="write a fleet's router config, certificates and client configs"
    )

    def cli_cmd(self) -> None:
        run_subcommand(self, "boiler-twin secure")
