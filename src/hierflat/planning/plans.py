"""Plans of the abstract system ż = v: the :class:`Plan` interface, straight lines and polynomials in σ.

Also the argument checks shared by the planners (intervals, vectors, names).
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as npoly

from .._frozen import ReadOnlyArrays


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


def values_at(fn, ts: np.ndarray, dim: int, what: str = "plan.z") -> np.ndarray:
    """A plan's ``z`` or ``v`` (``fn``) at the 1-D times ``ts``, shape ``(len(ts), dim)``.

    One vectorized call when the plan returns the documented ``t.shape + (dim,)``
    (or ``(len(ts),)`` for ``dim`` 1); otherwise one call per time, each of which
    must return ``dim`` values.  A vectorized answer of another shape (for example
    ``(dim, len(ts))``, the components first) is never reshaped into place.
    """
    ts = np.asarray(ts, dtype=float)
    N = ts.size
    try:
        out = np.asarray(fn(ts), dtype=float)
    except (TypeError, ValueError):  # a plan evaluated at one time only
        out = None
    if out is not None:
        if dim == 1 and out.shape == (N,):
            return out.reshape(N, 1)
        if out.shape == (N, dim):
            if N != dim or N < 2:
                return out
            # as many times as components: (dim, N) has the same shape; one time tells them apart
            first = np.asarray(fn(float(ts[0])), dtype=float).ravel()
            if first.size == dim and np.array_equal(out[0], first, equal_nan=True):
                return out
    rows = []
    for t in ts:
        row = np.asarray(fn(float(t)), dtype=float)
        if row.size != dim:
            raise ValueError(
                f"{what}(t) returned {row.size} values at t = {float(t):g} for a plan of dimension {dim}: "
                f"return shape ({dim},) for a scalar t (and t.shape + ({dim},) for an array t)"
            )
        rows.append(row.reshape(dim))
    return np.array(rows).reshape(N, dim)


class Plan(ReadOnlyArrays, abc.ABC):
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
