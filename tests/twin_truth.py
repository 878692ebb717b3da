"""Known truth for the estimator and forecaster tests: a governed fleet stepped by the plant.

Each sample time t_k the sensors read the plant as it is (x after the last step, valves as
applied over it), with Gaussian noise of the filter's stated σ, at 10 Hz for pressure,
levels and steam flow and 2 Hz for the valves (a random phase per boiler), with random
drops. Then the governors (on the true state, as the onboard controller's own instruments)
choose the next inputs and the plant advances with its input faults.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from twin_core import augmented as aug
from twin_core.estimation import FilterParams, FilterState, Innovations, Measurements, step
from twin_core.governors import PIDParams, PIDState, pid_params, pid_step
from twin_core.models import Model
from twin_core.plant import InputFaults, initial_state, make_plant, outputs, plant_step
from twin_core.rating import SIGNALS, VARIABLE
from twin_core.terms import FloatArray

DT_S = 0.1
FAST = ("drum_pressure", "level_a", "level_b", "steam_flow")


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
) -> Run:
    """Run the truth; ``demand(t)`` gives the steam valve (b,), ``faults(k)`` the faults of
    step k and ``disturbance(k)`` the true [d_leak, d_p, g_fuel] (b, 3) they amount to."""
    am, model = fp.am, fp.model
    b = fp.batch
    rng = np.random.default_rng(seed)
    gov = governed or (seed_governors(b) if model.name == "seed" else ba_governors(b))
    gidx = [model.inputs.index(g) for g in gov.inputs]
    steam = am.roles.steam
    plant = make_plant(model, am.coeffs, DT_S)
    state = initial_state(plant, x0, u0)
    pstate = PIDState.initial((b, len(gidx)), integral0)
    n_steps = round(duration_s / DT_S)
    std = np.sqrt(fp.R[:, [list(aug.MEASURED).index(s) for s in FAST]])
    std_all = np.zeros((b, len(SIGNALS)))
    std_all[:, [SIGNALS.index(s) for s in FAST]] = std
    for sig in aug.INPUT_SIGNALS:
        j = model.inputs.index(VARIABLE[model.name][sig])
        std_all[:, SIGNALS.index(sig)] = np.sqrt(fp.input_var[:, j])
    phase = rng.integers(0, 5, size=b)
    slow = np.array([s in aug.INPUT_SIGNALS for s in SIGNALS])
    rec: dict[str, list[FloatArray]] = {k: [] for k in ("x", "y", "s", "u", "tr", "mz", "pr", "i")}
    u = u0.copy()
    for k in range(n_steps + 1):
        t = k * DT_S
        y = outputs(plant, state)
        tr = _signals(model, state.x, y, u)
        present = rng.random((b, len(SIGNALS))) >= drop
        present[:, slow] &= ((k + phase) % 5 == 0)[:, None]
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
    st = {k: np.stack(v) for k, v in rec.items()}
    t_s = np.arange(n_steps + 1) * DT_S
    return Run(t_s, st["x"], st["y"], st["s"], st["u"], st["tr"], st["mz"], st["pr"], st["i"])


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
