"""A Python zenoh router standing in for ``zenohd`` (tests, demos, a quick fleet):

    python -m services.bus.router [--listen ENDPOINT]... [--connect ENDPOINT]... [--config FILE]

It opens ``zenoh_config.router_config`` (default ``tcp/127.0.0.1:0``: loopback, any
free port), prints ``READY <endpoint> ...`` (the endpoints it listens on, port 0
resolved) on stdout and routes until SIGINT, SIGTERM or, with ``--stdin``, until its
standard input closes. It has none of zenohd's plugins (no REST, no storage).
Exit status 2 with one line on stderr for a bad endpoint or one that cannot be bound.
``RouterProcess`` runs it as a child process (tests, benchmarks).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Self

import zenoh

from services.bus.zenoh_config import bound_endpoints, router_config


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="python -m services.bus.router",
        description="A Python zenoh router (in place of zenohd), on loopback by default.",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:0, any free port)",
    )
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="another router (repeatable)"
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="a zenoh router config file (JSON5), e.g. the router.json5 of boiler-twin "
        "secure init (TLS, passwords, access control); --listen/--connect override its own",
    )
    p.add_argument("--stdin", action="store_true", help="also stop when stdin closes")
    return p.parse_args(argv)


def _config(args: argparse.Namespace) -> zenoh.Config:
    if args.config is None:
        return router_config(listen=args.listen or ("tcp/127.0.0.1:0",), connect=args.connect or ())
    try:
        config = zenoh.Config.from_file(args.config)
    except zenoh.ZError as err:
        raise ValueError(f"zenoh config file {args.config!r}: {err}") from None
    config.insert_json5("mode", '"router"')
    for flag, key in (("listen", "listen/endpoints"), ("connect", "connect/endpoints")):
        if getattr(args, flag):
            config.insert_json5(key, json.dumps(getattr(args, flag)))
    return config


def _endpoints(session: zenoh.Session, config: zenoh.Config) -> list[str]:
    """Where the router listens: from its admin space (port 0 resolved) if it has one on,
    else as its config says."""
    try:
        return bound_endpoints(session, timeout_s=1.0)
    except RuntimeError:
        return [str(e) for e in json.loads(config.get_json("listen/endpoints"))]


def cli(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    stop = threading.Event()
    try:
        config = _config(args)
        session = zenoh.open(config)
    except (ValueError, zenoh.ZError) as err:
        print(f"router: error: {err}", file=sys.stderr)
        return 2
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if args.stdin:

        def until_stdin_closes() -> None:
            sys.stdin.read()
            stop.set()

        threading.Thread(target=until_stdin_closes, daemon=True).start()
    try:
        print(f"READY {' '.join(_endpoints(session, config))}", flush=True)
        while not stop.wait(0.2):  # a wait without a timeout let no signal handler run
            pass
    finally:
        session.close()  # type: ignore[no-untyped-call]  # untyped in zenoh 1.10
    return 0


class RouterProcess:
    """``python -m services.bus.router --stdin`` as a child process; ``endpoint`` is
    where it listens. Closing it (or leaving its ``with``) closes its stdin, which
    stops it."""

    def __init__(self, *args: str) -> None:
        root = str(Path(__file__).resolve().parents[2])
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.bus.router", "--stdin", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=root,
            env={**os.environ, "PYTHONPATH": path, "PYTHONUNBUFFERED": "1"},
        )
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("READY "):
            self.close()
            raise RuntimeError(f"the router did not start: {line.strip()}")
        self.endpoints = line.split()[1:]
        self.endpoint = self.endpoints[0]

    def close(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


if __name__ == "__main__":
    sys.exit(cli())
