"""The model catalogue: every model behind one interface, chosen by name."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from twin_core.model.models import bell_astrom, seed
from twin_core.model.params import ParamSet, ParamSpec, load_param_set, param_set_names
from twin_core.model.terms import FloatArray, ModelDef


def _no_outputs(x: FloatArray, u: FloatArray) -> FloatArray:
    return np.zeros((*x.shape[:-1], 0))


@dataclass(frozen=True)
class Model:
    """A model: its equations as data, its coefficients, outputs and conventions."""

    name: str
    title: str
    definition: ModelDef
    param_specs: tuple[ParamSpec, ...]
    units: Mapping[str, str]
    descriptions: Mapping[str, str]
    linear: bool
    default_initial: Mapping[str, float]
    default_measured: Mapping[str, str]  # governed input → the variable it regulates
    ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    """Declared limits of every state and input (valves: their travel, [0, 1])."""
    outputs: tuple[str, ...] = ()
    output_fn: Callable[[FloatArray, FloatArray], FloatArray] = field(default=_no_outputs)
    operating_u: Mapping[str, float] = field(default_factory=dict)

    @property
    def states(self) -> tuple[str, ...]:
        return self.definition.states

    @property
    def inputs(self) -> tuple[str, ...]:
        return self.definition.inputs

    def group(self, name: str) -> str:
        """ "state", "input" or "output": which kind of variable ``name`` is."""
        if name in self.states:
            return "state"
        if name in self.inputs:
            return "input"
        if name in self.outputs:
            return "output"
        raise ValueError(f"{self.name}: no variable {name!r}")

    def param_set(self, name: str = "nominal") -> ParamSet:
        return load_param_set(self.name, name, self.param_specs)

    def param_set_names(self) -> list[str]:
        return param_set_names(self.name)


SEED = Model(
    name="seed",
    title="System-dynamics drum boiler (relative variables)",
    definition=seed.DEFINITION,
    param_specs=seed.PARAM_SPECS,
    units={"phi_k": "1", "phi_y": "1", "mu_g": "1", "mu_v": "1", "mu_p": "1"},
    descriptions={
        "phi_k": "relative steam pressure (1 = nominal working pressure)",
        "phi_y": "relative water level (1 = normal water level)",
        "mu_g": "fuel valve position",
        "mu_v": "feed-water valve position",
        "mu_p": "steam discharge valve position (steam consumption)",
    },
    linear=True,
    default_initial={"phi_k": 1.0, "phi_y": 1.0},
    default_measured={"mu_g": "phi_k", "mu_v": "phi_y"},
    ranges={
        "phi_k": (-5.0, 5.0),
        "phi_y": (-5.0, 5.0),
        "mu_g": (0.0, 1.0),
        "mu_v": (0.0, 1.0),
        "mu_p": (0.0, 1.0),
    },
)

BELL_ASTROM = Model(
    name="bell_astrom",
    title="Bell–Åström 1987 boiler–turbine (160 MW, physical units)",
    definition=bell_astrom.DEFINITION,
    param_specs=bell_astrom.PARAM_SPECS,
    units={"x1": "kg/cm2", "x2": "MW", "x3": "kg/m3", "u1": "1", "u2": "1", "u3": "1", "y3": "m"},
    descriptions={
        "x1": "drum pressure",
        "x2": "electric output",
        "x3": "fluid density in the system",
        "u1": "fuel valve position",
        "u2": "steam control valve position (to the turbine)",
        "u3": "feed-water valve position",
        "y3": "drum level deviation",
    },
    linear=False,
    default_initial=dict(zip(bell_astrom.DEFINITION.states, bell_astrom.OPERATING_X, strict=True)),
    default_measured={"u1": "x1", "u2": "x2", "u3": "y3"},
    ranges={
        "x1": (1.0, 250.0),
        "x2": (0.0, 250.0),
        "x3": (50.0, 1000.0),
        "u1": (0.0, 1.0),
        "u2": (0.0, 1.0),
        "u3": (0.0, 1.0),
    },
    outputs=("y3",),
    output_fn=bell_astrom.outputs,
    operating_u=dict(zip(bell_astrom.DEFINITION.inputs, bell_astrom.OPERATING_U, strict=True)),
)

MODELS: dict[str, Model] = {m.name: m for m in (SEED, BELL_ASTROM)}


def get_model(name: str) -> Model:
    """The model called ``name``; ValueError listing the known ones otherwise."""
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}") from None
