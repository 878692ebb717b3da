"""A fleet of boilers advanced one step at a time, for services that run in step with time.

Offline runs use twin_core.model.simulate; the sensor simulator and the twin need the plant as
``new_state = plant_step(plant, state, u, faults)`` with inputs chosen outside (by
governors acting on measured values). Process faults act on the inputs the plant really
receives: ``u_eff = gain·u + offset`` per boiler and input. A steam leak is extra steam
draw (an offset on the steam valve's input), a failing feed pump or a flame failure a
gain below one on the feed or fuel input, fouling a slowly falling gain on the fuel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from twin_core.model import discretize
from twin_core.model.models import Model
from twin_core.model.simulate import rk4_step
from twin_core.model.terms import FloatArray, descriptor


@dataclass(frozen=True)
class Plant:
    """A model with per-boiler coefficients and a fixed step ``dt_s``."""

    model: Model
    params: Mapping[str, FloatArray]  # name → (b,)
    dt_s: float
    z_map: discretize.DiscreteZ | None  # the exact step of a linear model

    @property
    def batch(self) -> int:
        return int(next(iter(self.params.values())).shape[0])


@dataclass(frozen=True)
class PlantState:
    """The true state ``x`` (b, n), ``z`` for a linear model, the last effective inputs."""

    t_s: float
    x: FloatArray
    z: FloatArray
    u_eff: FloatArray


@dataclass(frozen=True)
class InputFaults:
    """``u_eff = gain·u + offset``, each (b, m); no fault is gain 1, offset 0."""

    gain: FloatArray
    offset: FloatArray

    @staticmethod
    def none(batch: int, m: int) -> InputFaults:
        return InputFaults(np.ones((batch, m)), np.zeros((batch, m)))


def make_plant(model: Model, params: Mapping[str, FloatArray], dt_s: float) -> Plant:
    """A plant over the batch given by the coefficient arrays (each of shape (b,))."""
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in params.items()}
    batch = next(iter(arrays.values())).shape[0]
    z_map = None
    if model.linear:
        d = descriptor(model.definition, arrays, batch)
        z_map = discretize.discretize(discretize.to_z_form(d), dt_s)
    return Plant(model, arrays, dt_s, z_map)


def initial_state(plant: Plant, x0: FloatArray, u0: FloatArray, t_s: float = 0.0) -> PlantState:
    z = discretize.x_to_z(plant.z_map, x0, u0) if plant.z_map is not None else x0.copy()
    return PlantState(t_s, x0.copy(), z, u0.copy())


def effective_inputs(u: FloatArray, faults: InputFaults | None) -> FloatArray:
    if faults is None:
        return u
    out: FloatArray = faults.gain * u + faults.offset
    return out


def plant_step(
    plant: Plant, state: PlantState, u: FloatArray, faults: InputFaults | None = None
) -> PlantState:
    """Advance every boiler by ``dt_s`` with inputs ``u`` (b, m) held over the step.

    For a linear model the inputs take effect at the start of the step, jumps included
    (x = z + J·u), exactly as in twin_core.model.simulate.
    """
    u_eff = effective_inputs(u, faults)
    if plant.z_map is not None:
        # z is continuous across input steps (x jumps by J·Δu): step it, never re-derive
        # it from x, which would lose the jump of the new inputs
        z = discretize.step(plant.z_map, state.z, u_eff)
        # x after the step, with the inputs still held (the next inputs add their own jump)
        x = discretize.z_to_x(plant.z_map, z, u_eff)
        return PlantState(state.t_s + plant.dt_s, x, z, u_eff)
    x = rk4_step(plant.model, state.x, u_eff, plant.params, plant.dt_s)
    return replace(state, t_s=state.t_s + plant.dt_s, x=x, z=x, u_eff=u_eff)


def outputs(plant: Plant, state: PlantState) -> FloatArray:
    """The model's outputs (b, k) at the state, with the last effective inputs."""
    return plant.model.output_fn(state.x, state.u_eff)
