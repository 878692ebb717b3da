"""What the study's plots draw: per model, each figure's columns, title and axis label.

Apart from dashboards.plots so that a recording's blueprint (dashboards.blueprints, loaded
by every twin process) gets the plots' layout without importing matplotlib, about 2 s of
each twin's start on 2 loaded cores."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlotSpec:
    """One figure: a file stem, a title, the columns it draws and the y-axis label."""

    stem: str
    title: str
    columns: tuple[str, ...]
    ylabel: str


PLOTS: dict[str, tuple[PlotSpec, ...]] = {
    "seed": (
        PlotSpec("pressure", "Relative steam pressure", ("phi_k",), "φK [-]"),
        PlotSpec("fuel_valve", "Fuel valve position", ("mu_g",), "μG [-]"),
        PlotSpec("level", "Relative water level", ("phi_y",), "φY [-]"),
        PlotSpec("feed_steam_valves", "Feed and steam valve positions", ("mu_v", "mu_p"), "μ [-]"),
    ),
    "bell_astrom": (
        PlotSpec("pressure", "Drum pressure", ("x1",), "x1 [kg/cm²]"),
        PlotSpec("fuel_valve", "Fuel valve position", ("u1",), "u1 [-]"),
        PlotSpec("level", "Drum level deviation", ("y3",), "y3 [m]"),
        PlotSpec("feed_steam_valves", "Feed and steam valve positions", ("u3", "u2"), "u [-]"),
        PlotSpec("power", "Electric output", ("x2",), "x2 [MW]"),
    ),
}

LABELS = {
    "mu_v": "feed valve μV",
    "mu_p": "steam valve μP",
    "u3": "feed valve u3",
    "u2": "steam valve u2",
}
