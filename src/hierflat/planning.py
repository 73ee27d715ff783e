"""Planners for the abstract system Σ2: ż = v, η = z (paper Section III-B, eq. 11).

By Theorem 3 the abstraction of a feedback-linearized system is one integrator
per flat output, so a *plan* is a trajectory z(t) of (some of) the flat outputs
together with v(t) = ż(t).  Section III-B reduces steering x(t0) → x(tf) to
finding such a trajectory; the last paragraph of Section III adds that input
constraints and the singularities of b(x) are handled by optimizing the
trajectory in flat space.  This module offers three planners, from simplest to
most careful:

* :func:`straight_line` — the paper's choice (Section IV): v constant, so only
  z(t0) = Πξ(t0) and z(tf) = Πξ(tf) are met.
* :func:`polynomial` / :func:`polynomial_from_states` — the lowest-degree
  polynomial per flat output that meets derivative boundary conditions at both
  ends, so that the whole ξ(t0) = T(x0), ξ(tf) = T(xf) is honoured.
* :func:`constrained` — polynomials with extra free coefficients, minimising a
  smoothness cost subject to path constraints on the *concrete* state and input
  (thrust range, tilt limit, ...) and a margin from the singular set of b(x),
  checked on a time grid.

Every plan is a frozen :class:`Plan` with ``z(t)``, ``v(t)`` and
``derivatives(t, order)``.  :func:`check_plan` evaluates any plan (the straight
line included) against the same constraints, recovering the concrete state
x = T⁻¹(ξ) with :class:`FlatInverse` (Newton on T(x) − ξ with the symbolic
Jacobian, continued along the time grid).
"""

from __future__ import annotations

import abc
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp
from numpy.polynomial import Legendre, Polynomial
from numpy.polynomial import polynomial as npoly
from scipy import optimize

from ._frozen import FrozenMap
from .codegen import CompiledFunction, compile_exprs
from .linearization import Linearization

__all__ = [
    "Plan",
    "StraightLinePlan",
    "PolynomialPlan",
    "ConstrainedPlan",
    "PlanReport",
    "Constraint",
    "BoundsConstraint",
    "TiltConstraint",
    "FlatInverse",
    "InfeasiblePlanError",
    "InversionError",
    "straight_line",
    "polynomial",
    "polynomial_from_states",
    "constrained",
    "check_plan",
    "bounds_constraint",
    "tilt_constraint",
    "singularity_margin",
    "flat_inverse",
]


# --------------------------------------------------------------------------- errors
class InfeasiblePlanError(ValueError):
    """No plan satisfying the constraints was found (see :func:`constrained`).

    Attributes
    ----------
    report : PlanReport or None
        Evaluation of the best plan the optimizer reached (or of the
        unconstrained starting plan when the request was refused before
        optimizing), so the caller can see which constraint failed, where.
    """

    def __init__(self, message: str, *, report: PlanReport | None = None):
        super().__init__(message)
        self.report = report


class InversionError(ArithmeticError):
    """x = T⁻¹(ξ) could not be computed (Newton did not converge).

    Usually the guess is too far from a solution, or ξ is near the image of the
    singular set of b(x), where ∂T/∂x is singular and Newton stalls (for the
    quadrotor: zero thrust).
    """


# --------------------------------------------------------------------------- helpers
def _readonly(a, dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)  # copy: the caller's array stays theirs
    arr.setflags(write=False)
    return arr


def _finite_vector(a, what: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a vector of numbers, got {a!r}") from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{what} must be a non-empty 1-d vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr.tolist()}")
    return arr


def _check_interval(t0, tf) -> tuple[float, float]:
    try:
        t0f, tff = float(t0), float(tf)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"t0 and tf must be numbers, got t0={t0!r}, tf={tf!r}") from exc
    if not (math.isfinite(t0f) and math.isfinite(tff)):
        raise ValueError(f"t0 and tf must be finite, got t0={t0f}, tf={tff}")
    if not tff > t0f:
        raise ValueError(f"the plan needs tf > t0, got t0={t0f:g}, tf={tff:g}; swap them or lengthen the interval")
    return t0f, tff


def _check_names(names, dim: int) -> tuple[str, ...] | None:
    if names is None:
        return None
    if isinstance(names, str):
        names = (names,)
    names = tuple(str(n) for n in names)
    if len(names) != dim:
        raise ValueError(f"names has {len(names)} entries for a plan of dimension {dim}: give one name per component")
    if len(set(names)) != len(names):
        raise ValueError(f"names must be distinct, got {names}")
    return names


