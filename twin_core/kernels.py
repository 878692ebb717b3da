"""Compiled inner loops (numba): the closed loop of a linear model, stepped exactly.

Time runs in the outer loop and boilers in the inner one, so one call advances a whole
fleet over many steps. The governor law is the scalar form of
twin_core.governors.pid_step; tests keep the two equal.
"""

from __future__ import annotations

import numba
import numpy as np

from twin_core.terms import FloatArray

# columns of the governor parameter and state arrays
SP, KP, KI, KD, TF, LO, HI, RDN, RUP = range(9)
INTEG, DERIV, YPREV, UPREV = range(4)


@numba.njit(cache=True, nogil=True, error_model="numpy")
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
    started: bool,  # False before the governors' first sample (no kick, no rate limit)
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
        first = (not started) and step == n_first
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
                p = pid[i, j]
                st = pstate[i, j]
                y = x[meas[j]]
                e = p[SP] - y
                dy = 0.0 if first else y - st[YPREV]
                # D[n] = (tf·D[n−1] − kd·Δy) / (tf + dt)
                deriv = (p[TF] * st[DERIV] - p[KD] * dy) / (p[TF] + dt)
                integ = st[INTEG]
                v = p[KP] * e + integ + deriv
                uu = min(max(v, p[LO]), p[HI])
                if not first:
                    uu = min(max(uu, st[UPREV] - p[RDN] * dt), st[UPREV] + p[RUP] * dt)
                # anti-windup: hold the integral while limited and e pushes further
                push = p[KI] * e
                held = v - uu
                if not ((push > 0.0 and held > 0.0) or (push < 0.0 and held < 0.0)):
                    integ += push * dt
                st[INTEG] = integ
                st[DERIV] = deriv
                st[YPREV] = y
                st[UPREV] = uu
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
