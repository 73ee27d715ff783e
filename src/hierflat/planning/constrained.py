"""Constrained planning (:func:`constrained`): the smoothest polynomial plan that keeps the concrete system
within path constraints and away from the singular set of b(x), found with SLSQP."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.polynomial import Legendre, Polynomial
from scipy import optimize

from .._frozen import FrozenMap
from ..linearization import Linearization
from .chains import _fixed_specs, _plan_xi_u, _resolve_outputs, _state_vector
from .check import PlanReport, _evaluate, _grid, _make_report
from .constraints import Constraint, _bind_all
from .cost import _quadratic_cost, _QuadraticCost, _smoothness_cost
from .errors import InfeasiblePlanError, InversionError
from .inverse import FlatInverse, flat_inverse
from .plans import PolynomialPlan, _check_interval
from .polynomials import polynomial_from_states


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
    >>> from hierflat.planning import bounds_constraint, tilt_constraint
    >>> lin = feedback_linearize(q.simplified_model(), prolong={"w1": 2})
    >>> plan = constrained(lin, q.PAPER_X0, q.PAPER_XF, 0, 20, outputs=("x", "y", "z"),
    ...                    fixed={"phi": 0.0}, grid=41,
    ...                    constraints=[bounds_constraint("w1", 0.5, 20), tilt_constraint(0.3)])
    >>> plan.report.feasible
    True
    """
    pb = _problem(
        linearization, x0, xf, t0, tf, outputs=outputs, fixed=fixed, constraints=constraints,
        singular_margin=singular_margin, grid=grid, degree=degree, tolerance=tolerance, max_iter=max_iter,
        inverse=inverse,
    )  # fmt: skip
    param = _parametrize(pb)
    responses = _affine_responses(pb, param)
    cost = _quadratic_cost(param.p0, param.blocks, pb.idx, pb.lin.relative_degrees, pb.tf - pb.t0, pb.degree)
    err0 = responses.xi_p[0] - pb.lin.T(pb.x0)
    errf = responses.xi_p[-1] - pb.lin.T(pb.xf)
    x_start = _start_states(pb, responses, err0, errf)
    evaluate = _GridConstraints(pb, responses, x_start)
    if param.nfree:
        _refuse_fixed_violations(pb, evaluate, param.nfree, x_start, responses.u_p, err0, errf)
    c_opt, nit, msg, elapsed = _optimize(cost, evaluate, param.nfree, pb.max_iter)
    return _final_plan(pb, param.coeffs_of(c_opt), nit, msg, elapsed, err0, errf, hold)


# --------------------------------------------------------------------------- the steps of constrained
_BIG = 1e3  # stands for a constraint value that could not be computed (x = T^-1(xi) failed, or not finite)


@dataclass(frozen=True, eq=False)
class _Problem:
    """The checked arguments of one call of :func:`constrained`."""

    lin: Linearization
    t0: float
    tf: float
    idx: tuple[int, ...]  # the planned flat outputs
    names: tuple[str, ...]  # their names
    fixed_spec: Mapping[int, Any]  # the other flat outputs: a value or a 1-d plan
    bound: tuple[Constraint, ...]
    scales: np.ndarray  # one typical size per constraint column
    x0: np.ndarray
    xf: np.ndarray
    t: np.ndarray  # the optimization grid
    degree: int
    singular_margin: float
    tolerance: float
    max_iter: int
    inv: FlatInverse


def _check_degree(degree, rmax: int) -> int:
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
    return degree


