"""Examples of the bus messages the API passes on, for the OpenAPI document (from a run
of the real twin, trimmed)."""

from __future__ import annotations

from typing import Any

STATE: dict[str, Any] = {
    "schema": "boiler-twin/twin-state/1",
    "t_s": 47.0,
    "model": "seed",
    "states": {
        "phi_k": {"mean": 0.99652, "std": 0.00038, "unit": "1"},
        "phi_y": {"mean": 0.99877, "std": 0.00068, "unit": "1"},
        "drum_pressure": {"mean": 15.944, "std": 0.006, "unit": "bar(g)"},
        "drum_level": {"mean": -0.62, "std": 0.34, "unit": "mm"},
    },
    "covariance": {"names": ["phi_k", "phi_y"], "matrix": [[1.4e-7, 2.7e-8], [2.7e-8, 4.7e-7]]},
    "status": "ok",
    "input_age_s": {"drum_pressure": 0.05, "level_a": 0.05, "fuel_valve": 0.3},
}

FORECAST: dict[str, Any] = {
    # the what-if of docs/api.md (steam valve 40 -> 80 % at 30 s), as the twin answers it
    "schema": "boiler-twin/forecast/2",
    "issued_t_s": 47.4,
    "horizon_s": 60.0,
    "t_s": [47.4, 67.4, 87.4, 107.4],
    "coverage": 0.9,
    "assumption": "plan+governors",
    "governor_step_s": 1.0,
    "signals": {
        "drum_level": {
            "unit": "mm",
            "mean": [2.67, -16.3, -33.5, -14.4],
            "lower": [2.1, -19.0, -38.6, -21.9],
            "upper": [3.2, -13.6, -28.4, -6.9],
        },
        "steam_valve": {
            "unit": "%",
            "mean": [40.0, 40.0, 80.0, 80.0],
            "lower": [40.0, 40.0, 80.0, 80.0],
            "upper": [40.0, 40.0, 80.0, 80.0],
        },
    },
    "crossings": [],
}

ALARM_EVENT: dict[str, Any] = {
    "schema": "boiler-twin/alarm-event/1",
    "alarm": "LAH-drum",
    "state": "acked",
    "previous": "unack",
    "priority": "high",
    "message": "Drum level high",
    "t_s": 670.0,
    "value": 84.0,
    "limit": 80.0,
    "user": "c.engineer",
    "comment": "feed valve checked",
}

PERFORMANCE: dict[str, Any] = {
    "schema": "boiler-twin/alarm-performance/1",
    "start_s": 0.0,
    "end_s": 86400.0,
    "boiler": None,
    "activations": 37,
    "rate_per_10min": 0.26,
    "peak_per_10min": 4,
    "floods": [],
    "time_in_flood_s": 0.0,
    "chattering": [],
    "stale": [],
    "most_frequent": [{"alarm": "aurora/b1/LAH-drum", "count": 12, "share": 0.32}],
}


PLAN: dict[str, Any] = {
    "schema": "boiler-twin/plan/1",
    "source": "bridge: passage plan, manoeuvring 14:00, full away 14:30",
    "t_s": [50_400.0, 52_200.0],
    "steam_valve": [35.0, 80.0],
    "valid_until_t_s": 57_600.0,
    "timing_s": 60.0,
}


def ok(example: dict[str, Any], description: str) -> dict[int | str, dict[str, Any]]:
    """A 200 entry with its example, for a route's ``responses``."""
    return {
        200: {"description": description, "content": {"application/json": {"example": example}}}
    }
