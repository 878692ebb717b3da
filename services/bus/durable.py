"""Publishing across a link that fails: zenoh's advanced publishers and subscribers.

A vessel reaches shore over a route that drops for minutes (satellite, port Wi-Fi). What
the twin publishes for shore (states, forecasts, alarm events) goes out through
``declare_cached_publisher``: a zenoh advanced publisher that keeps its last ``history``
messages, numbers them, and sends a heartbeat (``HEARTBEAT_S``) with its latest number.
A subscriber declared with ``declare_recovering_subscriber`` learns from the numbers and
the heartbeat which messages it missed while the link was down, asks the publisher's cache
for them when the link heals, and delivers them in the publisher's order, each once;
what the cache no longer holds it reports to ``on_miss`` (counted, never silent). The
subscriber also asks the cache of every publisher it discovers, late or after a cut, for
its history. Nothing here is home-made: this is ``zenoh.ext`` as zenoh ships it (marked
unstable in 1.10, tested here: ``tests/test_ship_to_shore.py``).

Plain subscribers receive the same messages (an advanced publisher's put is an ordinary
sample) without recovery: the API's latest-state cache is one.

Memory: a publisher's cache holds up to ``history`` payloads (a state is about 1.5 kB;
600 states of 1,000 boilers are about 0.9 GB); size it to the longest cut to bridge at
the rate the key is published.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import zenoh
from zenoh.ext import (
    AdvancedPublisher,
    AdvancedSubscriber,
    CacheConfig,
    HistoryConfig,
    Miss,
    MissDetectionConfig,
    RecoveryConfig,
    declare_advanced_publisher,
    declare_advanced_subscriber,
)

from services.bus.zenoh_config import JSON, declare_json_publisher

__all__ = [
    "HEARTBEAT_S",
    "AdvancedPublisher",
    "AdvancedSubscriber",
    "declare_cached_publisher",
    "declare_publisher",
    "declare_recovering_subscriber",
]

HEARTBEAT_S: Final = 0.5
"""How often a cached publisher tells its subscribers its latest sequence number, when it
changed (zenoh's sporadic heartbeat: an idle alarm key costs nothing): a lost last
message is found within this (plus the link's delay) once the link is up."""


def declare_cached_publisher(
    session: zenoh.Session,
    key: str,
    *,
    history: int,
    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK,
    priority: zenoh.Priority = zenoh.Priority.DATA,
    sporadic: bool = True,
) -> AdvancedPublisher:
    """A JSON publisher on ``key`` whose last ``history`` messages (≥ 1) recovering
    subscribers may ask for, with sequence numbers and a heartbeat: ``sporadic`` (sent only
    when the number changed, for keys published all the time: the next message tells a
    miss too) or every HEARTBEAT_S (for rare events: the heartbeat after a cut heals is
    what tells a subscriber it missed the last one)."""
    if history < 1:
        raise ValueError(f"a cached publisher keeps at least 1 message, got history={history}")
    return declare_advanced_publisher(
        session,
        key,
        encoding=JSON,
        congestion_control=congestion_control,
        priority=priority,
        cache=CacheConfig(max_samples=history),
        sample_miss_detection=(
            MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_S)
            if sporadic
            else MissDetectionConfig(heartbeat=HEARTBEAT_S, sporadic_heartbeat=None)
        ),
        publisher_detection=True,
    )


def declare_publisher(
    session: zenoh.Session, key: str, history: int
) -> zenoh.Publisher | AdvancedPublisher:
    """A JSON publisher on ``key`` (congestion control BLOCK): cached, so recovering
    subscribers get its last ``history`` messages, or plain if history is 0."""
    if history > 0:
        return declare_cached_publisher(session, key, history=history)
    return declare_json_publisher(session, key)


def declare_recovering_subscriber(
    session: zenoh.Session,
    key: str,
    handler: Callable[[zenoh.Sample], object],
    *,
    on_miss: Callable[[str, int], object] | None = None,
) -> AdvancedSubscriber[None]:
    """A subscriber on ``key`` (a key expression) that gets from each cached publisher
    its history when it finds it, and after a cut what it missed, in order, once.

    ``handler`` runs on zenoh's threads for every sample; ``on_miss(source, n)`` when
    ``n`` messages of the publisher ``source`` (its zenoh entity id) are lost for good
    (gone from its cache before they could be asked for)."""
    sub = declare_advanced_subscriber(
        session,
        key,
        handler,
        history=HistoryConfig(detect_late_publishers=True),
        recovery=RecoveryConfig(periodic_queries=None, heartbeat=True),
    )
    if on_miss is not None:
        report = on_miss

        def missed(miss: Miss) -> None:
            report(str(miss.source), int(miss.nb))

        sub.sample_miss_listener(missed)
    return sub
