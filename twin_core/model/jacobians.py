"""Derivatives for the estimator and the forecaster, and a batched matrix exponential.

The right-hand side of a model is a term table (twin_core/model/terms.py): sums of signed
monomials ``c · Π v_i^p_i``, so its Jacobians are analytic,

    ∂/∂v_j (c · Π v_i^p_i) = c · p_j · v_j^(p_j − 1) · Π_{i≠j} v_i^p_i,

one product rule per factor occurrence. A model's outputs beyond its states (the
Bell–Åström drum level) are plain numpy code, not a term table; their Jacobian is taken
by complex step, ``∂y/∂v ≈ Im y(v + i·h) / h`` with h = 1e-30, which has no subtraction
and so is exact to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import cast

import numpy as np

from twin_core.model.models import Model
from twin_core.model.terms import FactorKind, FloatArray, ModelDef

COMPLEX_STEP = 1e-30


def rate_jacobians(
    model: ModelDef, x: FloatArray, u: FloatArray, p: Mapping[str, FloatArray]
) -> tuple[FloatArray, FloatArray]:
    """∂(dx/dt)/∂x (b, n, n) and ∂(dx/dt)/∂u (b, n, m) of a term table without rate factors."""
    b, n = x.shape
    m = u.shape[1]
    values: dict[str, FloatArray] = {s: x[:, i] for i, s in enumerate(model.states)}
    values.update({s: u[:, j] for j, s in enumerate(model.inputs)})
    dfdx = np.zeros((b, n, n))
    dfdu = np.zeros((b, n, m))
    for i, eq in enumerate(model.equations):
        tau = 1.0 if eq.tau is None else np.asarray(p[eq.tau], dtype=np.float64)
        for t in eq.terms:
            coef = np.full(b, float(t.sign))
            variables: list[tuple[str, float]] = []
            for name, power in t.factors:
                kind = model.kind(name)
                if kind is FactorKind.PARAM:
                    coef = coef * np.asarray(p[name], dtype=np.float64) ** power
                elif kind in (FactorKind.STATE, FactorKind.INPUT):
                    variables.append((name, power))
                else:
                    raise ValueError(f"{model.name}: rate factor {name!r}; use the descriptor form")
            for j, (name, power) in enumerate(variables):
                # c · p_j · v_j^(p_j − 1) · Π_{i≠j} v_i^p_i
                d = coef * power * np.power(values[name], power - 1.0)
                for k, (other, q) in enumerate(variables):
                    if k != j:
                        d = d * np.power(values[other], q)
                if model.kind(name) is FactorKind.STATE:
                    dfdx[:, i, model.states.index(name)] += d / tau
                else:
                    dfdu[:, i, model.inputs.index(name)] += d / tau
    return dfdx, dfdu


def output_jacobians(
    model: Model, x: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Outputs y (b, o) and ∂y/∂x (b, o, n), ∂y/∂u (b, o, m), by complex step.

    All n + m perturbations go through the output function in one call, stacked on the
    batch axis; the real part of any of them is y itself (to rounding, h² = 1e-60).
    """
    b, n = x.shape
    m = u.shape[1]
    if not model.outputs:
        return model.output_fn(x, u), np.zeros((b, 0, n)), np.zeros((b, 0, m))
    k = n + m
    # perturbation j moves variable j (the states first, then the inputs) by i·h
    step = np.zeros((k, 1, k), dtype=np.complex128)
    step[np.arange(k), 0, np.arange(k)] = 1j * COMPLEX_STEP
    v = np.concatenate([x, u], axis=1).astype(np.complex128)[None] + step  # (k, b, k)
    flat = v.reshape(k * b, k)
    out = model.output_fn(cast(FloatArray, flat[:, :n]), cast(FloatArray, flat[:, n:]))
    out = out.reshape(k, b, -1)
    y: FloatArray = np.real(out[0]).copy()
    d = np.imag(out).transpose(1, 2, 0) / COMPLEX_STEP  # (b, o, k)
    return y, d[:, :, :n].copy(), d[:, :, n:].copy()


def expm(M: FloatArray) -> FloatArray:
    """exp(M) for a batch of small matrices (b, k, k): scaling and squaring, Taylor series.

    M is scaled by 2^−s so that every ‖M/2^s‖₁ = ν ≤ 1/2; the Taylor series is cut at the
    lowest order q ≤ 12 whose remainder bound ν^(q+1)/(q+1)!·e^ν is below 1e-16 (at
    ν = 1/2, q = 12 and 2e-14 relative; a filter step of 0.1 s needs q ≈ 6), and s
    squarings restore exp(M). One s and q for the whole batch, so the work is a fixed
    number of batched matrix products.
    """
    b, k, _ = M.shape
    norm = float(np.max(np.abs(M).sum(axis=1))) if b else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    nu = norm / 2.0**s
    q, bound = 1, nu * nu / 2.0 * math.exp(nu)
    while q < 12 and bound > 1e-16:
        q += 1
        bound *= nu / (q + 1)
    A = M / (2.0**s)
    eye = np.broadcast_to(np.eye(k), M.shape)
    # Horner: exp(A) ≈ I + A(I + A/2(I + A/3(… (I + A/q))))
    E = eye + A / float(q)
    for j in range(q - 1, 0, -1):
        E = eye + (A @ E) / float(j)
    for _ in range(s):
        E = E @ E
    return np.asarray(E, dtype=np.float64)


def expm_phi1(X: FloatArray) -> tuple[FloatArray, FloatArray]:
    """e^X and φ₁(X) = Σ X^k/(k+1)! (so that ∫₀^h e^(A·τ) dτ = h·φ₁(A·h)), batched.

    For ‖X‖₁ ≤ 1/2 (a filter or forecast step of a slow plant) by one Taylor series of
    φ₁, cut as in expm, and e^X = I + X·φ₁(X); otherwise from the exponential of the
    augmented matrix [X I; 0 0] = [e^X φ₁(X); 0 I].
    """
    b, n, _ = X.shape
    norm = float(np.max(np.abs(X).sum(axis=1))) if b else 0.0
    eye = np.broadcast_to(np.eye(n), X.shape)
    if norm > 0.5:
        M = np.zeros((b, 2 * n, 2 * n))
        M[:, :n, :n] = X
        M[:, :n, n:] = np.eye(n)
        Phi = expm(M)
        return Phi[:, :n, :n].copy(), Phi[:, :n, n:].copy()
    # the remainder of φ₁ cut after X^q/(q+1)! is below ν^(q+1)/(q+2)!·e^ν
    q, bound = 0, norm / 2.0 * math.exp(norm)
    while q < 12 and bound > 1e-16:
        q += 1
        bound *= norm / (q + 2)
    # Horner: φ₁(X) ≈ I + X/2(I + X/3(… (I + X/(q+1))))
    phi1 = eye + X / float(q + 1) if q else eye.copy()
    for j in range(q, 1, -1):
        phi1 = eye + (X @ phi1) / float(j)
    E = eye + X @ phi1
    return np.asarray(E, dtype=np.float64), np.asarray(phi1, dtype=np.float64)
