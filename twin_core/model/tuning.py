"""Governor tuning: PI gains for a boiler's governors, chosen on its model over scenarios.

Every candidate set of gains is a boiler of one batch run (twin_core.model.simulate: the
governors' gains are per-boiler arrays), so a whole population of candidates costs one
compiled run per scenario. A candidate is scored on each scenario by each governor's
integrated absolute error (IAE) of its measured variable from its set point, in
engineering units (bar, mm), relative to the current gains' IAE on the same scenario, and
summed with the governors' weights. Constraints, as penalties added to that score:

- the drum level within its alarm limits less a margin (``TuningSpec.level_limits_mm``,
  the builtin alarm set's LAL/LAH for the model, and ``level_margin_mm``);
- each governor's valve travel (the total variation of its output) at most
  ``max_travel_ratio`` times the current gains' on the same scenario;
- each governor's overshoot above its set point after the variable first reaches it at
  most ``max_overshoot`` of its scale (bar, mm) more than the current gains';
- each governor's valve noise, the proportional gain times its transmitter's noise
  (kp · σ, σ in the model's units: ``TuningSpec.sensor_std``), at most
  ``max_valve_noise`` of the valve's travel (1σ), since the runs themselves are
  noise-free and would otherwise favour gains that shake a real valve;
- a run that diverges (or leaves the model's range) is rejected.

A gain the search puts within a tenth of the search's edge is flagged (``edges``).

The search: scipy's differential evolution over log10 of each governor's kp and ki,
``decades`` either side of the current gains, the population evaluated as one batch.
Baselines in the same run: the current gains, and the SIMC rule (Skogestad 2003) from a
step test of each loop on the model (``simc``): a first-order-plus-dead-time or an
integrating-plus-dead-time fit of its open-loop step response, the other loops closed.

Pure: scenarios and coefficients in, gains and scores out; no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import optimize

from twin_core.model import simulate as sim
from twin_core.model.models import Model, get_model
from twin_core.model.rating import Rating, to_engineering
from twin_core.model.scenario import Constant, Pid, Scenario, Step, measured_of
from twin_core.model.terms import FloatArray

PENALTY = 1e3
"""Score added per unit of a constraint's excess (relative): a violation outweighs any IAE."""
REJECTED = 1e9
"""The score of a candidate whose run diverged."""


@dataclass(frozen=True)
class Gains:
    """PI gains per governed input, in the model's order of its governed inputs."""

    inputs: tuple[str, ...]
    kp: FloatArray  # (g,)
    ki: FloatArray  # (g,)

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {
            name: {"kp": float(p), "ki": float(i)}
            for name, p, i in zip(self.inputs, self.kp, self.ki, strict=True)
        }


@dataclass(frozen=True)
class TuningSpec:
    """What the tuning minimises and under which constraints (see the module)."""

    scenarios: tuple[Scenario, ...]
    params: Mapping[str, float] = field(default_factory=dict)
    rating: Rating = field(default_factory=Rating)
    weights: Mapping[str, float] = field(default_factory=dict)  # input → weight (default 1)
    level_limits_mm: tuple[float, float] = (-150.0, 150.0)
    level_margin_mm: float = 50.0
    max_travel_ratio: float = 1.5
    max_overshoot: float = 0.02  # of the variable's scale (bar, mm / level span) beyond current
    sensor_std: Mapping[str, float] = field(default_factory=dict)  # input → σ of its measure
    max_valve_noise: float = 0.05  # kp · σ at most this share of the valve's travel (1σ)
    decades: float = 1.5
    score_from_s: float = 0.0  # IAE counted from this time of each scenario


@dataclass(frozen=True)
class Scores:
    """Per candidate and scenario: each governor's IAE, travel, overshoot; the level's
    extremes [mm]; whether the run diverged. Arrays (S, scenarios, g) or (S, scenarios)."""

    iae: FloatArray
    travel: FloatArray
    overshoot: FloatArray
    level_min_mm: FloatArray
    level_max_mm: FloatArray
    diverged: np.ndarray
    kp: FloatArray  # (S, g) the candidates' proportional gains
    max_rate: FloatArray  # (S, scenarios, g) each valve's fastest move [travel/s]


def governed(scenario: Scenario) -> tuple[str, ...]:
    """The scenario's governed inputs, in the model's input order."""
    model = get_model(scenario.model)
    return tuple(n for n in model.inputs if isinstance(scenario.inputs[n], Pid))


