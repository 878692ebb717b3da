"""Settings of the entry points above the services: the demo's, and the check that a
server's port is free before anything starts (every service's own settings are in
services/*/settings.py and api/settings.py)."""

from __future__ import annotations

import errno
import socket
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field


class DemoSettings(BaseModel):
    """What the demo runs: how many boilers, for how long, how fast, and where it writes."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    boilers: int = Field(default=2, ge=1, le=1000, description="boilers b1 … bN of one vessel")
    duration_s: float | None = Field(
        default=None, gt=0, description="sensor seconds to run; unset: until Ctrl-C"
    )
    speed: float = Field(default=10.0, gt=0, le=1e6, description="sensor time / wall time")
    rrd: Path = Field(default=Path("out/demo/twin.rrd"), description="the rerun recording")
    store: Path | None = Field(
        default=None,
        description="the voyage store (docs/store.md); default: store/ beside the recording",
    )
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port of the REST API")
    seed: int = Field(default=0, ge=0, description="seeds coefficients, noise and voyage")
    fault: bool = Field(
        default=True,
        description="a steam leak is injected on the last boiler halfway (--no-fault: none)",
    )
    api: bool = Field(default=True, description="the REST API is served (--no-api: not started)")
    resume: bool = Field(
        default=False,
        description="continue the journal's last twin (its alarms, what it learned); "
        "default: a new run, the journal's older runs kept as history",
    )
    web: bool = Field(
        default=False,
        description="stream the recording to rerun's web viewer on 127.0.0.1 too "
        "(boiler-twin view), served until Ctrl-C",
    )
    web_port: int = Field(default=9090, ge=1, le=65535, description="the web viewer's port")
    web_grpc_port: int = Field(
        default=9876, ge=1, le=65535, description="the web viewer's data (gRPC) port"
    )


def check_port(host: str, port: int) -> None:
    """OSError naming ``host:port`` if a server could not listen there now."""
    with socket.socket() as s:
        # as uvicorn binds: a port left in TIME_WAIT is free, one with a listener is not
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as err:
            reason = "already in use" if err.errno == errno.EADDRINUSE else err.strerror
            raise OSError(err.errno, f"port {port} on {host}: {reason}") from None
