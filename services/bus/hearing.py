"""Deafness: a service that has heard nothing it should says so, once, in one line.

A session can open and stay silent: two peers joined only through a router never hear
each other (docs/zenoh.md, Modes), a router may be down, a prefix or vessel may differ.
Each service watches for what it must hear (the twin: a gateway; the sensors: a
subscriber to their publishers; the API: a twin; ``inject``: a simulator's answer) with
one ``DeafWatch``, which after ``after_s`` of silence gives the warning: what was not
heard, the session's mode and connections, the likely cause and the fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

DEAF_AFTER_S = 10.0
"""Wall seconds after start before a service that heard nothing warns (the default of
the services' ``deaf_after_s`` settings)."""


def connections(session: zenoh.Session) -> tuple[int, int]:
    """(routers, peers) the session is connected to now."""
    info = session.info
    return len(info.routers_zid()), len(info.peers_zid())


def deaf_line(
    service: str,
    missing: str,
    *,
    mode: str,
    routers: int,
    peers: int,
    endpoints: Sequence[str] = (),
    remedy: str = "",
) -> str:
    """The one-line warning: ``missing`` (what was not heard, e.g. ``no gateway heard
    in 10 s``), the session (``mode``, its ``routers`` and ``peers``, the ``endpoints``
    it connects to), the likely cause and its fix (``remedy`` when the session is
    connected and the mode is not at fault)."""
    where = ", ".join(endpoints) if endpoints else "no endpoint"
    session = (
        f"this {mode} session connects to {where}, connected to {routers} router(s) "
        f"and {peers} peer(s)"
    )
    if routers + peers == 0:
        cause = (
            "it reaches nothing: start the router or peer at the --connect endpoint, or "
            "fix --connect (or let the others connect to this one's --listen)"
        )
    elif mode == "peer" and routers:
        cause = (
            "peers joined only through a router do not hear each other: make every "
            "service a client of the router (--mode client, or --mode auto, the default, "
            "with --connect and no --listen), or give each peer a --listen the others "
            "can reach"
        )
    else:
        cause = remedy or "nothing on the bus sends it: is the other service running?"
    return f"{service}: warning: {missing}; {session}: {cause}"


@dataclass
class DeafWatch:
    """Warns once when nothing was heard ``after_s`` wall seconds from ``started``.

    ``check`` is called from the service's own loop with whether it has heard what it
    must; the first True ends the watch (after a warning, with one more line: heard at
    last), and ``after_s`` 0 disables it. ``warnings`` keeps the lines given (for the
    service's summary or status)."""

    service: str
    missing: str
    remedy: str
    mode: str
    endpoints: Sequence[str]
    started: float
    after_s: float = DEAF_AFTER_S
    heard: bool = False
    warnings: list[str] = field(default_factory=list)

    def check(self, session: zenoh.Session, heard: bool, now: float) -> str | None:
        """The warning, the one time it is due (else None)."""
        if self.heard or self.after_s <= 0:
            return None
        if heard:
            self.heard = True
            if not self.warnings:
                return None
            line = (
                f"{self.service}: heard at last, {now - self.started:.1f} s after start: "
                "the warning above no longer holds"
            )
            self.warnings.append(line)
            return line
        if self.warnings:
            return None
        if now - self.started < self.after_s:
            return None
        routers, peers = connections(session)
        line = deaf_line(
            self.service,
            f"{self.missing} in {self.after_s:g} s",
            mode=self.mode,
            routers=routers,
            peers=peers,
            endpoints=self.endpoints,
            remedy=self.remedy,
        )
        self.warnings.append(line)
        return line
