"""Compiled inner loops of the twin (numba), each held by tests to the numpy code it
replaces: ``linear_forecast`` (twin_core.twin.forecast's loop for the seed model) and
``scalar_updates`` (twin_core.twin.estimation's gated measurement updates). Layout and
conventions as in twin_core.model.kernels.

``linear_forecast`` is one loop over the forecast's steps calling one helper per step of
the method; the helpers are ``inline="always"``, so numba compiles them into the loop
as if written there."""

from __future__ import annotations

import numba
import numpy as np

from twin_core.model.terms import FloatArray
from twin_core.twin.augmented import FEED_GAIN, GAIN, LEAK, OFFSET

FAST = {"contract", "reassoc", "nsz", "arcp"}
"""Floating-point liberties for the forecast: fused multiply-adds and reordered sums (the
results move by rounding only), never the assumption that no value is infinite or NaN."""


@numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=FAST)
def linear_forecast(
    Ad: FloatArray,  # (n, n, b) the exact step of z for h
    Bd: FloatArray,  # (n, m + 1, b), column m: the pressure offset d_p
    J: FloatArray,  # (n, m, b): x = z + J·u_eff
    s: FloatArray,  # (n + 4, b) the augmented state [z; d_leak; d_p; g_fuel; g_feed], in place
    u0: FloatArray,  # (m, b) the valves held (where neither a plan nor a governor acts)
    Pc: FloatArray,  # (nc, nc, b) covariance of c = [x; integrals; prev outputs; d], in place
    roles: np.ndarray,  # (3,) int: the fuel, feed and steam inputs
    gidx: np.ndarray,  # (g,) int: the input each governor drives
    gmeas: np.ndarray,  # (g,) int: the state each governor measures
    pid: FloatArray,  # (9, g, b): setpoint kp ki kd tf lo hi rate_down rate_up
    pstate: FloatArray,  # (4, g, b): integral deriv prev_measured prev_output, in place
    noisy: bool,  # governors act on measurements with sensor noise of variance nvar
    nvar: FloatArray,  # (g, b)
    q_s: FloatArray,  # (n + 4, b) white-noise PSD on the augmented state's rates
    plan_lead: FloatArray,  # (Tp,) ascending lead times from which plan_val holds
    plan_idx: np.ndarray,  # (p,) int: the planned inputs
    plan_val: FloatArray,  # (Tp, p, b)
    h: float,
    record: np.ndarray,  # (n_steps + 1,) int: the output row of each step's time, or -1
    mean: FloatArray,  # out (rows, n + m, b): states, then inputs
    var: FloatArray,  # out (rows, n + m, b)
) -> None:
    """twin_core.twin.forecast.forecast for a linear model without outputs, compiled.

    The same closed loop and the same linearization, step for step (tests hold the two
    equal): the mean through the saturating governors, the covariance of
    c = [x; integrals; previous outputs; disturbances] through Φ·P_c·Φᵀ + Q, with the
    disturbances' rows of Φ the identity, so only its first n + 2g rows are formed. The
    loop steps at the governors' step h; only the steps ``record`` names are written out.
    """
    n, m, b = J.shape[0], J.shape[1], J.shape[2]
    g, nc = gidx.shape[0], Pc.shape[0]
    npg = n + 2 * g  # rows of Φ formed
    u = np.empty((m, b))
    fac = np.ones((m, b))  # ∂u_eff/∂u: g_fuel, g_feed, else 1
    ueff = np.empty((m, b))
    x = np.empty((n, b))
    ys = np.empty((g, b))
    M = np.zeros((g, nc, b))  # ∂y/∂c of what each governor measures
    du_dc = np.zeros((g, nc, b))
    dI_dc = np.zeros((g, nc, b))
    du_dn = np.zeros((g, b))
    dI_dn = np.zeros((g, b))
    L = np.zeros((n + m, nc, b))
    Phi = np.zeros((npg, nc, b))
    T = np.empty((npg, nc, b))
    gam = np.zeros((npg, b))
    acc = np.empty(b)
    kplan = 0
    n_steps = record.shape[0] - 1
    for k in range(n_steps + 1):
        row = record[k]
        kplan = _held_and_planned(k * h, u0, plan_lead, plan_idx, plan_val, kplan, u)
        _input_gains(s, roles, n, fac)
        if g > 0:
            # the governors read the plant driven by their previous outputs
            _previous_outputs(u0, pstate, gidx, u)
            _effective(u, s, fac, roles[2], n, ueff)
            _measured(s, J, u, ueff, fac, roles, gidx, gmeas, ys, M)
            _governors(pid, pstate, ys, M, gidx, h, n, u, du_dc, dI_dc, du_dn, dI_dn)
        _effective(u, s, fac, roles[2], n, ueff)
        _states(s, J, ueff, x)
        if row >= 0:
            _state_rows(row, x, J, u, roles, gidx, du_dc, fac, mean, L)
            _input_rows(row, u, gidx, du_dc, n, mean, L)
            _variances(row, L, Pc, J, fac, gidx, noisy, du_dn, nvar, acc, var)
        if k == n_steps:
            break
        _transition(Ad, Bd, u, fac, roles, gidx, du_dc, dI_dc, Phi)
        _propagate(Phi, Pc, T)
        _add_process_noise(Ad, Bd, u, roles, q_s, h, Pc)
        if noisy:
            _add_governor_noise(Bd, fac, gidx, du_dn, dI_dn, nvar, gam, Pc)
        _advance(Ad, Bd, s, ueff, x)