def current_gains(scenario: Scenario) -> Gains:
    names = governed(scenario)
    specs = [scenario.inputs[n] for n in names]
    kp = np.array([s.kp for s in specs if isinstance(s, Pid)], dtype=float)
    ki = np.array([s.ki for s in specs if isinstance(s, Pid)], dtype=float)
    return Gains(names, kp, ki)


_ENGINEERING = {
    "phi_k": "drum_pressure",
    "x1": "drum_pressure",
    "phi_y": "level_a",
    "y3": "level_a",
}


def _engineering(
    model: Model, rating: Rating, names: Sequence[str], v: FloatArray
) -> dict[str, FloatArray]:
    """The columns ``names`` of ``v`` (T, S, cols) as every signal in engineering units."""
    cols = {n: v[:, :, i] for i, n in enumerate(names)}
    return to_engineering(model, rating, cols)


def evaluate(
    spec: TuningSpec,
    kp: FloatArray,
    ki: FloatArray,
    params: Mapping[str, FloatArray] | None = None,
) -> Scores:
    """Scores of S candidates, ``kp``/``ki`` (S, g) in ``governed`` order, on every
    scenario; ``params``: per-candidate coefficients (S,) over ``spec.params`` (e.g. draws
    of a calibration's uncertainty, one set of gains repeated)."""
    s_count, g = kp.shape
    shape = (s_count, len(spec.scenarios), g)
    out = Scores(
        np.zeros(shape), np.zeros(shape), np.zeros(shape),
        np.zeros(shape[:2]), np.zeros(shape[:2]), np.zeros(shape[:2], dtype=bool),
        np.asarray(kp, dtype=float), np.zeros(shape),
    )  # fmt: skip
    coeffs: dict[str, FloatArray] = {n: np.full(s_count, float(v)) for n, v in spec.params.items()}
    coeffs.update({n: np.asarray(v, dtype=float) for n, v in (params or {}).items()})
    for k, scenario in enumerate(spec.scenarios):
        _score_one(spec, scenario, kp, ki, out, k, coeffs)
    return out


def _score_one(
    spec: TuningSpec,
    scenario: Scenario,
    kp: FloatArray,
    ki: FloatArray,
    out: Scores,
    k: int,
    coeffs: Mapping[str, FloatArray],
) -> None:
    names = governed(scenario)
    model = get_model(scenario.model)
    p = sim.plan(scenario, kp.shape[0], coeffs)
    cols = [model.inputs.index(n) for n in names]
    kp_all, ki_all = p.pid.kp.copy(), p.pid.ki.copy()
    kp_all[:, cols], ki_all[:, cols] = kp, ki
    p = replace(p, pid=replace(p.pid, kp=kp_all, ki=ki_all))
    with np.errstate(all="ignore"):
        values = sim.run_plan(p)  # (T, S, cols)
    col_names = model.states + model.inputs + model.outputs
    bad = ~np.isfinite(values).all(axis=(0, 2))
    values = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
    eng = _engineering(model, spec.rating, col_names, values)
    dt = scenario.dt_s * scenario.output_stride
    t = np.arange(values.shape[0]) * dt
    scored = t >= spec.score_from_s
    level = eng["level_a"][scored]
    out.level_min_mm[:, k], out.level_max_mm[:, k] = level.min(axis=0), level.max(axis=0)
    out.diverged[:, k] = bad
    for j, name in enumerate(names):
        pid = scenario.inputs[name]
        assert isinstance(pid, Pid)
        var = measured_of(scenario, name)
        sig = _ENGINEERING.get(var)
        y = eng[sig] if sig is not None else values[:, :, col_names.index(var)]
        sp = _setpoint_engineering(model, spec.rating, var, pid.setpoint)
        e = (sp - y)[scored]
        out.iae[:, k, j] = np.abs(e).sum(axis=0) * dt
        u = values[:, :, col_names.index(name)][scored]
        moves = np.abs(np.diff(u, axis=0))
        out.travel[:, k, j] = moves.sum(axis=0)
        # the governors' first move is their bumpless start, not a rate a valve must make
        out.max_rate[:, k, j] = moves[1:].max(axis=0, initial=0.0) / dt
        out.overshoot[:, k, j] = overshoot(y[scored], sp) / _scale(var, spec.rating)


def overshoot(y: FloatArray, sp: float) -> FloatArray:
    """(S,) how far each column of ``y`` (T, S) goes beyond ``sp`` once it has reached it,
    in the direction it approached from (0 where it starts at the set point)."""
    d = np.sign(sp - y[0])  # (S,): +1 approaching from below
    beyond = (y - sp) * d
    reached = np.maximum.accumulate(beyond >= 0, axis=0)
    return np.maximum(np.where(reached, beyond, 0.0).max(axis=0), 0.0)


