"""Exact discretization of a linear descriptor model with input-rate terms.

The model ``E·ẋ = A0·x + B0·u + B1·u̇`` has impulses on the right-hand side whenever an
input steps. In the coordinates ``z = x − J·u`` with ``J = E⁻¹·B1`` every derivative
vanishes:

    ż = E⁻¹A0 · z + E⁻¹(A0·J + B0) · u          (no u̇ left)

so with inputs held over a step (zero-order hold) the step is exact for any dt:

    z[n+1] = Ad·z[n] + Bd·u[n],   [Ad Bd; 0 I] = expm([A B; 0 0]·dt)

and an input step of size Δu moves x by exactly J·Δu, whatever dt is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from twin_core.model.terms import Descriptor, FloatArray


@dataclass(frozen=True)
class ContinuousZ:
    """``ż = A·z + B·u`` and ``x = z + J·u``, batched (b, n, n), (b, n, m), (b, n, m)."""

    A: FloatArray
    B: FloatArray
    J: FloatArray


@dataclass(frozen=True)
class DiscreteZ:
    """``z[n+1] = Ad·z[n] + Bd·u[n]`` and ``x = z + J·u`` for one step of ``dt_s``."""

    Ad: FloatArray
    Bd: FloatArray
    J: FloatArray
    dt_s: float


def to_z_form(d: Descriptor) -> ContinuousZ:
    """Remove the input-rate terms by the change of coordinates ``z = x − E⁻¹B1·u``."""
    Einv = np.linalg.inv(d.E)
    J = Einv @ d.B1
    A = Einv @ d.A0
    B = Einv @ (d.A0 @ J + d.B0)
    return ContinuousZ(A, B, J)


def discretize(c: ContinuousZ, dt_s: float) -> DiscreteZ:
    """Zero-order-hold discretization by the augmented matrix exponential (exact)."""
    if not dt_s > 0:
        raise ValueError(f"dt_s must be positive, got {dt_s}")
    b, n, m = c.B.shape
    M = np.zeros((b, n + m, n + m))
    M[:, :n, :n] = c.A * dt_s
    M[:, :n, n:] = c.B * dt_s
    # boilers that share coefficients share one exponential
    flat, inverse = np.unique(M.reshape(b, -1), axis=0, return_inverse=True)
    Phi = scipy.linalg.expm(flat.reshape(-1, n + m, n + m))[inverse.reshape(-1)]
    return DiscreteZ(Phi[:, :n, :n].copy(), Phi[:, :n, n:].copy(), c.J, dt_s)


def x_to_z(c: ContinuousZ | DiscreteZ, x: FloatArray, u: FloatArray) -> FloatArray:
    """``z = x − J·u`` for batches x (b, n), u (b, m)."""
    return x - np.einsum("bij,bj->bi", c.J, u)


def z_to_x(c: ContinuousZ | DiscreteZ, z: FloatArray, u: FloatArray) -> FloatArray:
    """``x = z + J·u``."""
    return z + np.einsum("bij,bj->bi", c.J, u)


def step(d: DiscreteZ, z: FloatArray, u: FloatArray) -> FloatArray:
    """One exact step ``z[n+1] = Ad·z[n] + Bd·u[n]``, batched."""
    return np.einsum("bij,bj->bi", d.Ad, z) + np.einsum("bij,bj->bi", d.Bd, u)
