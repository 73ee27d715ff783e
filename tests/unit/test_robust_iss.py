"""Input-to-state simulation functions (hierflat.robust.iss): the bound with a disturbance is never exceeded,
also by worst-case inputs aligned with the gradient of V, and it is tight within a stated factor."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from hierflat import LinearSystem, abstract, simulation_function
from hierflat.robust import ISSGains, gain_of, iss_gains


def design(rds, lam):
    sys_ = LinearSystem.brunovsky(rds)
    return simulation_function(sys_, abstract(sys_), decay=lam)


def fly_error(sf, gains, e0, v_of, d_of, t_end):
    """The error system ė = (A+BK)e + (BR − PG)v + E d of the interface (4), integrated tightly."""
    Acl, X = sf.closed_loop

    def f(t, e):
        return Acl @ e + X @ v_of(t, e) + gains.E @ d_of(t, e)

    sol = solve_ivp(f, (0.0, t_end), e0, rtol=1e-10, atol=1e-13, max_step=0.02, dense_output=True)
    assert sol.success
    t = np.linspace(0.0, t_end, 801)
    return t, sol.sol(t).T


def aligned(Mat, sf, size):
    """An input of norm ``size`` along Matᵀ M e, the direction that increases V fastest."""

    def of(t, e):
        s = Mat.T @ sf.M @ e
        return size * s / math.sqrt(float(s @ s) + 1e-300)

    return of


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rds=st.lists(st.integers(1, 3), min_size=1, max_size=2),
    lam=st.floats(0.3, 3.0),
    v_max=st.floats(0.0, 2.0),
    d_max=st.floats(0.0, 2.0),
    channel=st.sampled_from(["inputs", "state"]),
    worst=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_the_robust_bound_is_never_exceeded(rds, lam, v_max, d_max, channel, worst, seed):
    sf = design(rds, lam)
    g = iss_gains(sf, channel)
    rng = np.random.default_rng(seed)
    n, q = sf.system.n, g.E.shape[1]
    e0 = rng.normal(size=n) * rng.choice([0.0, 0.1, 1.0])
    Acl, X = sf.closed_loop
    if worst:  # both inputs along the gradient of V, at their full size
        v_of, d_of = aligned(X, sf, v_max), aligned(g.E, sf, d_max)
    else:  # random piecewise-constant inputs within their norms
        vs = rng.normal(size=(50, X.shape[1]))
        ds = rng.normal(size=(50, q))
        vs *= v_max * rng.uniform(0, 1, (50, 1)) / np.linalg.norm(vs, axis=1, keepdims=True)
        ds *= d_max * rng.uniform(0, 1, (50, 1)) / np.linalg.norm(ds, axis=1, keepdims=True)
        t_end = 8.0 / lam

        def v_of(t, e):
            return vs[min(int(t / t_end * 50), 49)]

        def d_of(t, e):
            return ds[min(int(t / t_end * 50), 49)]

    t, e = fly_error(sf, g, e0, v_of, d_of, 8.0 / lam)
    V = np.sqrt(np.einsum("ti,ij,tj->t", e, sf.M, e))
    y = np.linalg.norm(e @ sf.system.C.T, axis=1)
    V0 = float(np.sqrt(e0 @ sf.M @ e0))
    env = g.bound_over_time(t, V0, v_max, d_max)
    slack = 1e-7 * (1.0 + env) + 1e-11  # (the integration's own error)
    assert np.all(V * g.output_factor <= env + slack), float(np.max(V * g.output_factor - env))
    assert np.all(y <= env + slack)
    assert np.all(env <= g.bound(V0, v_max, d_max) + slack)


@pytest.mark.parametrize("rds, lam", [([1], 1.0), ([2], 1.0), ([3], 1.0), ([4], 3.0), ([2, 2], 1.0)])
def test_the_bound_is_tight_within_a_stated_factor(rds, lam):
    # from rest, a disturbance of norm 1 along the gradient of V (the worst case for V): V reaches at least
    # 60 % of the radius (γ_d‖d‖∞)/λ' (measured: 100 % for one integrator, 65 % for two, 82 % for three,
    # 85 % for four), the output ‖Ce‖ at least 30 % of the bound (measured 33–52 %: ‖Ce‖ ≤ V is the loss)
    sf = design(rds, lam)
    g = iss_gains(sf)
    e0 = np.zeros(sf.system.n)
    e0[-1] = 1e-12  # (the gradient direction needs e ≠ 0)
    zero = np.zeros(sf.closed_loop[1].shape[1])
    t, e = fly_error(sf, g, e0, lambda t, e: zero, aligned(g.E, sf, 1.0), 40.0 / lam)
    V = np.sqrt(np.einsum("ti,ij,tj->t", e, sf.M, e))
    y = np.linalg.norm(e @ sf.system.C.T, axis=1)
    assert V.max() <= g.radius(0.0, 1.0) * (1 + 1e-7)
    assert V.max() >= 0.6 * g.radius(0.0, 1.0)
    assert y.max() >= 0.3 * g.bound(0.0, 0.0, 1.0)


def test_without_a_disturbance_it_is_eq_7_with_the_decay_m_proves():
    sf = design([2, 2], 1.0)
    g = iss_gains(sf)
    assert g.decay >= sf.decay * (1 - 1e-8) and g.output_factor == 1.0
    # γ_v / λ is the paper's γ gain (eq. 5), to the rounding up of the certified gain
    assert g.gamma_v / sf.decay == pytest.approx(sf.gamma_gain, rel=1e-8)
    z0, xi0 = np.zeros(2), np.array([0.3, 0.0, -0.2, 0.1])
    assert g.bound(sf.value(z0, xi0), 0.5) <= sf.bound(z0, xi0, 0.5) * (1 + 1e-8)
    # one integrator: the disk region puts the pole beyond −λ, and the decay M proves is that pole
    one = design([1], 1.0)
    assert iss_gains(one).decay == pytest.approx(-float(one.closed_loop[0][0, 0]), rel=1e-7)


def test_a_gain_is_rounded_up_and_checked():
    M = np.array([[2.0, 0.3], [0.3, 1.0]])
    X = np.array([[1.0], [0.5]])
    gam = gain_of(M, X)
    exact = math.sqrt(float((X.T @ M @ X)[0, 0]))
    assert exact <= gam <= exact * (1 + 1e-8)
    assert gain_of(M, np.zeros((2, 0))) == 0.0


def test_largest_disturbance_inverts_the_bound():
    g = iss_gains(design([2], 1.0))
    d = g.largest_disturbance(0.2, v_inf=0.05)
    assert g.bound(0.0, 0.05, d) == pytest.approx(0.2, rel=1e-12)
    assert g.largest_disturbance(0.2, v_inf=0.05, V0=0.5) == 0.0  # the start alone exceeds it
    assert g.largest_disturbance(1e-9, v_inf=1.0) == 0.0  # the plan's speed alone exceeds it
    with pytest.raises(ValueError, match="positive error bound"):
        g.largest_disturbance(0.0, v_inf=0.0)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda g: g.bound(-1.0, 0.0), "V0 must be a finite norm >= 0"),
        (lambda g: g.radius(0.0, float("nan")), "d_inf must be a finite norm >= 0"),
        (lambda g: g.bound_over_time([-1.0], 0.0, 0.0), "t >= t0"),
    ],
)
def test_bad_arguments_say_what_is_wrong(call, match):
    with pytest.raises(ValueError, match=match):
        call(iss_gains(design([1], 1.0)))


def test_a_channel_of_the_wrong_shape_is_refused():
    sf = design([2], 1.0)
    with pytest.raises(ValueError, match=r"E must be a finite \(2, q\) matrix"):
        iss_gains(sf, np.ones((3, 1)))
    with pytest.raises(ValueError, match="channel must be 'inputs', 'state'"):
        iss_gains(sf, "everywhere")
    assert isinstance(iss_gains(sf, [1.0, 0.0]), ISSGains)  # a vector is one column


def test_a_design_whose_certificate_fails_gives_no_bound():
    import dataclasses

    sf = design([2], 1.0)
    broken = dataclasses.replace(sf, M=np.eye(2) * 1e-3)  # M ≽ CᵀC fails
    with pytest.raises(ValueError, match="certificate of this design fails"):
        iss_gains(broken)


def test_a_constant_input_disturbance_on_a_plant_stays_under_the_robust_bound():
    """End to end: hierflat.simulate with a constant disturbance of a double integrator's inputs."""
    from hierflat import TwoLevelController, simulate
    from hierflat.linearization import feedback_linearize
    from hierflat.planning import straight_line
    from hierflat.systems import ControlAffineSystem

    x, xd, u = sp.symbols("x x_dot u", real=True)
    plant = ControlAffineSystem(states=[x, xd], inputs=[u], f=[xd, 0], g=[[0], [1]], outputs=[x], name="cart")
    lin = feedback_linearize(plant)  # a = 0, b = 1: the disturbance of w is the disturbance of u
    sf = simulation_function(lin.linear_system, abstract(lin.linear_system), decay=1.0)
    plan = straight_line([0.0], [2.0], 0.0, 10.0)
    g = iss_gains(sf)
    x0 = np.array([0.1, 0.0])
    for d in (0.5, -5.0):
        res = simulate(plant, TwoLevelController(lin, sf, plan), x0, (0.0, 10.0), disturbance=[d], t_eval=501)
        assert res.ok
        env = g.bound_over_time(res.t, res.bound_initial, v_inf=0.2, d_inf=abs(d))
        assert np.all(res.output_error <= env * (1 + 1e-7) + 1e-10)
        if abs(d) > 1:  # the nominal bound (7) does not cover a large disturbance; the robust one does
            assert res.max_output_error > res.bound