def _setpoint_engineering(model: Model, rating: Rating, var: str, setpoint: float) -> float:
    sig = _ENGINEERING.get(var)
    if sig is None:
        return setpoint
    probe = {n: np.zeros(1) for n in model.states + model.inputs + model.outputs}
    probe[var] = np.array([setpoint])
    return float(to_engineering(model, rating, probe)[sig][0])


def _scale(var: str, rating: Rating) -> float:
    """A variable's scale for overshoot: the nominal pressure [bar], the level span [mm]."""
    sig = _ENGINEERING.get(var)
    if sig == "drum_pressure":
        return rating.nominal_pressure_bar_g
    if sig == "level_a":
        return rating.level_span_mm
    return 1.0


def cost(spec: TuningSpec, scores: Scores, baseline: Scores, inputs: Sequence[str]) -> FloatArray:
    """Each candidate's score (S,): weighted relative IAE plus the constraints' penalties."""
    w = np.array([spec.weights.get(n, 1.0) for n in inputs])
    rel = scores.iae / np.maximum(baseline.iae[:1], 1e-12)
    total = (rel * w).sum(axis=(1, 2)) / (w.sum() * scores.iae.shape[1])
    lo, hi = spec.level_limits_mm
    m = spec.level_margin_mm
    excess = np.maximum(lo + m - scores.level_min_mm, 0) + np.maximum(
        scores.level_max_mm - hi + m, 0
    )
    total += PENALTY * (excess / max(hi - lo, 1.0)).sum(axis=1)
    travel = scores.travel / np.maximum(baseline.travel[:1], 1e-12) - spec.max_travel_ratio
    total += PENALTY * np.maximum(travel, 0).sum(axis=(1, 2))
    over = scores.overshoot - baseline.overshoot[:1] - spec.max_overshoot
    total += PENALTY * np.maximum(over, 0).sum(axis=(1, 2))
    noise = valve_noise(spec, scores.kp, inputs) - spec.max_valve_noise
    total += PENALTY * np.maximum(noise, 0).sum(axis=1)
    return np.where(scores.diverged.any(axis=1), REJECTED, total)


def valve_noise(spec: TuningSpec, kp: FloatArray, inputs: Sequence[str]) -> FloatArray:
    """(S, g) each governor's valve noise, kp · σ of its transmitter (share of travel)."""
    sigma = np.array([spec.sensor_std.get(n, 0.0) for n in inputs])
    return np.abs(kp) * sigma


@dataclass(frozen=True)
class TuningResult:
    """The gains found, the baselines, and each one's scores."""

    current: Gains
    simc: Gains | None
    tuned: Gains
    scores: dict[str, Scores]  # "current", "simc", "tuned" → Scores of one candidate
    costs: dict[str, float]
    evaluations: int
    simc_fits: dict[str, dict[str, float | str]] = field(default_factory=dict)
    edges: list[str] = field(default_factory=list)  # gains found near the search's edge


