"""Inject a fault into a running simulator from the command line, over zenoh.

    python -m services.sensors.inject SPEC [--connect ENDPOINT | --zenoh-config FILE]

``SPEC`` is the syntax of ``boiler-twin sensors --fault``
(``KIND[:TARGET][,start=S][,end=S][,magnitude=M][,boiler=bN][,id=ID]``), with two
differences: ``boiler=`` is required (repeatable), since the simulator's fleet is not
known here, and it may name a manifest's boiler (``boiler=exhaust_gas``). Times are
sensor time; a start already past (the default, 0) means now. For each boiler the
command goes out as a get on ``{prefix}/{vessel}/{boiler}/sim/fault`` with a
``FaultCommand`` payload, and the simulator's answer is printed: ``accepted`` (the
fault's ground truth then appears on ``.../sim/truth``) or ``rejected: REASON``. The
same fault id with ``end=`` ends the fault early.

Exit status: 0 when every boiler accepted, 1 when one rejected it or none answered, 2 on
bad input (one line on stderr, as every ``boiler-twin`` command).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Final, TextIO

import zenoh

from services.bus import BoilerId, DecodeError, FaultCommand, KeySpace, encode
from services.bus.hearing import connections, deaf_line
from services.bus.keys import validate_chunk
from services.bus.zenoh_config import (
    JSON,
    MODES,
    announce_if_open,
    connect_endpoints,
    decode_sample,
    service_config,
    session_mode,
    wait_for_connection,
)
from services.sensors.settings import FaultSpecError, parse_fault_spec
from twin_core.model.fault_kinds import FIXED_TARGET

CONNECT_TIMEOUT_S = 5.0


def _named_boilers(spec: str) -> tuple[str, list[str]]:
    """The spec without its ``boiler=NAME`` pairs that name a manifest's boiler (not
    ``bN``, ``N`` or ``all``), and those names, each checked as a key chunk."""
    kept, names = [], []
    for part in spec.split(","):
        key, eq, value = part.strip().partition("=")
        number = value.removeprefix("b")
        if key == "boiler" and eq and value != "all" and not number.isdigit():
            names.append(validate_chunk(value, "boiler"))
        else:
            kept.append(part)
    return ",".join(kept), names


def commands(spec: str, vessel: str, keys: KeySpace) -> list[tuple[str, FaultCommand]]:
    """(key, command) for every boiler the spec names (``boiler=b2`` or a manifest's
    name, ``boiler=exhaust_gas``); ValueError naming what is wrong."""
    rest, names = _named_boilers(spec)
    fault = parse_fault_spec(rest)
    if not fault.boilers and not names:
        raise FaultSpecError(f"fault {spec!r}: name the boiler(s): boiler=b1[,boiler=b2…]")
    command = FaultCommand(
        fault_id=fault.fault_id or f"cli-{fault.kind}",
        kind=fault.kind,
        target=fault.target or _default_target(fault.kind),
        start_s=fault.start_s,
        end_s=fault.end_s,
        magnitude=fault.magnitude,
    )
    named = [f"b{n}" for n in fault.boilers or ()] + names
    return [(keys.fault(BoilerId(vessel, name)), command) for name in named]


def _default_target(kind: str) -> str:
    target = FIXED_TARGET.get(kind)
    if target is None:
        raise FaultSpecError(f"fault kind {kind} needs a target: {kind}:TARGET")
    return target


def send(
    session: zenoh.Session,
    key: str,
    command: FaultCommand,
    *,
    timeout_s: float,
) -> str:
    """The simulator's answer to one command: ``accepted`` or ``rejected: …``, or
    ``no answer`` when no simulator serves that key, or ``TIMED_OUT`` when one was asked
    and did not answer within ``timeout_s`` (zenoh's own "Timeout" error reply: the
    command may still have been applied, a loaded simulator answering late)."""
    answers: list[str] = []
    for reply in session.get(key, payload=encode(command), encoding=JSON, timeout=timeout_s):
        if reply.ok is not None:
            try:
                decode_sample(reply.ok, FaultCommand)
                answers.append("accepted")
            except DecodeError as err:
                answers.append(f"bad answer: {err}")
        elif reply.err is not None:
            text = reply.err.payload.to_string()
            try:
                body = json.loads(text)
                where = f" ({body['field']})" if body.get("field") else ""
                answers.append(f"rejected: {body['reason']}{where}: {body['message']}")
            except (ValueError, KeyError, TypeError):
                answers.append(TIMED_OUT if text.strip() == "Timeout" else f"rejected: {text}")
    return "; ".join(answers) if answers else "no answer"


TIMED_OUT: Final = (
    "no answer in time: it may still be applied (its truth on .../sim/truth tells; "
    "a larger --timeout waits longer)"
)


def main(
    config: zenoh.Config,
    targets: Sequence[tuple[str, FaultCommand]],
    *,
    timeout_s: float = 5.0,
    out: TextIO = sys.stdout,
) -> int:
    """Send every command, print one line per boiler; 0 if all were accepted."""
    ok, unanswered = True, []
    with zenoh.open(config) as session:
        announce_if_open(config)
        wait_for_connection(session, timeout_s=CONNECT_TIMEOUT_S)
        for key, command in targets:
            answer = send(session, key, command, timeout_s=timeout_s)
            ok &= answer == "accepted"
            if answer == "no answer":
                unanswered.append(key)
            print(f"{key}: {command.kind} {command.target} {command.fault_id}: {answer}", file=out)
        if unanswered:
            routers, peers = connections(session)
            line = deaf_line(
                "inject",
                f"no simulator answered on {', '.join(unanswered)} in {timeout_s:g} s",
                mode=session_mode(config),
                routers=routers,
                peers=peers,
                endpoints=connect_endpoints(config),
                remedy="no simulator serves those boilers: is boiler-twin sensors running, "
                "with the same --prefix and --vessel and these boilers?",
            )
            print(line, file=sys.stderr, flush=True)
    return 0 if ok else 1


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.sensors.inject",
        description="Inject a fault into a running boiler-twin sensors, over zenoh.",
    )
    p.add_argument("spec", help="KIND[:TARGET][,start=S][,end=S][,magnitude=M],boiler=bN[,id=ID]")
    p.add_argument("--vessel", default="aurora", help="the vessel's name (aurora)")
    p.add_argument("--prefix", default="fleet", help="root of every key (fleet)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for an answer")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint")
    p.add_argument("--zenoh-config", metavar="FILE", help="a zenoh config file (JSON5)")
    p.add_argument(
        "--mode",
        choices=MODES,
        help="zenoh session mode (default auto: a client when it only connects to a router)",
    )
    return p.parse_args(argv)


def cli(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        targets = commands(args.spec, args.vessel, KeySpace(args.prefix))
        config = service_config(
            connect=args.connect or (),
            listen=args.listen or (),
            config_file=args.zenoh_config,
            mode=args.mode,
        )
    except ValueError as err:  # FaultSpecError, KeyExprError, a bad endpoint or file
        print(f"inject: error: {err}", file=sys.stderr)
        return 2
    return main(config, targets, timeout_s=args.timeout)


if __name__ == "__main__":
    sys.exit(cli())
