"""Integrator parts: Butcher tableaus (order conditions, dense output), the step size controller, and the
numpy reference integrator (against scipy and against hierflat's compiled engine)."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.integrate._ivp import common as ivp_common
from scipy.integrate._ivp import rk as ivp_rk

from hierflat.sim.reference import IntegrationError, compiled_closed_loop_rhs, integrate
from hierflat.sim.stepsize import StepSizeController
from hierflat.sim.tableau import DOP853, DOPRI5, DOPRI5_CONTD5_D, TABLEAUS, TSIT5, ButcherTableau

ALL = list(TABLEAUS.values())
IDS = list(TABLEAUS)


# ----------------------------------------------------------------------------- rooted trees
def _grow(t):
    # every tree obtained from t (a sorted tuple of child trees) by attaching one new leaf
    yield tuple(sorted((*t, ()), key=repr))
    for i, ch in enumerate(t):
        for g in _grow(ch):
            yield tuple(sorted((*t[:i], g, *t[i + 1 :]), key=repr))


def rooted_trees(order: int) -> dict[int, list]:
    trees = {1: [()]}
    for n in range(2, order + 1):
        trees[n] = sorted({g for t in trees[n - 1] for g in _grow(t)}, key=repr)
    return trees


TREES = rooted_trees(9)


def gamma(t) -> float:
    size = 1 + sum(_size(c) for c in t)
    return size * math.prod(gamma(c) for c in t)


def _size(t) -> int:
    return 1 + sum(_size(c) for c in t)


def stage_weights(t, A: np.ndarray) -> np.ndarray:
    # the elementary weight of t at every stage: Φ(t) = b · stage_weights(t, A)
    v = np.ones(A.shape[0])
    for c in t:
        v = v * (A @ stage_weights(c, A))
    return v


def worst_defect(weights: np.ndarray, A: np.ndarray, order: int) -> float:
    return max(abs(weights @ stage_weights(t, A) - 1.0 / gamma(t)) for t in TREES[order])


def test_tree_counts():
    # the number of rooted trees of order 1..9 (OEIS A000081): the generator misses none
    assert [len(TREES[n]) for n in range(1, 10)] == [1, 1, 2, 4, 9, 20, 48, 115, 286]


# ----------------------------------------------------------------------------- tableaus
@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_row_sums_and_structure(tb):
    # c = a·1, up to the rounding of the sums (a few ulps of Σ_j |a_ij|)
    for a, c in ((tb.a, tb.c), (tb.a_dense, tb.c_dense)):
        assert np.all(np.abs(a.sum(axis=1) - c) <= 8 * np.finfo(float).eps * np.abs(a).sum(axis=1))
    assert np.all(np.triu(tb.a_dense) == 0.0)
    assert tb.fsal and tb.c[-1] == 1.0 and np.array_equal(tb.a[-1], tb.b)
    for arr in (tb.a, tb.b, tb.c, tb.b_error, tb.dense):
        assert not arr.flags.writeable


@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_order_conditions(tb):
    # all rooted-tree conditions up to the order hold; some of the next order fails: the order is exact
    for n in range(1, tb.order + 1):
        assert worst_defect(tb.b, tb.a, n) < 1e-13, (tb.name, n)
    assert worst_defect(tb.b, tb.a, tb.order + 1) > 1e-6


@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_embedded_orders(tb):
    estimators = [tb.b_error] + ([] if tb.b_error3 is None else [tb.b_error3])
    assert len(estimators) == len(tb.embedded_orders)
    for be, p in zip(estimators, tb.embedded_orders):
        bhat = tb.b - be
        for n in range(1, p + 1):
            assert worst_defect(bhat, tb.a, n) < 1e-13, (tb.name, p, n)
        assert worst_defect(bhat, tb.a, p + 1) > 1e-6


@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_dense_output_order_conditions(tb):
    # b_i(θ) = Σ_j P[i, j] θ^(j+1) must satisfy Σ_i b_i(θ) Φ_i(t) = θ^|t| / γ(t) for |t| <= dense order,
    # i.e. power by power: Σ_i P[i, j] Φ_i(t) = [j + 1 == |t|] / γ(t)
    P, A = tb.dense, tb.a_dense
    q = P.shape[1]

    def defect(n):
        target = np.zeros(q)
        if n <= q:
            target[n - 1] = 1.0
        return max(np.abs(P.T @ stage_weights(t, A) - target / gamma(t)).max() for t in TREES[n])

    for n in range(1, tb.dense_order + 1):
        assert defect(n) < 5e-12, (tb.name, n)
    assert defect(tb.dense_order + 1) > 1e-6


@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_dense_weights_at_the_ends(tb):
    np.testing.assert_array_equal(tb.dense_weights(0.0), np.zeros(tb.dense_stages))
    w1 = tb.dense_weights(1.0)
    np.testing.assert_allclose(w1[: tb.stages], tb.b, rtol=0, atol=1e-13)
    np.testing.assert_allclose(w1[tb.stages :], 0.0, rtol=0, atol=1e-13)
    assert tb.dense_weights(np.array([0.2, 0.5])).shape == (2, tb.dense_stages)


# Hairer's contd5 coefficients (DOPRI5 code), d2 = 0
CONTD5_D = {
    1: "-12715105075/11282082432",
    3: "87487479700/32700410799",
    4: "-10690763975/1880347072",
    5: "701980252875/199316789632",
    6: "-1453857185/822651844",
    7: "69997945/29380423",
}


def _contd5(y, K, h, th, d):
    y_new = y + h * (DOPRI5.b @ K)
    ydiff = y_new - y
    bspl = h * K[0] - ydiff
    r5 = h * (d @ K)
    return y + th * (ydiff + (1 - th) * (bspl + th * (ydiff - h * K[6] - bspl + (1 - th) * r5)))


def test_dopri5_dense_matrix_is_contd5_exactly():
    # contd5 expanded in exact arithmetic (y = 0, h = 1: it is affine in y and linear in h k_i); P holds
    # the nearest doubles of its coefficients
    import sympy as sp

    th = sp.Symbol("theta")
    k = sp.symbols("k1:8")
    b = [sp.Rational(x) for x in ("35/384", "0", "500/1113", "125/192", "-2187/6784", "11/84", "0")]
    d = [sp.Rational(CONTD5_D.get(i, "0")) for i in range(1, 8)]
    u = sum(bi * ki for bi, ki in zip(b, k))
    bspl = k[0] - u
    r5 = sum(di * ki for di, ki in zip(d, k))
    expr = sp.expand(th * (u + (1 - th) * (bspl + th * (u - k[6] - bspl + (1 - th) * r5))))
    poly = sp.Poly(expr, th)
    assert poly.degree() == DOPRI5.dense.shape[1]
    exact = np.array([[float(poly.coeff_monomial(th ** (j + 1)).coeff(ki)) for j in range(4)] for ki in k])
    np.testing.assert_array_equal(DOPRI5.dense, exact)
    np.testing.assert_array_equal(DOPRI5_CONTD5_D, [float(x) for x in d])


def test_dopri5_dense_matrix_reproduces_contd5():
    # P against the contd5 formula on random data, steps whose increments h·k are below the state (as in
    # an integration; with |h k| ~ |y| both formulas round at a few 1e-15)
    rng = np.random.default_rng(7)
    d = np.array([float(Fraction(CONTD5_D.get(i, "0"))) for i in range(1, 8)])
    for _ in range(200):
        y = rng.standard_normal(5)
        K = rng.standard_normal((7, 5))
        h = rng.uniform(1e-3, 0.1)
        for th in rng.uniform(0.0, 1.0, 5):
            contd5 = _contd5(y, K, h, th, d)
            ours = y + h * (DOPRI5.dense_weights(th) @ K)
            assert np.abs(ours - contd5).max() <= 1e-15 * max(1.0, np.abs(contd5).max())


def test_dop853_dense_matrix_is_scipys_interpolant():
    # one scipy DOP853 step; our P with scipy's 16 stages gives scipy's dense output
    def f(t, y):
        return np.array([y[1], (1 - y[0] ** 2) * y[1] - y[0]])

    solver = ivp_rk.DOP853(f, 0.0, np.array([2.0, 0.0]), 10.0, rtol=1e-6, atol=1e-8)
    solver.step()
    solver.step()
    sol = solver.dense_output()  # computes the 3 extra stages into K_extended
    K = solver.K_extended
    h = solver.t - solver.t_old
    for th in (0.0, 0.1, 0.35, 0.8, 1.0):
        ours = solver.y_old + h * (DOP853.dense_weights(th) @ K)
        np.testing.assert_allclose(ours, sol(solver.t_old + th * h), rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(DOP853.c_extra, ivp_rk.DOP853.C_EXTRA, rtol=0, atol=0)


def test_dop853_comes_from_scipy():
    from scipy.integrate._ivp import dop853_coefficients as dc

    np.testing.assert_array_equal(DOP853.a[:12, :12], dc.A[:12, :12])
    np.testing.assert_array_equal(DOP853.b[:12], dc.B)
    np.testing.assert_array_equal(DOP853.b_error, dc.E5)
    np.testing.assert_array_equal(DOP853.b_error3, dc.E3)
    assert DOP853.error_combination == "dop853" and DOPRI5.error_combination == "rms"


def _fixed_step(tb, f, t0, y0, t1, N):
    h = (t1 - t0) / N
    y = np.array(y0, dtype=float)
    for k in range(N):
        t = t0 + k * h
        K = np.zeros((tb.stages, y.size))
        for i in range(tb.stages):
            K[i] = f(t + tb.c[i] * h, y + h * (tb.a[i, :i] @ K[:i]))
        y = y + h * (tb.b @ K)
    return y


PROBLEMS = {
    "linear": (lambda t, y: -1.0 * y, [1.0], 10.0, lambda t: np.exp(-t)),
    "logistic": (lambda t, y: y * (1.0 - y), [0.1], 10.0, lambda t: 1.0 / (1.0 + 9.0 * np.exp(-t))),
}


@pytest.mark.parametrize("tb", ALL, ids=IDS)
@pytest.mark.parametrize("problem", list(PROBLEMS))
def test_fixed_step_convergence_order(tb, problem):
    f, y0, t1, exact = PROBLEMS[problem]
    Ns = (160, 320) if tb.order == 5 else (20, 30)
    errs = [abs(_fixed_step(tb, f, 0.0, y0, t1, N)[0] - exact(t1)) / exact(t1) for N in Ns]
    slope = math.log(errs[0] / errs[1]) / math.log(Ns[1] / Ns[0])
    assert abs(slope - tb.order) < 0.3, (errs, slope)


@pytest.mark.parametrize("tb", ALL, ids=IDS)
def test_dense_output_local_order(tb):
    # one step from the exact solution of y' = -2 t y² (y = 1/(1 + t²)); the interpolant's error at
    # t0 + θh is O(h^(dense_order + 1))
    def f(t, y):
        return -2.0 * t * y**2

    def exact(t):
        return 1.0 / (1.0 + t * t)

    A, c = tb.a_dense, tb.c_dense
    t0 = 0.5
    hs = (0.025, 0.0125) if tb.dense_order == 4 else (0.1, 0.05)
    for th in (0.3, 0.7):
        errs = []
        for h in hs:
            y = np.array([exact(t0)])
            K = np.zeros((tb.dense_stages, 1))
            for i in range(tb.dense_stages):
                K[i] = f(t0 + c[i] * h, y + h * (A[i, :i] @ K[:i]))
            errs.append(abs((y + h * (tb.dense_weights(th) @ K))[0] - exact(t0 + th * h)))
        slope = math.log(errs[0] / errs[1]) / math.log(hs[0] / hs[1])
        assert abs(slope - (tb.dense_order + 1)) < 0.3, (th, errs, slope)


def test_tableau_validation():
    base = dict(name="x", order=1, error_order=0, c=[0.0], a=[[0.0]], b=[1.0], b_error=[0.0], fsal=False, dense=[[1.0]])
    ButcherTableau(**base)
    with pytest.raises(ValueError, match="strictly lower triangular"):
        ButcherTableau(**{**base, "a": [[0.5]]})
    with pytest.raises(ValueError, match="FSAL"):
        ButcherTableau(**{**base, "fsal": True})
    with pytest.raises(ValueError, match="dense"):
        ButcherTableau(**{**base, "dense": [[1.0], [0.0]]})
    with pytest.raises(ValueError, match="b_error3"):
        ButcherTableau(**{**base, "error_combination": "dop853"})


# ----------------------------------------------------------------------------- step size controller
def test_controller_factor_rule():
    ctl = StepSizeController()
    assert ctl.factor(0.0, 4) == 10.0
    assert ctl.factor(1e-30, 4) == 10.0
    assert ctl.factor(1e30, 4) == 0.2
    assert ctl.factor(0.5, 4) == 0.9 * 0.5**-0.2
    assert ctl.factor(2.0, 7) == 0.9 * 2.0 ** (-1 / 8)
    with pytest.raises(ValueError, match="safety"):
        StepSizeController(safety=1.5)


def test_controller_error_norms_match_scipy():
    rng = np.random.default_rng(3)
    ctl = StepSizeController()
    n, h, rtol, atol = 6, 0.37, 1e-6, 1e-9
    y, y_new = rng.standard_normal(n), rng.standard_normal(n)
    scale = atol + rtol * np.maximum(np.abs(y), np.abs(y_new))
    # DOPRI5: the RMS norm of the scaled estimate, as scipy's RK45
    K = rng.standard_normal((7, n))
    err = h * (DOPRI5.b_error @ K)
    expected = ivp_common.norm(h * (K.T @ ivp_rk.RK45.E) / scale)
    assert ctl.error_norm(err, y, y_new, rtol, atol) == pytest.approx(expected, rel=1e-13)
    # DOP853: Hairer's combination of the two estimates, as scipy's DOP853
    K = rng.standard_normal((13, n))
    e5, e3 = h * (DOP853.b_error @ K), h * (DOP853.b_error3 @ K)
    solver = ivp_rk.DOP853(lambda t, v: -v, 0.0, np.ones(n), 1.0)
    expected = solver._estimate_error_norm(K, h, scale)
    assert ctl.error_norm(e5, y, y_new, rtol, atol, e3) == pytest.approx(expected, rel=1e-13)
    assert ctl.error_norm(0 * e5, y, y_new, rtol, atol, 0 * e3) == 0.0


def test_initial_step_matches_scipy():
    def f(t, y):
        return np.array([y[1], -np.sin(y[0]) + 0.1 * t])

    ctl = StepSizeController()
    for y0, rtol, order in (([1.0, 0.0], 1e-6, 4), ([0.3, 2.0], 1e-9, 7), ([0.0, 0.0], 1e-8, 4)):
        y0 = np.array(y0)
        f0 = f(0.0, y0)
        ours = ctl.initial_step(f, 0.0, y0, f0, 10.0, rtol, rtol / 100, order)
        theirs = ivp_common.select_initial_step(f, 0.0, y0, 10.0, np.inf, f0, 1.0, order, rtol, rtol / 100)
        assert min(ours, 10.0) == pytest.approx(theirs, rel=1e-12)


# ----------------------------------------------------------------------------- reference integrator
def _vdp(t, y):
    return np.array([y[1], (1 - y[0] ** 2) * y[1] - y[0]])


def _lotka(t, y):
    return np.array([1.5 * y[0] - y[0] * y[1], -3.0 * y[1] + y[0] * y[1]])


@pytest.fixture(scope="module")
def vdp_truth():
    T = np.linspace(0.0, 10.0, 41)
    return T, solve_ivp(_vdp, (0.0, 10.0), [2.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-13, t_eval=T).y.T


@pytest.mark.parametrize("f,y0", [(_vdp, [2.0, 0.0]), (_lotka, [10.0, 5.0])], ids=["vdp", "lotka"])
def test_reference_agrees_with_scipy_rk45(f, y0):
    T = np.linspace(0.0, 10.0, 41)
    rtol, atol = 1e-8, 1e-10
    truth = solve_ivp(f, (0.0, 10.0), y0, method="DOP853", rtol=1e-13, atol=1e-13, t_eval=T).y.T
    sp = solve_ivp(f, (0.0, 10.0), y0, method="RK45", rtol=rtol, atol=atol, t_eval=T)
    for tb in (DOPRI5, TSIT5):
        ours = integrate(f, 0.0, y0, T, tableau=tb, rtol=rtol, atol=atol)
        scale = max(1.0, np.abs(truth).max())
        assert np.abs(ours.y - truth).max() < 10 * rtol * scale
        if tb is DOPRI5:  # the same pair and controller as scipy's RK45, bar its interpolant and first step
            assert np.abs(ours.y - sp.y.T).max() < 10 * rtol * scale
            assert abs(ours.nfev - sp.nfev) <= 0.05 * sp.nfev


def test_reference_dop853_agrees_with_scipy(vdp_truth):
    T, truth = vdp_truth
    rtol, atol = 1e-12, 1e-14
    sp = solve_ivp(_vdp, (0.0, 10.0), [2.0, 0.0], method="DOP853", rtol=rtol, atol=atol, t_eval=T)
    ours = integrate(_vdp, 0.0, [2.0, 0.0], T, tableau=DOP853, rtol=rtol, atol=atol)
    scale = max(1.0, np.abs(truth).max())
    assert np.abs(ours.y - sp.y.T).max() < 10 * rtol * scale
    assert np.abs(ours.y - truth).max() < 10 * rtol * scale
    assert abs(ours.nfev - sp.nfev) <= 0.05 * sp.nfev


def test_reference_output_times_and_counts():
    T = [0.0, 0.0, 0.3, 1.0, 1.0]
    sol = integrate(lambda t, y: -y, 0.0, [2.0], T, rtol=1e-10, atol=1e-12)
    y, nfev, n_steps = sol
    assert y.shape == (5, 1) and not y.flags.writeable
    assert y[0, 0] == 2.0 and y[1, 0] == 2.0
    np.testing.assert_allclose(y[:, 0], 2.0 * np.exp(-np.array(T)), rtol=1e-9)
    assert nfev == 2 + 6 * n_steps  # FSAL, no rejection on this problem: first evaluation, first step, 6 a step
    with pytest.raises(ValueError, match="sorted"):
        integrate(lambda t, y: -y, 0.0, [1.0], [1.0, 0.5])
    with pytest.raises(ValueError, match="before t0"):
        integrate(lambda t, y: -y, 1.0, [1.0], [0.5, 2.0])


def test_reference_non_fsal_path_gives_the_same_steps():
    # DOPRI5 flagged as not FSAL: the first stage is recomputed at each new step (the same numbers)
    from dataclasses import replace

    T = np.linspace(0.0, 10.0, 11)
    a = integrate(_vdp, 0.0, [2.0, 0.0], T, rtol=1e-7, atol=1e-9)
    b = integrate(_vdp, 0.0, [2.0, 0.0], T, tableau=replace(DOPRI5, fsal=False), rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(a.y, b.y)
    assert a.n_steps == b.n_steps and b.nfev == a.nfev + a.n_steps - 1


def test_reference_blow_up_raises():
    # y' = y², y(0) = 1 blows up at t = 1
    with pytest.raises(IntegrationError, match="underflow|not finite"):
        integrate(lambda t, y: y**2, 0.0, [1.0], [0.0, 2.0])


def test_reference_max_step():
    sol = integrate(lambda t, y: -y, 0.0, [1.0], [0.0, 1.0], max_step=0.01)
    assert sol.n_steps >= 100


# ----------------------------------------------------------------------------- the compiled engine's steps
@pytest.fixture(scope="module")
def paper_two_level():
    from hierflat.scenario import load_scenarios

    return load_scenarios("paper_quadrotor")["two_level"].build()


@pytest.mark.parametrize("tab", [DOPRI5, TSIT5], ids=lambda t: t.name)
@pytest.mark.parametrize("rtol", [1e-6, 1e-8, 1e-10])
def test_reference_takes_the_engines_steps(paper_two_level, rtol, tab):
    import hierflat

    b = paper_two_level
    T = np.linspace(*b.t_span, 201)
    kw = dict(t_eval=T, rtol=rtol, atol=rtol / 100, integrator=tab.name.lower())
    res = hierflat.simulate(b.plant, b.controller, b.x0, b.t_span, **kw)
    rhs = compiled_closed_loop_rhs(b.controller, b.plant)
    ours = integrate(rhs, b.t_span[0], b.x0, T, tableau=tab, rtol=rtol, atol=rtol / 100)
    assert ours.nfev == res.rhs_evaluations
    # the same steps; only the dense output's evaluation order differs
    np.testing.assert_allclose(ours.y, res.x, rtol=0, atol=1e-13 * np.abs(res.x).max())


def test_reference_on_the_public_closed_loop(paper_two_level):
    # interop's closed loop is the same function up to rounding; the accept/reject sequence of this
    # loop is sensitive to last-bit differences, so the count agrees closely but not exactly
    import hierflat
    from hierflat.interop import closed_loop_iosystem

    b = paper_two_level
    cl = closed_loop_iosystem(b.plant, b.controller)
    T = np.linspace(*b.t_span, 21)
    rtol = 1e-8
    kw = dict(t_eval=T, rtol=rtol, atol=rtol / 100, integrator="dopri5")
    res = hierflat.simulate(b.plant, b.controller, b.x0, b.t_span, **kw)
    ours = integrate(lambda t, y: cl.updfcn(t, y, np.zeros(0), {}), b.t_span[0], b.x0, T, rtol=rtol, atol=rtol / 100)
    assert abs(ours.nfev - res.rhs_evaluations) <= 0.05 * res.rhs_evaluations
    assert np.abs(ours.y - res.x).max() < 10 * rtol * np.abs(res.x).max()
