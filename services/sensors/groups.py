"""The simulated boilers of a manifest: one simulated fleet per group.

The plant's fleet has one model, rating and scenario (twin_core.plant.onboard.Fleet); a
manifest's vessel may have boilers of several (services.manifest.sensor_groups). One
group runs as before, on this thread; several share one zenoh session, each fleet on a
thread of its own, stopped together by the signals caught here on the main thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from services.groups import merged, run_groups
from services.manifest import DEFAULT_SCENARIO, Group, resolve, sensor_groups
from services.sensors.service import Summary, _open, main, stop_on_signals
from services.sensors.settings import SensorSettings
from services.store.writer import new_run_id
from twin_core.model import scenario as scenarios

CLOSE_SETTLE_S = 1.0
"""Wait after the shared session closed before the process may exit: zenoh drops the
groups' Python callbacks on its own threads after the close, and one dropped while the
interpreter finalizes aborts the process ("FATAL: exception not rethrown": 3 of 6 runs
of deploy/fleet.toml without it, 0 of 6 with it)."""


def groups_of(settings: SensorSettings) -> list[Group]:
    """The manifest's groups (``--vessel``: that vessel's), or ``--boilers N`` (b1 … bN)
    of the scenario's model."""
    chosen = settings.vessel if "vessel" in settings.model_fields_set else None
    model = scenarios.resolve(settings.scenario_name).model if settings.manifest is None else ""
    vessels, base = resolve(
        settings.manifest,
        chosen,
        boilers=settings.boilers,
        default_vessel=settings.vessel,
        model=model or "seed",
    )
    return sensor_groups(vessels, base)


def own_settings(settings: SensorSettings, g: Group) -> SensorSettings:
    """The simulator's settings for one group: its vessel, boilers, scenario, spread."""
    scenario = g.scenario
    given = settings.scenario
    if scenario is None and given is not None and scenarios.resolve(given).model == g.model:
        scenario = given
    return settings.model_copy(
        update={
            "vessel": g.vessel,
            "boilers": len(g.boilers),
            "scenario": scenario or DEFAULT_SCENARIO[g.model],
            "demand": settings.demand_source,
            "spread": settings.spread if g.spread is None else g.spread,
        }
    )


def serve(
    config: zenoh.Config,
    settings: SensorSettings,
    *,
    stop: threading.Event | None = None,
    ready: Callable[[str], None] | None = None,
) -> Summary:
    """Simulate every group until stopped or the duration; the summary of them all."""
    stop = stop or threading.Event()
    if settings.store is not None and settings.run_id is None:  # the groups' one run
        settings = settings.model_copy(update={"run_id": new_run_id()})
    if settings.manifest is None:  # the shorthand: b1 … bN exactly as before
        return main(config, settings, stop=stop, ready=ready)
    groups = groups_of(settings)
    if len(groups) == 1:
        return main(
            config, own_settings(settings, groups[0]), stop=stop, ready=ready, group=groups[0]
        )
    if settings.faults:
        raise ValueError(
            "--fault: a manifest of several groups numbers no boilers; "
            "use boiler-twin inject with the boiler's name"
        )

    def all_ready(_: list[str]) -> None:
        message = f"ready: {len(groups)} groups: " + "; ".join(g.label for g in groups)
        print(f"sensors: {message}", flush=True)
        if ready is not None:
            ready(message)

    def work(i: int, one_ready: Callable[[str], None]) -> Summary:
        g = groups[i]
        own = own_settings(settings, g)
        return main(config, own, stop=stop, ready=one_ready, group=g, session=session)

    problems: list[str] = []
    caught: list[str] = []
    with _open(config, problems) as session, stop_on_signals(stop, caught):
        summaries = run_groups([f"sensors-{g.label}" for g in groups], work, stop, all_ready)
    time.sleep(CLOSE_SETTLE_S)
    done = [s for s in summaries if s is not None]
    summary = merged(
        Summary(stopped_by=""), done, ("sensor_time_s", "wall_s", "max_lag_s", "speed")
    )
    summary.problems += problems
    summary.stopped_by = caught[0] if caught else summary.stopped_by
    return summary