@numba.njit(inline="always", fastmath=FAST)
def _held_and_planned(
    lead: float,
    u0: FloatArray,
    plan_lead: FloatArray,
    plan_idx: np.ndarray,
    plan_val: FloatArray,
    kplan: int,
    u: FloatArray,
) -> int:
    """u = u0, with the planned inputs set from the plan's last row at or before ``lead``
    [s] (1e-9 s tolerance); returns that row, from which the next step's search starts."""
    m, b = u.shape
    for j in range(m):
        for i in range(b):
            u[j, i] = u0[j, i]
    p = plan_idx.shape[0]
    if p > 0:
        while kplan + 1 < plan_lead.shape[0] and plan_lead[kplan + 1] <= lead + 1e-9:
            kplan += 1
        for q in range(p):
            for i in range(b):
                u[plan_idx[q], i] = plan_val[kplan, q, i]
    return kplan


@numba.njit(inline="always", fastmath=FAST)
def _input_gains(s: FloatArray, roles: np.ndarray, n: int, fac: FloatArray) -> None:
    """fac = ∂u_eff/∂u: the estimated gains g_fuel and g_feed on their valves (1 elsewhere)."""
    fuel, feed = roles[0], roles[1]
    for i in range(s.shape[1]):
        fac[fuel, i] = s[n + GAIN, i]
        fac[feed, i] = s[n + FEED_GAIN, i]


@numba.njit(inline="always", fastmath=FAST)
def _previous_outputs(u0: FloatArray, pstate: FloatArray, gidx: np.ndarray, u: FloatArray) -> None:
    """u_a = the governor's previous output (u0 before its first sample) on each governed
    input."""
    for a in range(gidx.shape[0]):
        jj = gidx[a]
        for i in range(u.shape[1]):
            prev = pstate[3, a, i]
            u[jj, i] = u0[jj, i] if np.isnan(prev) else prev


@numba.njit(inline="always", fastmath=FAST)
def _effective(
    u: FloatArray, s: FloatArray, fac: FloatArray, steam: int, n: int, out: FloatArray
) -> None:
    """u_eff = u·fac with the leak added to the steam valve (twin_core.twin.augmented)."""
    m, b = u.shape
    for j in range(m):
        for i in range(b):
            out[j, i] = u[j, i] * fac[j, i]
    for i in range(b):
        out[steam, i] += s[n + LEAK, i]


