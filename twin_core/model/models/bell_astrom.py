"""The Bell–Åström (1987) boiler–turbine model, model.md §2.

    dx1/dt = −c_s·u2·x1^(9/8) + c_f·u1 − c_w·u3                    drum pressure [kg/cm²]
    dx2/dt = ((c_e·u2 − e_0)·x1^(9/8) − x2) / tau_e                 electric output [MW]
    dx3/dt = (c_r·u3 − (c_v·u2 − r_0)·x1) / tau_r                   fluid density [kg/m³]

with the published coefficients c_s = 0.0018, c_f = 0.9, c_w = 0.15, c_e = 0.73,
e_0 = 0.16, tau_e = 10 s, c_r = 141, c_v = 1.1, r_0 = 0.19, tau_r = 85 s. The drum level
y3 [m] is a nonlinear output (shrink and swell).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Final

import numpy as np

from twin_core.model.params import ParamSpec
from twin_core.model.terms import Equation, FloatArray, ModelDef, term

P98 = ("x1", 9.0 / 8.0)

DEFINITION = ModelDef(
    name="bell_astrom",
    states=("x1", "x2", "x3"),
    inputs=("u1", "u2", "u3"),
    params=("c_s", "c_f", "c_w", "c_e", "e_0", "tau_e", "c_r", "c_v", "r_0", "tau_r"),
    equations=(
        # dx1/dt = −c_s·u2·x1^(9/8) + c_f·u1 − c_w·u3
        Equation("x1", (term(-1, "c_s", "u2", P98), term(+1, "c_f", "u1"), term(-1, "c_w", "u3"))),
        # tau_e·dx2/dt = c_e·u2·x1^(9/8) − e_0·x1^(9/8) − x2
        Equation(
            "x2",
            (term(+1, "c_e", "u2", P98), term(-1, "e_0", P98), term(-1, "x2")),
            tau="tau_e",
        ),
        # tau_r·dx3/dt = c_r·u3 − c_v·u2·x1 + r_0·x1
        Equation(
            "x3",
            (term(+1, "c_r", "u3"), term(-1, "c_v", "u2", "x1"), term(+1, "r_0", "x1")),
            tau="tau_r",
        ),
    ),
)

PARAM_SPECS = (
    ParamSpec("c_s", "1/s", "steam flow coefficient in the pressure balance"),
    ParamSpec("c_f", "kg/cm²/s", "fuel effect on pressure"),
    ParamSpec("c_w", "kg/cm²/s", "feed-water effect on pressure"),
    ParamSpec("c_e", "MW", "turbine power coefficient"),
    ParamSpec("e_0", "MW", "turbine power offset"),
    ParamSpec("tau_e", "s", "turbine time constant", lower=0.01),
    ParamSpec("c_r", "kg/m³", "feed-water effect on fluid density"),
    ParamSpec("c_v", "kg/m³/(kg/cm²)", "steam-valve effect on fluid density"),
    ParamSpec("r_0", "kg/m³/(kg/cm²)", "offset of the steam-valve effect on density"),
    ParamSpec("tau_r", "s", "fluid density time constant", lower=0.01),
)

OPERATING_X = (108.0, 66.65, 427.9)
OPERATING_U = (0.340, 0.690, 0.436)


def steam_quality(x1: FloatArray, x3: FloatArray) -> FloatArray:
    """αcs = (1 − 0.001538·x3)·(0.8·x1 − 25.6) / (x3·(1.0394 − 0.0012304·x1))."""
    return (1.0 - 0.001538 * x3) * (0.8 * x1 - 25.6) / (x3 * (1.0394 - 0.0012304 * x1))


def evaporation_of(x1: Any, u1: Any, u2: Any, u3: Any) -> Any:
    """qe = (0.854·u2 − 0.147)·x1 + 45.59·u1 − 2.514·u3 − 2.096 [kg/s], of arrays or
    scalars (the calibration's compiled filter calls it on scalars)."""
    return (0.854 * u2 - 0.147) * x1 + 45.59 * u1 - 2.514 * u3 - 2.096


def evaporation(x1: FloatArray, u: FloatArray) -> FloatArray:
    """qe = (0.854·u2 − 0.147)·x1 + 45.59·u1 − 2.514·u3 − 2.096 [kg/s]."""
    out: FloatArray = evaporation_of(x1, u[..., 0], u[..., 1], u[..., 2])
    return out


def level_of(x1: Any, x3: Any, u1: Any, u2: Any, u3: Any) -> Any:
    """y3 = 0.05·(0.13073·x3 + 100·αcs + qe/9 − 67.975) [m], of arrays or scalars."""
    return 0.05 * (
        0.13073 * x3 + 100.0 * steam_quality(x1, x3) + evaporation_of(x1, u1, u2, u3) / 9.0
        - 67.975
    )  # fmt: skip


def level(x: FloatArray, u: FloatArray) -> FloatArray:
    """Drum level deviation y3 = 0.05·(0.13073·x3 + 100·αcs + qe/9 − 67.975) [m]."""
    y3: FloatArray = level_of(x[..., 0], x[..., 2], u[..., 0], u[..., 1], u[..., 2])
    return y3


def pressure_rate(x1: Any, u1: Any, u2: Any, u3: Any, c_s: Any, c_f: Any, c_w: Any) -> Any:
    """dx1/dt = −c_s·u2·x1^(9/8) + c_f·u1 − c_w·u3 [kg/cm²/s] (DEFINITION's first
    equation, written out for the calibration's compiled filter)."""
    return -c_s * u2 * x1**1.125 + c_f * u1 - c_w * u3


def density_rate(x1: Any, u2: Any, u3: Any, c_r: Any, c_v: Any, r_0: Any, tau_r: Any) -> Any:
    """dx3/dt = (c_r·u3 − (c_v·u2 − r_0)·x1) / tau_r [kg/m³/s] (the third equation)."""
    return (c_r * u3 - (c_v * u2 - r_0) * x1) / tau_r


MEASURED_STATES: Final = ("x1", "x3")
"""The states a boiler's sensors see: drum pressure (x1) and, through the level y3, the
fluid density (x3). The electric output x2 feeds back into neither and has no sensor in
a ship's log (rating.SIGNALS), so c_e, e_0 and tau_e cannot be fitted from one."""

GAUGE: Final = "tau_r"
"""Held at nominal by the fit: c_r, c_v, r_0 and tau_r enter dx3/dt only as ratios to
tau_r (scaling all four changes nothing a sensor sees), so one of them must be."""

ELECTRIC: Final = ("c_e", "e_0", "tau_e")
"""The turbine's coefficients: only an electric-output (x2) reading determines them."""

EXCITATION: Final[Mapping[str, str]] = {
    # what moves each term of the model's equations apart from the others (model.md §2)
    "c_s": "load changes: steam-valve moves held for minutes, at several loads",
    "c_f": "fuel moves apart from the load (a pressure set-point step)",
    "c_w": "feed-water moves apart from the load (a level set-point step)",
    "c_r": "feed-water moves apart from the load (a level set-point step); with tau_r "
    "held, its spread (--prior) is in the interval, which is seldom under 10 %: a "
    "--tolerance of 0.15 or more may let it count as determined",
    "c_v": "load changes: steam-valve moves held for minutes, at several loads (with tau_r "
    "held, its spread is in the interval, seldom under 10 %: a --tolerance of 0.15 or more "
    "may let it count)",
    "r_0": "pressure changes at steady load (a pressure set-point step; with tau_r held, "
    "its spread is in the interval, seldom under 10 %: a --tolerance of 0.15 or more may "
    "let it count)",
    "tau_r": "none: c_r, c_v, r_0 and tau_r enter only as ratios to tau_r, so it is held "
    "(the density's scale; a known tau_r, e.g. from the drum's water volume, fixes the others)",
    "c_e": "an electric-output reading (x2, MW): the voyage has none",
    "e_0": "an electric-output reading (x2, MW): the voyage has none",
    "tau_e": "an electric-output reading (x2, MW): the voyage has none",
    "drum_pressure_offset": "steady running at several pressures (the level's steam "
    "quality then tells the true pressure from the reading)",
}


def outputs(x: FloatArray, u: FloatArray) -> FloatArray:
    """The model's outputs beyond its states: (y3,), shape (b, 1)."""
    return np.stack([level(x, u)], axis=-1)
