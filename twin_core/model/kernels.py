"""Compiled inner loop of the fleet simulation (numba), held by tests to the numpy code it
replaces: ``linear_closed_loop``, the closed loop of a linear model stepped exactly
(twin_core.model.simulate). The twin's kernels (twin_core.twin.kernels) follow the same
layout and conventions.

Arrays are laid out boiler-last (structure of arrays), and every innermost loop runs
over the boilers of a fleet, ``for i in range(b)`` on a contiguous axis, so LLVM
vectorizes it; time runs in an outer loop, so one call advances a whole fleet over many
steps. Each step of the loop is a helper compiled with ``inline="always"``, so numba
builds it into the loop as if written there. The governor law is the scalar form of
twin_core.model.governors.pid_step. No ``fastmath`` assumption of finite values:
infinite rate limits must stay infinite (the forecast allows itself only contraction
and reassociation, twin_core.twin.kernels.FAST).
"""

from __future__ import annotations

import numba
import numpy as np

from twin_core.model.terms import FloatArray

# rows of the governor parameter and state arrays
SP, KP, KI, KD, TF, LO, HI, RDN, RUP = range(9)
INTEG, DERIV, YPREV, UPREV = range(4)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def linear_closed_loop(
    Ad: FloatArray,  # (n, n, b)
    Bd: FloatArray,  # (n, m, b)
    J: FloatArray,  # (n, m, b), zero in governed columns
    z: FloatArray,  # (n, b), advanced in place
    sched: FloatArray,  # (T, m) scheduled input values at each step
    gov: np.ndarray,  # (m,) bool: governed input
    meas: np.ndarray,  # (m,) int: state index a governor measures
    pid: FloatArray,  # (9, m, b): setpoint kp ki kd tf lo hi rate_down rate_up
    pstate: FloatArray,  # (4, m, b): integral deriv prev_measured prev_output, in place
    started: bool,  # False before the governors' first sample (no kick, no rate limit)
    dt: float,
    n_first: int,
    n_last: int,  # exclusive
    n_steps: int,  # z advances only while step < n_steps
    stride: int,
    out: FloatArray,  # (T_out, n + m, b): x and u recorded every `stride` steps
) -> None:
    """Steps n_first … n_last − 1 of the closed loop: each step the states from z and the
    scheduled inputs, the governed inputs from their governors, the record every
    ``stride`` steps, and z advanced exactly."""
    n, b = z.shape
    m = sched.shape[1]
    x = np.empty((n, b))
    u = np.empty((m, b))
    znew = np.empty((n, b))
    for step in range(n_first, n_last):
        first = (not started) and step == n_first
        _states(z, J, sched[step], gov, x)
        for j in range(m):
            if gov[j]:
                _governor(x[meas[j]], pid, pstate, j, first, dt, u[j])
            else:
                _scheduled(sched[step, j], u[j])
        if stride > 0 and step % stride == 0:
            _record(x, u, out[step // stride])
        if step < n_steps:
            _advance(Ad, Bd, u, z, znew)


@numba.njit(inline="always")
def _states(
    z: FloatArray, J: FloatArray, s_now: FloatArray, gov: np.ndarray, x: FloatArray
) -> None:
    """x = z + J·u over the scheduled inputs (J is zero in the governed columns)."""
    n, m = J.shape[0], J.shape[1]
    b = z.shape[1]
    for r in range(n):
        xr, zr = x[r], z[r]
        for i in range(b):
            xr[i] = zr[i]
        for j in range(m):
            if not gov[j]:
                s, Jrj = s_now[j], J[r, j]
                for i in range(b):
                    xr[i] += Jrj[i] * s


@numba.njit(inline="always")
def _scheduled(value: float, uj: FloatArray) -> None:
    """u_j = the schedule's value at this step, for every boiler."""
    for i in range(uj.shape[0]):
        uj[i] = value


@numba.njit(inline="always")
def _governor(
    y_a: FloatArray,
    pid: FloatArray,
    pstate: FloatArray,
    j: int,
    first: bool,
    dt: float,
    uj: FloatArray,
) -> None:
    """One sample of the governor on input j for every boiler, on the state it measures
    y_a (twin_core.model.governors.pid_step): its output into uj, its state in place."""
    sp, kp, ki, kd, tf = pid[SP, j], pid[KP, j], pid[KI, j], pid[KD, j], pid[TF, j]
    lo, hi, rdn, rup = pid[LO, j], pid[HI, j], pid[RDN, j], pid[RUP, j]
    integ_a, deriv_a = pstate[INTEG, j], pstate[DERIV, j]
    yprev_a, uprev_a = pstate[YPREV, j], pstate[UPREV, j]
    for i in range(uj.shape[0]):
        y = y_a[i]
        e = sp[i] - y
        dy = 0.0 if first else y - yprev_a[i]
        # D[n] = (tf·D[n−1] − kd·Δy) / (tf + dt)
        deriv = (tf[i] * deriv_a[i] - kd[i] * dy) / (tf[i] + dt)
        integ = integ_a[i]
        v = kp[i] * e + integ + deriv
        uu = min(max(v, lo[i]), hi[i])
        if not first:
            uu = min(max(uu, uprev_a[i] - rdn[i] * dt), uprev_a[i] + rup[i] * dt)
        # anti-windup: hold the integral while limited and e pushes further
        push = ki[i] * e
        held = v - uu
        winding = ((push > 0.0) & (held > 0.0)) | ((push < 0.0) & (held < 0.0))
        integ_a[i] = integ if winding else integ + push * dt
        deriv_a[i] = deriv
        yprev_a[i] = y
        uprev_a[i] = uu
        uj[i] = uu


@numba.njit(inline="always")
def _record(x: FloatArray, u: FloatArray, o: FloatArray) -> None:
    """One output sample: o = [x; u]."""
    n, m, b = x.shape[0], u.shape[0], x.shape[1]
    for r in range(n):
        orow, xr = o[r], x[r]
        for i in range(b):
            orow[i] = xr[i]
    for j in range(m):
        orow, uj = o[n + j], u[j]
        for i in range(b):
            orow[i] = uj[i]


@numba.njit(inline="always")
def _advance(
    Ad: FloatArray, Bd: FloatArray, u: FloatArray, z: FloatArray, znew: FloatArray
) -> None:
    """z[n+1] = Ad·z[n] + Bd·u[n], through znew, in place."""
    n, m, b = Ad.shape[0], Bd.shape[1], Ad.shape[2]
    for r in range(n):
        zn = znew[r]
        for i in range(b):
            zn[i] = 0.0
        for c in range(n):
            a, zc = Ad[r, c], z[c]
            for i in range(b):
                zn[i] += a[i] * zc[i]
        for j in range(m):
            bj, uj = Bd[r, j], u[j]
            for i in range(b):
                zn[i] += bj[i] * uj[i]
    for r in range(n):
        zr, zn = z[r], znew[r]
        for i in range(b):
            zr[i] = zn[i]
