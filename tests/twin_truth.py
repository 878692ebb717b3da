"""Known truth for the estimator and forecaster tests: a governed fleet stepped by the plant.

Each sample time t_k the sensors read the plant as it is (x after the last step, valves as
applied over it), with Gaussian noise of the filter's stated σ, at the rates of the sensor
specifications (twin_core.model.instruments.RULES: 10 Hz pressure and levels, 2 Hz valves and
steam flow, a random phase per boiler), with random drops. Then the governors (on the
true state, as the onboard controller's own instruments) choose the next inputs and the
plant advances with its input faults.

With ``walk`` (a filter tuning) the truth is the filter's own model of the world: the
disturbances are random walks of the tuning's σ from ``d0``, realized on the plant as the
faults they stand for (leak: steam-input offset; g_fuel, g_feed: input gains; d_p: a fuel
offset ta1·d_p in the seed model, a pressure rate on x1 in bell_astrom), and the states
get white noise of the tuning's PSD. That is the truth a NEES test needs.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from twin_core.model.governors import PIDParams, PIDState, pid_params, pid_step
from twin_core.model.instruments import RULES, default_rating
from twin_core.model.models import MODELS, Model
from twin_core.model.rating import SIGNALS, VARIABLE, to_engineering
from twin_core.model.terms import FloatArray
from twin_core.plant.boiler import (
    InputFaults,
    PlantState,
    initial_state,
    make_plant,
    outputs,
    plant_step,
)
from twin_core.twin import augmented as aug
from twin_core.twin.estimation import (
    TUNING,
    FilterParams,
    FilterState,
    Innovations,
    Measurements,
    Tuning,
    estimate,
    filter_params,
    step,
)
from twin_core.twin.estimation import initial_state as filter_initial
from twin_core.twin.forecast import default_governors, forecast

if TYPE_CHECKING:
    from services.sensors.service import Setup
    from twin_core.plant.onboard import FleetState
    from twin_core.plant.sensors import Samples
    from twin_core.twin.fleet import FleetTwin, Update

DT_S = 0.1
PERIOD_STEPS: dict[str, int] = {s: round(1.0 / (RULES[s].rate_hz * DT_S)) for s in SIGNALS}
"""Sample period of each signal in truth steps."""


@dataclass(frozen=True)
class Run:
    """A fleet's truth and its measurements at the sample times (T,)."""

    t_s: FloatArray  # (T,)
    x: FloatArray  # (T, b, n) true state
    y: FloatArray  # (T, b, o) true outputs
    s: FloatArray  # (T, b, ns) true augmented state, filter coordinates
    u: FloatArray  # (T, b, m) valve positions applied over the step that ends at t_k
    truth: FloatArray  # (T, b, 7) noise-free signals, model units
    meas: FloatArray  # (T, b, 7) measurements, model units
    present: np.ndarray  # (T, b, 7)
    integral: FloatArray  # (T, b, g) governor integrals before the governor acts at t_k


@dataclass(frozen=True)
class Governed:
    inputs: tuple[str, ...]
    measured: tuple[str, ...]
    params: PIDParams


def seed_governors(batch: int) -> Governed:
    p = [pid_params((batch,), kp=3.0, ki=0.08), pid_params((batch,), kp=4.0, ki=0.2)]
    fields = {
        f: np.stack([getattr(q, f) for q in p], axis=1) for f in PIDParams.__dataclass_fields__
    }
    return Governed(("mu_g", "mu_v"), ("phi_k", "phi_y"), PIDParams(**fields))


def ba_governors(batch: int) -> Governed:
    p = [
        pid_params((batch,), setpoint=108.0, kp=0.02, ki=0.0008, rate_limits=(0.007, 0.007)),
        pid_params((batch,), setpoint=0.0, kp=0.5, ki=0.02, rate_limits=(0.05, 0.05)),
    ]
    fields = {
        f: np.stack([getattr(q, f) for q in p], axis=1) for f in PIDParams.__dataclass_fields__
    }
    return Governed(("u1", "u3"), ("x1", "y3"), PIDParams(**fields))


