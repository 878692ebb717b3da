"""The twin of a manifest's boilers: one core fleet (a ``TwinLoop``) per group.

The core's fleet object has one model, one rating, one coefficient set and one alarm
set (twin_core.twin.step.TwinParams); a manifest's vessel may have boilers of several
(services.manifest.twin_groups). One group is served as before, on this thread. Several
share one zenoh session, one recording and the journal's file, each loop on a thread of
its own; the signals are caught here, on the main thread, and stop them all.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TextIO

import zenoh

from dashboards.live import RunInfo, TwinRecorder
from services.groups import merged, run_groups
from services.manifest import Group, resolve, twin_groups
from services.sensors.service import stop_on_signals
from services.store.writer import new_run_id
from services.twin.loop import TwinLoop
from services.twin.report import Summary, log
from services.twin.settings import TwinSettings


def groups_of(settings: TwinSettings) -> list[Group]:
    """The groups the settings serve: the manifest's (``--vessel``: that vessel's), or
    ``--boilers N`` of ``--vessel`` with ``--model`` (b1 … bN)."""
    chosen = settings.vessel if "vessel" in settings.model_fields_set else None
    vessels, base = resolve(
        settings.manifest,
        chosen,
        boilers=settings.boilers,
        default_vessel=settings.vessel,
        model=settings.model,
    )
    return twin_groups(vessels, base)


def serve(
    config: zenoh.Config,
    settings: TwinSettings,
    *,
    stop: threading.Event,
    ready: Callable[[str], None] | None,
    out: TextIO,
) -> Summary:
    """Serve every group until stopped; the summary of them all."""
    groups = groups_of(settings)
    if settings.run_id is None:  # the groups' one run: their store's and recording's
        settings = settings.model_copy(update={"run_id": new_run_id()})

    def own(g: Group) -> TwinSettings:
        return settings.model_copy(update={"vessel": g.vessel, "model": g.model})

    if len(groups) == 1:
        g = groups[0]
        return TwinLoop(own(g), stop=stop, out=out, group=g).run(config, ready)
    names = [f"{g.vessel}/{b}" for g in groups for b in g.boilers]
    run = RunInfo(
        ", ".join(sorted({g.model for g in groups})),
        ", ".join(sorted({g.vessel for g in groups})),
        tuple(names),
        run_id=str(settings.run_id),
    )
    recorder = (
        TwinRecorder(
            settings.rrd,
            names[: settings.record_boilers],
            prefix=settings.prefix,
            run=run,
            viewer_url=settings.viewer,
        )
        if settings.rrd is not None or settings.viewer is not None
        else None
    )
    loops = [TwinLoop(own(g), stop=stop, out=out, group=g, recorder=recorder) for g in groups]

    def all_ready(_: list[str]) -> None:
        message = f"ready: serving {len(names)} boilers in {len(groups)} groups: " + "; ".join(
            g.label for g in groups
        )
        log(message, out)
        if ready is not None:
            ready(message)

    caught: list[str] = []
    try:
        with zenoh.open(config) as session, stop_on_signals(stop, caught):
            summaries = run_groups(
                [f"twin-{g.label}" for g in groups],
                lambda i, one_ready: loops[i].run(config, one_ready, session),
                stop,
                all_ready,
            )
    finally:
        if recorder is not None:
            recorder.close()
    done = [s for s in summaries if s is not None]
    summary = merged(Summary(boilers=0), done, ("sensor_time_s", "wall_s"))
    summary.stopped_by = caught[0] if caught else summary.stopped_by
    log(f"stopped by {summary.stopped_by}", out)
    if recorder is not None and recorder.compaction is not None:
        summary.compaction = str(recorder.compaction)
    return summary
