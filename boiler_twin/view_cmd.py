"""``boiler-twin view [RECORDING] [--port P]``: rerun's web viewer on loopback, offline
(dashboards.web_viewer, docs/recording.md)."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field
from pydantic_settings import CliPositionalArg

from boiler_twin.errors import CliError

RRD_MAGIC = b"RRF2"
"""The first bytes of a rerun recording (rerun 0.41's .rrd)."""


def check_recording(path: Path) -> None:
    """CliError naming ``path`` unless it is a readable rerun recording."""
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC))
    except IsADirectoryError:
        raise CliError(f"{path}: a directory, not a recording (.rrd)") from None
    except OSError as err:
        raise CliError(f"{path}: {err.strerror}") from None
    if head != RRD_MAGIC:
        raise CliError(f"{path}: not a rerun recording (no {RRD_MAGIC.decode()} header)")


class ViewCommand(BaseModel):
    """Serves rerun's web viewer on 127.0.0.1 with a recording (or, without one, a
    server a twin streams to: boiler-twin twin --viewer URL), offline (no request leaves
    the machine), and prints the URL to open. Stops on Ctrl-C or SIGTERM."""

    model_config = ConfigDict(extra="forbid")

    recording: CliPositionalArg[Path | None] = Field(
        default=None, description="the .rrd to show (none: a live server)"
    )
    port: int = Field(default=9090, ge=1, le=65535, description="TCP port of the viewer's page")
    grpc_port: int = Field(
        default=9876, ge=1, le=65535, description="TCP port of the data (the page's gRPC)"
    )
    memory_limit: str = Field(
        default="1GiB",
        pattern=r"^[0-9]+(\.[0-9]+)?\s*([KMGT]i?B|B|%)$",
        description="what rerun's server buffers at most (16GB, 50%)",
    )

    def cli_cmd(self) -> None:
        from dashboards.web_viewer import ViewerError, WebViewer
        from services.sensors.service import stop_on_signals

        if self.recording is not None:
            check_recording(self.recording)
        if self.port == self.grpc_port:
            raise CliError(f"--port and --grpc-port: both {self.port}; they must differ")
        viewer = WebViewer(
            self.recording,
            port=self.port,
            grpc_port=self.grpc_port,
            memory_limit=self.memory_limit,
        )
        stop = threading.Event()
        caught: list[str] = []
        with stop_on_signals(stop, caught):
            try:
                viewer.start()
            except ViewerError as err:
                raise CliError(str(err)) from None
            try:
                what = self.recording if self.recording is not None else "a live server"
                print(f"view: {what} in rerun's web viewer (offline); open:", file=sys.stderr)
                print(viewer.url, flush=True)
                if self.recording is None:
                    print(
                        f"view: stream to it with boiler-twin twin --viewer {viewer.grpc_url}",
                        file=sys.stderr,
                    )
                print("view: Ctrl-C stops", file=sys.stderr, flush=True)
                while not stop.wait(0.5):
                    if not viewer.alive():
                        raise CliError("rerun's web viewer ended by itself")
            finally:
                viewer.stop()
        print(f"view: stopped ({caught[0] if caught else 'done'})", file=sys.stderr)
