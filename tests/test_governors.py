"""PID governors: limits, anti-windup, rate limits, filtered derivative; numpy vs compiled."""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import scenario_doc
from twin_core.model.governors import PIDState, pid_params, pid_step
from twin_core.model.scenario import parse_scenario
from twin_core.model.simulate import simulate

finite = st.floats(min_value=-50, max_value=50, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(
    kp=st.floats(0, 20),
    ki=st.floats(0, 5),
    kd=st.floats(0, 5),
    lo=st.floats(0, 0.4),
    width=st.floats(0.05, 0.6),
    rate=st.one_of(st.none(), st.floats(0.01, 5)),
    setpoint=st.floats(0.5, 1.5),
    amplitude=st.floats(0, 1),
)
def test_closed_loop_valve_outputs_never_leave_their_limits(
    kp: float,
    ki: float,
    kd: float,
    lo: float,
    width: float,
    rate: float | None,
    setpoint: float,
    amplitude: float,
) -> None:
    doc = scenario_doc("paper", duration_s=260.0, dt_s=0.1)
    limits = [lo, lo + width]
    pid: dict[str, Any] = {
        "kind": "pid",
        "setpoint": setpoint,
        "kp": kp,
        "ki": ki,
        "kd": kd,
        "limits": limits,
    }
    if rate is not None:
        pid["rate_limits"] = [rate, rate]
    doc["inputs"]["mu_g"] = pid
    doc["inputs"]["mu_v"] = {**pid, "setpoint": 1.0}
    doc["inputs"]["mu_p"]["amplitude"] = amplitude
    for engine in ("numba", "numpy"):
        tr = simulate(parse_scenario(doc), engine=engine)
        for name in ("mu_g", "mu_v"):
            u = tr[name][:, 0]
            assert np.all(np.isfinite(u))
            assert u.min() >= limits[0] - 1e-12 and u.max() <= limits[1] + 1e-12
            if rate is not None:
                assert np.abs(np.diff(u)).max() <= rate * 0.1 * (1 + 1e-9)


def test_anti_windup_stops_the_integral_while_saturated() -> None:
    p = pid_params((1,), setpoint=1.0, kp=1.0, ki=1.0, limits=(0.0, 1.0))
    s = PIDState.initial((1,))
    for _ in range(100):  # a large error for a long time: output pinned at 1
        s, u = pid_step(s, np.array([-10.0]), p, 0.1)
        assert u[0] == 1.0
    assert s.integral[0] == 0.0
    # when the error reverses, the output leaves the limit at once (no wound-up integral)
    s, u = pid_step(s, np.array([2.0]), p, 0.1)
    assert u[0] == 0.0


def test_derivative_acts_on_the_measurement_through_its_filter() -> None:
    p = pid_params((1,), setpoint=0.0, kp=0.0, ki=0.0, kd=2.0, tf_s=0.5, limits=(-10, 10))
    s = PIDState.initial((1,))
    s, u0 = pid_step(s, np.array([0.0]), p, 0.1)
    assert u0[0] == 0.0  # no kick on the first sample
    s, u1 = pid_step(s, np.array([1.0]), p, 0.1)
    assert u1[0] == -2.0 * 1.0 / (0.5 + 0.1)  # D = (tf·0 − kd·Δy) / (tf + dt)
    s, u2 = pid_step(s, np.array([1.0]), p, 0.1)
    assert u2[0] == 0.5 * u1[0] / 0.6  # decays with the filter


def test_the_governor_is_vectorized_over_any_batch_shape() -> None:
    shape = (4, 3)
    p = pid_params(shape, setpoint=1.0, kp=2.0, ki=0.5)
    s = PIDState.initial(shape)
    y = np.linspace(0, 1.5, 12).reshape(shape)
    s2, u = pid_step(s, y, p, 0.1)
    for idx in np.ndindex(shape):
        one = pid_params((1,), setpoint=1.0, kp=2.0, ki=0.5)
        _, u1 = pid_step(PIDState.initial((1,)), np.array([y[idx]]), one, 0.1)
        assert u[idx] == u1[0]
    assert s2.integral.shape == shape
