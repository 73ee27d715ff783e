"""Planners for the abstract system ż = v (paper Section III-B and the last paragraph of Section III).

Mathematical checks: boundary conditions met to 1e-9, derivatives consistent with
finite differences, T(T⁻¹(ξ)) = ξ, constraints respected on a finer grid than the
one optimised on (up to the between-grid bound max|g''| h² / 8), and clear errors.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.planning import (
    ConstrainedPlan,
    Constraint,
    InfeasiblePlanError,
    InversionError,
    Plan,
    PolynomialPlan,
    StraightLinePlan,
    bounds_constraint,
    check_plan,
    constrained,
    flat_inverse,
    polynomial,
    polynomial_from_states,
    singularity_margin,
    straight_line,
    tilt_constraint,
)

X0, XF = quadrotor.PAPER_X0, quadrotor.PAPER_XF
XYZ = ("x", "y", "z")
YAW0 = {"phi": 0.0}  # the paper's yaw, tracked by its own PD loop to phi_d = 0


@pytest.fixture(scope="module")
def lin():
    return feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})


@pytest.fixture(scope="module")
def inv(lin):
    return flat_inverse(lin)


@pytest.fixture(scope="module")
def quad_plan(lin, inv):
    """The constrained plan of Section IV's boundary states: thrust in [0.5, 15], tilt <= 0.3 rad."""
    cons = [bounds_constraint("w1", 0.5, 15.0), tilt_constraint(0.3)]
    plan = constrained(lin, X0, XF, 0.0, 20.0, outputs=XYZ, fixed=YAW0, constraints=cons, grid=101, inverse=inv)
    return plan, cons


# ------------------------------------------------------------------ straight line (Section IV)
def test_straight_line_paper_numbers():
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)
    assert isinstance(plan, StraightLinePlan) and isinstance(plan, Plan)
    assert plan.t0 == 0.0 and plan.tf == 20.0 and plan.dim == 3
    np.testing.assert_allclose(plan.v(0.0), [0.2, 0.25, 0.25], rtol=0, atol=1e-15)
    np.testing.assert_allclose(plan.velocity, [0.2, 0.25, 0.25], rtol=0, atol=1e-15)
    np.testing.assert_allclose(plan.z(0.0), [1, 2, 3], atol=1e-15)
    np.testing.assert_allclose(plan.z(20.0), [5, 7, 8], atol=1e-14)
    np.testing.assert_allclose(plan.z(10.0), [3, 4.5, 5.5], atol=1e-14)
    d = plan.derivatives(7.0, 3)
    assert d.shape == (4, 3)
    np.testing.assert_array_equal(d[2:], 0.0)


def test_plan_shapes_scalar_and_array_times():
    plan = polynomial([[0.0, 1.0], [1.0, 0.0]], [[2.0, 3.0], [0.0, 0.0]], 1.0, 3.0)
    assert plan.z(2.0).shape == (2,) and plan.v(2.0).shape == (2,)
    t = np.linspace(1.0, 3.0, 5)
    assert plan.z(t).shape == (5, 2) and plan.v(t).shape == (5, 2)
    assert plan.derivatives(2.0, 3).shape == (4, 2)
    assert plan.derivatives(t, 3).shape == (5, 4, 2)
    tt = t[:4].reshape(2, 2)
    assert plan.derivatives(tt, 1).shape == (2, 2, 2, 2)
    np.testing.assert_array_equal(plan.derivatives(tt, 1)[..., 0, :], plan.z(tt))
    np.testing.assert_array_equal(plan.derivatives(t, 2)[:, 1], plan.v(t))
    # derivatives above the degree are exactly zero
    assert plan.degree == 3
    np.testing.assert_array_equal(plan.derivatives(t, 6)[:, 4:], 0.0)


