"""Faults as data, and the pure functions that apply them to sensors and to the plant.

A ``Fault`` names its kind, its target, the boiler (index in the fleet), a start, an
optional end and a magnitude; it acts on ``start_s ≤ t < end_s`` of sensor time. This
module applies the kinds listed in twin_core.model.fault_kinds, the one list of the project
(the bus schema takes ``FaultKind`` from there).

Sensor faults (the target is a signal, magnitude in the signal's unit):

    bias      measured = true + magnitude
    drift     measured = true + magnitude·(t − start_s)        magnitude per second
    gain      measured = true · magnitude
    noise     measured = true + N(0, magnitude²)               a noise burst
    stuck     measured held at the last value published before start_s
    spike     outliers of + magnitude: the first sample after start_s, then each sample
              with probability SPIKE_PROBABILITY
    dropout   no samples (the sequence number does not advance: a dropout is not a loss)
    nan       the value is NaN

Process faults (the target is an actuator: ``fuel``, ``feed`` or ``steam``). The
actuator faults move the valve itself, so the valve's position sensor sees them; the
others act on the flow the plant receives, ``u_eff = gain·u_valve + offset``
(twin_core.plant.boiler.InputFaults), which no valve sensor sees:

    actuator_stuck  the valve held at its position at start_s
    actuator_bias   valve position = commanded + magnitude, within [0, 1]
    steam_leak      extra steam draw: offset + magnitude on steam (fraction of the input's
                    range, e.g. 0.1 = 10 % of rated steam for the seed model)
    leak            a flow lost through the target: steam as steam_leak; feed or fuel
                    offset − magnitude (never below zero flow)
    feed_pump       feed pump failing: gain (1 − magnitude) on feed, magnitude in [0, 1]
    flame_failure   gain (1 − magnitude) on fuel, magnitude in [0, 1] (1: flame out)
    fuel_loss       gain (1 − magnitude) on fuel, magnitude in [0, 1] (partial loss)
    fouling         gain max(0, 1 − magnitude·(t − start_s)/3600) on fuel: the fuel's
                    effect falls by ``magnitude`` per hour
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Final, cast

import numpy as np

from twin_core.model.fault_kinds import (
    ACTUATOR_FAULT_KINDS,
    ACTUATORS,
    DESCRIPTIONS,
    FAULT_KINDS,
    FIXED_TARGET,
    FRACTION_KINDS,
    NO_MAGNITUDE,
    PROCESS_FAULT_KINDS,
    SENSOR_FAULT_KINDS,
    FaultError,
    FaultKind,
    canonical_target,
    check_magnitude,
)
from twin_core.model.rating import VARIABLE
from twin_core.model.terms import FloatArray
from twin_core.plant.boiler import InputFaults
from twin_core.plant.sensors import SensorBank, SensorEffects

HOUR_S: Final = 3600.0
_EPS_S: Final = 1e-9

__all__ = [
    "ACTUATORS",
    "ACTUATOR_FAULT_KINDS",
    "DESCRIPTIONS",
    "FAULT_KINDS",
    "FIXED_TARGET",
    "NO_MAGNITUDE",
    "PROCESS_FAULT_KINDS",
    "SENSOR_FAULT_KINDS",
    "Fault",
    "FaultError",
    "FaultKind",
    "activity",
    "actuator_inputs",
    "actuator_positions",
    "canonical_target",
    "check_magnitude",
    "input_faults",
    "make_fault",
    "sensor_effects",
]


@dataclass(frozen=True)
class Fault:
    """One fault of one boiler; validated by ``make_fault``."""

    fault_id: str
    kind: FaultKind
    target: str
    boiler: int
    start_s: float
    end_s: float | None = None
    magnitude: float = 0.0

    def active(self, t_s: float) -> bool:
        """Whether the fault acts at sensor time ``t_s`` (start_s ≤ t < end_s)."""
        if t_s < self.start_s - _EPS_S:
            return False
        return self.end_s is None or t_s < self.end_s - _EPS_S

    @property
    def is_sensor_fault(self) -> bool:
        return self.kind in SENSOR_FAULT_KINDS


def make_fault(
    fault_id: str,
    kind: str,
    target: str | None,
    boiler: int,
    start_s: float,
    end_s: float | None = None,
    magnitude: float = 0.0,
    *,
    signals: Sequence[str],
    batch: int,
) -> Fault:
    """A validated fault for boiler ``boiler`` (0 … batch − 1) of a fleet whose sensors
    are ``signals``; FaultError naming the field otherwise."""
    if not fault_id:
        raise FaultError("fault_id", "must not be empty")
    canonical = canonical_target(kind, target, signals)
    if not (isinstance(boiler, int) and 0 <= boiler < batch):
        raise FaultError("boiler", f"no boiler {boiler!r} in a fleet of {batch}")
    if not math.isfinite(start_s):
        raise FaultError("start_s", f"must be finite, got {start_s}")
    if end_s is not None and not (math.isfinite(end_s) and end_s > start_s):
        raise FaultError("end_s", f"must be after start_s ({start_s}), got {end_s}")
    mag = check_magnitude(kind, magnitude)
    return Fault(fault_id, cast(FaultKind, kind), canonical, boiler, float(start_s), end_s, mag)


def actuator_inputs(model_name: str, inputs: Sequence[str]) -> dict[str, int]:
    """Each actuator's column in the model's input vector (seed: fuel → mu_g, ...)."""
    variables = VARIABLE[model_name]
    return {a: list(inputs).index(variables[f"{a}_valve"]) for a in ACTUATORS}


def activity(faults: Iterable[Fault], t_s: float) -> dict[tuple[int, str], bool]:
    """Whether each fault, keyed by (boiler, fault_id), acts at ``t_s``."""
    return {(f.boiler, f.fault_id): f.active(t_s) for f in faults}


# -- sensors --------------------------------------------------------------------------


def sensor_effects(
    faults: Iterable[Fault], t_s: float, bank: SensorBank, batch: int
) -> SensorEffects | None:
    """What the sensor faults active at ``t_s`` do, per boiler and signal (b, s); None
    when none is active. Several faults on one sensor combine: gains multiply, offsets
    and spikes add, noise adds in quadrature."""
    active = [f for f in faults if f.is_sensor_fault and f.active(t_s)]
    if not active:
        return None
    fx = SensorEffects.none(batch, len(bank.specs))
    for f in active:
        i, j = f.boiler, bank.index(f.target)
        m = f.magnitude
        if f.kind == "bias":
            fx.offset[i, j] += m
        elif f.kind == "drift":
            fx.offset[i, j] += m * (t_s - f.start_s)
        elif f.kind == "gain":
            fx.gain[i, j] *= m
        elif f.kind == "noise":
            fx.noise_std[i, j] = math.hypot(fx.noise_std[i, j], m)
        elif f.kind == "stuck":
            fx.stuck[i, j] = True
        elif f.kind == "spike":
            fx.spike[i, j] += m
            # the first sample of the sensor's clock at or after the onset
            fx.spike_now[i, j] |= t_s - f.start_s < bank.period_s[j] - _EPS_S
        elif f.kind == "dropout":
            fx.dropout[i, j] = True
        elif f.kind == "nan":
            fx.nan[i, j] = True
    return fx


# -- process --------------------------------------------------------------------------


def actuator_positions(
    faults: Iterable[Fault],
    t_s: float,
    u_cmd: FloatArray,
    prev_valve: FloatArray,
    held: FloatArray,
    columns: Mapping[str, int],
) -> tuple[FloatArray, FloatArray]:
    """The valve positions (b, m) the commanded inputs ``u_cmd`` give under the actuator
    faults active at ``t_s``, and the new held positions (NaN: not stuck).

    ``prev_valve`` are the positions of the last step: a valve that sticks keeps it.
    ``columns`` maps each actuator to its input column (``actuator_inputs``).
    """
    u = u_cmd.copy()
    stuck = np.zeros(u.shape, dtype=bool)
    for f in faults:
        if f.kind not in ACTUATOR_FAULT_KINDS or not f.active(t_s):
            continue
        i, j = f.boiler, columns[f.target]
        if f.kind == "actuator_bias":
            u[i, j] = min(1.0, max(0.0, u[i, j] + f.magnitude))
        else:
            stuck[i, j] = True
    onset = stuck & np.isnan(held)
    new_held = np.where(onset, np.where(np.isnan(prev_valve), u, prev_valve), held)
    new_held = np.where(stuck, new_held, np.nan)
    return np.where(stuck, new_held, u), new_held


def input_faults(
    faults: Iterable[Fault], t_s: float, u_valve: FloatArray, columns: Mapping[str, int]
) -> InputFaults | None:
    """The plant's ``u_eff = gain·u_valve + offset`` (b, m) under the process faults
    active at ``t_s``; None when none is active. Gains multiply, offsets add."""
    active = [
        f
        for f in faults
        if f.kind in PROCESS_FAULT_KINDS and f.kind not in ACTUATOR_FAULT_KINDS and f.active(t_s)
    ]
    if not active:
        return None
    b, m = u_valve.shape
    out = InputFaults.none(b, m)
    for f in active:  # gains first: a leak of feed or fuel is bounded by what flows
        i, j = f.boiler, columns[f.target]
        if f.kind in FRACTION_KINDS:
            out.gain[i, j] *= 1.0 - f.magnitude
        elif f.kind == "fouling":
            out.gain[i, j] *= max(0.0, 1.0 - f.magnitude * (t_s - f.start_s) / HOUR_S)
    for f in active:
        i, j = f.boiler, columns[f.target]
        if f.kind == "steam_leak" or (f.kind == "leak" and f.target == "steam"):
            out.offset[i, j] += f.magnitude
        elif f.kind == "leak":
            flowing = out.gain[i, j] * u_valve[i, j] + out.offset[i, j]
            out.offset[i, j] -= min(f.magnitude, max(0.0, flowing))
    return out