@numba.njit(inline="always", fastmath=FAST)
def _measured(
    s: FloatArray,
    J: FloatArray,
    u: FloatArray,
    ueff: FloatArray,
    fac: FloatArray,
    roles: np.ndarray,
    gidx: np.ndarray,
    gmeas: np.ndarray,
    ys: FloatArray,
    M: FloatArray,
) -> None:
    """What each governor a measures, y_a = z_r + J_r·u_eff (r = gmeas[a]), and its row of
    ∂y/∂c, M_a: 1 on x_r, J_r·fac on the previous outputs, J_r·∂u_eff/∂d on d."""
    n, m, b = J.shape[0], J.shape[1], J.shape[2]
    g, nc = gidx.shape[0], M.shape[1]
    D = n + 2 * g
    fuel, feed, steam = roles[0], roles[1], roles[2]
    for a in range(g):
        r = gmeas[a]
        for i in range(b):
            y = s[r, i]
            for j in range(m):
                y += J[r, j, i] * ueff[j, i]
            ys[a, i] = y
            for c in range(nc):
                M[a, c, i] = 0.0
            M[a, r, i] = 1.0
            M[a, D + LEAK, i] = J[r, steam, i]
            M[a, D + GAIN, i] = J[r, fuel, i] * u[fuel, i]
            M[a, D + FEED_GAIN, i] = J[r, feed, i] * u[feed, i]
            for a2 in range(g):
                j2 = gidx[a2]
                M[a, n + g + a2, i] = J[r, j2, i] * fac[j2, i]


@numba.njit(inline="always", fastmath=FAST)
def _governors(
    pid: FloatArray,
    pstate: FloatArray,
    ys: FloatArray,
    M: FloatArray,
    gidx: np.ndarray,
    h: float,
    n: int,
    u: FloatArray,
    du_dc: FloatArray,
    dI_dc: FloatArray,
    du_dn: FloatArray,
    dI_dn: FloatArray,
) -> None:
    """One sample of every governor on what it measures: its output into u, and the
    derivatives of output and integral by c and by the measurement noise n_a. Linear:
    ∂u/∂c = e_I − kp·M, at a rate limit ∂u/∂c = e_u (the previous output), at a value
    limit 0; ∂I/∂c = e_I − ki·h·M, or e_I while the integral is held."""
    g, nc, b = du_dc.shape[0], du_dc.shape[1], du_dc.shape[2]
    for a in range(g):
        jj = gidx[a]
        for i in range(b):
            uu, lin, rate, wind = _governor(pid, pstate, a, i, ys[a, i], h)
            kp, ki = pid[1, a, i], pid[2, a, i]
            wi = 0.0 if wind else ki * h
            for c in range(nc):
                du_dc[a, c, i] = -kp * M[a, c, i] if lin else 0.0
                dI_dc[a, c, i] = -wi * M[a, c, i]
            if lin:
                du_dc[a, n + a, i] += 1.0
            elif rate:
                du_dc[a, n + g + a, i] = 1.0
            dI_dc[a, n + a, i] += 1.0
            du_dn[a, i] = -kp if lin else 0.0
            dI_dn[a, i] = -wi
            u[jj, i] = uu


@numba.njit(inline="always", fastmath=FAST)
def _governor(
    pid: FloatArray, pstate: FloatArray, a: int, i: int, y: float, h: float
) -> tuple[float, bool, bool, bool]:
    """One sample of governor a of boiler i (twin_core.model.governors.pid_step, in place):
    its output, and whether it acts linearly, at a rate limit, or winds (integral held)."""
    sp, kp, ki, kd, tf = pid[0, a, i], pid[1, a, i], pid[2, a, i], pid[3, a, i], pid[4, a, i]
    lo, hi, rdn, rup = pid[5, a, i], pid[6, a, i], pid[7, a, i], pid[8, a, i]
    e = sp - y
    yprev = pstate[2, a, i]
    first = np.isnan(yprev)
    dy = 0.0 if first else y - yprev
    deriv = (tf * pstate[1, a, i] - kd * dy) / (tf + h)
    integ = pstate[0, a, i]
    v = kp * e + integ + deriv
    lim = min(max(v, lo), hi)
    uu = lim
    if not first:
        prev = pstate[3, a, i]
        uu = min(max(lim, prev - rdn * h), prev + rup * h)
    push, held = ki * e, v - uu
    wind = uu != v and ((push > 0.0 and held > 0.0) or (push < 0.0 and held < 0.0))
    rate = (not first) and uu != lim
    lin = (not rate) and lim == v
    pstate[0, a, i] = integ if wind else integ + push * h
    pstate[1, a, i] = deriv
    pstate[2, a, i] = y
    pstate[3, a, i] = uu
    return uu, lin, rate, wind