def test_plans_are_frozen_with_readonly_arrays():
    plan = straight_line([0, 0], [1, 1], 0, 1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        plan.tf = 2.0
    with pytest.raises(ValueError):
        plan.z0[0] = 5.0
    z0 = np.array([0.0, 1.0])
    plan = straight_line(z0, [1, 1], 0, 1)
    z0[0] = 9.0  # the plan keeps its own copy
    assert plan.z0[0] == 0.0
    poly = polynomial([[0.0]], [[1.0]], 0, 1)
    with pytest.raises(ValueError):
        poly.coeffs[0, 0] = 1.0


# ------------------------------------------------------------------ derivatives
def _fd_check(plan, order, ts, h=1e-4):
    """d/dt of derivative k matches derivative k+1 (central differences, O(h^2))."""
    d = plan.derivatives(ts, order + 1)
    dp, dm = plan.derivatives(ts + h, order), plan.derivatives(ts - h, order)
    fd = (dp - dm) / (2 * h)
    scale = 1.0 + np.max(np.abs(d))
    np.testing.assert_allclose(fd, d[:, 1:], atol=1e-6 * scale, rtol=0)


def test_derivatives_match_finite_differences(quad_plan):
    rng = np.random.default_rng(7)
    a, b = rng.uniform(-2, 2, (4, 3)), rng.uniform(-2, 2, (3, 3))
    poly = polynomial(a, b, -1.0, 4.0)
    _fd_check(poly, 4, np.linspace(-0.9, 3.9, 9))
    _fd_check(straight_line([1, 2, 3], [5, 7, 8], 0, 20), 3, np.linspace(1, 19, 5))
    plan, _ = quad_plan
    _fd_check(plan, 4, np.linspace(0.5, 19.5, 7))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    k0=st.integers(0, 4),
    k1=st.integers(0, 4),
    dim=st.integers(1, 3),
    t0=st.floats(-10, 10),
    duration=st.floats(0.5, 30),
    seed=st.integers(0, 2**32 - 1),
)
def test_polynomial_meets_boundary_conditions(k0, k1, dim, t0, duration, seed):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-10, 10, (k0 + 1, dim))
    end = rng.uniform(-10, 10, (k1 + 1, dim))
    plan = polynomial(start, end, t0, t0 + duration)
    assert plan.degree == k0 + k1 + 1  # the lowest degree that meets k0 + k1 + 2 conditions
    np.testing.assert_allclose(plan.derivatives(t0, k0), start, rtol=0, atol=1e-9)
    np.testing.assert_allclose(plan.derivatives(t0 + duration, k1), end, rtol=0, atol=1e-9)


def test_polynomial_accepts_values_only_and_rest_to_rest_is_symmetric():
    plan = polynomial([0.0, 1.0], [2.0, 3.0], 0.0, 4.0)  # values only: a straight line
    np.testing.assert_allclose(plan.v(1.0), [0.5, 0.5], atol=1e-14)
    cubic = polynomial([[0.0], [0.0]], [[1.0], [0.0]], 0.0, 2.0)
    np.testing.assert_allclose(cubic.z(1.0), [0.5], atol=1e-14)
    np.testing.assert_allclose(cubic.v([0.0, 2.0]), [[0.0], [0.0]], atol=1e-14)


# ------------------------------------------------------------------ from states (Section III-B)
def test_polynomial_from_states_honours_xi_blocks_exactly(lin):
    offs = np.concatenate([[0], np.cumsum(lin.relative_degrees)[:-1]])
    xi0, xif = lin.T(X0), lin.T(XF)
    for outputs in (XYZ, None, ("phi", 0)):
        plan = polynomial_from_states(lin, X0, XF, 0.0, 20.0, outputs=outputs)
        names = plan.names
        for col, name in enumerate(names):
            i = lin.system.output_names.index(name)
            r = lin.relative_degrees[i]
            np.testing.assert_allclose(plan.derivatives(0.0, r - 1)[:, col], xi0[offs[i] : offs[i] + r], atol=1e-9)
            np.testing.assert_allclose(plan.derivatives(20.0, r - 1)[:, col], xif[offs[i] : offs[i] + r], atol=1e-9)
    assert polynomial_from_states(lin, X0, XF, 0, 20).names == ("x", "y", "z", "phi")
    assert polynomial_from_states(lin, X0, XF, 0, 20, outputs=XYZ).degree == 7  # 2 r - 1 with r = 4


