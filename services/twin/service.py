"""``boiler-twin twin``: the twin of a fleet, in step with its sensor streams over zenoh.

The shell around twin_core.twin.fleet.FleetTwin. Zenoh's callback threads only queue what
arrives; one loop (``loop.TwinLoop``) drains the queue, decodes (``intake``), hands the
samples to the core as arrays, advances the estimates and publishes (``publishing``),
paced by a doorbell (``pacing``), while the queryables answer (``queries``):

- ``{p}/{v}/{b}/twin/state``: a TwinState after every update of that boiler (or every
  ``state_every_s`` of sensor time); a queryable answers with the latest;
- ``{p}/{v}/{b}/twin/forecast``: a Forecast every ``forecast_every_s`` of sensor time;
  the queryable answers with the latest, with a fresh one for parameters ``horizon_s`` /
  ``step_s``, and with a what-if for a WhatIfRequest payload;
- ``{p}/{v}/{b}/twin/alive``: a liveliness token per boiler served.

Every sample that cannot be used is counted by its reason (the codec's reasons, and
``unknown_boiler``, ``unknown_signal``, ``unit_mismatch``, ``key_mismatch``; the
aligner's ``duplicate``, ``too_late``, ``future``) and reported in the status lines and
the summary. Sensor time, not wall time, drives everything; the run stops on SIGINT /
SIGTERM, after ``duration_s`` of sensor time or ``idle_timeout_s`` without samples.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from typing import TextIO

import zenoh

from services.twin.groups import serve
from services.twin.intake import fast_readings
from services.twin.loop import TwinLoop
from services.twin.report import Summary, print_summary
from services.twin.settings import TwinSettings

__all__ = ["Summary", "TwinLoop", "fast_readings", "main", "print_summary"]


def main(
    config: zenoh.Config,
    settings: TwinSettings,
    *,
    stop: threading.Event | None = None,
    ready: Callable[[str], None] | None = None,
    out: TextIO = sys.stderr,
) -> Summary:
    """Serve the fleet until stopped (the manifest's groups: services.twin.groups);
    return what was done."""
    return serve(config, settings, stop=stop or threading.Event(), ready=ready, out=out)
