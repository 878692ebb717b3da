"""What the model says at the estimate: its rates, the drum level's rate, and the two
balances (pressure, level) the disturbances upset, with the signature of each single
process fault and the one that best explains them."""

from __future__ import annotations

import numpy as np

from twin_core.model.rating import VARIABLE
from twin_core.model.terms import FloatArray, evaluate_rates
from twin_core.twin import augmented as aug
from twin_core.twin.diagnostics.common import LEVEL_STATE
from twin_core.twin.diagnostics.params import DiagnosticParams


def state_rates(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> FloatArray:
    """The model's rates of the filter's states (b, n) at the estimate, inputs held."""
    am, n = p.am, p.am.n
    u_eff = aug.effective_inputs(am, s, u)
    if am.cz is not None:
        # ż = A·z + B·[u_eff; d_p]
        v = np.concatenate([u_eff, s[:, n + aug.OFFSET, None]], axis=1)
        out: FloatArray = np.einsum("bij,bj->bi", am.cz.A, s[:, :n]) + np.einsum(
            "bij,bj->bi", am.cz.B, v
        )
        return out
    x, _, _ = aug.physical(am, s, u)
    f = evaluate_rates(p.model.definition, x, u_eff, am.coeffs)
    f[:, am.roles.pressure] += s[:, n + aug.OFFSET]
    return f


def level_rate_mm(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> FloatArray:
    """d(level)/dt [mm/s] that the model predicts at the estimate, inputs held."""
    am = p.am
    name = VARIABLE[p.model.name]["level_a"]
    _, d_s, _ = aug.observe(am, s, u, (name,))
    rate = np.einsum("bi,bi->b", d_s[:, 0, : am.n], state_rates(p, s, u))
    out: FloatArray = rate / p.level_gain
    return out


def balances(p: DiagnosticParams, s: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """What the disturbances do to the pressure and level balances, r (b, 2), and the
    signature of each single fault (b, 3, 2): a unit steam draw no meter sees, the loss
    of the whole feed flow, of the whole fuel effect. Rows are scaled by the steam draw's
    signature, so a leak of α reads (α, α)."""
    am, model = p.am, p.model
    ro, n = am.roles, am.n
    u_eff = aug.effective_inputs(am, s, u)
    rows = [ro.pressure, model.states.index(LEVEL_STATE[model.name])]
    if am.cz is not None:
        # linear: ż = A·z + B·[u; d_p], so the disturbances add B·Δv
        B = am.cz.B
        dv = np.concatenate([u_eff - u, s[:, n + aug.OFFSET, None]], axis=1)
        r = np.einsum("bij,bj->bi", B, dv)
        d_steam = B[:, :, ro.steam]
        d_feed = -B[:, :, ro.feed] * u[:, ro.feed, None]
        d_fuel = -B[:, :, ro.fuel] * u[:, ro.fuel, None]
    else:
        x, _, _ = aug.physical(am, s, u)
        f0 = evaluate_rates(model.definition, x, u, am.coeffs)
        r = evaluate_rates(model.definition, x, u_eff, am.coeffs) - f0
        r[:, ro.pressure] += s[:, n + aug.OFFSET]

        def effect(j: int, amount: FloatArray) -> FloatArray:
            du = u.copy()
            du[:, j] = du[:, j] + amount
            out: FloatArray = evaluate_rates(model.definition, x, du, am.coeffs) - f0
            return out

        d_steam = effect(ro.steam, np.ones(s.shape[0]))
        d_feed = effect(ro.feed, -u[:, ro.feed])
        d_fuel = effect(ro.fuel, -u[:, ro.fuel])
    scale = d_steam[:, rows]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(np.abs(scale) > 1e-12, 1.0 / scale, np.nan)
        dirs = np.stack([d[:, rows] * w for d in (d_steam, d_feed, d_fuel)], axis=1)
        out = r[:, rows] * w
    return out, dirs


def explain(r: FloatArray, dirs: FloatArray) -> FloatArray:
    """The single fault (leak, feed, fuel) that best explains r (b, 2): its amount ≥ 0 by
    least squares along its signature (b, 3, 2), the others 0 (the sparsest explanation)."""
    return hypotheses(r, dirs)[0]


def hypotheses(r: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Each single fault (leak, feed, fuel) scored against r (b, 2): the amounts (b, 3) of
    the best (the others 0), and the share of |r| each leaves unexplained (b, 3), 1 for
    one that cannot explain r at all (a negative amount), NaN where r is 0 or not finite."""
    dd = np.einsum("bkr,bkr->bk", dirs, dirs)
    c = np.maximum(np.einsum("bkr,br->bk", dirs, r) / np.maximum(dd, 1e-300), 0.0)
    resid = np.linalg.norm(r[:, None, :] - c[:, :, None] * dirs, axis=2)
    best = np.argmin(np.where(np.isfinite(resid), resid, np.inf), axis=1)
    out: FloatArray = np.where(np.arange(3)[None, :] == best[:, None], c, 0.0)
    norm = np.linalg.norm(r, axis=1)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        share: FloatArray = np.where(norm > 0, resid / norm, np.nan)
    return np.where(np.isfinite(out), out, 0.0), share