def test_check_plan_shows_the_straight_line_jumps_at_the_boundaries(lin, inv):
    line = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0, names=XYZ)
    rep = check_plan(lin, line, [], 21, x0=X0, xf=XF, fixed=YAW0, inverse=inv)
    xi0 = lin.T(X0)
    # ξ_plan(t0) − T(x0): positions match, the rest of each chain does not (v vs ẋ, 0 vs ẍ, ...)
    err = rep.boundary_error_t0
    assert np.all(np.abs(err[[0, 4, 8]]) < 1e-12)
    np.testing.assert_allclose(err[[1, 5, 9]], [0.2 - 0.1, 0.25 - 0.1, 0.25 - 0.3], atol=1e-12)
    np.testing.assert_allclose(err[10], 0.0 - xi0[10], atol=1e-12)  # z'' of the line is 0, T(x0) has -8.815
    assert abs(err[10]) > 8.8
    assert np.max(np.abs(rep.boundary_error_tf[:12])) > 7.8  # z''(tf) = -7.81 is not met either
    # The polynomial of Section III-B meets the planned chains at both ends.
    poly = polynomial_from_states(lin, X0, XF, 0.0, 20.0, outputs=XYZ)
    rep = check_plan(lin, poly, [], 21, x0=X0, xf=XF, fixed=YAW0, inverse=inv)
    assert np.max(np.abs(rep.boundary_error_t0[:12])) < 1e-9
    assert np.max(np.abs(rep.boundary_error_tf[:12])) < 1e-9
    np.testing.assert_allclose(rep.x[-1][:12], XF[:12], atol=1e-8)  # continuation ends on xf's branch


# ------------------------------------------------------------------ T^-1
def test_inverse_round_trip_on_the_quadrotor(lin, inv):
    rng = np.random.default_rng(3)
    n = lin.n
    xs = rng.uniform(-1, 1, (50, n))
    xs[:, 3:6] *= 0.5  # angles within +-0.5 rad
    xs[:, 12] = rng.uniform(2.0, 15.0, 50)  # thrust away from 0
    xi = lin.T(xs)
    guess = xs + rng.normal(scale=0.05, size=xs.shape)
    sol = inv.solve(xi, guess)
    np.testing.assert_allclose(lin.T(sol), xi, atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol, xs, atol=1e-8)  # same branch as the nearby guess
    # Continuation along a path from x0 (the way plans are checked)
    path = lin.T(X0) + np.linspace(0, 1, 30)[:, None] * (lin.T(XF) - lin.T(X0))
    xpath = inv.along(path, X0)
    np.testing.assert_allclose(lin.T(xpath), path, atol=1e-9, rtol=0)
    np.testing.assert_allclose(xpath[0], X0, atol=1e-12)


def test_inverse_reports_non_convergence(lin, inv):
    with pytest.raises(InversionError, match="did not converge.*guess"):
        flat_inverse(lin, max_iter=1).solve(lin.T(XF), X0)
    # At zero thrust T is not locally injective (the angles are free): Newton still finds a
    # preimage, and the singularity margin says it lies on the singular set.
    xi = lin.T(X0).copy()
    xi[[2, 3, 6, 7, 11]] = 0.0
    xi[10] = -9.81  # (x'', y'', z'' + g) = 0 and zero jerk: w1 = w1_dot = 0
    x = inv.solve(xi, X0)
    np.testing.assert_allclose(lin.T(x), xi, atol=1e-9)
    assert abs(x[12]) < 1e-6 and singularity_margin(lin, x) < 1e-3


def test_singularity_margin(lin):
    assert 0.5 < singularity_margin(lin, X0) <= 1.0
    x = X0.copy()
    x[12] = 0.0
    assert singularity_margin(lin, x) == 0.0
    assert singularity_margin(lin, np.stack([X0, x])).shape == (2,)


