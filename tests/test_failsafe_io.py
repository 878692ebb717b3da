"""Fail-safe I/O: forecasts bounded in points (core, bus and REST alike)."""

from __future__ import annotations

import json
import math
from typing import Any

import httpx
import numpy as np
import pytest

from services.bus.codec import DecodeError, decode, encode
from services.bus.schemas import WhatIfRequest
from tests.test_twin_core import feed
from twin_core.twin.bounds import MAX_FORECAST_POINTS, MIN_FORECAST_STEP_S, check_forecast_span
from twin_core.twin.fleet import FleetTwin, TwinConfig
from twin_core.twin.forecast import forecast

# -- bounded work -------------------------------------------------------------------------

BAD_STEPS = [0.001, 1e-5, 5e-324, math.nan, math.inf, -1.0, 0.0]


@pytest.fixture(scope="module")
def twin() -> FleetTwin:
    twin = FleetTwin(1, TwinConfig(lateness_s=0.0, horizon_s=120.0))
    feed(twin, 1, 5.0)
    return twin


@pytest.mark.parametrize("step_s", BAD_STEPS)
def test_the_core_refuses_a_step_below_the_floor_naming_it(twin: FleetTwin, step_s: float) -> None:
    with pytest.raises(ValueError, match=r"^step_s: must be a finite step of at least 0\.1 s"):
        forecast(twin.state, twin.fp, None, horizon_s=60.0, step_s=step_s)
    if math.isfinite(step_s):  # the fleet clamps an infinite step to the horizon
        with pytest.raises(ValueError, match=r"^step_s: "):
            twin.forecast(horizon_s=60.0, step_s=step_s)


def test_the_core_refuses_too_many_points_or_a_step_over_the_horizon(twin: FleetTwin) -> None:
    with pytest.raises(ValueError, match=r"^step_s: horizon_s / step_s = 6000 points exceeds 3600"):
        twin.forecast(horizon_s=600.0, step_s=0.1)
    with pytest.raises(ValueError, match=r"^step_s: 20 s must not exceed horizon_s = 10 s"):
        check_forecast_span(10.0, 20.0)
    for horizon in (math.nan, math.inf, -5.0, 1e308):
        with pytest.raises(ValueError, match=r"^(horizon_s|step_s): "):
            check_forecast_span(horizon, 1.0)


def test_a_legal_small_step_still_forecasts(twin: FleetTwin) -> None:
    fc = twin.forecast(horizon_s=MAX_FORECAST_POINTS * MIN_FORECAST_STEP_S, step_s=0.1)
    assert fc.lead_s.shape == (MAX_FORECAST_POINTS + 1,)
    assert np.all(np.isfinite(fc.mean))


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        *(({"step_s": s}, "step_s") for s in (0.001, 1e-5, 5e-324, -1.0, 0.0)),
        ({"horizon_s": 600.0, "step_s": 0.1}, "step_s"),  # 6000 points
        ({"horizon_s": 10.0, "step_s": 20.0}, "step_s"),
        ({"horizon_s": 7200.0}, "horizon_s"),
    ],
)
def test_a_zenoh_what_if_out_of_bounds_is_refused_naming_the_field(
    doc: dict[str, Any], field: str
) -> None:
    payload = json.dumps({"schema": WhatIfRequest.SCHEMA, **doc}).encode()
    with pytest.raises(DecodeError) as info:
        decode(payload, WhatIfRequest)
    assert info.value.field == field, info.value
    assert field in str(info.value)


def test_a_zenoh_what_if_within_bounds_is_accepted() -> None:
    req = WhatIfRequest(horizon_s=360.0, step_s=0.1)
    assert decode(encode(req), WhatIfRequest) == req


REST_BAD = [
    *(
        ({"horizon_s": 60, "step_s": s}, "query.step_s")
        for s in ("0.001", "1e-5", "5e-324", "nan", "inf", "-1", "0")
    ),
    ({"horizon_s": 10, "step_s": 20}, "query.step_s"),
    ({"horizon_s": 600, "step_s": 0.1}, "query.step_s"),  # 6000 points
    ({"step_s": 0.5}, "query.step_s"),  # against a twin's horizon of up to 3600 s
]


@pytest.mark.parametrize(("params", "field"), REST_BAD)
def test_rest_forecast_out_of_bounds_is_a_422_naming_the_field(
    api: httpx.Client, params: dict[str, Any], field: str
) -> None:
    r = api.get("/boilers/aurora/b1/forecast", params=params)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and "step_s" in r.json()["message"], r.json()


@pytest.mark.parametrize(
    ("body", "field"),
    [
        *(({"horizon_s": 60, "step_s": s}, "body.step_s") for s in (0.001, 1e-5, 5e-324, -1, 0)),
        ({"horizon_s": 10, "step_s": 20}, "body.step_s"),
        ({"horizon_s": 600, "step_s": 0.1}, "body.step_s"),
    ],
)
def test_rest_what_if_out_of_bounds_is_a_422_naming_the_field(
    api: httpx.Client, body: dict[str, Any], field: str
) -> None:
    r = api.post("/boilers/aurora/b1/forecast/what-if", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field and "step_s" in r.json()["message"], r.json()


def test_rest_non_finite_what_if_steps_are_a_422(api: httpx.Client) -> None:
    for text in (b"NaN", b"Infinity", b"-Infinity", b"1e999"):
        body = b'{"horizon_s": 60, "step_s": ' + text + b"}"
        r = api.post(
            "/boilers/aurora/b1/forecast/what-if",
            content=body,
            headers={"Content-Type": "application/json"},
        )
        assert r.status_code == 422, (text, r.text)
        assert r.json()["field"] == "body.step_s", r.json()


def test_rest_a_legal_small_step_still_works(api: httpx.Client) -> None:
    r = api.get("/boilers/aurora/b1/forecast", params={"horizon_s": 60, "step_s": 0.1})
    assert r.status_code == 200, r.text
    plan = {"horizon_s": 60, "step_s": 0.1}
    assert api.post("/boilers/aurora/b1/forecast/what-if", json=plan).status_code == 200
