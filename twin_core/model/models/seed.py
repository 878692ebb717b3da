"""The system-dynamics ("seed") boiler model, equations (1) and (2) of model.md.

    Ta1 · dφK/dt = μG + a1·μV − a2·μP − a3·dμP/dt − k·φK            (1) steam pressure
    Ta2 · dφY/dt = μV − b1·φK − b2·dφK/dt − b3·μP − b4·dμP/dt        (2) water level

All variables relative (1 = nominal). Linear between valve limits, so it is stepped by
the exact discretization of twin_core.model.discretize.
"""

from __future__ import annotations

from twin_core.model.params import ParamSpec
from twin_core.model.terms import Equation, ModelDef, term

DEFINITION = ModelDef(
    name="seed",
    states=("phi_k", "phi_y"),
    inputs=("mu_g", "mu_v", "mu_p"),
    params=("ta1", "ta2", "k", "a1", "a2", "a3", "b1", "b2", "b3", "b4"),
    equations=(
        # (1) Ta1·dφK/dt = μG + a1·μV − a2·μP − a3·dμP/dt − k·φK
        Equation(
            "phi_k",
            (
                term(+1, "mu_g"),
                term(+1, "a1", "mu_v"),
                term(-1, "a2", "mu_p"),
                term(-1, "a3", "dmu_p_dt"),
                term(-1, "k", "phi_k"),
            ),
            tau="ta1",
        ),
        # (2) Ta2·dφY/dt = μV − b1·φK − b2·dφK/dt − b3·μP − b4·dμP/dt
        Equation(
            "phi_y",
            (
                term(+1, "mu_v"),
                term(-1, "b1", "phi_k"),
                term(-1, "b2", "dphi_k_dt"),
                term(-1, "b3", "mu_p"),
                term(-1, "b4", "dmu_p_dt"),
            ),
            tau="ta2",
        ),
    ),
)

PARAM_SPECS = (
    ParamSpec("ta1", "s", "time constant of the pressure balance", lower=0.01),
    ParamSpec("ta2", "s", "time constant of the level balance", lower=0.01),
    ParamSpec("k", "1", "self-regulation coefficient of the pressure"),
    ParamSpec("a1", "1", "effect of feed water on the pressure balance", lower=-1e6),
    ParamSpec("a2", "1", "effect of steam consumption on the pressure balance", lower=-1e6),
    ParamSpec("a3", "s", "effect of the steam valve's rate on the pressure", lower=-1e6),
    ParamSpec("b1", "1", "effect of pressure on the level balance", lower=-1e6),
    ParamSpec("b2", "s", "effect of the pressure's rate on the level (swell)", lower=-1e6),
    ParamSpec("b3", "1", "effect of steam consumption on the level balance", lower=-1e6),
    ParamSpec("b4", "s", "effect of the steam valve's rate on the level", lower=-1e6),
)