# ------------------------------------------------------------ constrained plan (Section III, last paragraph)
def test_constrained_quadrotor_plan_respects_thrust_and_tilt(lin, inv, quad_plan):
    plan, cons = quad_plan
    assert isinstance(plan, ConstrainedPlan) and isinstance(plan, PolynomialPlan)
    rep = plan.report
    assert rep.feasible and rep.worst <= rep.tolerance
    assert rep.grid.size == 101 and rep.iterations >= 1 and rep.solve_time > 0
    assert dict(plan.fixed) == YAW0 and plan.names == XYZ
    # The thrust bound matters: the unconstrained (minimal-degree) plan exceeds 15.
    free = check_plan(lin, polynomial_from_states(lin, X0, XF, 0, 20, outputs=XYZ), cons, 101,
                      x0=X0, fixed=YAW0, inverse=inv)  # fmt: skip
    assert not free.feasible and free.constraint_max["w1 <= 15"] > 1.0
    assert rep.constraint_max["w1 <= 15"] > -1e-3  # active at the optimum
    # Boundary conditions xi(t0) = T(x0), xi(tf) = T(xf) for the planned chains
    offs, r = (0, 4, 8), 4
    for col, o in enumerate(offs):
        np.testing.assert_allclose(plan.derivatives(0.0, r - 1)[:, col], lin.T(X0)[o : o + r], atol=1e-9)
        np.testing.assert_allclose(plan.derivatives(20.0, r - 1)[:, col], lin.T(XF)[o : o + r], atol=1e-9)
    # A 10x finer grid than the optimisation grid: any violation must be within what
    # the grid spacing allows, max|g''| h^2 / 8 (g'' from the fine grid), per constraint.
    fine = check_plan(lin, plan, cons, 1001, x0=X0, xf=XF, fixed=YAW0, inverse=inv)
    h = rep.grid[1] - rep.grid[0]
    dt = fine.grid[1] - fine.grid[0]
    w1 = fine.x[:, 12]
    tilt = np.arccos(np.cos(fine.x[:, 4]) * np.cos(fine.x[:, 5]))
    for label, g in (("w1 <= 15", w1 - 15.0), ("w1 >= 0.5", 0.5 - w1), ("tilt <= 0.3 rad", tilt - 0.3)):
        g2 = np.max(np.abs(np.diff(g, 2))) / dt**2
        allowed = 1.5 * g2 * h**2 / 8 + rep.tolerance
        assert fine.constraint_max[label] <= allowed, (label, fine.constraint_max[label], allowed)
    assert fine.constraint_max["w1 <= 15"] < 5e-3
    assert fine.min_singular_margin > 0.5


def test_constrained_refuses_bounds_violated_by_the_boundary_states(lin, inv):
    # x(t0) has thrust w1 = 1: the paper's start is near free fall (z'' = -8.8).
    with pytest.raises(InfeasiblePlanError, match=r"'w1 >= 5'.*x0") as exc:
        constrained(lin, X0, XF, 0, 20, outputs=XYZ, fixed=YAW0, inverse=inv, grid=21,
                    constraints=[bounds_constraint("w1", 5.0, 15.0)])  # fmt: skip
    assert isinstance(exc.value, ValueError)
    assert exc.value.report is not None and not exc.value.report.feasible
    assert exc.value.report.iterations is None  # refused before optimising


def test_constrained_raises_when_no_plan_exists(lin, inv):
    # z'(tf) - z'(t0) = ∫ (w1 cosθ cosψ - g) dt = -0.27 forces a mean thrust of about 9.8,
    # so w1 <= 9 is infeasible whatever the plan.
    with pytest.raises(InfeasiblePlanError, match="relax") as exc:
        constrained(lin, X0, XF, 0, 20, outputs=XYZ, fixed=YAW0, inverse=inv, grid=21, max_iter=15,
                    constraints=[bounds_constraint("w1", 0.5, 9.0)])  # fmt: skip
    rep = exc.value.report
    assert not rep.feasible and rep.worst_constraint == "w1 <= 9" and rep.worst > 0.1


def test_constrained_with_a_generic_callable_constraint_and_other_models():
    # Unicycle (prolong "auto": v is integrated), forward speed and turn rate bounded.
    uni = feedback_linearize(catalog.unicycle(), prolong="auto")
    x0, xf = np.array([0.0, 0.0, 0.0, 1.0]), np.array([5.0, 3.0, np.pi / 2, 1.0])

    def slow_turns(t, x, w):  # |omega| <= 0.5, written by hand: shape (N, 2)
        return np.stack([w[:, 1] - 0.5, -w[:, 1] - 0.5], axis=1)

    turns = Constraint(labels=("omega <= 0.5", "omega >= -0.5"), function=slow_turns)
    plan = constrained(uni, x0, xf, 0, 10, constraints=[bounds_constraint("v", 0.2, 1.5), turns], grid=51)
    assert plan.report.feasible and plan.report.w_max[1] <= 0.5 + 1e-6
    # PVTOL with epsilon = 0 (prolong "auto"): hover to hover, thrust and pitch bounded.
    pv = feedback_linearize(catalog.pvtol(0.0), prolong="auto")
    x0 = np.array([0, 0, 0, 0, 0, 0, 1.0, 0])
    xf = np.array([4, 1, 0, 0, 0, 0, 1.0, 0])
    cons = [bounds_constraint("u1", 0.8, 1.2), bounds_constraint("theta", -0.15, 0.15)]
    plan = constrained(pv, x0, xf, 0, 15, constraints=cons, grid=51)
    assert plan.report.feasible
    rep = check_plan(pv, plan, cons, 301, x0=x0, xf=xf)
    assert rep.worst < 1e-3
    assert np.max(np.abs(rep.boundary_error_t0)) < 1e-9 and np.max(np.abs(rep.boundary_error_tf)) < 1e-9


