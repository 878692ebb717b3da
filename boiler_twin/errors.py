"""Every way a command fails, as the one line ``boiler-twin`` prints on stderr.

contract.md: on bad input, one line naming the field or file at fault and a non-zero
status (2 here), never a traceback. ``one_line`` turns each failure the commands know
into that line; the command line (boiler_twin.cli) adds the program's name.
"""

from __future__ import annotations

import re

from pydantic import BaseModel
from pydantic_settings import CliApp, get_subcommand

BAD_INPUT = 2
"""Exit status of every error ``one_line`` describes."""
INTERRUPTED = 130
"""Exit status after Ctrl-C (128 + SIGINT), as a shell reports it."""


class CliError(Exception):
    """Bad input found by a command itself; the message is the line printed."""


class UsageError(Exception):
    """A command line argparse cannot parse; the message names the command, as
    ``boiler-twin scenario run: error: …``."""


class ExitStatus(Exception):  # noqa: N818 (an outcome, not an error)
    """A command that ran but ends with a non-zero status (``inject``: a boiler refused)."""

    def __init__(self, status: int) -> None:
        super().__init__(status)
        self.status = status


def run_subcommand(command: BaseModel, prog: str) -> None:
    """Run the subcommand given to ``command`` (``prog``); UsageError if none was."""
    if get_subcommand(command, is_required=False) is None:
        names = [f.alias or n for n, f in type(command).model_fields.items() if f.metadata]
        raise UsageError(
            f"{prog}: error: a command is required: {', '.join(names)} (see {prog} --help)"
        )
    CliApp.run_subcommand(command)


# zenoh's Rust errors end each clause with the source line that raised it
_RUST_LOCATION = re.compile(r"\s+at \S+\.rs:\d+\.?")


def flatten(text: str) -> str:
    """A message on one line, without the Rust source locations zenoh puts in it."""
    return " ".join(_RUST_LOCATION.sub("", text).split())


def one_line(err: BaseException) -> str | None:
    """The error line for a failure a command may meet (None: not one of them).

    Bad values (ValueError: a scenario file, a fault spec, an endpoint), files and
    ports (OSError), the journal (JournalError) and zenoh (ZError: an endpoint that
    cannot be listened on, a router that refuses the session). Validation errors of
    the settings are named by their flag in boiler_twin.cli.
    """
    import zenoh

    from services.journal.store import JournalError

    if isinstance(err, CliError | JournalError | ValueError):
        return flatten(str(err))
    if isinstance(err, zenoh.ZError):
        text = f"zenoh: {flatten(str(err))}"
        if "Unable to connect" in text:
            text += (
                " (is a router or peer up there? for a secured bus: the user and password"
                " of the --zenoh-config, and its CA, must be the fleet's; docs/zenoh.md)"
            )
        return text
    if isinstance(err, OSError):
        where = f"{err.filename}: " if err.filename else ""
        return flatten(f"{where}{err.strerror or err}")
    return None
