"""The ``boiler-twin`` command line (contract.md).

Exit status 0 on success; on bad input a one-line error on stderr naming the field or
file at fault and status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar, cast

from twin_core.model import scenario as scenarios
from twin_core.model.models import MODELS, get_model

T = TypeVar("T")


class CliError(Exception):
    """Bad input from the command line; printed as one line."""


def _scenario_list(args: argparse.Namespace) -> int:
    for name in scenarios.builtin_names():
        s = scenarios.builtin(name)
        print(f"{name}\t{s.model}\t{s.duration_s:g} s\t{s.description}")
    return 0


def _scenario_run(args: argparse.Namespace) -> int:
    from services.offline import run_scenario

    s = scenarios.resolve(args.scenario)
    result = run_scenario(s, Path(args.out), show_progress=not args.quiet)
    steps = s.n_steps
    print(
        f"scenario {s.name} ({s.model}): {steps} steps of {s.dt_s:g} s simulated in "
        f"{result.simulate_s * 1e3:.0f} ms; outputs written in {result.total_s:.2f} s"
    )
    print(f"  trajectory: {result.csv}")
    for p in result.plots:
        print(f"  plot:       {p}")
    print(f"  recording:  {result.recording}  (open with: rerun {result.recording})")
    return 0


def _structure(args: argparse.Namespace) -> int:
    from twin_core.model import structure

    model = get_model(args.model)
    st = structure.derive(model, governors=args.governors)
    if args.out:
        from dashboards.structure_diagram import draw

        draw(st, Path(args.out))
    if args.json:
        print(json.dumps(st.to_json(), indent=2))
    else:
        print(st.to_text())
    if args.out:
        print(f"diagram: {args.out}", file=sys.stderr)
    return 0


def _sensors(args: argparse.Namespace) -> int:
    from services.bus.zenoh_config import service_config
    from services.sensors.service import main as run_sensors
    from services.sensors.service import print_summary
    from services.sensors.settings import SensorSettings, parse_fault_spec

    given = {
        "boilers": args.boilers,
        "vessel": args.vessel,
        "prefix": args.prefix,
        "speed": args.speed,
        "seed": args.seed,
        "scenario": args.scenario,
        "demand": args.demand,
        "voyage_scale": args.voyage_scale,
        "duration_s": args.duration,
        "dt_s": args.dt,
        "spread": args.spread,
        "publish": "batches" if args.batch and args.publish is None else args.publish,
        "history": args.history,
        "status_every_s": args.status_every,
    }
    if args.fault:
        given["faults"] = tuple(parse_fault_spec(spec) for spec in args.fault)
    flags = {"duration_s": "duration", "dt_s": "dt", "status_every_s": "status-every"}
    settings = build_settings(SensorSettings, given, flags)
    config = service_config(
        connect=args.connect or (), listen=args.listen or (), config_file=args.zenoh_config
    )
    summary = run_sensors(config, settings)
    print_summary(summary, as_json=args.json_summary)
    return 0


def _add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to"
    )
    p.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on"
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh config file (JSON5)")


def _add_sensors_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from twin_core.plant.faults import FAULT_KINDS

    se = sub.add_parser(
        "sensors",
        help="simulated boilers publishing their sensors on zenoh",
        description="A fleet of simulated boilers, governed on measured values, publishing "
        "their sensors on zenoh in sensor time (speed x wall time). Stops on SIGINT/SIGTERM "
        "or after --duration and prints a summary.",
    )
    se.add_argument("--boilers", type=int, metavar="N", help="boilers in the fleet (default 1)")
    se.add_argument("--vessel", help="the vessel's name (default aurora)")
    se.add_argument("--prefix", help="root of every key (default fleet)")
    se.add_argument("--speed", type=float, metavar="X", help="sensor time / wall time (1)")
    se.add_argument("--seed", type=int, metavar="S", help="random seed (default 0)")
    se.add_argument(
        "--scenario", metavar="NAME-or-FILE", help="model, governors, demand, faults (in_port)"
    )
    se.add_argument(
        "--demand",
        choices=["scenario", "voyage"],
        help="steam demand: the scenario's schedule or a voyage profile drawn from the seed "
        "(default: voyage without --scenario, else scenario)",
    )
    se.add_argument("--voyage-scale", type=float, metavar="F", help="shorten voyage legs by F")
    se.add_argument("--duration", type=float, metavar="S", help="run S s of sensor time")
    se.add_argument("--dt", type=float, metavar="S", help="plant step in s (default 0.1)")
    se.add_argument("--spread", type=float, help="spread of the true coefficients (0.05)")
    se.add_argument(
        "--fault",
        action="append",
        metavar="SPEC",
        help="KIND[:TARGET][,start=S][,end=S][,magnitude=M][,boiler=bN][,id=ID]; kinds: "
        + ", ".join(FAULT_KINDS),
    )
    se.add_argument(
        "--publish", choices=["samples", "batches", "both"], help="what to put (samples)"
    )
    se.add_argument("--batch", action="store_true", help="same as --publish batches")
    se.add_argument("--history", type=int, metavar="N", help="samples cached per key (0)")
    se.add_argument("--status-every", type=float, metavar="S", help="status line every S s")
    se.add_argument("--json-summary", action="store_true", help="print the summary as JSON")
    _add_zenoh_arguments(se)
    se.set_defaults(func=_sensors)


def _api(args: argparse.Namespace) -> int:
    from api.main import run
    from api.settings import ApiSettings

    given = {
        "port": args.port,
        "zenoh_connect": tuple(args.connect) if args.connect else None,
        "zenoh_listen": tuple(args.listen) if args.listen else None,
        "zenoh_config": args.zenoh_config,
        "journal": args.journal,
    }
    flags = {"zenoh_connect": "connect", "zenoh_listen": "listen"}
    run(build_settings(ApiSettings, given, flags))
    return 0


def _add_api_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    ap = sub.add_parser(
        "api",
        help="the REST API (FastAPI under uvicorn) over the twin and scenario runs",
        description="The REST API on http://127.0.0.1:PORT (OpenAPI at /openapi.json, docs "
        "at /docs). Settings also from BOILER_TWIN_API_* in the environment; the key for "
        "writes from BOILER_TWIN_API_KEY.",
    )
    ap.add_argument("--port", type=int, metavar="P", help="TCP port (default 8000)")
    ap.add_argument("--journal", metavar="FILE", help="the twin's alarm journal (SQLite)")
    _add_zenoh_arguments(ap)
    ap.set_defaults(func=_api)


def build_settings(cls: type[T], given: dict[str, Any], flags: dict[str, str]) -> T:
    """Settings from the given options (None: not given); CliError naming the flag."""
    from pydantic import ValidationError

    try:
        return cls(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as err:
        first = err.errors()[0]
        name = str(first["loc"][0]) if first["loc"] else "settings"
        flag = flags.get(name, name).replace("_", "-")
        msg = first["msg"].removeprefix("Value error, ")
        raise CliError(f"--{flag}: {msg}") from None


def _twin(args: argparse.Namespace) -> int:
    from services.bus.zenoh_config import service_config
    from services.twin.service import main as run_twin
    from services.twin.service import print_summary
    from services.twin.settings import TwinSettings

    given = {
        "boilers": args.boilers,
        "vessel": args.vessel,
        "prefix": args.prefix,
        "model": args.model,
        "lateness_s": args.lateness,
        "horizon_s": args.horizon,
        "forecast_every_s": args.forecast_every,
        "state_every_s": args.state_every,
        "duration_s": args.duration,
        "idle_timeout_s": args.idle_timeout,
        "rrd": args.rrd,
        "journal": args.journal,
        "status_every_s": args.status_every,
    }
    flags = {
        "lateness_s": "lateness",
        "horizon_s": "horizon",
        "forecast_every_s": "forecast-every",
        "state_every_s": "state-every",
        "duration_s": "duration",
        "idle_timeout_s": "idle-timeout",
        "status_every_s": "status-every",
    }
    settings = build_settings(TwinSettings, given, flags)
    config = service_config(
        connect=args.connect or (), listen=args.listen or (), config_file=args.zenoh_config
    )
    summary = run_twin(config, settings)
    print_summary(summary, as_json=args.json_summary)
    return 0


def _add_twin_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    tw = sub.add_parser(
        "twin",
        help="the twin: estimates and forecasts in step with the sensor streams",
        description="Subscribes to the boilers' sensors on zenoh, estimates their state with "
        "its uncertainty in sensor time, publishes states and forecasts, answers queries for "
        "the latest and for what-if forecasts. Stops on SIGINT/SIGTERM, after --duration of "
        "sensor time or --idle-timeout without samples, and prints a summary.",
    )
    tw.add_argument("--boilers", type=int, metavar="N", help="boilers served, b1..bN (1)")
    tw.add_argument("--vessel", help="the vessel's name (default aurora)")
    tw.add_argument("--prefix", help="root of every key (default fleet)")
    tw.add_argument("--model", choices=sorted(MODELS), help="the model (default seed)")
    tw.add_argument("--lateness", type=float, metavar="S", help="wait for late samples (0.2)")
    tw.add_argument("--horizon", type=float, metavar="S", help="forecast horizon (600)")
    tw.add_argument("--forecast-every", type=float, metavar="S", help="forecast cadence (1)")
    tw.add_argument("--state-every", type=float, metavar="S", help="state cadence (0: each)")
    tw.add_argument("--duration", type=float, metavar="S", help="stop after S s sensor time")
    tw.add_argument("--idle-timeout", type=float, metavar="S", help="stop after S s idle")
    tw.add_argument("--rrd", metavar="PATH", help="write the rerun recording to PATH")
    tw.add_argument(
        "--journal", metavar="FILE", help="alarm journal, SQLite (out/twin/journal.sqlite)"
    )
    tw.add_argument("--status-every", type=float, metavar="S", help="status line every S s")
    tw.add_argument("--json-summary", action="store_true", help="print the summary as JSON")
    _add_zenoh_arguments(tw)
    tw.set_defaults(func=_twin)


def _demo(args: argparse.Namespace) -> int:
    from services.demo import DemoSettings
    from services.demo import main as run_demo
    from services.twin.service import print_summary

    if args.boilers < 1:
        raise CliError("--boilers: must be at least 1")
    if args.speed <= 0:
        raise CliError("--speed: must be a positive number")
    if args.duration is not None and args.duration <= 0:
        raise CliError("--duration: must be a positive number of seconds")
    if not 0 <= args.port <= 65535:
        raise CliError("--port: must be a TCP port number, 0 to 65535")
    settings = DemoSettings(
        boilers=args.boilers,
        duration_s=args.duration,
        speed=args.speed,
        rrd=Path(args.rrd),
        port=args.port,
        seed=args.seed,
        fault=not args.no_fault,
        api=not args.no_api,
    )
    print_summary(run_demo(settings))
    return 0


def _add_demo_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    de = sub.add_parser(
        "demo",
        help="the whole system on this machine: sensors, twin, REST API, recording",
        description="Simulated sensors -> zenoh -> twin -> REST API on http://127.0.0.1:PORT, "
        "and a rerun recording, on embedded defaults (nothing else to start). A steam leak "
        "is injected on the last boiler halfway through. Stops after --duration of sensor "
        "time or on Ctrl-C.",
    )
    de.add_argument("--boilers", type=int, default=2, metavar="N", help="boilers (2)")
    de.add_argument(
        "--duration", type=float, default=None, metavar="S", help="sensor seconds (forever)"
    )
    de.add_argument("--speed", type=float, default=10.0, metavar="X", help="time factor (10)")
    de.add_argument("--rrd", default="out/demo/twin.rrd", metavar="PATH", help="recording")
    de.add_argument("--port", type=int, default=8000, metavar="P", help="REST port (8000)")
    de.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (0)")
    de.add_argument("--no-fault", action="store_true", help="no steam leak")
    de.add_argument("--no-api", action="store_true", help="no REST API")
    de.set_defaults(func=_demo)


def _inject(args: argparse.Namespace) -> int:
    from services.bus import KeySpace
    from services.bus.zenoh_config import service_config
    from services.sensors.inject import commands
    from services.sensors.inject import main as send_commands

    targets = commands(args.spec, args.vessel, KeySpace(args.prefix))
    config = service_config(
        connect=args.connect or (), listen=args.listen or (), config_file=args.zenoh_config
    )
    return send_commands(config, targets, timeout_s=args.timeout)


def _add_inject_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from twin_core.plant.faults import FAULT_KINDS

    ij = sub.add_parser(
        "inject",
        help="inject a fault into running simulated sensors, over zenoh",
        description="Sends a fault command to a running boiler-twin sensors and prints its "
        "answer per boiler; exit status 1 if any boiler refused it. Kinds: "
        + ", ".join(FAULT_KINDS),
    )
    ij.add_argument("spec", help="KIND[:TARGET][,start=S][,end=S][,magnitude=M],boiler=bN[,id=ID]")
    ij.add_argument("--vessel", default="aurora", help="the vessel's name (aurora)")
    ij.add_argument("--prefix", default="fleet", help="root of every key (fleet)")
    ij.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for answers")
    _add_zenoh_arguments(ij)
    ij.set_defaults(func=_inject)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr (contract.md), status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="boiler-twin", description="Boiler Twin: a digital twin of a ship's steam boiler."
    )
    sub = cast(
        "argparse._SubParsersAction[argparse.ArgumentParser]",
        parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser),
    )

    sc = sub.add_parser("scenario", help="offline scenarios (what-if simulations)")
    sc_sub = sc.add_subparsers(dest="action", required=True)
    sc_list = sc_sub.add_parser("list", help="the built-in scenarios, one per line, name first")
    sc_list.set_defaults(func=_scenario_list)
    sc_run = sc_sub.add_parser("run", help="run a scenario offline")
    sc_run.add_argument("scenario", help="a built-in scenario name or a scenario JSON file")
    sc_run.add_argument("--out", required=True, help="output directory")
    sc_run.add_argument("--quiet", action="store_true", help="no progress bar")
    sc_run.set_defaults(func=_scenario_run)

    st = sub.add_parser("structure", help="causal links and feedback loops of a model")
    st.add_argument("--model", default="seed", choices=sorted(MODELS))
    st.add_argument(
        "--governors", action="store_true", help="close the loops through the governors"
    )
    st.add_argument("--json", action="store_true", help="print JSON")
    st.add_argument("--out", help="write the diagram (.svg or .png)")
    st.set_defaults(func=_structure)

    _add_sensors_parser(sub)
    _add_inject_parser(sub)
    _add_twin_parser(sub)
    _add_demo_parser(sub)
    _add_api_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except (CliError, ValueError) as err:  # ScenarioError is a ValueError
        print(f"boiler-twin: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an output that cannot be written, a port in use, ...
        where = f"{err.filename}: " if err.filename else ""
        print(f"boiler-twin: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into a reader that stopped early (head)
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("boiler-twin: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":
    sys.exit(main())
