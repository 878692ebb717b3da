"""A model's equations as data: signed terms over named factors.

Each equation reads ``tau · d(state)/dt = Σ sign · Π factor**power``. The same table
drives the numbers (the linear descriptor form, or a nonlinear right-hand side) and the
causal structure, so the two can never disagree.

Factor names follow one register: states (``phi_k``), inputs (``mu_p``), a state's or an
input's rate of change (``dphi_k_dt``, ``dmu_p_dt``) and parameters (``ta1``, ``k``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def rate_name(name: str) -> str:
    """The name of a variable's rate of change: ``phi_k`` → ``dphi_k_dt``."""
    return f"d{name}_dt"


class FactorKind(Enum):
    STATE = "state"
    INPUT = "input"
    STATE_RATE = "state_rate"
    INPUT_RATE = "input_rate"
    PARAM = "param"


@dataclass(frozen=True)
class Term:
    """One signed product of factors, ``sign · Π name**power``."""

    sign: int
    factors: tuple[tuple[str, float], ...]

    def __post_init__(self) -> None:
        if self.sign not in (-1, 1):
            raise ValueError(f"term sign must be +1 or -1, got {self.sign}")


def term(sign: int, *factors: str | tuple[str, float]) -> Term:
    """Build a term: ``term(-1, "a2", "mu_p")`` is ``− a2·mu_p``."""
    parsed = tuple((f, 1.0) if isinstance(f, str) else (f[0], float(f[1])) for f in factors)
    return Term(sign, parsed)


@dataclass(frozen=True)
class Equation:
    """``tau · d(state)/dt = Σ terms``; ``tau`` is a parameter name or None (tau = 1)."""

    state: str
    terms: tuple[Term, ...]
    tau: str | None = None


@dataclass(frozen=True)
class ModelDef:
    """A model's variables and equations, in the order of the state vector."""

    name: str
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    params: tuple[str, ...]
    equations: tuple[Equation, ...]

    def __post_init__(self) -> None:
        if tuple(eq.state for eq in self.equations) != self.states:
            raise ValueError(f"{self.name}: one equation per state, in state order")
        for eq in self.equations:
            if eq.tau is not None and eq.tau not in self.params:
                raise ValueError(f"{self.name}: time constant {eq.tau!r} is not a parameter")
            for t in eq.terms:
                for f, _ in t.factors:
                    self.kind(f)  # raises on an unknown factor

    def kind(self, name: str) -> FactorKind:
        """What a factor name refers to; ValueError naming it if nothing."""
        if name in self.states:
            return FactorKind.STATE
        if name in self.inputs:
            return FactorKind.INPUT
        if name in self.params:
            return FactorKind.PARAM
        if name in {rate_name(s) for s in self.states}:
            return FactorKind.STATE_RATE
        if name in {rate_name(u) for u in self.inputs}:
            return FactorKind.INPUT_RATE
        raise ValueError(f"{self.name}: unknown factor {name!r}")

    def base_of_rate(self, rate: str) -> str:
        """``dmu_p_dt`` → ``mu_p``."""
        return rate[1:-3]


@dataclass(frozen=True)
class Descriptor:
    """Linear descriptor form ``E·ẋ = A0·x + B0·u + B1·u̇``, batched: (batch, n, n) etc."""

    E: FloatArray
    A0: FloatArray
    B0: FloatArray
    B1: FloatArray


def _coefficient(
    model: ModelDef, t: Term, p: Mapping[str, FloatArray], batch: int
) -> tuple[str, FloatArray]:
    """Split a linear term into its one variable and the product of its parameters."""
    coef = np.full(batch, float(t.sign))
    variables = []
    for name, power in t.factors:
        if model.kind(name) is FactorKind.PARAM:
            coef = coef * np.asarray(p[name], dtype=np.float64) ** power
        else:
            if power != 1.0:
                raise ValueError(f"{model.name}: {name}**{power} is not linear")
            variables.append(name)
    if len(variables) != 1:
        raise ValueError(f"{model.name}: term {t} is not linear in exactly one variable")
    return variables[0], coef


def descriptor(model: ModelDef, p: Mapping[str, FloatArray], batch: int) -> Descriptor:
    """The linear descriptor matrices of a linear term table, one set per boiler."""
    n, m = len(model.states), len(model.inputs)
    E = np.zeros((batch, n, n))
    A0 = np.zeros((batch, n, n))
    B0 = np.zeros((batch, n, m))
    B1 = np.zeros((batch, n, m))
    for i, eq in enumerate(model.equations):
        E[:, i, i] = 1.0 if eq.tau is None else np.asarray(p[eq.tau], dtype=np.float64)
        for t in eq.terms:
            var, c = _coefficient(model, t, p, batch)
            kind = model.kind(var)
            if kind is FactorKind.STATE:
                A0[:, i, model.states.index(var)] += c
            elif kind is FactorKind.INPUT:
                B0[:, i, model.inputs.index(var)] += c
            elif kind is FactorKind.STATE_RATE:
                # a rate on the right-hand side moves to the left: E·ẋ gains −c.
                E[:, i, model.states.index(model.base_of_rate(var))] -= c
            else:
                B1[:, i, model.inputs.index(model.base_of_rate(var))] += c
    return Descriptor(E, A0, B0, B1)


def evaluate_rates(
    model: ModelDef, x: FloatArray, u: FloatArray, p: Mapping[str, FloatArray]
) -> FloatArray:
    """dx/dt of a term table without rate factors, batched: x (b, n), u (b, m)."""
    values: dict[str, FloatArray] = {s: x[:, i] for i, s in enumerate(model.states)}
    values.update({s: u[:, j] for j, s in enumerate(model.inputs)})
    dx = np.empty_like(x)
    for i, eq in enumerate(model.equations):
        acc = np.zeros(x.shape[0])
        for t in eq.terms:
            prod = np.full(x.shape[0], float(t.sign))
            for name, power in t.factors:
                v = np.asarray(p[name]) if name in p else values[name]
                prod = prod * (v if power == 1.0 else np.power(v, power))
            acc = acc + prod
        dx[:, i] = acc if eq.tau is None else acc / np.asarray(p[eq.tau])
    return dx