@numba.njit(inline="always", fastmath=FAST)
def _states(s: FloatArray, J: FloatArray, ueff: FloatArray, x: FloatArray) -> None:
    """The states x = z + J·u_eff."""
    n, m, b = J.shape[0], J.shape[1], J.shape[2]
    for r in range(n):
        for i in range(b):
            xr = s[r, i]
            for j in range(m):
                xr += J[r, j, i] * ueff[j, i]
            x[r, i] = xr


@numba.njit(inline="always", fastmath=FAST)
def _state_rows(
    k: int,
    x: FloatArray,
    J: FloatArray,
    u: FloatArray,
    roles: np.ndarray,
    gidx: np.ndarray,
    du_dc: FloatArray,
    fac: FloatArray,
    mean: FloatArray,
    L: FloatArray,
) -> None:
    """The states x into mean[k], and their rows of L = ∂x/∂c: 1 on x_r, J·∂u_eff/∂d
    on d, then the governed inputs' part (``_through_governors``)."""
    n, b = J.shape[0], J.shape[2]
    nc, D = L.shape[1], n + 2 * gidx.shape[0]
    fuel, feed, steam = roles[0], roles[1], roles[2]
    for r in range(n):
        for i in range(b):
            mean[k, r, i] = x[r, i]
            for c in range(nc):
                L[r, c, i] = 0.0
            L[r, r, i] = 1.0
            L[r, D + LEAK, i] = J[r, steam, i]
            L[r, D + OFFSET, i] = 0.0
            L[r, D + GAIN, i] = J[r, fuel, i] * u[fuel, i]
            L[r, D + FEED_GAIN, i] = J[r, feed, i] * u[feed, i]
        _through_governors(L, r, J, fac, gidx, du_dc)


@numba.njit(inline="always", fastmath=FAST)
def _input_rows(
    k: int,
    u: FloatArray,
    gidx: np.ndarray,
    du_dc: FloatArray,
    n: int,
    mean: FloatArray,
    L: FloatArray,
) -> None:
    """The valves into mean[k] after the states, and their rows of L: ∂u_j/∂c of the
    governor driving input j, 0 for a held or planned input."""
    m, b = u.shape
    nc = L.shape[1]
    for j in range(m):
        for i in range(b):
            mean[k, n + j, i] = u[j, i]
        for c in range(nc):
            for i in range(b):
                L[n + j, c, i] = 0.0
        for a in range(gidx.shape[0]):
            if gidx[a] == j:
                for c in range(nc):
                    for i in range(b):
                        L[n + j, c, i] = du_dc[a, c, i]


@numba.njit(inline="always", fastmath=FAST)
def _variances(
    k: int,
    L: FloatArray,
    Pc: FloatArray,
    J: FloatArray,
    fac: FloatArray,
    gidx: np.ndarray,
    noisy: bool,
    du_dn: FloatArray,
    nvar: FloatArray,
    acc: FloatArray,
    var: FloatArray,
) -> None:
    """var[k] = diag(L·P_c·Lᵀ) (P_c symmetric: each pair of columns once), plus, with
    noisy governors, Σ_a (∂variable/∂n_a)²·σ_a²."""
    nr, nc, b = L.shape[0], L.shape[1], L.shape[2]
    n = J.shape[0]
    for r in range(nr):
        for i in range(b):
            acc[i] = 0.0
        for c1 in range(nc):
            for i in range(b):
                acc[i] += L[r, c1, i] * Pc[c1, c1, i] * L[r, c1, i]
            for c2 in range(c1 + 1, nc):
                for i in range(b):
                    acc[i] += 2.0 * L[r, c1, i] * Pc[c1, c2, i] * L[r, c2, i]
        if noisy:
            for a in range(gidx.shape[0]):
                jj = gidx[a]
                for i in range(b):
                    # ∂(variable r)/∂u_jj: through J·fac for a state, 1 for itself
                    d = J[r, jj, i] * fac[jj, i] if r < n else (1.0 if r - n == jj else 0.0)
                    w = d * du_dn[a, i]
                    acc[i] += w * w * nvar[a, i]
        for i in range(b):
            var[k, r, i] = acc[i]


