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


def boiler_views(prefix: str, boiler: str) -> rrb.Vertical:
    """Pressure and level with measurement, estimate and band; valves; forecasts; events."""
    root = f"{prefix}/{boiler}"

    def series(title: str, *paths: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(
            name=f"{boiler}: {title}", origin=root, contents=[f"{root}/{p}" for p in paths]
        )

    pressure = series(
        "drum pressure [bar(g)]",
        "sensor/drum_pressure",
        "twin/state/drum_pressure/**",
        "twin/forecast/drum_pressure/ahead_60s",
    )
    level = series(
        "drum level [mm]",
        "sensor/level_a",
        "sensor/level_b",
        "twin/state/level_a/**",
        "twin/forecast/level_a/ahead_60s",
    )
    sensors = ("fuel_valve", "feed_valve", "steam_valve", "steam_flow")
    valves = series("valves [%] and steam flow [t/h]", *(f"sensor/{n}" for n in sensors))
    forecast = rrb.Horizontal(
        rrb.Spatial2DView(
            name=f"{boiler}: pressure forecast", origin=f"{root}/twin/forecast/drum_pressure"
        ),
        rrb.Spatial2DView(name=f"{boiler}: level forecast", origin=f"{root}/twin/forecast/level_a"),
    )
    events = rrb.TextLogView(name=f"{boiler}: events", origin=f"{root}/events")
    return rrb.Vertical(pressure, level, valves, forecast, events, row_shares=[3, 3, 2, 2, 2])


def twin_blueprint(prefix: str, boilers: list[str]) -> rrb.Blueprint:
    """One tab per boiler (the first few of the fleet)."""
    if not boilers:
        return rrb.Blueprint(rrb.TextLogView(origin=prefix), collapse_panels=True)
    return rrb.Blueprint(
        rrb.Tabs(*[boiler_views(prefix, b) for b in boilers]), collapse_panels=True
    )
