"""PID governors with output limits, anti-windup, filtered derivative and rate limits.

Pure and vectorized: every field is an array over any batch shape, and
``pid_step(state, measured, params, dt)`` returns the new state and the output. The
discrete law, at sample n with error e = setpoint − y:

    P = kp·e
    D[n] = (tf·D[n−1] − kd·(y[n] − y[n−1])) / (tf + dt)     derivative on measurement,
                                                            first-order filter (backward Euler)
    v = P + I[n] + D[n]                                     unlimited output
    u = clip(clip(v, lo, hi), u[n−1] − r_down·dt, u[n−1] + r_up·dt)
    I[n+1] = I[n] + ki·e·dt, unless u is limited and e pushes further into the limit
                                                            (conditional integration, anti-windup)

The first sample has no derivative kick and no rate limit.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from twin_core.model.terms import FloatArray


@dataclass(frozen=True)
class PIDParams:
    """Gains and limits; ``rate_down``/``rate_up`` are positive slew rates [1/s] (inf: none)."""

    setpoint: FloatArray
    kp: FloatArray
    ki: FloatArray
    kd: FloatArray
    tf_s: FloatArray
    lo: FloatArray
    hi: FloatArray
    rate_down: FloatArray
    rate_up: FloatArray


@dataclass(frozen=True)
class PIDState:
    """Integral, filtered derivative, last measurement and last output (NaN: none yet)."""

    integral: FloatArray
    deriv: FloatArray
    prev_measured: FloatArray
    prev_output: FloatArray

    @staticmethod
    def initial(shape: tuple[int, ...], integral: FloatArray | float = 0.0) -> PIDState:
        nan = np.full(shape, np.nan)
        return PIDState(np.broadcast_to(integral, shape).astype(float), np.zeros(shape), nan, nan)


def pid_params(
    shape: tuple[int, ...],
    *,
    setpoint: float = 1.0,
    kp: float = 1.0,
    ki: float = 0.0,
    kd: float = 0.0,
    tf_s: float = 1.0,
    limits: tuple[float, float] = (0.0, 1.0),
    rate_limits: tuple[float, float] = (np.inf, np.inf),
) -> PIDParams:
    """Scalars broadcast to ``shape``; validated."""
    if not limits[0] < limits[1]:
        raise ValueError(f"limits: lower {limits[0]} must be below upper {limits[1]}")
    if tf_s <= 0:
        raise ValueError(f"tf_s: derivative filter time constant must be positive, got {tf_s}")
    if min(rate_limits) <= 0:
        raise ValueError(f"rate_limits: slew rates must be positive, got {rate_limits}")

    def full(v: float) -> FloatArray:
        return np.full(shape, float(v))

    return PIDParams(
        full(setpoint),
        full(kp),
        full(ki),
        full(kd),
        full(tf_s),
        full(limits[0]),
        full(limits[1]),
        full(rate_limits[0]),
        full(rate_limits[1]),
    )


def pid_step(
    state: PIDState, measured: FloatArray, p: PIDParams, dt_s: float
) -> tuple[PIDState, FloatArray]:
    """One sample of the governor: (new state, output)."""
    first = np.isnan(state.prev_measured)
    e = p.setpoint - measured
    # D[n] = (tf·D[n−1] − kd·Δy) / (tf + dt), no kick on the first sample
    dy = np.where(first, 0.0, measured - state.prev_measured)
    deriv = (p.tf_s * state.deriv - p.kd * dy) / (p.tf_s + dt_s)
    v = p.kp * e + state.integral + deriv
    u = np.clip(v, p.lo, p.hi)
    prev = state.prev_output
    u = np.where(first, u, np.clip(u, prev - p.rate_down * dt_s, prev + p.rate_up * dt_s))
    # anti-windup: stop integrating while the output is held and e pushes further
    limited = u != v
    winding = limited & (np.sign(p.ki * e) == np.sign(v - u))
    integral = np.where(winding, state.integral, state.integral + p.ki * e * dt_s)
    return replace(state, integral=integral, deriv=deriv, prev_measured=measured, prev_output=u), u
