"""Blueprints: the layout a recording opens with, built from small functions."""

from __future__ import annotations

import rerun.blueprint as rrb

from dashboards.plot_specs import PLOTS
from twin_core.model.models import get_model


def plot_view(
    model_name: str, root: str, title: str, columns: tuple[str, ...]
) -> rrb.TimeSeriesView:
    """A time-series view of some variables of one run."""
    m = get_model(model_name)
    contents = [f"{root}/sim/{m.group(c)}/{c}" for c in columns]
    return rrb.TimeSeriesView(origin=root, contents=contents, name=title)


def scenario_blueprint(model_name: str, root: str) -> rrb.Blueprint:
    """The study's plots as a grid of time-series views."""
    views = [plot_view(model_name, root, p.title, p.columns) for p in PLOTS[model_name]]
    return rrb.Blueprint(rrb.Grid(*views), collapse_panels=True)


def _whole_run() -> rrb.TimeAxis:
    """A time axis over the whole run (the viewer's default follows the last minute)."""
    every = rrb.TimeRangeBoundary.infinite()
    return rrb.TimeAxis(view_range=rrb.TimeRange(every, every))


def _series(root: str, title: str, *paths: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        name=title, origin=root, contents=[f"{root}/{p}" for p in paths], axis_x=_whole_run()
    )


def _lanes(name: str, origin: str, contents: str | list[str] = "$origin/**") -> rrb.View:
    return rrb.StateTimelineView(
        name=name, origin=origin, contents=contents, time_view=_whole_run()
    )


def boiler_views(prefix: str, boiler: str) -> rrb.Vertical:
    """One boiler's tab: pressure and level (both transmitters, estimate, band,
    forecasts), valves and steam flow, the hidden disturbances and the diagnoses, the
    alarms (states, counts, log) and the events."""
    root = f"{prefix}/{boiler}"
    pressure = _series(
        root,
        f"{boiler}: drum pressure [bar(g)]: sensor, estimate, 90 % band, forecasts",
        "sensor/drum_pressure",
        "twin/state/drum_pressure/**",
        "twin/forecast/drum_pressure/**",
    )
    level = _series(
        root,
        f"{boiler}: drum level [mm]: transmitters A and B, estimate, 90 % band, forecasts",
        "sensor/level_a",
        "sensor/level_b",
        "twin/state/drum_level/**",
        "twin/forecast/drum_level/**",
    )
    valves = _series(
        root,
        f"{boiler}: valves [%] and steam flow [t/h]",
        *(f"sensor/{n}" for n in ("fuel_valve", "feed_valve", "steam_valve", "steam_flow")),
    )
    hidden = rrb.Horizontal(
        _series(root, f"{boiler}: hidden disturbances (filter, 90 % band)", "twin/disturbance/**"),
        _series(root, f"{boiler}: diagnosis (process condition values)", "twin/diagnosis/**"),
        name=f"{boiler}: disturbances and diagnosis",
    )
    alarms = rrb.Horizontal(
        _lanes(f"{boiler}: alarm states", f"{root}/twin/alarms"),
        _series(
            root,
            f"{boiler}: alarm states (3 unack, 2 acked, 1 rtn_unack, 0 normal, <0 out) and counts",
            "twin/alarms/**",
        ),
        rrb.TextLogView(name=f"{boiler}: alarm log", origin=f"{root}/twin/alarms"),
        rrb.TextLogView(
            name=f"{boiler}: events (data quality, crossings)", origin=f"{root}/events"
        ),
        name=f"{boiler}: alarms and events",
    )
    return rrb.Vertical(
        pressure, level, valves, hidden, alarms, row_shares=[3, 3, 2, 2, 2], name=boiler
    )


def fleet_views(prefix: str, boilers: list[str]) -> rrb.Vertical:
    """The fleet's tab: one row per boiler (status, the alarms needing attention), each
    boiler's status over time, and its count of active alarms."""
    return rrb.Vertical(
        rrb.TextDocumentView(
            name="fleet: status and alarms of each boiler", origin=f"{prefix}/overview"
        ),
        _lanes(
            "fleet: status of each boiler",
            prefix,
            [f"{prefix}/{b}/twin/status" for b in boilers],
        ),
        rrb.TimeSeriesView(
            name="fleet: active alarms of each boiler",
            origin=prefix,
            contents=[f"{prefix}/{b}/twin/alarms/active" for b in boilers],
            axis_x=_whole_run(),
        ),
        row_shares=[2, 2, 2],
        name="fleet",
    )


def twin_blueprint(prefix: str, boilers: list[str]) -> rrb.Blueprint:
    """The fleet's tab, then one tab per boiler (the first few of the fleet)."""
    if not boilers:
        return rrb.Blueprint(rrb.TextLogView(origin=prefix, name="events"), collapse_panels=True)
    return rrb.Blueprint(
        rrb.Tabs(
            fleet_views(prefix, boilers),
            *[boiler_views(prefix, b) for b in boilers],
            name="boiler twin",
        ),
        # the cursor at the latest sensor time: the fleet's rows as they are now (live),
        # or as the run ended (a file); the time panel scrubs back
        rrb.TimePanel(timeline="sensor_time", play_state="following"),
        collapse_panels=True,
    )
