"""Checking a plan on the concrete system: :func:`check_plan` and its :class:`PlanReport`."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .._frozen import FrozenMap
from ..linearization import Linearization
from .chains import _fixed_specs, _plan_xi_u, _planned_columns, _state_vector
from .constraints import Constraint, _bind_all
from .cost import _smoothness_cost
from .errors import InversionError
from .inverse import FlatInverse, _input_terms, flat_inverse
from .plans import Plan, PolynomialPlan, _readonly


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
        w = self.worst
        margin = "no constraint" if w != w else (f"a margin of {-w:.4g}" if w <= 0 else f"violated by {w:.4g}")
        lines = [
            f"feasible: {self.feasible} (tolerance {self.tolerance:g}); worst constraint "
            f"{self.worst_constraint or '-'}: g = {self.worst:.4g} at t = {self.worst_time:.4g} (g ≤ 0 where it is "
            f"met: {margin})",
            f"min singularity margin {self.min_singular_margin:.4g} at "
            f"t = {self.min_singular_margin_time:.4g}; grid of {self.grid.size} points",
        ]
        for lbl, v in self.constraint_max.items():
            lines.append(f"  {lbl}: max {v:.4g}")
        if self.message:
            lines.append(self.message)
        return "\n".join(lines)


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
    >>> from hierflat.planning import bounds_constraint, straight_line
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