@numba.njit(inline="always", fastmath=FAST)
def _transition(
    Ad: FloatArray,
    Bd: FloatArray,
    u: FloatArray,
    fac: FloatArray,
    roles: np.ndarray,
    gidx: np.ndarray,
    du_dc: FloatArray,
    dI_dc: FloatArray,
    Phi: FloatArray,
) -> None:
    """Φ's rows for x: [Ad | 0 | ∂z'/∂d] + G_gov·∂u/∂c with G = Bd·diag(fac); then the
    integrals' rows ∂I/∂c and the previous outputs' rows ∂u/∂c."""
    n, b = Ad.shape[0], Ad.shape[2]
    g, nc = du_dc.shape[0], du_dc.shape[1]
    m, D = u.shape[0], n + 2 * g
    fuel, feed, steam = roles[0], roles[1], roles[2]
    for r in range(n):
        for i in range(b):
            for c in range(n):
                Phi[r, c, i] = Ad[r, c, i]
            for c in range(n, D):
                Phi[r, c, i] = 0.0
            for dd in range(4):
                Phi[r, D + dd, i] = _dz_dd(r, dd, Bd, u, fuel, feed, steam, m, i)
        _through_governors(Phi, r, Bd, fac, gidx, du_dc)
    for a in range(g):
        for c in range(nc):
            for i in range(b):
                Phi[n + a, c, i] = dI_dc[a, c, i]
                Phi[n + g + a, c, i] = du_dc[a, c, i]


@numba.njit(inline="always", fastmath=FAST)
def _through_governors(
    out: FloatArray, r: int, W: FloatArray, fac: FloatArray, gidx: np.ndarray, du_dc: FloatArray
) -> None:
    """out[r] += Σ_a W[r, gidx[a]]·fac[gidx[a]]·∂u_a/∂c: row r's dependence on c through
    the governed inputs (W = J for x, Bd for z')."""
    nc, b = du_dc.shape[1], du_dc.shape[2]
    for a in range(gidx.shape[0]):
        jj = gidx[a]
        for c in range(nc):
            for i in range(b):
                out[r, c, i] += W[r, jj, i] * fac[jj, i] * du_dc[a, c, i]


@numba.njit(inline="always", fastmath=FAST)
def _dz_dd(
    r: int, dd: int, Bd: FloatArray, u: FloatArray, fuel: int, feed: int, steam: int, m: int, i: int
) -> float:
    """∂z'_r/∂d_dd: the disturbances through the inputs they act on."""
    if dd == LEAK:
        return Bd[r, steam, i]
    if dd == OFFSET:
        return Bd[r, m, i]
    if dd == GAIN:
        return Bd[r, fuel, i] * u[fuel, i]
    return Bd[r, feed, i] * u[feed, i]


@numba.njit(inline="always", fastmath=FAST)
def _propagate(Phi: FloatArray, Pc: FloatArray, T: FloatArray) -> None:
    """P_c ← Φ·P_c·Φᵀ with Φ's disturbance rows the identity: T = Φ_p·P_c, then
    P_pp = T·Φ_pᵀ, P_pd = T_d, P_dd kept (p: the first n + 2g rows formed in Φ)."""
    npg, nc, b = Phi.shape[0], Phi.shape[1], Phi.shape[2]
    for r in range(npg):
        for c in range(nc):
            for i in range(b):
                T[r, c, i] = 0.0
            for a in range(nc):
                for i in range(b):
                    T[r, c, i] += Phi[r, a, i] * Pc[a, c, i]
    for r in range(npg):
        for c in range(r, npg):
            for i in range(b):
                Pc[r, c, i] = 0.0
            for a in range(nc):
                for i in range(b):
                    Pc[r, c, i] += T[r, a, i] * Phi[c, a, i]
            for i in range(b):
                Pc[c, r, i] = Pc[r, c, i]
        for c in range(npg, nc):
            for i in range(b):
                Pc[r, c, i] = T[r, c, i]
                Pc[c, r, i] = T[r, c, i]


