"""A boiler's rating: the data that turns model variables into engineering units and back.

A data-acquisition gateway sends pressure in bar(g), level in mm from the normal water
level, valve positions in % and steam flow in t/h. The seed model works in relative
variables, so the conversion comes from each boiler's rating (nominal working pressure,
level span, rated steam output); the Bell–Åström model is in physical units already and
needs only unit changes. The sensor simulator converts with the rating, the twin converts
back with the same rating: ``to_model(from_model(v)) == v``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from twin_core.model.models import Model
from twin_core.model.terms import FloatArray

KG_CM2_TO_BAR = 0.980665
KG_S_TO_T_H = 3.6

SIGNALS: tuple[str, ...] = (
    "drum_pressure",
    "level_a",
    "level_b",
    "fuel_valve",
    "feed_valve",
    "steam_valve",
    "steam_flow",
)
"""Every sensor a boiler carries; ships carry two independent level transmitters."""

UNITS: Mapping[str, str] = {
    "drum_pressure": "bar(g)",
    "level_a": "mm",
    "level_b": "mm",
    "fuel_valve": "%",
    "feed_valve": "%",
    "steam_valve": "%",
    "steam_flow": "t/h",
}

# which model variable each signal measures
VARIABLE: Mapping[str, Mapping[str, str]] = {
    "seed": {
        "drum_pressure": "phi_k",
        "level_a": "phi_y",
        "level_b": "phi_y",
        "fuel_valve": "mu_g",
        "feed_valve": "mu_v",
        "steam_valve": "mu_p",
        "steam_flow": "mu_p",
    },
    "bell_astrom": {
        "drum_pressure": "x1",
        "level_a": "y3",
        "level_b": "y3",
        "fuel_valve": "u1",
        "feed_valve": "u3",
        "steam_valve": "u2",
        "steam_flow": "u2",
    },
}


@dataclass(frozen=True)
class Rating:
    """Nameplate data of one boiler (used for the seed model's relative variables)."""

    nominal_pressure_bar_g: float = 16.0  # φK = 1
    level_span_mm: float = 500.0  # φY − 1 = 1 is this many mm above normal water level
    rated_steam_t_h: float = 20.0  # μP = 1 at nominal pressure

    def __post_init__(self) -> None:
        for name in ("nominal_pressure_bar_g", "level_span_mm", "rated_steam_t_h"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"rating.{name} must be a positive number, got {value}")


def to_engineering(
    model: Model, rating: Rating, values: Mapping[str, FloatArray]
) -> dict[str, FloatArray]:
    """Every signal in engineering units from the model's variables (each an array)."""
    v = values
    if model.name == "seed":
        p = rating.nominal_pressure_bar_g * v["phi_k"]
        level = (v["phi_y"] - 1.0) * rating.level_span_mm
        flow = rating.rated_steam_t_h * v["mu_p"]
        valves = (100.0 * v["mu_g"], 100.0 * v["mu_v"], 100.0 * v["mu_p"])
    elif model.name == "bell_astrom":
        p = KG_CM2_TO_BAR * v["x1"]
        level = 1000.0 * v["y3"]
        # steam flow out of the drum, from the density balance: (1.1·u2 − 0.19)·x1 [kg/s]
        flow = KG_S_TO_T_H * (1.1 * v["u2"] - 0.19) * v["x1"]
        valves = (100.0 * v["u1"], 100.0 * v["u3"], 100.0 * v["u2"])
    else:
        raise ValueError(f"no engineering units for model {model.name!r}")
    fuel, feed, steam = valves
    return {
        "drum_pressure": p,
        "level_a": level,
        "level_b": level,
        "fuel_valve": fuel,
        "feed_valve": feed,
        "steam_valve": steam,
        "steam_flow": flow,
    }


def to_model(model: Model, rating: Rating, signal: str, value: FloatArray) -> FloatArray:
    """A measurement in engineering units back to the model variable it measures."""
    if signal not in UNITS:
        raise ValueError(f"unknown signal {signal!r}; signals: {list(SIGNALS)}")
    out: FloatArray
    if signal.endswith("_valve"):
        out = value / 100.0
    elif model.name == "seed":
        if signal == "drum_pressure":
            out = value / rating.nominal_pressure_bar_g
        elif signal.startswith("level"):
            out = 1.0 + value / rating.level_span_mm
        else:
            out = value / rating.rated_steam_t_h
    elif signal == "drum_pressure":
        out = value / KG_CM2_TO_BAR
    elif signal.startswith("level"):
        out = value / 1000.0
    else:
        raise ValueError(f"{signal} does not invert to one variable of {model.name}")
    return out
