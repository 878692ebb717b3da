"""Compiled inner loops (numba): the closed loop of a linear model, stepped exactly.

Time runs in the outer loop and boilers in the inner one, so one call advances a whole
fleet. The governor law is the scalar form of twin_core.governors.pid_step; a test
keeps the two equal.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from twin_core.terms import FloatArray


@numba.njit(cache=True, nogil=True)
def linear_closed_loop(
    Ad: FloatArray,  # (b, n, n)
    Bd: FloatArray,  # (b, n, m)
    J: FloatArray,  # (b, n, m), zero in governed columns
    z: FloatArray,  # (b, n), advanced in place
    sched: FloatArray,  # (T, m) scheduled input values at each step
    gov: np.ndarray,  # (m,) bool: governed input
    meas: np.ndarray,  # (m,) int: state index a governor measures
    pid: FloatArray,  # (b, m, 9): setpoint kp ki kd tf lo hi rate_down rate_up
    pstate: FloatArray,  # (b, m, 4): integral deriv prev_measured prev_output, in place
    dt: float,
    n_first: int,
    n_last: int,  # exclusive
    n_steps: int,  # z advances only while step < n_steps
    stride: int,
    out: FloatArray,  # (T_out, b, n + m) recorded x and u every `stride` steps
) -> None:
    b, n = z.shape
    m = sched.shape[1]
    x = np.empty(n)
    u = np.empty(m)
    znew = np.empty(n)
    for step in range(n_first, n_last):
        for i in range(b):
            # x = z + J·u over the scheduled inputs
            for r in range(n):
                acc = z[i, r]
                for j in range(m):
                    if not gov[j]:
                        acc += J[i, r, j] * sched[step, j]
                x[r] = acc
            for j in range(m):
                if not gov[j]:
                    u[j] = sched[step, j]
                    continue
                y = x[meas[j]]
                sp, kp, ki, kd, tf, lo, hi, rdn, rup = pid[i, j]
                integ, deriv, yprev, uprev = pstate[i, j]
                first = math.isnan(yprev)
                e = sp - y
                dy = 0.0 if first else y - yprev
                deriv = (tf * deriv - kd * dy) / (tf + dt)
                v = kp * e + integ + deriv
                uu = min(max(v, lo), hi)
                if not first:
                    uu = min(max(uu, uprev - rdn * dt), uprev + rup * dt)
                winding = uu != v and np.sign(ki * e) == np.sign(v - uu)
                if not winding:
                    integ += ki * e * dt
                pstate[i, j, 0] = integ
                pstate[i, j, 1] = deriv
                pstate[i, j, 2] = y
                pstate[i, j, 3] = uu
                u[j] = uu
            if stride > 0 and step % stride == 0:
                k = step // stride
                for r in range(n):
                    out[k, i, r] = x[r]
                for j in range(m):
                    out[k, i, n + j] = u[j]
            if step < n_steps:
                # z[n+1] = Ad·z[n] + Bd·u[n]
                for r in range(n):
                    acc = 0.0
                    for c in range(n):
                        acc += Ad[i, r, c] * z[i, c]
                    for j in range(m):
                        acc += Bd[i, r, j] * u[j]
                    znew[r] = acc
                for r in range(n):
                    z[i, r] = znew[r]