@numba.njit(inline="always", fastmath=FAST)
def _add_process_noise(
    Ad: FloatArray,
    Bd: FloatArray,
    u: FloatArray,
    roles: np.ndarray,
    q_s: FloatArray,
    h: float,
    Pc: FloatArray,
) -> None:
    """P_c += Q = ½(F·Qc·Fᵀ + Qc)·h over [x; d], F's x rows those of Φ before the
    governors ([Ad | ∂z'/∂d]), Qc = diag(q_s[:, i]) for boiler i."""
    n, b = Ad.shape[0], Ad.shape[2]
    m, D = u.shape[0], Pc.shape[0] - 4
    fuel, feed, steam = roles[0], roles[1], roles[2]
    for r in range(n):
        for r2 in range(r, n):
            for i in range(b):
                qq = q_s[r, i] if r == r2 else 0.0
                for c in range(n):
                    qq += Ad[r, c, i] * q_s[c, i] * Ad[r2, c, i]
                for dd in range(4):
                    qq += (
                        _dz_dd(r, dd, Bd, u, fuel, feed, steam, m, i)
                        * q_s[n + dd, i]
                        * _dz_dd(r2, dd, Bd, u, fuel, feed, steam, m, i)
                    )
                Pc[r, r2, i] += 0.5 * h * qq
                if r2 != r:
                    Pc[r2, r, i] = Pc[r, r2, i]
        for dd in range(4):
            for i in range(b):
                qd = 0.5 * h * _dz_dd(r, dd, Bd, u, fuel, feed, steam, m, i) * q_s[n + dd, i]
                Pc[r, D + dd, i] += qd
                Pc[D + dd, r, i] += qd
    for dd in range(4):
        for i in range(b):
            Pc[D + dd, D + dd, i] += h * q_s[n + dd, i]


@numba.njit(inline="always", fastmath=FAST)
def _add_governor_noise(
    Bd: FloatArray,
    fac: FloatArray,
    gidx: np.ndarray,
    du_dn: FloatArray,
    dI_dn: FloatArray,
    nvar: FloatArray,
    gam: FloatArray,
    Pc: FloatArray,
) -> None:
    """P_c += Γ·diag(σ_n²)·Γᵀ, Γ[:, a] = ∂[x; I; u]'/∂n_a: nonzero on x (Bd·fac·∂u/∂n),
    I_a and u_a only."""
    n, b = Bd.shape[0], Bd.shape[2]
    g = gidx.shape[0]
    for a in range(g):
        jj = gidx[a]
        for i in range(b):
            for r in range(n):
                gam[r, i] = Bd[r, jj, i] * fac[jj, i] * du_dn[a, i]
            gam[n, i] = dI_dn[a, i]
            gam[n + 1, i] = du_dn[a, i]
        for r1 in range(n + 2):
            c1 = r1 if r1 < n else (n + a if r1 == n else n + g + a)
            for r2 in range(n + 2):
                c2 = r2 if r2 < n else (n + a if r2 == n else n + g + a)
                for i in range(b):
                    Pc[c1, c2, i] += gam[r1, i] * nvar[a, i] * gam[r2, i]