def tune(
    spec: TuningSpec,
    *,
    identify: Scenario | None = None,
    seed: int = 0,
    maxiter: int = 40,
    popsize: int = 12,
) -> TuningResult:
    """PI gains minimising ``cost`` over ``spec.scenarios`` (see the module); ``identify``:
    a scenario at steady state for the SIMC baseline's step tests (None: no SIMC)."""
    if not spec.scenarios:
        raise ValueError("tuning needs at least one scenario")
    cur = current_gains(spec.scenarios[0])
    for s in spec.scenarios[1:]:
        if governed(s) != cur.inputs or s.model != spec.scenarios[0].model:
            raise ValueError(
                f"scenario {s.name}: governs {', '.join(governed(s))} of {s.model}; every "
                f"scenario must govern {', '.join(cur.inputs)} of {spec.scenarios[0].model}"
            )
    if not cur.inputs:
        raise ValueError(f"scenario {spec.scenarios[0].name} has no governor to tune")
    if (cur.kp <= 0).any() or (cur.ki <= 0).any():
        raise ValueError("the current gains must be positive (kp > 0, ki > 0) to search around")
    base = evaluate(spec, cur.kp[None], cur.ki[None])
    if base.diverged.any():
        raise ValueError("the current gains diverge on a scenario: nothing to compare with")
    g = len(cur.inputs)
    x0 = np.concatenate([np.log10(cur.kp), np.log10(cur.ki)])
    bounds = [(v - spec.decades, v + spec.decades) for v in x0]
    count = 0

    def objective(x: FloatArray) -> FloatArray:
        nonlocal count
        xs = np.atleast_2d(x.T)  # (S, 2g)
        count += xs.shape[0]
        sc = evaluate(spec, 10 ** xs[:, :g], 10 ** xs[:, g:])
        c = cost(spec, sc, base, cur.inputs)
        return c if x.ndim > 1 else c[:1]

    res = optimize.differential_evolution(
        objective,
        bounds,
        x0=x0,
        seed=seed,
        maxiter=maxiter,
        popsize=popsize,
        tol=1e-4,
        polish=False,
        vectorized=True,
        updating="deferred",
    )
    tuned = Gains(cur.inputs, 10 ** res.x[:g], 10 ** res.x[g:])
    found: dict[str, Gains] = {"current": cur, "tuned": tuned}
    fits: dict[str, dict[str, float | str]] = {}
    simc_gains = None
    if identify is not None:
        simc_gains, fits = simc(identify, spec.params, spec.rating)
        found["simc"] = simc_gains
    scores, costs = {}, {}
    for name, gains in found.items():
        sc = evaluate(spec, gains.kp[None], gains.ki[None])
        scores[name] = sc
        costs[name] = float(cost(spec, sc, base, cur.inputs)[0])
    if costs["tuned"] > costs["current"]:  # the search found nothing better: keep them
        tuned = cur
        scores["tuned"], costs["tuned"] = scores["current"], costs["current"]
    edges = []
    for label, found_g, start in (("kp", tuned.kp, cur.kp), ("ki", tuned.ki, cur.ki)):
        for name, a, b in zip(cur.inputs, found_g, start, strict=True):
            off = float(np.log10(a / b))
            if abs(off) > 0.9 * spec.decades:
                edges.append(
                    f"{name} {label} {a:.4g} is {off:+.2f} decades from the current {b:.4g}, "
                    f"near the search's edge ({spec.decades:g}): widen it or check the constraints"
                )
    return TuningResult(cur, simc_gains, tuned, scores, costs, count, fits, edges)


def sensitivity(
    spec: TuningSpec, gains: Gains, draws: Mapping[str, FloatArray]
) -> dict[str, FloatArray]:
    """How ``gains`` fare over draws of the coefficients (each (n,)): per draw, the
    weighted IAE relative to the current gains' at nominal, the level's worst margin to
    its limits [mm] (negative: beyond) and whether any constraint is violated."""
    n = len(next(iter(draws.values())))
    cur = current_gains(spec.scenarios[0])
    base = evaluate(spec, cur.kp[None], cur.ki[None])
    sc = evaluate(spec, np.tile(gains.kp, (n, 1)), np.tile(gains.ki, (n, 1)), draws)
    lo, hi = spec.level_limits_mm
    margin = np.minimum(sc.level_min_mm - lo, hi - sc.level_max_mm).min(axis=1)
    c = cost(spec, sc, base, cur.inputs)
    w = np.array([spec.weights.get(i, 1.0) for i in cur.inputs])
    rel = (sc.iae / np.maximum(base.iae, 1e-12) * w).sum(axis=(1, 2)) / (w.sum() * sc.iae.shape[1])
    return {"relative_iae": rel, "level_margin_mm": margin, "violated": c >= PENALTY / 10}


# -- the SIMC baseline ------------------------------------------------------------------


def step_test(
    scenario: Scenario, name: str, params: Mapping[str, float], size: float = 0.05
) -> tuple[FloatArray, FloatArray, float]:
    """The open-loop response of ``name``'s measured variable to a step of ``size`` in
    ``name`` at 10 % of the run, the other governors closed and every schedule held at
    its start: (time after the step [s], response (model units), step)."""
    pid = scenario.inputs[name]
    assert isinstance(pid, Pid)
    at = round(0.1 * scenario.duration_s / scenario.dt_s) * scenario.dt_s
    u0 = float(np.clip(pid.integral, *pid.limits))
    after = float(np.clip(u0 + size, *pid.limits))
    inputs: dict[str, object] = {}
    for n, spec in scenario.inputs.items():
        if n == name:
            inputs[n] = Step(kind="step", at_s=at, before=u0, after=after)
        elif isinstance(spec, Pid):
            inputs[n] = spec
        else:
            t0 = sim.plan(scenario.model_copy(update={"duration_s": scenario.dt_s}), 1).sched[0]
            j = get_model(scenario.model).inputs.index(n)
            inputs[n] = Constant(kind="constant", value=float(t0[j]))
    test = scenario.model_copy(update={"inputs": inputs, "name": f"{scenario.name}-step-{name}"})
    traj = sim.simulate(test, params={k: np.array(float(v)) for k, v in params.items()})
    var = measured_of(scenario, name)
    y = traj[var][:, 0]
    keep = traj.time_s >= at
    return traj.time_s[keep] - at, y[keep] - y[keep][0], after - u0


