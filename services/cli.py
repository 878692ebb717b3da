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

from twin_core import scenario as scenarios
from twin_core.models import MODELS, get_model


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
    from twin_core import structure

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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="boiler-twin", description="Boiler Twin: a digital twin of a ship's steam boiler."
    )
    sub = parser.add_subparsers(dest="command", required=True)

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
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except (CliError, ValueError) as err:  # ScenarioError is a ValueError
        print(f"boiler-twin: error: {err}", file=sys.stderr)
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