@numba.njit(inline="always", fastmath=FAST)
def _advance(
    Ad: FloatArray, Bd: FloatArray, s: FloatArray, ueff: FloatArray, z: FloatArray
) -> None:
    """z' = Ad·z + Bd·[u_eff; d_p] into s's first n rows (z a scratch row block); the
    disturbances are held."""
    n, m, b = Ad.shape[0], ueff.shape[0], Ad.shape[2]
    for r in range(n):
        for i in range(b):
            zr = Bd[r, m, i] * s[n + OFFSET, i]
            for c in range(n):
                zr += Ad[r, c, i] * s[c, i]
            for j in range(m):
                zr += Bd[r, j, i] * ueff[j, i]
            z[r, i] = zr
    for r in range(n):
        for i in range(b):
            s[r, i] = z[r, i]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def scalar_updates(
    s: FloatArray,  # (ns, b) the predicted mean, updated in place
    P: FloatArray,  # (ns, ns, b) its covariance, updated in place
    y: FloatArray,  # (k, b) the measurements
    present: np.ndarray,  # (k, b) bool
    h0: FloatArray,  # (k, b) the predicted measurements at the predicted mean s0
    H0: FloatArray,  # (k, ns, b) their Jacobian there
    r: FloatArray,  # (k, b) measurement variance, the inputs' error included
    t: FloatArray,  # (b,) the boilers' time
    since: FloatArray,  # (k, b) start of each signal's run of rejections (NaN: none), in place
    last: FloatArray,  # (k, b) when each was last accepted (NaN: never), in place
    partners: np.ndarray,  # (k, p) int: redundant signals of the same variable, -1 padded
    gate_nis: float,
    reacquire_s: float,
    nu: FloatArray,  # out (k, b), NaN where absent
    S_out: FloatArray,  # out (k, b)
    nis_out: FloatArray,  # out (k, b)
    accepted: np.ndarray,  # out (k, b) bool
) -> bool:
    """twin_core.twin.estimation.update's sequential scalar updates, compiled: gated, in the
    Joseph form. Returns False, leaving the outputs half-written, as soon as a boiler
    would re-acquire a signal (a run of rejections of reacquire_s): that rare case, with
    its covariance jump, is the numpy update's alone."""
    ns, b = s.shape
    n_k = y.shape[0]
    s0 = s.copy()
    PH = np.empty((ns, b))
    gain = np.empty((ns, b))
    for k in range(n_k):
        for i in range(b):
            nu[k, i] = np.nan
            S_out[k, i] = np.nan
            nis_out[k, i] = np.nan
            accepted[k, i] = False
        for i in range(b):
            if not present[k, i]:
                continue
            vetoed = False
            for q in range(partners.shape[1]):
                j = partners[k, q]
                if j >= 0 and np.isnan(since[j, i]) and t[i] - last[j, i] < reacquire_s:
                    vetoed = True
            h = h0[k, i]
            for c in range(ns):
                h += H0[k, c, i] * (s[c, i] - s0[c, i])
            hph = 0.0
            for c in range(ns):
                acc = 0.0
                for d in range(ns):
                    acc += P[c, d, i] * H0[k, d, i]
                PH[c, i] = acc
                hph += H0[k, c, i] * acc
            S = hph + r[k, i]
            v = y[k, i] - h
            nis = v * v / S
            reject = nis > gate_nis
            if reject and not vetoed and t[i] - since[k, i] >= reacquire_s:
                return False
            nu[k, i], S_out[k, i], nis_out[k, i] = v, S, nis
            if reject:
                if np.isnan(since[k, i]):
                    since[k, i] = t[i]
                continue
            accepted[k, i] = True
            since[k, i] = np.nan
            last[k, i] = t[i]
            for c in range(ns):
                gain[c, i] = PH[c, i] / S
                s[c, i] += gain[c, i] * v
            # P ← (I − K·Hᵀ)·P·(I − K·Hᵀ)ᵀ + r·K·Kᵀ = P − K·(PH)ᵀ − PH·Kᵀ + S·K·Kᵀ
            for c in range(ns):
                for d in range(c, ns):
                    p = (
                        P[c, d, i]
                        - gain[c, i] * PH[d, i]
                        - PH[c, i] * gain[d, i]
                        + S * gain[c, i] * gain[d, i]
                    )
                    P[c, d, i] = p
                    P[d, c, i] = p
    return True