def _problem(
    lin: Linearization,
    x0,
    xf,
    t0,
    tf,
    *,
    outputs,
    fixed,
    constraints,
    singular_margin,
    grid,
    degree,
    tolerance,
    max_iter,
    inverse,
) -> _Problem:
    """Check and bind the arguments of :func:`constrained`, in its order (several bad ones: the first error)."""
    t0, tf = _check_interval(t0, tf)
    idx = _resolve_outputs(lin, outputs)
    fixed_spec = _fixed_specs(lin, idx, fixed)
    bound = _bind_all(lin, constraints)
    x0v = _state_vector(lin, x0, "x0")
    xfv = _state_vector(lin, xf, "xf")
    t = _grid(grid, t0, tf)
    rs = lin.relative_degrees
    degree = _check_degree(degree, max(rs[i] for i in idx))
    if not (math.isfinite(singular_margin) and 0 <= singular_margin < 1):
        raise ValueError(f"singular_margin must be in [0, 1), got {singular_margin!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
    inv = inverse if inverse is not None else flat_inverse(lin)
    names = tuple(lin.system.output_names[i] for i in idx)
    scales = np.concatenate([np.full(len(cn.labels), cn.scale) for cn in bound]) if bound else np.zeros(0)
    return _Problem(
        lin=lin, t0=t0, tf=tf, idx=idx, names=names, fixed_spec=fixed_spec, bound=bound, scales=scales,
        x0=x0v, xf=xfv, t=t, degree=degree, singular_margin=singular_margin, tolerance=tolerance,
        max_iter=max_iter, inv=inv,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Parametrization:
    """Coefficients p0 + Σ_blocks B c: a particular solution meeting all BCs plus zero-BC perturbations."""

    p0: np.ndarray  # (degree + 1, len(idx))
    blocks: tuple[tuple[int, np.ndarray], ...]  # (column, basis (degree + 1, k))

    @property
    def nfree(self) -> int:
        return sum(B.shape[1] for _, B in self.blocks)

    def coeffs_of(self, c: np.ndarray) -> np.ndarray:
        out = self.p0.copy()
        k = 0
        for col, B in self.blocks:
            out[:, col] += B @ c[k : k + B.shape[1]]
            k += B.shape[1]
        return out


def _parametrize(pb: _Problem) -> _Parametrization:
    """The particular solution (meets all BCs) and a basis of zero-BC perturbations per chain."""
    rs = pb.lin.relative_degrees
    base = polynomial_from_states(pb.lin, pb.x0, pb.xf, pb.t0, pb.tf, outputs=pb.idx)
    p0 = np.zeros((pb.degree + 1, len(pb.idx)))
    p0[: base.coeffs.shape[0]] = base.coeffs
    blocks = []
    for col, i in enumerate(pb.idx):
        extra = pb.degree - 2 * rs[i] + 1
        if extra > 0:
            blocks.append((col, _free_basis(rs[i], extra)))
    return _Parametrization(p0=p0, blocks=tuple(blocks))


@dataclass(frozen=True, eq=False)
class _Responses:
    """ξ and u on the grid are affine in c: ξ = xi_p + Σ_j c_j xi_b[j], u = u_p + Σ_j c_j u_b[j]."""

    xi_p: np.ndarray  # (N, n)
    u_p: np.ndarray  # (N, m)
    xi_b: np.ndarray  # (nfree, N, n)
    u_b: np.ndarray  # (nfree, N, m)


def _affine_responses(pb: _Problem, param: _Parametrization) -> _Responses:
    lin, t = pb.lin, pb.t
    plan = PolynomialPlan(t0=pb.t0, tf=pb.tf, coeffs=param.p0, names=pb.names)
    xi_p, u_p = _plan_xi_u(lin, plan, pb.idx, pb.fixed_spec, t)
    nfree = param.nfree
    xi_b = np.zeros((nfree, t.size, lin.n))
    u_b = np.zeros((nfree, t.size, lin.m))
    k = 0
    fixed_zero = {i: 0.0 for i in pb.fixed_spec}
    for col, B in param.blocks:
        for j in range(B.shape[1]):
            cz = np.zeros((pb.degree + 1, len(pb.idx)))
            cz[:, col] = B[:, j]
            plan_j = PolynomialPlan(t0=pb.t0, tf=pb.tf, coeffs=cz, names=pb.names)
            xi_j, u_j = _plan_xi_u(lin, plan_j, pb.idx, fixed_zero, t)
            xi_b[k], u_b[k] = xi_j, u_j
            k += 1
    return _Responses(xi_p=xi_p, u_p=u_p, xi_b=xi_b, u_b=u_b)


def _start_states(pb: _Problem, responses: _Responses, err0, errf) -> np.ndarray:
    """x = T^-1(ξ) along the unconstrained plan: the first warm start (refused when it crosses the singular set)."""
    lin = pb.lin
    try:
        return pb.inv.along(responses.xi_p, pb.x0)
    except InversionError as exc:
        raise InfeasiblePlanError(
            f"the unconstrained plan from x0 to xf already crosses the singular set "
            f"({lin.singular_condition}), where x = T^-1(xi) is undefined: {exc}. Change x0/xf or [t0, tf].",
            report=_make_report(
                lin,
                pb.bound,
                pb.t,
                None,
                responses.u_p,
                singular_margin=pb.singular_margin,
                tolerance=pb.tolerance,
                err0=err0,
                errf=errf,
                message=str(exc),
            ),
        ) from exc


class _GridConstraints:
    """SLSQP's constraint function of c: values (≥ 0 when satisfied, negated) and forward-difference Jacobian.

    One per call of :func:`constrained`: it keeps the last grid states as the
    warm start of the next Newton solve and the last evaluation (SLSQP asks for
    the values and the Jacobian at the same c in two calls).
    """

    def __init__(self, pb: _Problem, responses: _Responses, x_start: np.ndarray):
        self.pb = pb
        self.r = responses
        self.nfree = responses.xi_b.shape[0]
        self._warm = x_start
        self._last: dict[str, Any] = {}

    def values(self, xg, u):
        """Scaled constraint values and the singularity margin on the grid, shape (N, K + 1)."""
        pb = self.pb
        w, G, margin = _evaluate(pb.lin, pb.bound, pb.t, xg, u)
        # aim a little inside the feasible set so that the report (tolerance on raw values) agrees
        Gn = (G + 0.5 * pb.tolerance) / pb.scales if G.size else G
        sing = (pb.singular_margin - margin)[:, None]
        out = np.concatenate([Gn, sing], axis=1)
        return np.where(np.isfinite(out), out, _BIG)

    def state_at(self, c):
        """ξ, u and x = T^-1(ξ) (None when it cannot be recovered) on the grid for coefficients c."""
        r, inv = self.r, self.pb.inv
        xi = r.xi_p + np.tensordot(c, r.xi_b, axes=1)
        u = r.u_p + np.tensordot(c, r.u_b, axes=1)
        x, ok = inv._newton(xi, self._warm)
        if not np.all(ok):
            try:
                x = inv.along(xi, self.pb.x0)
            except InversionError:
                return xi, u, None
        return xi, u, x

    def __call__(self, c):
        """(values (N·(K + 1),), Jacobian (N·(K + 1), nfree)) at c."""
        key = c.tobytes()
        if self._last.get("key") == key:
            return self._last["val"]
        t, nfree, inv = self.pb.t, self.nfree, self.pb.inv
        xi, u, x = self.state_at(c)
        if x is None:
            K = len(self.pb.scales) + 1
            val = (np.full(t.size * K, _BIG), np.zeros((t.size * K, nfree)))
            self._last.update(key=key, val=val)
            return val
        self._warm = x
        G = self.values(x, u)
        # forward differences, all perturbations in one batched Newton
        h = 1e-6
        J = inv.jacobian(x)  # (N, n, n)
        dxi = self.r.xi_b * h  # (nfree, N, n)
        with np.errstate(all="ignore"):
            try:
                pred = np.linalg.solve(J[None], dxi[..., None])[..., 0]
            except np.linalg.LinAlgError:
                pred = np.zeros_like(dxi)
        xs, oks = inv._newton(xi[None] + dxi, x[None] + pred)
        jac = np.zeros((nfree,) + G.shape)
        for j in range(nfree):
            if np.all(oks[j]):
                jac[j] = (self.values(xs[j], u + h * self.r.u_b[j]) - G) / h
        val = (G.ravel(), jac.reshape(nfree, -1).T)
        self._last.update(key=key, val=val)
        return val


def _refuse_fixed_violations(pb: _Problem, evaluate: _GridConstraints, nfree: int, x_start, u_p, err0, errf):
    """Constraints that the boundary states fix (unchanged by any c) and violate: refuse before optimizing."""
    t, scales, lin = pb.t, pb.scales, pb.lin
    Gv, Jv = evaluate(np.zeros(nfree))
    K = len(scales) + 1
    G0, J0 = Gv.reshape(t.size, K), Jv.reshape(t.size, K, nfree)
    labels = [lbl for cn in pb.bound for lbl in cn.labels] + [f"singularity margin >= {pb.singular_margin:g}"]
    thr = np.concatenate([pb.tolerance / scales, [0.0]]) if pb.bound else np.array([0.0])
    for row, tname in ((0, "t0"), (t.size - 1, "tf")):
        for j in range(K):
            if G0[row, j] > thr[j] and np.max(np.abs(J0[row, j])) < 1e-9:
                rep = _make_report(
                    lin,
                    pb.bound,
                    t,
                    x_start,
                    u_p,
                    singular_margin=pb.singular_margin,
                    tolerance=pb.tolerance,
                    err0=err0,
                    errf=errf,
                )
                val = G0[row, j] * (scales[j] if j < len(scales) else 1.0)
                state = "x0" if row == 0 else "xf"
                if j == len(scales):
                    fix = (
                        f"{state} is (near) the singular set ({lin.singular_condition}); lower "
                        f"singular_margin below {pb.singular_margin - val:.3g} or move {state} away from it."
                    )
                else:
                    fix = f"Relax '{labels[j]}' so that {state} satisfies it, or change {state}."
                raise InfeasiblePlanError(
                    f"constraint '{labels[j]}' is violated at {tname} = {t[row]:g} by {val:.4g}, and no "
                    f"plan can change that: the state there is fixed by {state} through "
                    f"xi = T({state}). {fix}",
                    report=rep,
                )


def _optimize(cost: _QuadraticCost, evaluate: _GridConstraints, nfree: int, max_iter) -> tuple:
    """SLSQP from c = 0 (the unconstrained optimum): (c, iterations, message, seconds)."""
    start = time.perf_counter()
    if nfree:
        res = optimize.minimize(
            cost.value,
            np.zeros(nfree),
            jac=cost.grad,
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
    return c_opt, nit, msg, time.perf_counter() - start


def _final_plan(pb: _Problem, coeffs, nit: int, msg: str, elapsed: float, err0, errf, hold) -> ConstrainedPlan:
    """Check the optimized coefficients on the grid; the plan if feasible, else InfeasiblePlanError."""
    lin, idx, t = pb.lin, pb.idx, pb.t
    plan_tmp = PolynomialPlan(t0=pb.t0, tf=pb.tf, coeffs=coeffs, names=pb.names)
    xi, u = _plan_xi_u(lin, plan_tmp, idx, pb.fixed_spec, t)
    try:
        x = pb.inv.along(xi, pb.x0)
        inv_msg = ""
    except InversionError as exc:
        x, inv_msg = None, str(exc)
    report = _make_report(
        lin, pb.bound, t, x, u, singular_margin=pb.singular_margin, tolerance=pb.tolerance,
        err0=err0, errf=errf, cost=_smoothness_cost(plan_tmp, idx, lin.relative_degrees), iterations=nit,
        solve_time=elapsed, message=(msg + ("; " + inv_msg if inv_msg else "")),
    )  # fmt: skip
    if not report.feasible:
        where = (
            f"worst constraint '{report.worst_constraint}' = {report.worst:.4g} at t = {report.worst_time:g}"
            if report.worst > pb.tolerance
            else f"singularity margin {report.min_singular_margin:.3g} < {pb.singular_margin:g} at "
            f"t = {report.min_singular_margin_time:g}"
        )
        raise InfeasiblePlanError(
            f"no feasible plan found after {nit} SLSQP iterations ({msg}): {where}. {_suggestions()}",
            report=report,
        )
    fixed_named = {lin.system.output_names[i]: v for i, v in pb.fixed_spec.items()}
    return ConstrainedPlan(
        t0=pb.t0, tf=pb.tf, coeffs=coeffs, names=pb.names, hold=hold, report=report, fixed=fixed_named
    )
