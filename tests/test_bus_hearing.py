"""The deafness warning: one line naming what was not heard, the session, the likely
cause and the fix; given once, after ``after_s``, and followed by one line if the
service hears at last. (Over real processes: tests/test_router.py.)"""

from __future__ import annotations

import zenoh

from services.bus.hearing import DeafWatch, deaf_line
from services.bus.zenoh_config import embedded_config

PEER_CAUSE = "peers joined only through a router do not hear each other"


def test_the_line_names_the_likely_cause() -> None:
    common = {"endpoints": ["tcp/127.0.0.1:7447"], "remedy": "start boiler-twin sensors"}
    alone = deaf_line(
        "twin", "no gateway heard in 10 s", mode="client", routers=0, peers=0, **common
    )
    assert alone.startswith("twin: warning: no gateway heard in 10 s; this client session ")
    assert "connects to tcp/127.0.0.1:7447" in alone and "it reaches nothing" in alone
    peer = deaf_line("twin", "no gateway heard", mode="peer", routers=1, peers=0, **common)
    assert PEER_CAUSE in peer and "--mode client" in peer
    client = deaf_line("twin", "no gateway heard", mode="client", routers=1, peers=0, **common)
    assert client.endswith(": start boiler-twin sensors") and PEER_CAUSE not in client
    assert "\n" not in alone + peer + client


def test_the_watch_warns_once_then_says_when_it_hears() -> None:
    with zenoh.open(embedded_config()) as session:
        watch = DeafWatch("api", "no twin heard", "start a twin", "peer", [], 100.0, 5.0)
        assert watch.check(session, False, 104.0) is None  # not yet due
        line = watch.check(session, False, 105.5)
        assert line is not None and line.startswith("api: warning: no twin heard in 5 s;")
        assert "it reaches nothing" in line
        assert watch.check(session, False, 107.0) is None  # once
        late = watch.check(session, True, 108.0)
        assert late == "api: heard at last, 8.0 s after start: the warning above no longer holds"
        assert watch.warnings == [line, late] and watch.heard
        assert watch.check(session, False, 200.0) is None
        quiet = DeafWatch("api", "no twin heard", "", "peer", [], 0.0, 5.0)
        assert quiet.check(session, True, 1.0) is None and quiet.warnings == []
        off = DeafWatch("api", "no twin heard", "", "peer", [], 0.0, after_s=0.0)
        assert off.check(session, False, 1e6) is None
