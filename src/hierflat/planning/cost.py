"""The smoothness cost Σ_i ∫ (y_i^(r_i))² dt of polynomial plans, exact (Gauss–Legendre quadrature)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as npoly

from .plans import PolynomialPlan


def _cost_factor(duration: float, r: int) -> float:
    """∫ (y^(r))² dt = factor · ∫_{-1}^{1} (p^(r)(σ))² dσ for y(t) = p(σ)."""
    half = 0.5 * duration
    return half ** (1 - 2 * r)


def _smoothness_cost(plan: PolynomialPlan, idx, rs) -> float:
    """Σ_i ∫ (y_i^(r_i))² dt of the planned chains, exact (Gauss–Legendre quadrature)."""
    nodes, weights = np.polynomial.legendre.leggauss(plan.degree + 2)
    total = 0.0
    for col, i in enumerate(idx):
        r = rs[i]
        if r > plan.degree:
            continue
        p = npoly.polyval(nodes, npoly.polyder(plan.coeffs[:, col], r))
        total += float(np.sum(weights * p * p)) * _cost_factor(plan.tf - plan.t0, r)
    return total


@dataclass(frozen=True, eq=False)
class _QuadraticCost:
    """The smoothness cost of the coefficients p0 + Σ B c, as (c0 + 2 g·c + cᵀ H c) / scale."""

    H: np.ndarray
    g: np.ndarray
    c0: float
    scale: float

    def value(self, c) -> float:
        return float((self.c0 + 2 * self.g @ c + c @ self.H @ c) / self.scale)

    def grad(self, c) -> np.ndarray:
        return (2 * self.g + 2 * self.H @ c) / self.scale


def _quadratic_cost(p0: np.ndarray, blocks, idx, rs, duration: float, degree: int) -> _QuadraticCost:
    """Smoothness cost as an exact quadratic form in the free coefficients (Gauss–Legendre quadrature).

    ``p0`` (degree + 1, len(idx)) meets the boundary conditions; ``blocks`` holds
    (column, basis (degree + 1, k)) of the zero-BC perturbations of each chain.
    """
    nfree = sum(B.shape[1] for _, B in blocks)
    sq, wq = np.polynomial.legendre.leggauss(degree + 2)
    H = np.zeros((nfree, nfree))
    gvec = np.zeros(nfree)
    c0 = 0.0
    k = 0
    for col, B in blocks:
        r = rs[idx[col]]
        fac = _cost_factor(duration, r)
        phi = npoly.polyval(sq, npoly.polyder(B, r, axis=0), tensor=True)  # (k, Q)
        base_r = npoly.polyval(sq, npoly.polyder(p0[:, col], r))
        sl = slice(k, k + B.shape[1])
        H[sl, sl] += fac * (phi * wq) @ phi.T
        gvec[sl] += fac * (phi * wq) @ base_r
        k += B.shape[1]
    for col, i in enumerate(idx):
        r = rs[i]
        c0 += _cost_factor(duration, r) * float(np.sum(wq * npoly.polyval(sq, npoly.polyder(p0[:, col], r)) ** 2))
    return _QuadraticCost(H=H, g=gvec, c0=c0, scale=max(c0, 1e-12))
