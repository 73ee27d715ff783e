"""Polynomial plans that meet derivative boundary conditions at both ends (two-point Hermite)."""

from __future__ import annotations

import math

import numpy as np

from ..linearization import Linearization
from .chains import _offsets, _resolve_outputs, _state_vector
from .plans import PolynomialPlan, _check_interval


def _hermite_coeffs(start: np.ndarray, end: np.ndarray, duration: float) -> np.ndarray:
    """Lowest-degree polynomial in σ ∈ [−1, 1] with given t-derivatives at both ends.

    ``start[k]`` = d^k y/dt^k at t0 (k = 0..k0), ``end[k]`` likewise at tf.
    Returns power coefficients in σ = (2t − t0 − tf)/(tf − t0), length k0 + k1 + 2
    (two-point Hermite interpolation; the system is always uniquely solvable).
    """
    half = 0.5 * duration
    size = start.size + end.size
    M = np.zeros((size, size))
    rhs = np.zeros(size)
    row = 0
    for sgn, bc in ((-1.0, start), (1.0, end)):
        for k in range(bc.size):  # d^k σ^i/dσ^k at σ = ±1 is i!/(i-k)! (±1)^(i-k)
            for i in range(k, size):
                M[row, i] = math.perm(i, k) * sgn ** (i - k)
            rhs[row] = bc[k] * half**k
            row += 1
    return np.linalg.solve(M, rhs)


def _as_bc(a, what: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be an array of numbers of shape (k + 1, dim), got {a!r}") from exc
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(
            f"{what} must have shape (k + 1, dim): row 0 the values, row k the k-th derivatives; "
            f"got shape {np.shape(a)}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr


def polynomial(start, end, t0: float, tf: float, *, names=None, hold: bool = False) -> PolynomialPlan:
    """Lowest-degree polynomial per component meeting derivative conditions at both ends (Section III-B).

    Section III-B plans in flat-output space a trajectory "that satisfies
    specific initial and terminal constraints"; with k0 + 1 conditions at t0 and
    k1 + 1 at tf the unique polynomial of degree k0 + k1 + 1 is returned (two-point
    Hermite interpolation).

    Parameters
    ----------
    start : array_like, shape (k0 + 1, dim) or (dim,)
        Row k holds d^k z/dt^k at t0 (row 0 the values). A 1-d array gives the
        values only.
    end : array_like, shape (k1 + 1, dim) or (dim,)
        The same at tf; k1 may differ from k0.
    t0, tf : float
        Interval, ``tf > t0``.
    names : sequence of str, optional
    hold : bool
        Hold z(tf) with v = 0 after tf (default False).

    Returns
    -------
    PolynomialPlan

    Examples
    --------
    Rest to rest in 2 s (a cubic):

    >>> plan = polynomial([[0.0], [0.0]], [[1.0], [0.0]], 0.0, 2.0)
    >>> plan.z(1.0).round(12).tolist(), plan.v(2.0).round(12).tolist()
    ([0.5], [0.0])
    """
    t0, tf = _check_interval(t0, tf)
    a = _as_bc(start, "start")
    b = _as_bc(end, "end")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"start and end must have the same number of components, got {a.shape[1]} and {b.shape[1]}")
    duration = tf - t0
    coeffs = np.stack([_hermite_coeffs(a[:, i], b[:, i], duration) for i in range(a.shape[1])], axis=1)
    return PolynomialPlan(t0=t0, tf=tf, coeffs=coeffs, names=names, hold=hold)


def polynomial_from_states(
    linearization: Linearization,
    x0,
    xf,
    t0: float,
    tf: float,
    outputs=None,
    *,
    hold: bool = False,
) -> PolynomialPlan:
    """Polynomial plan whose flat-output derivatives honour ξ(t0) = T(x0) and ξ(tf) = T(xf).

    Section III-B maps x(t0), x(tf) to ξ(t0), ξ(tf) through the diffeomorphism T;
    for each planned flat output y_i of relative degree r_i the derivatives
    0..r_i − 1 (the ξ block of that chain) are imposed at both ends, giving a
    polynomial of degree 2 r_i − 1.  The planned part of ξ along the plan then
    starts and ends exactly at T(x0), T(xf), not only z = Πξ.

    Parameters
    ----------
    linearization : Linearization
    x0, xf : array_like, shape (n,)
        Extended states (prolongation states appended, as the paper's 14-vector).
    t0, tf : float
    outputs : sequence of str or int, optional
        Flat outputs to plan, by name or index (default all).
    hold : bool

    Returns
    -------
    PolynomialPlan
        With ``names`` set to the planned outputs' names.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> plan = polynomial_from_states(lin, q.PAPER_X0, q.PAPER_XF, 0, 20, outputs=("x", "y", "z"))
    >>> plan.names, plan.degree
    (('x', 'y', 'z'), 7)
    """
    t0, tf = _check_interval(t0, tf)
    idx = _resolve_outputs(linearization, outputs)
    xi0 = linearization.T(_state_vector(linearization, x0, "x0"))
    xif = linearization.T(_state_vector(linearization, xf, "xf"))
    offs = _offsets(linearization)
    rs = linearization.relative_degrees
    cols = []
    for i in idx:
        sl = slice(offs[i], offs[i] + rs[i])
        cols.append(_hermite_coeffs(xi0[sl], xif[sl], tf - t0))
    deg = max(c.size for c in cols)
    coeffs = np.zeros((deg, len(idx)))
    for j, c in enumerate(cols):
        coeffs[: c.size, j] = c
    names = tuple(linearization.system.output_names[i] for i in idx)
    return PolynomialPlan(t0=t0, tf=tf, coeffs=coeffs, names=names, hold=hold)