def _fit(t: FloatArray, y: FloatArray, du: float) -> dict[str, float | str]:
    """FOPTD (kind "foptd": gain k, time constant tau_s, dead time theta_s) or integrating
    (kind "integrating": k the slope per unit step, theta_s) fit of a step response, whichever fits
    better (the integrating one where its squared error is under half the other's)."""

    def fopdt(x: FloatArray) -> FloatArray:
        k, tau, theta = x
        r = np.where(t > theta, 1 - np.exp(-(t - theta) / max(tau, 1e-6)), 0.0)
        return k * du * r - y

    def integ(x: FloatArray) -> FloatArray:
        kk, theta = x
        return kk * du * np.maximum(t - theta, 0.0) - y

    span = float(t[-1])
    k_guess = float(y[-1] / du) if du else 1.0
    box = ([-np.inf, 1e-3, 0], [np.inf, 10 * span, span / 2])
    a = optimize.least_squares(fopdt, [k_guess, span / 5, span / 100], bounds=box)
    slope = float(np.polyfit(t, y, 1)[0] / du) if du else 0.0
    b = optimize.least_squares(integ, [slope, span / 100],
                               bounds=([-np.inf, 0], [np.inf, span / 2]))  # fmt: skip
    if float(np.sum(b.fun**2)) < 0.5 * float(np.sum(a.fun**2)):
        return {"kind": "integrating", "k": float(b.x[0]), "theta_s": float(b.x[1])}
    return {"kind": "foptd", "k": float(a.x[0]), "tau_s": float(a.x[1]), "theta_s": float(a.x[2])}


def simc(
    scenario: Scenario, params: Mapping[str, float], rating: Rating, tau_c_s: float | None = None
) -> tuple[Gains, dict[str, dict[str, float | str]]]:
    """SIMC PI gains for every governor of ``scenario`` (at steady state) from step tests:
    FOPTD kp = tau / (k (tau_c + theta)), Ti = min(tau, 4 (tau_c + theta)); integrating
    kp = 1 / (k' (tau_c + theta)), Ti = 4 (tau_c + theta). ``tau_c_s`` (None): the current
    gains' closed-loop time constant estimated from the fit (1 / (k kp) for an integrating
    loop, tau / (1 + k kp) for a self-regulating one), or the dead time if larger."""
    del rating  # the gains act in the model's units, as the scenario's
    cur = current_gains(scenario)
    kp, ki = [], []
    fits: dict[str, dict[str, float | str]] = {}
    for j, name in enumerate(cur.inputs):
        t, y, du = step_test(scenario, name, params)
        f = _fit(t, y, du)
        k = float(f["k"])
        sign = 1.0 if k >= 0 else -1.0
        k = abs(k) if abs(k) > 1e-12 else 1e-12
        theta = float(f["theta_s"])
        if f["kind"] == "integrating":
            tc = tau_c_s if tau_c_s is not None else max(theta, 1.0 / (k * cur.kp[j]))
            p = 1.0 / (k * (tc + theta))
            ti = 4.0 * (tc + theta)
        else:
            tau = float(f["tau_s"])
            tc = tau_c_s if tau_c_s is not None else max(theta, tau / (1.0 + k * cur.kp[j]))
            p = tau / (k * (tc + theta))
            ti = min(tau, 4.0 * (tc + theta))
        kp.append(sign * p)
        ki.append(sign * p / ti)
        fits[name] = {**f, "tau_c_s": float(tc)}
    return Gains(cur.inputs, np.array(kp), np.array(ki)), fits


def with_gains(scenario: Scenario, gains: Gains) -> Scenario:
    """The scenario with its governors' kp and ki replaced by ``gains``."""
    inputs = dict(scenario.inputs)
    for name, p, i in zip(gains.inputs, gains.kp, gains.ki, strict=True):
        spec = inputs[name]
        assert isinstance(spec, Pid)
        inputs[name] = spec.model_copy(update={"kp": float(p), "ki": float(i)})
    return scenario.model_copy(update={"inputs": inputs})
