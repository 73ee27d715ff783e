"""Path constraints g(t, x, w) ≤ 0 on the concrete state and input: bounds, tilt, your own."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..linearization import Linearization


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