# ------------------------------------------------------------------ bad input
def test_bad_input_errors(lin):
    with pytest.raises(ValueError, match="same length"):
        straight_line([1, 2, 3], [5, 7], 0, 20)
    with pytest.raises(ValueError, match="tf > t0"):
        straight_line([1, 2], [5, 7], 20, 20)
    with pytest.raises(ValueError, match="tf > t0"):
        polynomial([[0.0]], [[1.0]], 1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        straight_line([1, np.nan], [5, 7], 0, 1)
    with pytest.raises(ValueError, match="same number of components"):
        polynomial([[0.0, 1.0]], [[1.0]], 0, 1)
    with pytest.raises(ValueError, match="14 components"):
        polynomial_from_states(lin, X0[:12], XF, 0, 20)
    with pytest.raises(ValueError, match="not a flat output"):
        polynomial_from_states(lin, X0, XF, 0, 20, outputs=("x", "roll"))
    with pytest.raises(ValueError, match=r"fixed=\{'phi': 0.0\}"):
        constrained(lin, X0, XF, 0, 20, outputs=XYZ)
    with pytest.raises(ValueError, match="neither a state nor an input"):
        constrained(lin, X0, XF, 0, 20, outputs=XYZ, fixed=YAW0, constraints=[bounds_constraint("thrust", 0, 1)])
    with pytest.raises(ValueError, match="degree >= 7"):
        constrained(lin, X0, XF, 0, 20, outputs=XYZ, fixed=YAW0, degree=5)
    with pytest.raises(ValueError, match="lo < hi"):
        bounds_constraint("w1", 3, 1)
    with pytest.raises(ValueError, match="max_angle"):
        tilt_constraint(-0.1)
    bad = Constraint(labels=("a", "b"), function=lambda t, x, w: x[:, 0])
    with pytest.raises(ValueError, match="one column per label"):
        check_plan(lin, straight_line([1, 2, 3], [5, 7, 8], 0, 20, names=XYZ), [bad], 5, x0=X0, fixed=YAW0)
    with pytest.raises(ValueError, match="say which ones"):
        check_plan(lin, straight_line([1, 2, 3], [5, 7, 8], 0, 20), [], 5, x0=X0, fixed=YAW0)


def test_evaluating_outside_the_interval(lin):
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)
    with pytest.raises(ValueError, match=r"\[t0, tf\] = \[0, 20\].*shorten t_span"):
        plan.z(20.5)
    with pytest.raises(ValueError, match="extend the plan"):
        plan.v(np.array([1.0, -0.1]))
    plan.z(20.0 + 1e-12)  # within the tolerance: clamped to tf
    assert plan.covers((0.0, 20.0)) and not plan.covers((0.0, 21.0))
    held = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0, hold=True)
    np.testing.assert_allclose(held.z(25.0), [5, 7, 8], atol=1e-14)
    np.testing.assert_array_equal(held.v(25.0), 0.0)
    assert held.covers((0.0, 100.0))
    with pytest.raises(ValueError, match="earlier t0"):
        held.z(-1.0)
    poly = polynomial_from_states(lin, X0, XF, 0, 20, outputs=XYZ, hold=True)
    np.testing.assert_allclose(poly.derivatives(30.0, 2)[0], XF[:3], atol=1e-9)
    np.testing.assert_array_equal(poly.derivatives(30.0, 2)[1:], 0.0)
