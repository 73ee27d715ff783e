"""Piecewise-polynomial plans: one polynomial per time interval (what :func:`reach_avoid` returns)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import numpy.polynomial.polynomial as npoly

from .plans import Plan, _check_names, _readonly

__all__ = ["PiecewisePolynomialPlan", "bezier_to_power"]


@dataclass(frozen=True, eq=False)
class PiecewisePolynomialPlan(Plan):
    """z(t) = Σ_k coeffs[j, k, :] σ_j^k on piece j, σ_j = (t − centre_j)/half_j ∈ [−1, 1].

    Piece ``j`` covers ``[breaks[j], breaks[j + 1]]``; a time on a break belongs
    to the later piece (derivatives the pieces do not share jump there).  The
    compiled engine runs these plans like polynomial ones.

    Attributes
    ----------
    breaks : numpy.ndarray, read-only, shape (pieces + 1,)
        Increasing times; ``t0 = breaks[0]``, ``tf = breaks[-1]``.
    coeffs : numpy.ndarray, read-only, shape (pieces, degree + 1, dim)
        Power-basis coefficients of each piece in its centred time, lowest first.
    continuity : int
        The highest derivative that is continuous across the breaks (checked).
    names : tuple of str or None
    hold : bool
    """

    breaks: np.ndarray
    coeffs: np.ndarray
    names: tuple[str, ...] | None = None
    hold: bool = False
    t0: float = field(init=False, default=0.0)
    tf: float = field(init=False, default=0.0)
    continuity: int = field(init=False, default=-1)

    def __post_init__(self):
        br = np.array(self.breaks, dtype=float).reshape(-1)
        c = np.array(self.coeffs, dtype=float)
        if br.size < 2 or not np.all(np.isfinite(br)) or np.any(np.diff(br) <= 0):
            raise ValueError(f"breaks must be at least two increasing finite times, got {self.breaks!r}")
        if c.ndim != 3 or c.shape[0] != br.size - 1 or c.shape[1] == 0 or c.shape[2] == 0:
            raise ValueError(
                f"coeffs must have shape (pieces, degree + 1, dim) = ({br.size - 1}, ., .), got {np.shape(self.coeffs)}"
            )
        if not np.all(np.isfinite(c)):
            raise ValueError("coeffs must be finite")
        set_ = object.__setattr__
        set_(self, "breaks", _readonly(br))
        set_(self, "coeffs", _readonly(c))
        set_(self, "t0", float(br[0]))
        set_(self, "tf", float(br[-1]))
        set_(self, "names", _check_names(self.names, c.shape[2]))
        set_(self, "hold", bool(self.hold))
        set_(self, "continuity", self._continuity())

    @property
    def dim(self) -> int:
        return int(self.coeffs.shape[2])

    @property
    def pieces(self) -> int:
        return int(self.coeffs.shape[0])

    @property
    def degree(self) -> int:
        return int(self.coeffs.shape[1] - 1)

    def piece_polynomial(self, j: int) -> tuple[float, float, np.ndarray]:
        """Piece ``j`` as ``(centre, half_width, coefficients (degree + 1, dim))``."""
        a, b = float(self.breaks[j]), float(self.breaks[j + 1])
        return 0.5 * (a + b), 0.5 * (b - a), np.asarray(self.coeffs[j])

    @functools.cached_property
    def _derivative_coeffs(self) -> tuple[np.ndarray, ...]:
        # per order k: (pieces, degree + 1 - k, dim) coefficients of d^k z / dσ^k, scaled by half_j^-k
        hw = 0.5 * np.diff(self.breaks)
        out, c = [], np.asarray(self.coeffs)
        for k in range(self.degree + 1):
            out.append(c * hw[:, None, None] ** (-k))
            c = npoly.polyder(c, 1, axis=1) if c.shape[1] > 1 else np.zeros_like(c[:, :1])
        return tuple(out)

    def _eval(self, t, order):
        br = self.breaks
        j = np.clip(np.searchsorted(br, t, side="right") - 1, 0, self.pieces - 1)
        sig = (t - 0.5 * (br[j] + br[j + 1])) / (0.5 * (br[j + 1] - br[j]))
        out = np.zeros((t.size, order + 1, self.dim))
        dc = self._derivative_coeffs
        for k in range(min(order, self.degree) + 1):
            c = dc[k][j]  # (N, terms, dim)
            acc = c[:, -1, :].copy()
            for i in range(c.shape[1] - 2, -1, -1):  # Horner
                acc = acc * sig[:, None] + c[:, i, :]
            out[:, k, :] = acc
        return out

    def _continuity(self) -> int:
        # the highest derivative order equal (to 1e-9 relative) on both sides of every break
        if self.pieces == 1:
            return self.degree
        inner = self.breaks[1:-1]
        scale = 1.0 + float(np.max(np.abs(self.coeffs)))
        for k in range(self.degree + 1):
            left = np.empty((inner.size, self.dim))
            right = np.empty((inner.size, self.dim))
            for i in range(inner.size):
                for side, j, s in ((left, i, 1.0), (right, i + 1, -1.0)):
                    tc, hw, c = self.piece_polynomial(j)
                    ck = npoly.polyder(c, k, axis=0) if k else c
                    side[i] = npoly.polyval(s, ck, tensor=True) * hw ** (-k)
            hwmin = float(np.min(np.diff(self.breaks))) / 2
            if not np.allclose(left, right, rtol=1e-9, atol=1e-9 * scale * max(1.0, hwmin ** (-k))):
                return k - 1
        return self.degree


def bezier_to_power(points: np.ndarray) -> np.ndarray:
    """Power-basis coefficients in σ ∈ [−1, 1] of the Bézier curve with these control points.

    ``points`` has shape ``(degree + 1, dim)``; the curve is
    ``Σ_k C(d, k) s^k (1 − s)^(d−k) P_k`` with ``s = (σ + 1)/2``.
    """
    from math import comb

    P = np.asarray(points, dtype=float)
    d = P.shape[0] - 1
    # Bernstein polynomial k in s, as a power series in σ: s = (1 + σ)/2, 1 − s = (1 − σ)/2
    out = np.zeros_like(P)
    s = np.array([0.5, 0.5])
    one_minus = np.array([0.5, -0.5])
    for k in range(d + 1):
        b = np.array([float(comb(d, k))])
        b = npoly.polymul(b, npoly.polypow(s, k))
        b = npoly.polymul(b, npoly.polypow(one_minus, d - k))
        out[: b.size] += b[:, None] * P[k]
    return out