# --------------------------------------------------------------------------- plans
class Plan(abc.ABC):
    """A trajectory z(t) of the abstract system ż = v (Section III-B, eq. 11).

    The abstract state z is the vector of planned flat outputs (η = z), so a
    plan of dimension ``dim`` gives, for ``t`` in ``[t0, tf]``:

    * ``z(t)`` — shape ``(dim,)`` for scalar ``t``, ``t.shape + (dim,)`` for an
      array;
    * ``v(t)`` — the abstract input v = ż, same shapes;
    * ``derivatives(t, order)`` — z and its derivatives up to ``order``:
      shape ``(order + 1, dim)`` for scalar ``t`` and ``t.shape + (order + 1,
      dim)`` for an array (time axes first; row ``k`` is z^(k)).

    Times outside ``[t0, tf]`` (beyond a relative tolerance of 1e-9) raise
    ``ValueError``, unless the plan was built with ``hold=True``: then after
    ``tf`` it holds z(tf) with all derivatives zero (a derivative jump at tf
    when v(tf) ≠ 0).  Times before ``t0`` always raise.

    Attributes
    ----------
    t0, tf : float
    dim : int
    names : tuple of str or None
        The flat outputs the components stand for (for example
        ``("x", "y", "z")``), used to match a plan with a linearization.
    hold : bool
    """

    t0: float
    tf: float
    names: tuple[str, ...] | None
    hold: bool

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Number of components of z (the number of planned flat outputs)."""

    @abc.abstractmethod
    def _eval(self, t: np.ndarray, order: int) -> np.ndarray:
        """Derivatives 0..order at times ``t`` (1-d, inside [t0, tf]): shape (N, order+1, dim)."""

    # ---------------------------------------------------------------- public
    def derivatives(self, t, order: int) -> np.ndarray:
        """z(t) and its time derivatives up to ``order``.

        Parameters
        ----------
        t : float or array_like
            Time(s) in ``[t0, tf]`` (or after ``tf`` when ``hold=True``).
        order : int
            Highest derivative wanted (0 gives z only).

        Returns
        -------
        numpy.ndarray
            Shape ``(order + 1, dim)`` for scalar ``t``, else
            ``t.shape + (order + 1, dim)``; entry ``[..., k, i]`` is
            d^k z_i / dt^k.
        """
        if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
            raise ValueError(f"order must be an integer >= 0, got {order!r}")
        order = int(order)
        tt = self._times(t)
        flat = tt.reshape(-1)
        out = np.zeros((flat.size, order + 1, self.dim))
        after = flat > self.tf
        inside = ~after
        if np.any(inside):
            out[inside] = self._eval(flat[inside], order)
        if np.any(after):  # only reachable with hold=True
            out[after, 0, :] = self._eval(np.array([self.tf]), 0)[0, 0]
        return out.reshape(tt.shape + (order + 1, self.dim))

    def z(self, t) -> np.ndarray:
        """The abstract state z(t) = η(t): shape ``(dim,)`` or ``t.shape + (dim,)``."""
        return self.derivatives(t, 0)[..., 0, :]

    def v(self, t) -> np.ndarray:
        """The abstract input v(t) = ż(t): shape ``(dim,)`` or ``t.shape + (dim,)``."""
        return self.derivatives(t, 1)[..., 1, :]

    def covers(self, t_span) -> bool:
        """Whether every time in ``t_span`` (e.g. ``(t_start, t_end)``) can be evaluated."""
        t = np.asarray(t_span, dtype=float)
        tol = self._tol
        lo_ok = bool(np.all(t >= self.t0 - tol))
        hi_ok = self.hold or bool(np.all(t <= self.tf + tol))
        return lo_ok and hi_ok

    # ---------------------------------------------------------------- internals
    @property
    def _tol(self) -> float:
        return 1e-9 * max(1.0, self.tf - self.t0, abs(self.t0), abs(self.tf))

    def _times(self, t) -> np.ndarray:
        try:
            tt = np.asarray(t, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"t must be a number or an array of numbers, got {t!r}") from exc
        if not np.all(np.isfinite(tt)):
            raise ValueError("t must be finite")
        tol = self._tol
        lo, hi = float(np.min(tt)) if tt.size else self.t0, float(np.max(tt)) if tt.size else self.t0
        if lo < self.t0 - tol or (not self.hold and hi > self.tf + tol):
            bad = lo if lo < self.t0 - tol else hi
            fix = (
                "extend the plan (an earlier t0)"
                if bad < self.t0
                else ("extend the plan (a later tf, or hold=True to keep z(tf) with v = 0 after tf)")
            )
            raise ValueError(
                f"{type(self).__name__} is defined on [t0, tf] = [{self.t0:g}, {self.tf:g}]; t = {bad:g} is "
                f"outside it. To fix: {fix}, or shorten t_span to lie inside [{self.t0:g}, {self.tf:g}]."
            )
        return np.clip(tt, self.t0, self.tf if not self.hold else np.inf)


@dataclass(frozen=True, eq=False)
class StraightLinePlan(Plan):
    """z(t) = z0 + (t − t0) v with constant v = (zf − z0)/(tf − t0) (Section IV).

    Build it with :func:`straight_line`.  All derivatives of order ≥ 2 are
    zero, so the plan meets only z(t0) and z(tf): the other components of
    ξ(t0) = T(x0) (velocities, accelerations, ...) are generally not matched
    (see :func:`check_plan`).

    Attributes
    ----------
    t0, tf : float
    z0, zf : numpy.ndarray, read-only, shape (dim,)
    names : tuple of str or None
    hold : bool
    """

    t0: float
    tf: float
    z0: np.ndarray
    zf: np.ndarray
    names: tuple[str, ...] | None = None
    hold: bool = False

    def __post_init__(self):
        t0, tf = _check_interval(self.t0, self.tf)
        z0 = _finite_vector(self.z0, "z0")
        zf = _finite_vector(self.zf, "zf")
        if z0.shape != zf.shape:
            raise ValueError(f"z0 and zf must have the same length, got {z0.size} and {zf.size}")
        set_ = object.__setattr__
        set_(self, "t0", t0)
        set_(self, "tf", tf)
        set_(self, "z0", _readonly(z0))
        set_(self, "zf", _readonly(zf))
        set_(self, "names", _check_names(self.names, z0.size))
        set_(self, "hold", bool(self.hold))

    @property
    def dim(self) -> int:
        return int(self.z0.size)

    @property
    def velocity(self) -> np.ndarray:
        """The constant abstract input v = (zf − z0)/(tf − t0)."""
        return (self.zf - self.z0) / (self.tf - self.t0)

    def _eval(self, t, order):
        out = np.zeros((t.size, order + 1, self.dim))
        vel = self.velocity
        out[:, 0, :] = self.z0 + (t - self.t0)[:, None] * vel
        if order >= 1:
            out[:, 1, :] = vel
        return out


@dataclass(frozen=True, eq=False)
class PolynomialPlan(Plan):
    """Per-component polynomial z_i(t) = Σ_k coeffs[k, i] σ^k, σ = (2t − t0 − tf)/(tf − t0).

    Coefficients are in the centred normalized time σ ∈ [−1, 1] (well
    conditioned for any interval; a basis on [0, 1] loses about two more
    digits at the far end); derivatives of every order are exact (polynomial
    differentiation, d/dt = 2 (tf − t0)⁻¹ d/dσ).  Built by :func:`polynomial`,
    :func:`polynomial_from_states` and :func:`constrained`.

    Attributes
    ----------
    t0, tf : float
    coeffs : numpy.ndarray, read-only, shape (degree + 1, dim)
        Power-basis coefficients in σ, lowest degree first.
    names : tuple of str or None
    hold : bool
    """

    t0: float
    tf: float
    coeffs: np.ndarray
    names: tuple[str, ...] | None = None
    hold: bool = False

    def __post_init__(self):
        t0, tf = _check_interval(self.t0, self.tf)
        c = np.array(self.coeffs, dtype=float)
        if c.ndim == 1:
            c = c[:, None]
        if c.ndim != 2 or c.shape[0] == 0 or c.shape[1] == 0:
            raise ValueError(f"coeffs must have shape (degree + 1, dim), got {np.shape(self.coeffs)}")
        if not np.all(np.isfinite(c)):
            raise ValueError("coeffs must be finite")
        set_ = object.__setattr__
        set_(self, "t0", t0)
        set_(self, "tf", tf)
        set_(self, "coeffs", _readonly(c))
        set_(self, "names", _check_names(self.names, c.shape[1]))
        set_(self, "hold", bool(self.hold))

    @property
    def dim(self) -> int:
        return int(self.coeffs.shape[1])

    @property
    def degree(self) -> int:
        """Length of the coefficient axis minus one (an upper bound on each component's degree)."""
        return int(self.coeffs.shape[0] - 1)

    def _eval(self, t, order):
        half = 0.5 * (self.tf - self.t0)
        sigma = (t - self.t0) / half - 1.0
        out = np.zeros((t.size, order + 1, self.dim))
        c = np.asarray(self.coeffs)
        for k in range(order + 1):
            if k > self.degree:
                break
            ck = npoly.polyder(c, k, axis=0) if k else c
            out[:, k, :] = npoly.polyval(sigma, ck, tensor=True).T * half ** (-k)
        return out


# --------------------------------------------------------------------------- straight line
def straight_line(z0, zf, t0: float, tf: float, *, names=None, hold: bool = False) -> StraightLinePlan:
    """The paper's plan: a straight line z(t0) = z0 → z(tf) = zf with constant v (Section IV).

    Parameters
    ----------
    z0, zf : array_like, shape (dim,)
        Start and end of the abstract state (z = Πξ, the flat outputs).
    t0, tf : float
        Interval, ``tf > t0``.
    names : sequence of str, optional
        Flat-output names of the components (e.g. ``("x", "y", "z")``).
    hold : bool
        Hold zf with v = 0 after tf (default False: evaluating after tf raises).

    Returns
    -------
    StraightLinePlan

    Examples
    --------
    >>> plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)
    >>> plan.v(3.0).tolist()
    [0.2, 0.25, 0.25]
    """
    return StraightLinePlan(t0=t0, tf=tf, z0=z0, zf=zf, names=names, hold=hold)


# --------------------------------------------------------------------------- polynomials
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


# --------------------------------------------------------------------------- chains of a linearization
def _resolve_outputs(lin: Linearization, outputs) -> tuple[int, ...]:
    names = tuple(lin.system.output_names)
    if outputs is None:
        return tuple(range(len(names)))
    if isinstance(outputs, (str, int, np.integer)):
        outputs = (outputs,)
    idx = []
    for o in outputs:
        if isinstance(o, (int, np.integer)) and not isinstance(o, bool):
            if not 0 <= int(o) < len(names):
                raise ValueError(f"output index {o} out of range: the flat outputs are {list(names)}")
            idx.append(int(o))
        elif str(o) in names:
            idx.append(names.index(str(o)))
        else:
            raise ValueError(f"{o!r} is not a flat output of {lin.system.name}; the flat outputs are {list(names)}")
    if len(set(idx)) != len(idx):
        raise ValueError(f"outputs lists a flat output twice: {list(outputs)}")
    if not idx:
        raise ValueError("outputs is empty: plan at least one flat output")
    return tuple(idx)


def _offsets(lin: Linearization) -> tuple[int, ...]:
    return tuple(int(v) for v in np.concatenate([[0], np.cumsum(lin.relative_degrees)[:-1]]))


def _state_vector(lin: Linearization, x, what: str) -> np.ndarray:
    x = _finite_vector(x, what)
    n = lin.n
    if x.size != n:
        names = list(lin.extended_system.state_names)
        raise ValueError(
            f"{what} must have the {n} components of the extended state {names} "
            f"(compensator states of the prolongation appended), got {x.size}"
        )
    return x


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


# --------------------------------------------------------------------------- T^-1
@dataclass(frozen=True, eq=False)
class FlatInverse:
    """Numeric inverse x = T⁻¹(ξ) of the diffeomorphism of eq. (9).

    Newton's method on T(x) − ξ with the Jacobian ∂T/∂x derived symbolically
    once and compiled (no finite differences), with step halving when the
    residual does not decrease.  T is only locally invertible (angles,
    the sign of the thrust, ...), so a guess selects the branch:
    :meth:`solve` starts every point from its own guess, :meth:`along`
    continues along a path of ξ from a known state (the branch connected to
    it), subdividing steps where Newton struggles.  Build it with
    :func:`flat_inverse`.

    Attributes
    ----------
    linearization : Linearization
    tol : float
        Convergence test: max |T(x) − ξ| ≤ tol · (1 + max |ξ|).
    max_iter : int
        Newton iterations per solve.
    jacobian : CompiledFunction
        ∂T/∂x, shape (n, n), batched over leading axes.
    """

    linearization: Linearization
    tol: float
    max_iter: int
    jacobian: CompiledFunction = field(repr=False)

    def solve(self, xi, guess) -> np.ndarray:
        """x with T(x) = ξ, started from ``guess``; ``xi`` and ``guess`` broadcast over leading axes.

        Raises
        ------
        InversionError
            If some point does not converge; the message gives how many and
            suggests a better guess or :meth:`along`.
        """
        x, ok = self._newton(xi, guess)
        if not np.all(ok):
            bad = int(np.size(ok) - np.count_nonzero(ok))
            raise InversionError(
                f"x = T^-1(xi) did not converge at {bad} of {np.size(ok)} point(s) of "
                f"{self.linearization.system.name}: xi may be (near) the image of the singular set "
                f"({self.linearization.singular_condition}) or the guess may be on another branch. "
                f"Give a guess closer to the solution, or use FlatInverse.along from a known state."
            )
        return x

    def along(self, xi_path, x_start) -> np.ndarray:
        """Continue x = T⁻¹(ξ) along a path ``xi_path`` (shape (N, n)) from the state ``x_start``.

        Point k is started from point k − 1 (point 0 from ``x_start``, which
        need not satisfy T(x_start) = ξ_0 exactly); a step that fails is split
        into up to 64 sub-steps of the straight segment in ξ.

        Returns
        -------
        numpy.ndarray, shape (N, n)

        Raises
        ------
        InversionError
            Naming the first path index where the continuation failed.
        """
        xi_path = np.asarray(xi_path, dtype=float)
        n = self.linearization.n
        if xi_path.ndim != 2 or xi_path.shape[1] != n:
            raise ValueError(f"xi_path must have shape (N, {n}), got {xi_path.shape}")
        prev_x = np.asarray(x_start, dtype=float).reshape(n)
        prev_xi = self.linearization.T(prev_x)
        out = np.empty_like(xi_path)
        for k in range(xi_path.shape[0]):
            target = xi_path[k]
            x, ok = self._newton(target[None, :], prev_x[None, :])
            if ok[0]:
                prev_x, prev_xi = x[0], target
                out[k] = prev_x
                continue
            pieces = 2
            while pieces <= 64:
                xs, fine = prev_x, True
                for j in range(1, pieces + 1):
                    sub = prev_xi + (target - prev_xi) * (j / pieces)
                    xj, okj = self._newton(sub[None, :], xs[None, :])
                    if not okj[0]:
                        fine = False
                        break
                    xs = xj[0]
                if fine:
                    break
                pieces *= 2
            if not fine:
                raise InversionError(
                    f"x = T^-1(xi) could not be continued to path point {k} of {xi_path.shape[0]} for "
                    f"{self.linearization.system.name}: the path of xi reaches (the image of) the singular "
                    f"set ({self.linearization.singular_condition}). Change the plan (or its constraints) "
                    f"so that it stays away from that set."
                )
            prev_x, prev_xi = xs, target
            out[k] = prev_x
        return out

    # ---------------------------------------------------------------- Newton
    def _newton(self, xi, guess) -> tuple[np.ndarray, np.ndarray]:
        n = self.linearization.n
        xi = np.asarray(xi, dtype=float)
        guess = np.asarray(guess, dtype=float)
        if xi.shape[-1:] != (n,) or guess.shape[-1:] != (n,):
            raise ValueError(f"xi and guess must have length {n} on the last axis, got {xi.shape} and {guess.shape}")
        shape = np.broadcast_shapes(xi.shape, guess.shape)
        xi2 = np.broadcast_to(xi, shape).reshape(-1, n)
        x = np.array(np.broadcast_to(guess, shape).reshape(-1, n))
        T = self.linearization.kernels["T"]
        scale = 1.0 + np.max(np.abs(xi2), axis=1)
        with np.errstate(all="ignore"):
            res = T(x) - xi2
            err = np.max(np.abs(res), axis=1) / scale
            err[~np.isfinite(err)] = np.inf
            done = err <= self.tol
            for _ in range(self.max_iter):
                act = np.flatnonzero(~done)
                if act.size == 0:
                    break
                J = self.jacobian(x[act])
                try:
                    dx = np.linalg.solve(J, res[act][..., None])[..., 0]
                except np.linalg.LinAlgError:
                    dx = np.einsum("kij,kj->ki", np.linalg.pinv(J), res[act])
                lam = np.ones(act.size)
                xa, ea = x[act], err[act]
                accepted = np.zeros(act.size, dtype=bool)
                xn = xa.copy()
                rn = res[act].copy()
                en = ea.copy()
                for _halving in range(10):
                    todo = np.flatnonzero(~accepted)
                    if todo.size == 0:
                        break
                    cand = xa[todo] - lam[todo, None] * dx[todo]
                    rc = T(cand) - xi2[act[todo]]
                    ec = np.max(np.abs(rc), axis=1) / scale[act[todo]]
                    ec[~np.isfinite(ec)] = np.inf
                    good = ec < ea[todo]
                    sel = todo[good]
                    xn[sel], rn[sel], en[sel] = cand[good], rc[good], ec[good]
                    accepted[sel] = True
                    lam[todo[~good]] *= 0.5
                stuck = ~accepted
                x[act], res[act], err[act] = xn, rn, en
                done[act] = en <= self.tol
                if np.all(stuck):  # no point made progress: further iterations cannot help
                    break
        return x.reshape(shape), done.reshape(shape[:-1])


def flat_inverse(linearization: Linearization, *, tol: float = 1e-12, max_iter: int = 30) -> FlatInverse:
    """Build the numeric inverse x = T⁻¹(ξ) of eq. (9) for ``linearization``.

    The Jacobian ∂T/∂x is differentiated symbolically and compiled once (tens
    of milliseconds for the quadrotor); keep the object and pass it to
    :func:`constrained` / :func:`check_plan` to reuse it.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> inv = flat_inverse(lin)
    >>> x = inv.solve(lin.T(q.PAPER_X0), q.PAPER_X0 + 0.05)
    >>> bool(abs(x - q.PAPER_X0).max() < 1e-9)
    True
    """
    if not isinstance(linearization, Linearization):
        raise TypeError(f"flat_inverse needs a Linearization, got {type(linearization).__name__}")
    if not (0 < tol < 1e-3):
        raise ValueError(f"tol must be in (0, 1e-3), got {tol!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    ext = linearization.extended_system
    J = sp.ImmutableMatrix(linearization.T_expr.jacobian(sp.Matrix(ext.states)))
    fn = compile_exprs(J, [ext.states], name=f"{linearization.system.name}.dT_dx", subs=dict(ext.params))
    return FlatInverse(linearization=linearization, tol=float(tol), max_iter=int(max_iter), jacobian=fn)


# --------------------------------------------------------------------------- singularity margin
def _input_terms(lin: Linearization, x: np.ndarray):
    """(a, b, margin) at states x (..., n) from the raw kernel, without raising on the singular set."""
    m = lin.m
    mm = m * m
    vals = lin.kernels["input"](np.atleast_2d(x))
    det = vals[..., 0]
    D = vals[..., 1 : 1 + mm].reshape(vals.shape[:-1] + (m, m))
    adj = vals[..., 1 + mm : 1 + 2 * mm].reshape(vals.shape[:-1] + (m, m))
    adj_lfr = vals[..., 1 + 2 * mm :]
    with np.errstate(all="ignore"):
        scale = np.prod(np.linalg.norm(D, axis=-1), axis=-1)
        margin = np.where(scale > 0, np.abs(det) / scale, 0.0)
        b = adj / det[..., None, None]
        a = -adj_lfr / det[..., None]
    return a, b, margin


def singularity_margin(linearization: Linearization, x) -> np.ndarray | float:
    """Distance-like measure of x from the singular set of b(x): |det D(x)| / Π_i ‖D_i(x)‖ ∈ [0, 1].

    D is the decoupling matrix (b = D⁻¹, Section III).  The measure is 1 when
    the rows of D are orthogonal and 0 on the singular set; it is invariant to
    scaling each flat output, and it is the quantity that
    :meth:`Linearization.input_map` compares with ``singular_tol``.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> x = q.PAPER_X0.copy(); x[12] = 0.0   # zero thrust: singular
    >>> float(singularity_margin(lin, x))
    0.0
    """
    xa = np.asarray(x, dtype=float)
    if xa.shape[-1:] != (linearization.n,):
        raise ValueError(f"x must have length {linearization.n} on the last axis, got shape {xa.shape}")
    margin = _input_terms(linearization, xa)[2]
    return float(margin[0]) if xa.ndim == 1 else margin.reshape(xa.shape[:-1])


# --------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class Constraint:
    """A path constraint g(t, x, w) ≤ 0, checked at every grid time (Section III, last paragraph).

    Attributes
    ----------
    labels : tuple of str
        One label per column of g (for reports), e.g. ``("w1 >= 5", "w1 <= 15")``.
    function : callable
        ``function(t, x, w)`` with ``t`` shape (N,), extended states ``x``
        shape (N, n) and extended inputs ``w`` shape (N, m) (after
        prolongation: the quadrotor's ``w1_ddot, w2, w3, w4``), returning shape
        (N,) or (N, k); a value ≤ 0 means satisfied.  It must be vectorized.
    scale : float
        Typical size of g, used only to scale the optimization problem.
    """

    labels: tuple[str, ...]
    function: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
    scale: float = 1.0

    def __post_init__(self):
        labels = (self.labels,) if isinstance(self.labels, str) else tuple(str(s) for s in self.labels)
        if not labels:
            raise ValueError("a Constraint needs at least one label")
        if not callable(self.function):
            raise TypeError(f"Constraint.function must be callable (t, x, w) -> array, got {self.function!r}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"Constraint.scale must be positive, got {self.scale!r}")
        object.__setattr__(self, "labels", labels)

    def bind(self, linearization: Linearization) -> Constraint:
        """Return the constraint for ``linearization`` (a plain Constraint needs no binding)."""
        return self

    def __call__(self, t, x, w) -> np.ndarray:
        g = np.asarray(self.function(t, x, w), dtype=float)
        N = np.shape(t)[0]
        if g.ndim == 1:
            g = g[:, None]
        if g.shape != (N, len(self.labels)):
            raise ValueError(
                f"constraint {self.labels}: expected values of shape ({N},) or ({N}, {len(self.labels)}) "
                f"(one column per label), got {g.shape}; vectorize the function over the time axis"
            )
        return g


def _lookup(lin: Linearization, name: str) -> tuple[str, int]:
    ext = lin.extended_system
    if name in ext.state_names:
        return "x", ext.state_names.index(name)
    if name in ext.input_names:
        return "w", ext.input_names.index(name)
    raise ValueError(
        f"{name!r} is neither a state nor an input of {ext.name}: states are {list(ext.state_names)} "
        f"(prolonged inputs such as a thrust are states), inputs are {list(ext.input_names)}"
    )


@dataclass(frozen=True)
class BoundsConstraint:
    """lo ≤ v ≤ hi on a named state or input; made by :func:`bounds_constraint`, bound by name on use."""

    name: str
    lo: float | None
    hi: float | None

    def bind(self, lin: Linearization) -> Constraint:
        where, i = _lookup(lin, self.name)
        labels = []
        if self.lo is not None:
            labels.append(f"{self.name} >= {self.lo:g}")
        if self.hi is not None:
            labels.append(f"{self.name} <= {self.hi:g}")
        lo, hi = self.lo, self.hi

        def g(t, x, w):
            v = (x if where == "x" else w)[:, i]
            out = []
            if lo is not None:
                out.append(lo - v)
            if hi is not None:
                out.append(v - hi)
            return np.stack(out, axis=1)

        finite = [abs(b) for b in (lo, hi) if b is not None]
        span = (hi - lo) if (lo is not None and hi is not None) else max(finite + [1.0])
        return Constraint(labels=tuple(labels), function=g, scale=float(max(span, 1e-12)))


def bounds_constraint(name: str, lo: float | None = None, hi: float | None = None) -> BoundsConstraint:
    """Bounds lo ≤ v ≤ hi on one named state or input of the extended system.

    The name is resolved when the constraint is used with a linearization:
    first among the extended states (a prolonged input such as the
    quadrotor's thrust ``w1`` is a state), then among the extended inputs
    (``w1_ddot``, ``w2``, ...).

    Examples
    --------
    >>> thrust = bounds_constraint("w1", 0.5, 15.0)     # quadrotor thrust range
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a state or input name (str), got {name!r}")
    vals = []
    for what, b in (("lo", lo), ("hi", hi)):
        if b is not None:
            b = float(b)
            if not math.isfinite(b):
                raise ValueError(f"{what} must be finite or None, got {b}")
        vals.append(b)
    lo, hi = vals
    if lo is None and hi is None:
        raise ValueError("give at least one of lo, hi")
    if lo is not None and hi is not None and not lo < hi:
        raise ValueError(f"bounds for {name!r} need lo < hi, got lo={lo:g}, hi={hi:g}")
    return BoundsConstraint(name, lo, hi)


@dataclass(frozen=True)
class TiltConstraint:
    """arccos(cos θ cos ψ) ≤ max_angle; made by :func:`tilt_constraint`, bound by name on use."""

    max_angle: float
    pitch: str
    roll: str

    def bind(self, lin: Linearization) -> Constraint:
        ip = _lookup(lin, self.pitch)
        ir = _lookup(lin, self.roll)
        if ip[0] != "x" or ir[0] != "x":
            raise ValueError(f"tilt angles {self.pitch!r}, {self.roll!r} must be states")
        a = self.max_angle

        def g(t, x, w):
            c = np.cos(x[:, ip[1]]) * np.cos(x[:, ir[1]])
            tilt = np.arctan2(np.sqrt(np.maximum(1.0 - c * c, 0.0)), c)
            return tilt - a

        return Constraint(labels=(f"tilt <= {a:g} rad",), function=g, scale=float(a))


def tilt_constraint(max_angle: float, *, pitch: str = "theta", roll: str = "psi") -> TiltConstraint:
    """Tilt of the thrust axis below ``max_angle`` (radians): arccos(cos θ cos ψ) ≤ max_angle.

    For the quadrotor of eq. (13) the thrust direction has vertical component
    cos θ cos ψ (pitch θ, roll ψ, Fig. 3), so this bounds the angle between the
    thrust axis and the vertical, whatever the yaw.  Bound each angle
    separately with :func:`bounds_constraint` instead if wanted.

    Examples
    --------
    >>> tilt = tilt_constraint(0.3)
    """
    a = float(max_angle)
    if not (0 < a < math.pi):
        raise ValueError(f"max_angle must be in (0, pi) radians, got {max_angle!r}")
    return TiltConstraint(a, str(pitch), str(roll))


def _bind_all(lin: Linearization, constraints) -> tuple[Constraint, ...]:
    if constraints is None:
        return ()
    if callable(constraints) or hasattr(constraints, "bind"):
        constraints = (constraints,)
    out = []
    for c in constraints:
        if hasattr(c, "bind"):
            out.append(c.bind(lin))
        elif callable(c):
            out.append(Constraint(labels=(getattr(c, "__name__", "constraint"),), function=c))
        else:
            raise TypeError(
                f"constraints must be Constraint objects, bounds_constraint(...)/tilt_constraint(...) "
                f"helpers, or callables (t, x, w) -> array <= 0; got {c!r}"
            )
    return tuple(out)


# --------------------------------------------------------------------------- report
@dataclass(frozen=True, eq=False)
class PlanReport:
    """Evaluation of a plan on the concrete system along a time grid (Section III, last paragraph).

    The concrete state is x(t) = T⁻¹(ξ(t)), continued along the grid from
    ``x0``, and the input is w = a(x) + b(x) y^(r) (Section III), where ξ and
    y^(r) come from the plan (planned chains) and from ``fixed`` (the others).

    Attributes
    ----------
    feasible : bool
        All constraint values ≤ ``tolerance``, the singularity margin ≥ the
        requested one, and x recovered at every grid time.
    worst : float
        Largest constraint value (≤ 0 when satisfied; −inf without constraints).
    worst_constraint : str
        Its label ("" without constraints).
    worst_time : float
        Where it occurs (nan without constraints).
    constraint_max : Mapping[str, float]
        Largest value of each constraint column, by label.
    min_singular_margin : float
        Smallest :func:`singularity_margin` along the grid.
    min_singular_margin_time : float
    grid : numpy.ndarray, shape (N,)
    x, w : numpy.ndarray, shapes (N, n), (N, m)
        Concrete (extended) state and input along the grid.
    x_min, x_max : numpy.ndarray, shape (n,)
    w_min, w_max : numpy.ndarray, shape (m,)
    state_names, input_names : tuple of str
    boundary_error_t0, boundary_error_tf : numpy.ndarray or None, shape (n,)
        ξ_plan(t0) − T(x0) and ξ_plan(tf) − T(xf) (None when the state was not
        given).  Nonzero entries of a planned chain mean the plan cannot be
        followed exactly from x0: ξ is continuous under any bounded input u,
        so a jump in y^(k) at t0 needs an impulse in y^(r) (the straight line
        jumps in velocity and acceleration).
    tolerance : float
    cost : float or None
        Smoothness cost Σ_i ∫ (y_i^(r_i))² dt of the planned chains (when computed).
    iterations : int or None
        Optimizer iterations (constrained plans only).
    solve_time : float or None
        Wall-clock seconds of the optimization (constrained plans only).
    message : str
    """

    feasible: bool
    worst: float
    worst_constraint: str
    worst_time: float
    constraint_max: Mapping[str, float]
    min_singular_margin: float
    min_singular_margin_time: float
    grid: np.ndarray
    x: np.ndarray
    w: np.ndarray
    x_min: np.ndarray
    x_max: np.ndarray
    w_min: np.ndarray
    w_max: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    boundary_error_t0: np.ndarray | None
    boundary_error_tf: np.ndarray | None
    tolerance: float
    cost: float | None = None
    iterations: int | None = None
    solve_time: float | None = None
    message: str = ""

    def extrema(self) -> dict[str, tuple[float, float]]:
        """``{name: (min, max)}`` for every state and input along the grid."""
        out = {n: (float(lo), float(hi)) for n, lo, hi in zip(self.state_names, self.x_min, self.x_max, strict=True)}
        out.update(
            {n: (float(lo), float(hi)) for n, lo, hi in zip(self.input_names, self.w_min, self.w_max, strict=True)}
        )
        return out

    def summary(self) -> str:
        """A few lines for humans."""
        lines = [
            f"feasible: {self.feasible} (tolerance {self.tolerance:g}); worst constraint "
            f"{self.worst_constraint or '-'} = {self.worst:.4g} at t = {self.worst_time:.4g}",
            f"min singularity margin {self.min_singular_margin:.4g} at "
            f"t = {self.min_singular_margin_time:.4g}; grid of {self.grid.size} points",
        ]
        for lbl, v in self.constraint_max.items():
            lines.append(f"  {lbl}: max {v:.4g}")
        if self.message:
            lines.append(self.message)
        return "\n".join(lines)


# --------------------------------------------------------------------------- flat context
def _fixed_specs(lin: Linearization, planned: tuple[int, ...], fixed) -> dict[int, Any]:
    names = tuple(lin.system.output_names)
    spec: dict[int, Any] = {}
    for key, val in dict(fixed or {}).items():
        (i,) = _resolve_outputs(lin, (key,))
        if i in planned:
            raise ValueError(f"flat output {names[i]!r} is both planned and fixed; drop it from one of them")
        if isinstance(val, Plan):
            if val.dim != 1:
                raise ValueError(f"fixed[{names[i]!r}] must be a plan of dimension 1, got dimension {val.dim}")
            spec[i] = val
        else:
            try:
                v = float(val)
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"fixed[{names[i]!r}] must be a number (held constant, zero derivatives) or a Plan of "
                    f"dimension 1, got {val!r}"
                ) from exc
            if not math.isfinite(v):
                raise ValueError(f"fixed[{names[i]!r}] must be finite")
            spec[i] = v
    missing = [names[i] for i in range(len(names)) if i not in planned and i not in spec]
    if missing:
        example = ", ".join(f"{n!r}: 0.0" for n in missing)
        raise ValueError(
            f"flat output(s) {missing} are neither planned nor fixed; the concrete state needs every chain "
            f"of xi. Plan them (outputs=...) or fix them, e.g. fixed={{{example}}} (held at 0 with zero "
            f"derivatives, like the paper's yaw with its own tracking loop)."
        )
    return spec


def _fixed_xi_u(lin: Linearization, spec: Mapping[int, Any], t: np.ndarray):
    """Contributions of the fixed chains to ξ (N, n) and u (N, m)."""
    offs, rs = _offsets(lin), lin.relative_degrees
    xi = np.zeros((t.size, lin.n))
    u = np.zeros((t.size, lin.m))
    for i, val in spec.items():
        if isinstance(val, Plan):
            d = val.derivatives(t, rs[i])[:, :, 0]
            xi[:, offs[i] : offs[i] + rs[i]] = d[:, : rs[i]]
            u[:, i] = d[:, rs[i]]
        else:
            xi[:, offs[i]] = val
    return xi, u


def _planned_columns(lin: Linearization, plan: Plan, outputs) -> tuple[int, ...]:
    names = tuple(lin.system.output_names)
    if outputs is not None:
        idx = _resolve_outputs(lin, outputs)
    elif plan.names is not None:
        idx = _resolve_outputs(lin, plan.names)
    elif plan.dim == len(names):
        idx = tuple(range(len(names)))
    else:
        raise ValueError(
            f"the plan has dimension {plan.dim} and no names, and {lin.system.name} has {len(names)} flat "
            f"outputs {list(names)}: say which ones it plans with outputs=(...) (or give the plan names)"
        )
    if len(idx) != plan.dim:
        raise ValueError(
            f"the plan has dimension {plan.dim} but {len(idx)} outputs were named: {[names[i] for i in idx]}"
        )
    return idx


def _grid(grid, t0: float, tf: float) -> np.ndarray:
    if isinstance(grid, (int, np.integer)) and not isinstance(grid, bool):
        if grid < 2:
            raise ValueError(f"grid must be at least 2 points, got {grid}")
        return np.linspace(t0, tf, int(grid))
    g = np.asarray(grid, dtype=float)
    if g.ndim != 1 or g.size < 2 or not np.all(np.isfinite(g)) or not np.all(np.diff(g) > 0):
        raise ValueError("grid must be a number of points (int >= 2) or an increasing 1-d array of finite times")
    tol = 1e-9 * max(1.0, tf - t0, abs(t0), abs(tf))
    if g[0] < t0 - tol or g[-1] > tf + tol:
        raise ValueError(f"grid times must lie in [t0, tf] = [{t0:g}, {tf:g}], got [{g[0]:g}, {g[-1]:g}]")
    return np.clip(g, t0, tf)


def _evaluate(
    lin: Linearization,
    constraints: Sequence[Constraint],
    t: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
):
    """w along the grid, the constraint matrix G (N, K) and the singularity margin (N,)."""
    a, b, margin = _input_terms(lin, x)
    w = a + np.einsum("...ij,...j->...i", b, u)
    cols = [c(t, x, w) for c in constraints]
    G = np.concatenate(cols, axis=1) if cols else np.zeros((t.size, 0))
    return w, G, margin


def _make_report(
    lin: Linearization,
    constraints: Sequence[Constraint],
    t: np.ndarray,
    x: np.ndarray | None,
    u: np.ndarray,
    *,
    singular_margin: float,
    tolerance: float,
    err0,
    errf,
    cost=None,
    iterations=None,
    solve_time=None,
    message="",
) -> PlanReport:
    ext = lin.extended_system
    labels = [lbl for c in constraints for lbl in c.labels]
    if x is None:  # T^-1 failed: nothing to evaluate
        nan_x = np.full((t.size, lin.n), np.nan)
        nan_w = np.full((t.size, lin.m), np.nan)
        return PlanReport(
            feasible=False, worst=math.inf, worst_constraint="T^-1", worst_time=math.nan,
            constraint_max=FrozenMap({lbl: math.inf for lbl in labels}), min_singular_margin=0.0,
            min_singular_margin_time=math.nan, grid=_readonly(t), x=_readonly(nan_x), w=_readonly(nan_w),
            x_min=_readonly(np.full(lin.n, np.nan)), x_max=_readonly(np.full(lin.n, np.nan)),
            w_min=_readonly(np.full(lin.m, np.nan)), w_max=_readonly(np.full(lin.m, np.nan)),
            state_names=ext.state_names, input_names=ext.input_names,
            boundary_error_t0=None if err0 is None else _readonly(err0),
            boundary_error_tf=None if errf is None else _readonly(errf),
            tolerance=tolerance, cost=cost, iterations=iterations, solve_time=solve_time, message=message,
        )  # fmt: skip
    w, G, margin = _evaluate(lin, constraints, t, x, u)
    Gs = np.where(np.isfinite(G), G, np.inf)
    if Gs.size:
        k = int(np.argmax(Gs))
        i, j = np.unravel_index(k, Gs.shape)
        worst, worst_lbl, worst_t = float(Gs[i, j]), labels[j], float(t[i])
        cmax = {lbl: float(np.max(Gs[:, jj])) for jj, lbl in enumerate(labels)}
    else:
        worst, worst_lbl, worst_t, cmax = -math.inf, "", math.nan, {}
    margin = np.where(np.isfinite(margin), margin, 0.0)
    im = int(np.argmin(margin))
    feasible = bool(worst <= tolerance and margin[im] >= singular_margin and np.all(np.isfinite(w)))
    return PlanReport(
        feasible=feasible,
        worst=worst,
        worst_constraint=worst_lbl,
        worst_time=worst_t,
        constraint_max=FrozenMap(cmax),
        min_singular_margin=float(margin[im]),
        min_singular_margin_time=float(t[im]),
        grid=_readonly(t),
        x=_readonly(x),
        w=_readonly(w),
        x_min=_readonly(np.min(x, axis=0)),
        x_max=_readonly(np.max(x, axis=0)),
        w_min=_readonly(np.min(w, axis=0)),
        w_max=_readonly(np.max(w, axis=0)),
        state_names=ext.state_names,
        input_names=ext.input_names,
        boundary_error_t0=None if err0 is None else _readonly(err0),
        boundary_error_tf=None if errf is None else _readonly(errf),
        tolerance=float(tolerance),
        cost=cost,
        iterations=iterations,
        solve_time=solve_time,
        message=message,
    )


def _plan_xi_u(lin: Linearization, plan: Plan, idx, fixed_spec, t: np.ndarray):
    offs, rs = _offsets(lin), lin.relative_degrees
    xi, u = _fixed_xi_u(lin, fixed_spec, t)
    rmax = max(rs[i] for i in idx)
    d = plan.derivatives(t, rmax)  # (N, rmax+1, dim)
    for col, i in enumerate(idx):
        xi[:, offs[i] : offs[i] + rs[i]] = d[:, : rs[i], col]
        u[:, i] = d[:, rs[i], col]
    return xi, u


def check_plan(
    linearization: Linearization,
    plan: Plan,
    constraints=(),
    grid=201,
    *,
    x0,
    xf=None,
    outputs=None,
    fixed=None,
    singular_margin: float = 0.0,
    tolerance: float = 1e-6,
    inverse: FlatInverse | None = None,
) -> PlanReport:
    """Evaluate any plan against path constraints on the concrete system (Section III, last paragraph).

    Builds ξ(t) and u = y^(r)(t) from the plan (its chains) and ``fixed`` (the
    flat outputs it does not plan), recovers x(t) = T⁻¹(ξ(t)) continued along the
    grid from ``x0`` (:meth:`FlatInverse.along`), then w = a(x) + b(x) u.

    Parameters
    ----------
    linearization : Linearization
    plan : Plan
    constraints : sequence
        :class:`Constraint` objects, helpers such as :func:`bounds_constraint`
        and :func:`tilt_constraint`, or callables ``(t, x, w) -> array <= 0``.
    grid : int or array_like
        Number of uniform grid points on [t0, tf] (default 201), or the times.
    x0 : array_like, shape (n,)
        Extended start state: the starting guess of the continuation, and the
        reference for ``boundary_error_t0``.
    xf : array_like, optional
        Extended end state, for ``boundary_error_tf``.
    outputs : sequence of str or int, optional
        Which flat outputs the plan's components are (default: ``plan.names``,
        or all outputs when the dimensions agree).
    fixed : mapping, optional
        For each flat output not planned: a number (held, zero derivatives) or
        a one-dimensional :class:`Plan`.
    singular_margin : float
        Required :func:`singularity_margin` (default 0: only reported).
    tolerance : float
        Constraint values up to this count as satisfied.
    inverse : FlatInverse, optional
        Reuse an inverse built by :func:`flat_inverse`.

    Returns
    -------
    PlanReport
        ``x = None``-like (all-nan) trajectories and ``feasible=False`` when
        T⁻¹ cannot be continued along the plan (the message says where).

    Examples
    --------
    The paper's straight line jumps in ξ at t0 (velocities, accelerations):

    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> line = straight_line([1, 2, 3], [5, 7, 8], 0, 20, names=("x", "y", "z"))
    >>> rep = check_plan(lin, line, [bounds_constraint("w1", 0.5, 15)], 21,
    ...                  x0=q.PAPER_X0, xf=q.PAPER_XF, fixed={"phi": 0.0})
    >>> round(float(rep.boundary_error_t0[10]), 3)   # z'' of the plan minus z''(t0)
    8.815
    """
    if not isinstance(plan, Plan):
        raise TypeError(f"plan must be a hierflat.planning.Plan, got {type(plan).__name__}")
    lin = linearization
    idx = _planned_columns(lin, plan, outputs)
    fixed_spec = _fixed_specs(lin, idx, fixed)
    bound = _bind_all(lin, constraints)
    t = _grid(grid, plan.t0, plan.tf)
    x0v = _state_vector(lin, x0, "x0")
    xfv = None if xf is None else _state_vector(lin, xf, "xf")
    inv = inverse if inverse is not None else flat_inverse(lin)
    xi, u = _plan_xi_u(lin, plan, idx, fixed_spec, t)
    errf = None
    ends = np.array([plan.t0, plan.tf])
    xi_ends, _ = _plan_xi_u(lin, plan, idx, fixed_spec, ends)
    err0 = xi_ends[0] - lin.T(x0v)
    if xfv is not None:
        errf = xi_ends[1] - lin.T(xfv)
    try:
        x = inv.along(xi, x0v)
        msg = ""
    except InversionError as exc:
        x, msg = None, str(exc)
    cost = _smoothness_cost(plan, idx, lin.relative_degrees) if isinstance(plan, PolynomialPlan) else None
    return _make_report(
        lin, bound, t, x, u, singular_margin=float(singular_margin), tolerance=float(tolerance),
        err0=err0, errf=errf, cost=cost, message=msg,
    )  # fmt: skip


# --------------------------------------------------------------------------- constrained planning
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


def _free_basis(r: int, extra: int) -> np.ndarray:
    """Power coefficients (in σ) of (1 − σ²)^r P_j(σ), j < extra: zero BCs to order r − 1 at σ = ±1."""
    bump = Polynomial([1, 0, -1]) ** r
    cols = []
    for j in range(extra):
        pj = Legendre.basis(j).convert(kind=Polynomial)
        cols.append((bump * pj).coef)
    deg = 2 * r + extra - 1
    out = np.zeros((deg + 1, extra))
    for j, c in enumerate(cols):
        out[: c.size, j] = c
    return out


@dataclass(frozen=True, eq=False)
class ConstrainedPlan(PolynomialPlan):
    """A :class:`PolynomialPlan` found by :func:`constrained`, with its :class:`PlanReport`.

    Attributes
    ----------
    report : PlanReport
        The plan checked on the optimization grid (feasible by construction).
    fixed : Mapping[str, float or Plan]
        The flat outputs held outside the plan (e.g. the quadrotor's yaw).
    """

    report: PlanReport = field(kw_only=True, repr=False)
    fixed: Mapping[str, Any] = field(kw_only=True, default_factory=dict)

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "fixed", FrozenMap(self.fixed))


def _suggestions() -> str:
    return (
        "To relax: widen the violated bound, lengthen [t0, tf], allow more freedom (a larger degree), "
        "lower singular_margin, or change x0/xf; a coarser grid only hides violations between grid points."
    )


def constrained(
    linearization: Linearization,
    x0,
    xf,
    t0: float,
    tf: float,
    *,
    outputs=None,
    fixed=None,
    constraints=(),
    singular_margin: float = 1e-3,
    grid=101,
    degree: int | None = None,
    tolerance: float = 1e-6,
    max_iter: int = 100,
    inverse: FlatInverse | None = None,
    hold: bool = False,
) -> ConstrainedPlan:
    """Smoothest polynomial flat-output plan that keeps the concrete system within constraints.

    The last paragraph of Section III proposes to "optimize the output
    trajectory in flat space" to avoid the singularities of b(x) and respect
    input constraints; Section III-B gives the boundary conditions ξ(t0) =
    T(x0), ξ(tf) = T(xf).  Each planned flat output y_i (relative degree r_i) is
    a polynomial of degree ``degree`` ≥ 2 r_i − 1 that meets its derivatives
    0..r_i − 1 at both ends exactly; the remaining ``degree − 2 r_i + 1`` free
    coefficients minimise Σ_i ∫ (y_i^(r_i))² dt (for the quadrotor: snap) subject to,
    at every grid time,

    * each constraint g(t, x, w) ≤ 0, with x = T⁻¹(ξ) (Newton, continued from
      x0) and w = a(x) + b(x) y^(r);
    * :func:`singularity_margin` (x) ≥ ``singular_margin``.

    Solved with SLSQP from the unconstrained optimum (the plan of
    :func:`polynomial_from_states`), constraint gradients by forward
    differences with batched Newton.  Constraints are only enforced at the
    grid times: between them a smooth constraint can exceed its bound by about
    max|g''| h² / 8 (h the grid step); check on a finer grid with
    :func:`check_plan`.

    Parameters
    ----------
    linearization : Linearization
    x0, xf : array_like, shape (n,)
        Extended start and end states.
    t0, tf : float
    outputs : sequence of str or int, optional
        Flat outputs to plan (default all).
    fixed : mapping, optional
        Value (held, zero derivatives) or 1-d :class:`Plan` for each flat output
        not planned, e.g. ``{"phi": 0.0}`` for the quadrotor's yaw, which the
        paper tracks with its own PD loop.
    constraints : sequence
        :func:`bounds_constraint`, :func:`tilt_constraint`, :class:`Constraint`,
        or callables ``(t, x, w) -> array <= 0`` (vectorized over the grid).
    singular_margin : float
        Lower bound on the singularity margin along the plan (default 1e-3).
    grid : int or array_like
        Optimization grid (default 101 uniform points).
    degree : int, optional
        Polynomial degree of every planned chain (default 2 max(r) + 3, i.e.
        four free coefficients for the largest relative degree).
    tolerance : float
        Constraint values up to ``tolerance`` count as satisfied.
    max_iter : int
        SLSQP iterations.
    inverse : FlatInverse, optional
        Reuse an inverse from :func:`flat_inverse`.
    hold : bool
        Returned plan holds z(tf) after tf.

    Returns
    -------
    ConstrainedPlan
        With ``report`` (feasible, worst constraint, margins, extrema, cost,
        iterations, solve time).

    Raises
    ------
    InfeasiblePlanError
        If a constraint is violated at t0 or tf where the boundary states fix
        it (raised before optimizing), or no feasible plan was found; the
        message names the constraint, the time and what to relax, and
        ``exc.report`` holds the evaluation of the best plan found.

    Examples
    --------
    >>> from hierflat.linearization import feedback_linearize
    >>> from hierflat.models import quadrotor as q
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> plan = constrained(lin, q.PAPER_X0, q.PAPER_XF, 0, 20, outputs=("x", "y", "z"),
    ...                    fixed={"phi": 0.0}, grid=41,
    ...                    constraints=[bounds_constraint("w1", 0.5, 20), tilt_constraint(0.3)])
    >>> plan.report.feasible
    True
    """
    lin = linearization
    t0, tf = _check_interval(t0, tf)
    idx = _resolve_outputs(lin, outputs)
    fixed_spec = _fixed_specs(lin, idx, fixed)
    bound = _bind_all(lin, constraints)
    x0v = _state_vector(lin, x0, "x0")
    xfv = _state_vector(lin, xf, "xf")
    t = _grid(grid, t0, tf)
    rs = lin.relative_degrees
    rmax = max(rs[i] for i in idx)
    if degree is None:
        degree = 2 * rmax + 3
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)):
        raise ValueError(f"degree must be an integer, got {degree!r}")
    degree = int(degree)
    if degree < 2 * rmax - 1:
        raise ValueError(
            f"degree {degree} cannot meet the {2 * rmax} boundary conditions of a chain of relative degree "
            f"{rmax}; use degree >= {2 * rmax - 1} (more gives the optimizer freedom)"
        )
    if not (math.isfinite(singular_margin) and 0 <= singular_margin < 1):
        raise ValueError(f"singular_margin must be in [0, 1), got {singular_margin!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    inv = inverse if inverse is not None else flat_inverse(lin)
    duration = tf - t0
    names = tuple(lin.system.output_names[i] for i in idx)
    fixed_named = {lin.system.output_names[i]: v for i, v in fixed_spec.items()}

    # Particular solution (meets all BCs) and a basis of zero-BC perturbations per chain.
    base = polynomial_from_states(lin, x0v, xfv, t0, tf, outputs=idx)
    p0 = np.zeros((degree + 1, len(idx)))
    p0[: base.coeffs.shape[0]] = base.coeffs
    blocks = []  # (column, basis (degree+1, k))
    for col, i in enumerate(idx):
        extra = degree - 2 * rs[i] + 1
        if extra > 0:
            blocks.append((col, _free_basis(rs[i], extra)))
    nfree = sum(B.shape[1] for _, B in blocks)

    def coeffs_of(c: np.ndarray) -> np.ndarray:
        out = p0.copy()
        k = 0
        for col, B in blocks:
            out[:, col] += B @ c[k : k + B.shape[1]]
            k += B.shape[1]
        return out

    # ξ and u on the grid are affine in c: precompute the responses.
    def xi_u_of_coeffs(coeffs):
        plan = PolynomialPlan(t0=t0, tf=tf, coeffs=coeffs, names=names)
        return _plan_xi_u(lin, plan, idx, fixed_spec, t)

    xi_p, u_p = xi_u_of_coeffs(p0)
    xi_b = np.zeros((nfree, t.size, lin.n))
    u_b = np.zeros((nfree, t.size, lin.m))
    k = 0
    fixed_zero = {i: 0.0 for i in fixed_spec}
    for col, B in blocks:
        for j in range(B.shape[1]):
            cz = np.zeros((degree + 1, len(idx)))
            cz[:, col] = B[:, j]
            plan_j = PolynomialPlan(t0=t0, tf=tf, coeffs=cz, names=names)
            xi_j, u_j = _plan_xi_u(lin, plan_j, idx, fixed_zero, t)
            xi_b[k], u_b[k] = xi_j, u_j
            k += 1

    # Smoothness cost: exact quadratic form via Gauss–Legendre quadrature.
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
    cost_scale = max(c0, 1e-12)

    def cost(c):
        return float((c0 + 2 * gvec @ c + c @ H @ c) / cost_scale)

    def cost_grad(c):
        return (2 * gvec + 2 * H @ c) / cost_scale

    scales = np.concatenate([np.full(len(cn.labels), cn.scale) for cn in bound]) if bound else np.zeros(0)
    err0 = xi_p[0] - lin.T(x0v)
    errf = xi_p[-1] - lin.T(xfv)

    # State for warm starts (local to this call).
    try:
        x_start = inv.along(xi_p, x0v)
    except InversionError as exc:
        raise InfeasiblePlanError(
            f"the unconstrained plan from x0 to xf already crosses the singular set "
            f"({lin.singular_condition}), where x = T^-1(xi) is undefined: {exc}. Change x0/xf or [t0, tf].",
            report=_make_report(
                lin,
                bound,
                t,
                None,
                u_p,
                singular_margin=singular_margin,
                tolerance=tolerance,
                err0=err0,
                errf=errf,
                message=str(exc),
            ),
        ) from exc
    warm = {"x": x_start}
    BIG = 1e3

    def g_all(xg, u):
        w, G, margin = _evaluate(lin, bound, t, xg, u)
        # aim a little inside the feasible set so that the report (tolerance on raw values) agrees
        Gn = (G + 0.5 * tolerance) / scales if G.size else G
        sing = (singular_margin - margin)[:, None]
        out = np.concatenate([Gn, sing], axis=1)
        return np.where(np.isfinite(out), out, BIG)

    def state_at(c):
        xi = xi_p + np.tensordot(c, xi_b, axes=1)
        u = u_p + np.tensordot(c, u_b, axes=1)
        x, ok = inv._newton(xi, warm["x"])
        if not np.all(ok):
            try:
                x = inv.along(xi, x0v)
            except InversionError:
                return xi, u, None
        return xi, u, x

    cache: dict[str, Any] = {}

    def evaluate(c):
        key = c.tobytes()
        if cache.get("key") == key:
            return cache["val"]
        xi, u, x = state_at(c)
        if x is None:
            val = (np.full(t.size * (len(scales) + 1), BIG), np.zeros((t.size * (len(scales) + 1), nfree)))
            cache.update(key=key, val=val)
            return val
        warm["x"] = x
        G = g_all(x, u)
        # forward differences, all perturbations in one batched Newton
        h = 1e-6
        J = inv.jacobian(x)  # (N, n, n)
        dxi = xi_b * h  # (nfree, N, n)
        with np.errstate(all="ignore"):
            try:
                pred = np.linalg.solve(J[None], dxi[..., None])[..., 0]
            except np.linalg.LinAlgError:
                pred = np.zeros_like(dxi)
        xs, oks = inv._newton(xi[None] + dxi, x[None] + pred)
        jac = np.zeros((nfree,) + G.shape)
        for j in range(nfree):
            if np.all(oks[j]):
                jac[j] = (g_all(xs[j], u + h * u_b[j]) - G) / h
        val = (G.ravel(), jac.reshape(nfree, -1).T)
        cache.update(key=key, val=val)
        return val

    # Constraints that the boundary states fix (unchanged by any c) and violate: refuse early.
    if nfree:
        Gv, Jv = evaluate(np.zeros(nfree))
        K = len(scales) + 1
        G0, J0 = Gv.reshape(t.size, K), Jv.reshape(t.size, K, nfree)
        labels = [lbl for cn in bound for lbl in cn.labels] + [f"singularity margin >= {singular_margin:g}"]
        thr = np.concatenate([tolerance / scales, [0.0]]) if bound else np.array([0.0])
        for row, tname in ((0, "t0"), (t.size - 1, "tf")):
            for j in range(K):
                if G0[row, j] > thr[j] and np.max(np.abs(J0[row, j])) < 1e-9:
                    rep = _make_report(
                        lin,
                        bound,
                        t,
                        x_start,
                        u_p,
                        singular_margin=singular_margin,
                        tolerance=tolerance,
                        err0=err0,
                        errf=errf,
                    )
                    val = G0[row, j] * (scales[j] if j < len(scales) else 1.0)
                    state = "x0" if row == 0 else "xf"
                    if j == len(scales):
                        fix = (
                            f"{state} is (near) the singular set ({lin.singular_condition}); lower "
                            f"singular_margin below {singular_margin - val:.3g} or move {state} away from it."
                        )
                    else:
                        fix = f"Relax '{labels[j]}' so that {state} satisfies it, or change {state}."
                    raise InfeasiblePlanError(
                        f"constraint '{labels[j]}' is violated at {tname} = {t[row]:g} by {val:.4g}, and no "
                        f"plan can change that: the state there is fixed by {state} through "
                        f"xi = T({state}). {fix}",
                        report=rep,
                    )

    start = time.perf_counter()
    if nfree:
        res = optimize.minimize(
            cost,
            np.zeros(nfree),
            jac=cost_grad,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda c: -evaluate(c)[0], "jac": lambda c: -evaluate(c)[1]}],
            options={"maxiter": int(max_iter), "ftol": 1e-10},
        )
        c_opt, nit, msg = res.x, int(res.nit), str(res.message)
    else:
        c_opt, nit, msg = (
            np.zeros(0),
            0,
            "no free coefficients (degree = 2r - 1): the plan is fixed by the BCs",
        )
    elapsed = time.perf_counter() - start

    coeffs = coeffs_of(c_opt)
    plan_tmp = PolynomialPlan(t0=t0, tf=tf, coeffs=coeffs, names=names)
    xi, u = _plan_xi_u(lin, plan_tmp, idx, fixed_spec, t)
    try:
        x = inv.along(xi, x0v)
        inv_msg = ""
    except InversionError as exc:
        x, inv_msg = None, str(exc)
    report = _make_report(
        lin, bound, t, x, u, singular_margin=singular_margin, tolerance=tolerance,
        err0=err0, errf=errf, cost=_smoothness_cost(plan_tmp, idx, rs), iterations=nit,
        solve_time=elapsed, message=(msg + ("; " + inv_msg if inv_msg else "")),
    )  # fmt: skip
    if not report.feasible:
        where = (
            f"worst constraint '{report.worst_constraint}' = {report.worst:.4g} at t = {report.worst_time:g}"
            if report.worst > tolerance
            else f"singularity margin {report.min_singular_margin:.3g} < {singular_margin:g} at "
            f"t = {report.min_singular_margin_time:g}"
        )
        raise InfeasiblePlanError(
            f"no feasible plan found after {nit} SLSQP iterations ({msg}): {where}. {_suggestions()}",
            report=report,
        )
    return ConstrainedPlan(t0=t0, tf=tf, coeffs=coeffs, names=names, hold=hold, report=report, fixed=fixed_named)
