"""The ``boiler-twin`` command line (contract.md), built by pydantic-settings from the
command models: one subcommand per field of ``BoilerTwin``, one flag per field of its
model (boiler_twin.offline, boiler_twin.serve).

Flags are the fields in kebab case; a field in seconds also takes its flag without the
unit (``duration_s``: ``--duration``), and the API's ``zenoh_connect`` / ``zenoh_listen``
/ ``zenoh_mode`` are ``--connect`` / ``--listen`` / ``--mode`` as in the other services.
Exit status 0 on success; on bad input one line on stderr naming the flag, file or
endpoint at fault and status 2, never a traceback; 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from typing import Any, NoReturn

from pydantic import BaseModel, Field, ValidationError
from pydantic_settings import (
    BaseSettings,
    CliApp,
    CliSettingsSource,
    CliSubCommand,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    SettingsError,
    get_subcommand,
)

from boiler_twin.api_key_cmd import ApiKeyCommand
from boiler_twin.calibrate_cmd import CalibrateCommand
from boiler_twin.errors import BAD_INPUT, INTERRUPTED, ExitStatus, UsageError, one_line
from boiler_twin.manifest_cmd import ManifestCommand
from boiler_twin.offline import ScenarioCommand, StructureCommand
from boiler_twin.replay_cmd import ReplayCommand
from boiler_twin.report_cmd import ReportCommand
from boiler_twin.secure import SecureCommand
from boiler_twin.serve import (
    ApiCommand,
    DemoCommand,
    InjectCommand,
    RecorderCommand,
    SensorsCommand,
    TwinCommand,
)
from boiler_twin.tune_cmd import TuneCommand
from boiler_twin.view_cmd import ViewCommand

PROG = "boiler-twin"


def _shortcuts(*models: type[BaseModel]) -> dict[str, str]:
    """Flag → the shorter flag it also goes by: seconds without their unit."""
    short = {"zenoh-connect": "connect", "zenoh-listen": "listen", "zenoh-mode": "mode"}
    for model in models:
        for name in model.model_fields:
            flag = name.replace("_", "-")
            if flag.endswith("-s") and flag[:-2].replace("-", "_") not in model.model_fields:
                short[flag] = flag[:-2]
    return short


SHORTCUTS = _shortcuts(SensorsCommand, TwinCommand, ApiCommand, DemoCommand, RecorderCommand)


class BoilerTwin(BaseSettings):
    """Boiler Twin: a digital twin of a ship's steam boiler."""

    model_config = SettingsConfigDict(
        cli_prog_name=PROG,
        cli_kebab_case=True,
        cli_implicit_flags="toggle",
        cli_enforce_required=True,
        cli_hide_none_type=True,
        cli_avoid_json=True,
        cli_exit_on_error=False,
        cli_shortcuts=SHORTCUTS,
    )

    version: bool = Field(default=False, description="print the version and exit")
    scenario: CliSubCommand[ScenarioCommand] = Field(
        description="offline scenarios (what-if simulations)"
    )
    structure: CliSubCommand[StructureCommand] = Field(
        description="causal links and feedback loops of a model"
    )
    sensors: CliSubCommand[SensorsCommand] = Field(
        description="simulated boilers publishing their sensors on zenoh"
    )
    inject: CliSubCommand[InjectCommand] = Field(
        description="inject a fault into running simulated sensors, over zenoh"
    )
    twin: CliSubCommand[TwinCommand] = Field(
        description="the twin: estimates and forecasts in step with the sensors"
    )
    demo: CliSubCommand[DemoCommand] = Field(
        description="the whole system on this machine: sensors, twin, REST API"
    )
    api: CliSubCommand[ApiCommand] = Field(
        description="the REST API (FastAPI under uvicorn) over the twin and runs"
    )
    api_key: CliSubCommand[ApiKeyCommand] = Field(
        description="named keys of the REST API: make one (its hash for the server)"
    )
    recorder: CliSubCommand[RecorderCommand] = Field(
        description="keep the twins' states, forecasts and alarms, recovered across link cuts"
    )
    replay: CliSubCommand[ReplayCommand] = Field(
        description="the twin again over a recorded voyage (a store or a CSV export)"
    )
    view: CliSubCommand[ViewCommand] = Field(
        description="rerun's web viewer on 127.0.0.1, offline: a recording, or live"
    )
    report: CliSubCommand[ReportCommand] = Field(
        description="a voyage's diagnosis report: one self-contained HTML file"
    )
    tune: CliSubCommand[TuneCommand] = Field(
        description="PI gains for the governors from the model over scenarios"
    )
    calibrate: CliSubCommand[CalibrateCommand] = Field(
        description="each boiler's model coefficients fitted to a recorded voyage"
    )
    secure: CliSubCommand[SecureCommand] = Field(
        description="a secured zenoh bus: router and client configs, certificates"
    )
    manifest: CliSubCommand[ManifestCommand] = Field(
        description="the fleet manifest: write one for --boilers N, check a file"
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        # the command line only: each service's settings read their own environment
        return (init_settings,)

    def cli_cmd(self) -> None:
        if self.version:
            print(f"{PROG} {package_version()}")
            return
        if get_subcommand(self, is_required=False) is None:
            raise UsageError(
                f"{PROG}: error: a command is required: {', '.join(commands())} (see {PROG} --help)"
            )
        CliApp.run_subcommand(self)


def package_version() -> str:
    """The version of the installed distribution (its metadata, not the source tree)."""
    try:
        return version(PROG)
    except PackageNotFoundError:
        return "unknown (not installed)"


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is an exception with one line (contract.md)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: error: {message} (see {self.prog} --help)")


def _add_argument(parser: argparse.ArgumentParser, *names: str, **kwargs: Any) -> Any:
    """argparse's ``add_argument`` as pydantic-settings calls it, with two changes."""
    # pydantic-settings splits each value of a list flag at its commas; a fault spec has
    # commas of its own, so each --fault value goes on as one quoted (JSON) string
    if kwargs.get("dest") == "sensors.fault":
        kwargs["type"] = _one_item
    # the metavar of a repeatable flag is one value's type (INT, not list[int]), in capitals
    metavar = kwargs.get("metavar")
    if isinstance(metavar, str) and not metavar.startswith("{"):
        if kwargs.get("action") == "append":
            metavar = metavar.partition("[")[2].partition(",")[0].rstrip("]") or metavar
        kwargs["metavar"] = metavar.upper()
    return parser.add_argument(*names, **kwargs)


def _one_item(value: str) -> str:
    if '"' in value or "\\" in value:
        raise argparse.ArgumentTypeError(f"{value!r}: quotes and backslashes are not allowed")
    return f'"{value}"'


def cli_source() -> CliSettingsSource[OneLineParser]:
    """The command line's parser, connected to the command models."""
    parser = OneLineParser(
        prog=PROG,
        description=BoilerTwin.__doc__,
        allow_abbrev=False,
    )
    return CliSettingsSource(
        BoilerTwin,
        root_parser=parser,
        add_argument_method=_add_argument,
        formatter_class=argparse.HelpFormatter,
    )


def commands() -> list[str]:
    """The subcommands, in the order of the help."""
    return [n for n, f in BoilerTwin.model_fields.items() if f.annotation is not bool]


def parse(argv: Sequence[str]) -> BoilerTwin:
    """The command line parsed and validated, not run (UsageError, ValidationError)."""
    return BoilerTwin(_cli_settings_source=cli_source()(args=list(argv)))


def flag(loc: tuple[int | str, ...]) -> str:
    """The flag of a validation error's location (``sensors.duration_s``: ``--duration``)."""
    model: type[BaseModel] = BoilerTwin
    for part in loc:
        field = model.model_fields.get(str(part))
        sub = _subcommand_model(field.annotation) if field is not None else None
        if sub is None:
            name = str(part) if field is None or field.alias is None else field.alias
            name = name.replace("_", "-")
            return f"--{SHORTCUTS.get(name, name)}"
        model = sub
    return "command"


def _subcommand_model(annotation: Any) -> type[BaseModel] | None:
    for arg in getattr(annotation, "__args__", ()):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return None


def _validation_line(err: ValidationError) -> str:
    first = err.errors()[0]
    message = first["msg"].removeprefix("Value error, ")
    return f"{flag(first['loc'])}: {' '.join(message.split())}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``boiler-twin ARGV``; the exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        CliApp.run(BoilerTwin, cli_args=args, cli_settings_source=cli_source())
        sys.stdout.flush()
    except BrokenPipeError:
        # the reader stopped early (| head): what is left of stdout goes nowhere
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return INTERRUPTED
    except ExitStatus as done:
        return done.status
    except UsageError as err:
        print(err, file=sys.stderr)
        return BAD_INPUT
    except ValidationError as err:
        print(f"{PROG}: error: {_validation_line(err)}", file=sys.stderr)
        return BAD_INPUT
    except SettingsError as err:
        first = str(err).splitlines()[0].removeprefix("error parsing CLI: ")
        print(f"{PROG}: error: {first}", file=sys.stderr)
        return BAD_INPUT
    except Exception as err:
        known = one_line(err)
        if known is None:
            # a failure no command expects: still one line, and not the status of bad input
            text = " ".join(str(err).split())
            print(f"{PROG}: internal error: {type(err).__name__}: {text}", file=sys.stderr)
            return 1
        print(f"{PROG}: error: {known}", file=sys.stderr)
        return BAD_INPUT
    return 0
