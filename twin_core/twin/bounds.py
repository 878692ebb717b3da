"""The bounds of a forecast request, in one place for the core, the bus and the REST API.

A forecast costs time and memory in proportion to its points, horizon_s / step_s, so a
request is bounded in points and its step has a floor: twin_core.twin.forecast refuses
anything else before it allocates, the bus schema (services/bus/schemas.py WhatIfRequest)
and the REST schemas (api/schemas.py, api/routers/boilers.py) refuse it with the same
numbers and the same message, naming the field.
"""

from __future__ import annotations

import math
from typing import Final

MAX_FORECAST_POINTS: Final = 3_600
"""The most steps a forecast may take (horizon_s / step_s): a 3,600 s horizon at 1 s."""
MIN_FORECAST_STEP_S: Final = 0.1
"""The smallest forecast step [s]: the sensors' sample period."""
MAX_FORECAST_STEP_S: Final = 60.0
"""The largest forecast step a request may ask for [s]."""
MAX_FORECAST_HORIZON_S: Final = 3_600.0
"""The longest horizon a request may ask for [s]."""


def forecast_span_error(horizon_s: float, step_s: float | None) -> tuple[str, str] | None:
    """What is wrong with a forecast of ``horizon_s`` at ``step_s`` (None: the twin's
    step, checked where it is known): (field, message), or None if it is within bounds."""
    # a horizon is at least one step (the twin's step is clamped to a shorter horizon)
    if not (math.isfinite(horizon_s) and horizon_s >= MIN_FORECAST_STEP_S):
        return "horizon_s", (
            f"horizon_s: must be a finite horizon of at least {MIN_FORECAST_STEP_S:g} s, "
            f"got {horizon_s!r}"
        )
    if step_s is None:
        return None
    if not (math.isfinite(step_s) and step_s >= MIN_FORECAST_STEP_S):
        return "step_s", (
            f"step_s: must be a finite step of at least {MIN_FORECAST_STEP_S:g} s, got {step_s!r}"
        )
    if step_s > horizon_s:
        return "step_s", f"step_s: {step_s:g} s must not exceed horizon_s = {horizon_s:g} s"
    # the forecast takes round(points) steps; a float compare, as points may be huge
    points = horizon_s / step_s
    if points >= MAX_FORECAST_POINTS + 0.5:
        return "step_s", (
            f"step_s: horizon_s / step_s = {points:.0f} points exceeds {MAX_FORECAST_POINTS}; "
            f"use a step of at least {horizon_s / MAX_FORECAST_POINTS:g} s"
        )
    return None


def check_forecast_span(horizon_s: float, step_s: float) -> None:
    """ValueError naming the field (``step_s: …``) unless a forecast of ``horizon_s`` at
    ``step_s`` is within the bounds above."""
    err = forecast_span_error(float(horizon_s), float(step_s))
    if err is not None:
        raise ValueError(err[1])