def seed_steady(mu_p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Steady valves at steam demand μP: μV = b1 + b3·μP, μG = k − a1·μV + a2·μP."""
    mu_v = 0.1 + 0.8 * mu_p
    mu_g = 0.5 - 0.2 * mu_v + 0.8 * mu_p
    return mu_g, mu_v


def _signals(model: Model, x: FloatArray, y: FloatArray, u: FloatArray) -> FloatArray:
    """Noise-free values of every signal in model units (b, 7), steam flow without leak."""
    var = VARIABLE[model.name]
    out = np.empty((x.shape[0], len(SIGNALS)))
    for k, sig in enumerate(SIGNALS):
        name = var[sig]
        if name in model.states:
            out[:, k] = x[:, model.states.index(name)]
        elif name in model.outputs:
            out[:, k] = y[:, model.outputs.index(name)]
        else:
            out[:, k] = u[:, model.inputs.index(name)]
    if model.name == "bell_astrom":
        out[:, SIGNALS.index("steam_flow")] = (1.1 * u[:, 1] - 0.19) * x[:, 0]
    return out


def simulate_fleet(
    fp: FilterParams,
    *,
    duration_s: float,
    x0: FloatArray,
    u0: FloatArray,
    integral0: FloatArray,
    demand: Callable[[float], FloatArray],
    faults: Callable[[int], InputFaults] | None = None,
    disturbance: Callable[[int], FloatArray] | None = None,
    seed: int = 0,
    drop: float = 0.05,
    governed: Governed | None = None,
    walk: Tuning | None = None,
    d0: FloatArray | None = None,
) -> Run:
    """Run the truth; ``demand(t)`` gives the steam valve (b,), ``faults(k)`` the faults of
    step k and ``disturbance(k)`` the true [d_leak, d_p, g_fuel, g_feed] (b, 4) they amount
    to; or ``walk`` and ``d0`` (b, 4) for random-walk disturbances (module docstring)."""
    am, model = fp.am, fp.model
    b = fp.batch
    rng = np.random.default_rng(seed)
    noise: Callable[[int], FloatArray] | None = None
    if walk is not None:
        if faults is not None or disturbance is not None:
            raise ValueError("walk: the disturbances are the random walk's")
        faults, disturbance, noise = _random_walk(fp, walk, d0, n_steps_of(duration_s), rng)
    gov = governed or (seed_governors(b) if model.name == "seed" else ba_governors(b))
    gidx = [model.inputs.index(g) for g in gov.inputs]
    steam = am.roles.steam
    plant = make_plant(model, am.coeffs, DT_S)
    state = initial_state(plant, x0, u0)
    pstate = PIDState.initial((b, len(gidx)), integral0)
    n_steps = n_steps_of(duration_s)
    std_all = np.zeros((b, len(SIGNALS)))
    for sig in aug.MEASURED:
        std_all[:, SIGNALS.index(sig)] = np.sqrt(fp.R[:, aug.MEASURED.index(sig)])
    for sig in aug.INPUT_SIGNALS:
        j = model.inputs.index(VARIABLE[model.name][sig])
        std_all[:, SIGNALS.index(sig)] = np.sqrt(fp.input_var[:, j])
    period = np.array([PERIOD_STEPS[s] for s in SIGNALS])
    phase = rng.integers(0, int(period.max()), size=b)
    rec: dict[str, list[FloatArray]] = {k: [] for k in ("x", "y", "s", "u", "tr", "mz", "pr", "i")}
    u = u0.copy()
    for k in range(n_steps + 1):
        t = k * DT_S
        y = outputs(plant, state)
        tr = _signals(model, state.x, y, u)
        present = rng.random((b, len(SIGNALS))) >= drop
        present &= (k + phase)[:, None] % period == 0
        rec["x"].append(state.x.copy())
        rec["y"].append(y)
        d = disturbance(k) if disturbance is not None else np.tile(aug.NEUTRAL, (b, 1))
        rec["s"].append(np.concatenate([state.z, d], axis=1))
        rec["u"].append(u.copy())
        rec["tr"].append(tr)
        rec["mz"].append(tr + std_all * rng.standard_normal(tr.shape))
        rec["pr"].append(present)
        rec["i"].append(pstate.integral.copy())
        if k == n_steps:
            break
        measured = np.stack(
            [
                state.x[:, model.states.index(v)]
                if v in model.states
                else y[:, model.outputs.index(v)]
                for v in gov.measured
            ],
            axis=1,
        )
        pstate, ug = pid_step(pstate, measured, gov.params, DT_S)
        u = u.copy()
        u[:, gidx] = ug
        u[:, steam] = demand(t)
        state = plant_step(plant, state, u, faults(k) if faults is not None else None)
        if noise is not None:
            state = _perturb(state, noise(k))
    st = {k: np.stack(v) for k, v in rec.items()}
    t_s = np.arange(n_steps + 1) * DT_S
    return Run(t_s, st["x"], st["y"], st["s"], st["u"], st["tr"], st["mz"], st["pr"], st["i"])


def n_steps_of(duration_s: float) -> int:
    return round(duration_s / DT_S)


def _random_walk(
    fp: FilterParams, tun: Tuning, d0: FloatArray | None, n_steps: int, rng: np.random.Generator
) -> tuple[Callable[[int], InputFaults], Callable[[int], FloatArray], Callable[[int], FloatArray]]:
    """Faults, disturbances and state increments of a random walk with the tuning's σ."""
    am, b = fp.am, fp.batch
    n, r = am.n, am.roles
    start = np.tile(aug.NEUTRAL, (b, 1)) if d0 is None else np.asarray(d0, dtype=np.float64)
    steps = rng.standard_normal((n_steps + 1, b, len(aug.DISTURBANCES)))
    steps *= np.asarray(tun.disturbance_rw) * np.sqrt(DT_S)
    steps[0] = 0.0
    d = start + np.cumsum(steps, axis=0)  # d[k]: the disturbances over step k
    w = rng.standard_normal((n_steps + 1, b, n)) * np.asarray(tun.state_rw) * np.sqrt(DT_S)
    ta1 = am.coeffs["ta1"] if fp.model.name == "seed" else None

    def faults(k: int) -> InputFaults:
        f = InputFaults.none(b, am.m)
        f.gain[:, r.fuel] = d[k, :, aug.GAIN]
        f.gain[:, r.feed] = d[k, :, aug.FEED_GAIN]
        f.offset[:, r.steam] = d[k, :, aug.LEAK]
        if ta1 is not None:
            # Ta1·dφK/dt = μG + …: a fuel offset of ta1·d_p is d_p on dφK/dt
            f.offset[:, r.fuel] = ta1 * d[k, :, aug.OFFSET]
        return f

    def increment(k: int) -> FloatArray:
        out = w[k].copy()
        if ta1 is None:
            out[:, r.pressure] += d[k, :, aug.OFFSET] * DT_S
        return out

    return faults, (lambda k: d[k]), increment


def _perturb(state: PlantState, dz: FloatArray) -> PlantState:
    """The plant state moved by dz (b, n) (z and x together: x = z + J·u_eff)."""
    return replace(state, x=state.x + dz, z=state.z + dz)


@dataclass(frozen=True)
class Filtered:
    s: FloatArray  # (T, b, ns)
    P: FloatArray  # (T, b, ns, ns)
    innovations: list[Innovations]
    states: list[FilterState]


def run_filter(
    run: Run, fp: FilterParams, state: FilterState, keep_states: bool = False
) -> Filtered:
    """Feed a run's measurements to the filter, one sample time after another."""
    s, P, inns, states = [], [], [], []
    for k, t in enumerate(run.t_s):
        state, inn = step(state, Measurements(run.meas[k], run.present[k]), fp, float(t))
        s.append(state.s)
        P.append(state.P)
        inns.append(inn)
        if keep_states:
            states.append(state)
    return Filtered(np.stack(s), np.stack(P), inns, states)


def nees(f: Filtered, run: Run) -> FloatArray:
    """Normalized estimation error squared (T, b): eᵀ·P⁻¹·e with e = ŝ − s."""
    e = f.s - run.s
    return np.einsum("tbi,tbi->tb", e, np.linalg.solve(f.P, e[..., None])[..., 0])


def estimates(f: Filtered, fp: FilterParams) -> tuple[tuple[str, ...], FloatArray, FloatArray]:
    """The published estimate over a run: names, mean (T, b, k) and std (T, b, k)."""
    key = id(f)
    if key in _ESTIMATES and _ESTIMATES[key][0] is f:
        return _ESTIMATES[key][1]
    if not f.states:
        raise ValueError("run_filter(..., keep_states=True) keeps what estimates needs")
    es = [estimate(s, fp) for s in f.states]
    out = es[0].names, np.stack([e.mean for e in es]), np.stack([e.std for e in es])
    _ESTIMATES[key] = (f, out)
    return out


_ESTIMATES: dict[int, tuple[Filtered, tuple[tuple[str, ...], FloatArray, FloatArray]]] = {}
"""estimates of the suites' runs, which several tests read (keyed by the Filtered)."""


# The scenario suite: one fleet per model, in three groups of boilers from the same
# operating point: a steam-demand step up at EVENT_S, a step down, a steam leak opening.
EVENT_S = 100.0
SUITE_S = 220.0
GROUPS = ("demand_up", "demand_down", "leak")


@dataclass(frozen=True)
class Suite:
    model: str
    fp: FilterParams
    run: Run
    filtered: Filtered
    group: tuple[str, ...]  # per boiler
    leak: FloatArray  # (b,) the true leak after EVENT_S (0 where none)

    def members(self, group: str) -> np.ndarray:
        return np.array([g == group for g in self.group])


def operating_point(model: Model, batch: int, rng: np.random.Generator) -> dict[str, FloatArray]:
    """Steady x0, u0 and governor integrals: the seed model at random steam demands
    0.3–0.5, bell_astrom at its nominal point."""
    if model.name == "seed":
        mu_p = rng.uniform(0.3, 0.5, batch)
        mu_g, mu_v = seed_steady(mu_p)
        u0 = np.stack([mu_g, mu_v, mu_p], axis=1)
        return {"x0": np.ones((batch, 2)), "u0": u0, "integral0": u0[:, :2].copy()}
    u0 = np.tile([0.340, 0.690, 0.436], (batch, 1))
    x0 = np.tile([108.0, 66.65, 427.9], (batch, 1))
    return {"x0": x0, "u0": u0, "integral0": u0[:, [0, 2]].copy()}


def engineering_at(model: Model, op: dict[str, FloatArray]) -> FloatArray:
    """Every signal in engineering units (b, 7), SIGNALS order, at an operating point of
    operating_point (default rating): a full, noise-free set of samples."""
    x, u = op["x0"], op["u0"]
    y = model.output_fn(x, u)
    values = {
        **{v: x[:, i] for i, v in enumerate(model.states)},
        **{v: u[:, j] for j, v in enumerate(model.inputs)},
        **{v: y[:, i] for i, v in enumerate(model.outputs)},
    }
    eng = to_engineering(model, default_rating(model.name), values)
    return np.stack([np.broadcast_to(eng[s], (x.shape[0],)) for s in SIGNALS], axis=1)


SUITE_SIZES: dict[str, tuple[float, tuple[float, float]]] = {
    # demand step (steam-valve units) and the range of leak sizes
    "seed": (0.12, (0.03, 0.08)),
    "bell_astrom": (0.04, (0.01, 0.03)),
}


SUITE_BATCH: dict[str, int] = {"seed": 30, "bell_astrom": 18}


@functools.cache
def suite(model_name: str, seed: int = 7) -> Suite:
    """The scenario suite's run and its filtered estimate (cached: several tests read it)."""
    model = MODELS[model_name]
    batch = SUITE_BATCH[model_name]
    fp = filter_params(model, batch=batch)
    rng = np.random.default_rng(seed)
    op = operating_point(model, batch, rng)
    group = tuple(GROUPS[i % len(GROUPS)] for i in range(batch))
    g = np.array(group)
    step_size, (leak_lo, leak_hi) = SUITE_SIZES[model_name]
    amp = np.where(g == "demand_up", step_size, np.where(g == "demand_down", -step_size, 0.0))
    leak = np.where(g == "leak", rng.uniform(leak_lo, leak_hi, batch), 0.0)
    steam = fp.am.roles.steam
    base = op["u0"][:, steam].copy()

    def demand(t: float) -> FloatArray:
        return base + (amp if t >= EVENT_S else 0.0)

    def faults(k: int) -> InputFaults:
        f = InputFaults.none(batch, fp.am.m)
        if k * DT_S >= EVENT_S:
            f.offset[:, steam] = leak
        return f

    def disturbance(k: int) -> FloatArray:
        d = np.tile(aug.NEUTRAL, (batch, 1))
        if k * DT_S >= EVENT_S:
            d[:, aug.LEAK] = leak
        return d

    run = simulate_fleet(
        fp,
        duration_s=SUITE_S,
        demand=demand,
        faults=faults,
        disturbance=disturbance,
        seed=seed,
        **op,
    )
    first = filter_initial(fp, 0.0, op["x0"], op["u0"])
    return Suite(model_name, fp, run, run_filter(run, fp, first, keep_states=True), group, leak)


PRESSURE: dict[str, str] = {"seed": "phi_k", "bell_astrom": "x1"}
LEVEL: dict[str, str] = {"seed": "phi_y", "bell_astrom": "y3"}
"""The model variable the pressure and level sensors read, per model."""


def truth_of(run: Run, model: Model, var: str) -> FloatArray:
    """A state's or an output's true value over a run (T, b)."""
    if var in model.states:
        return run.x[:, :, model.states.index(var)]
    return run.y[:, :, model.outputs.index(var)]


MATCHED_BATCH: dict[str, int] = {"seed": 40, "bell_astrom": 24}


@functools.cache
def matched(model_name: str, duration_s: float = 120.0) -> tuple[Run, Filtered, int]:
    """A truth drawn from the filter's own model of the world (simulate_fleet's walk):
    random-walk disturbances of the tuning's σ from a start drawn from the prior, white
    state noise, steam-demand steps, and the prior's error on the filter's initial state.
    Returns the run, the filtered estimate and the augmented state's size."""
    model = MODELS[model_name]
    b = MATCHED_BATCH[model_name]
    # the truth's governors act on the true state: their valves do not jitter
    tun = replace(TUNING[model_name], governor_jitter=False)
    fp = filter_params(model, batch=b, tuning=tun)
    rng = np.random.default_rng(11)
    op = operating_point(model, b, rng)
    n = fp.am.n
    prior = np.asarray(tun.prior_std)
    d0 = np.tile(aug.NEUTRAL, (b, 1)) + rng.standard_normal((b, 4)) * prior[n:]
    base = op["u0"][:, fp.am.roles.steam].copy()
    at = rng.uniform(40.0, 100.0, b)
    amp = rng.uniform(-1.0, 1.0, b) * SUITE_SIZES[model_name][0]

    def demand(t: float) -> FloatArray:
        return base + np.where(t >= at, amp, 0.0)

    run = simulate_fleet(fp, duration_s=duration_s, demand=demand, walk=tun, d0=d0, seed=12, **op)
    x_start = op["x0"] + rng.standard_normal((b, n)) * prior[:n]
    first = filter_initial(fp, 0.0, x_start, op["u0"])
    return run, run_filter(run, fp, first), fp.am.ns


AFTER_S = (105.0, 115.0, 130.0, 160.0)
"""Forecast issue times 5–60 s after the suite's event: the plant is in its transient."""
STEADY_S = (30.0, 40.0)
"""Forecast issue times in steady state, the horizon ending before the event."""


@functools.cache
def suite_forecasts(
    model_name: str, issue_s: tuple[float, ...] = AFTER_S, lead_s: float = 60.0
) -> dict[str, FloatArray]:
    """Forecasts of the suite under the default assumption, over issue times and boilers:
    ``{var}:err`` the error at lead_s, ``{var}:persist`` persistence's (the current
    estimate held), ``{var}:z`` the normalized error at every lead 1…lead_s s."""
    s = suite(model_name)
    model = s.fp.model
    names, est_mean, _ = estimates(s.filtered, s.fp)
    out: dict[str, list[FloatArray]] = {}
    for t0 in issue_s:
        k0 = round(t0 / DT_S)
        st = s.filtered.states[k0]
        fc = forecast(st, s.fp, default_governors(st, s.fp), horizon_s=lead_s)
        for var in (PRESSURE[model_name], LEVEL[model_name]):
            m, sd = fc[var]
            ahead = truth_of(s.run, model, var)[k0 + np.round(fc.lead_s / DT_S).astype(int)]
            out.setdefault(f"{var}:err", []).append(m[-1] - ahead[-1])
            out.setdefault(f"{var}:persist", []).append(
                est_mean[k0, :, names.index(var)] - ahead[-1]
            )
            out.setdefault(f"{var}:z", []).append(((m[1:] - ahead[1:]) / sd[1:]).T)
    return {k: np.concatenate(v) for k, v in out.items()}


LOW_LOW: dict[str, float] = {"seed": 0.7, "bell_astrom": -0.1}
"""A low-low level limit per model: −150 mm on the seed's ±500 mm span; −100 mm."""


@functools.cache
def feed_trip(
    model_name: str, batch: int = 24, t0: float = 40.0, after_s: float = 45.0
) -> tuple[Run, Filtered, FilterParams, float]:
    """Feed water lost at t0 (the plant's feed input gain drops to 0) on a steady fleet;
    the filter runs up to t0 only (the twin's estimate when it happens)."""
    model = MODELS[model_name]
    fp = filter_params(model, batch=batch)
    op = operating_point(model, batch, np.random.default_rng(21))
    feed = fp.am.roles.feed
    base = op["u0"][:, fp.am.roles.steam].copy()

    def faults(k: int) -> InputFaults:
        f = InputFaults.none(batch, fp.am.m)
        if k * DT_S >= t0:
            f.gain[:, feed] = 0.0
        return f

    run = simulate_fleet(
        fp, duration_s=t0 + after_s, demand=lambda t: base, faults=faults, seed=22, **op
    )
    k0 = round(t0 / DT_S)
    upto = replace(run, t_s=run.t_s[: k0 + 1], meas=run.meas[: k0 + 1])
    first = filter_initial(fp, 0.0, op["x0"], op["u0"])
    return run, run_filter(upto, fp, first, keep_states=True), fp, t0


def fed_scans(
    twin: FleetTwin, setup: Setup, steps: int
) -> Iterator[tuple[FleetState, Samples, Update]]:
    """``steps`` scans of the simulated fleet of ``setup`` (twin_core.plant.onboard, as
    `boiler-twin sensors` makes them), each offered to ``twin`` and advanced in one
    round: per scan, the fleet's state it was read from, its samples, the round."""
    from twin_core.plant.onboard import fleet_step

    state = setup.state
    for _ in range(steps):
        read, (state, s) = state, fleet_step(setup.fleet, state, setup.noise_rng, setup.faults)
        rows, cols = np.nonzero(s.emitted)
        twin.offer_many(
            rows, cols, np.full(len(rows), s.t_s), s.seq[rows, cols], s.value[rows, cols]
        )
        yield read, s, twin.advance()
