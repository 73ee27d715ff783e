"""Lemma 1, Theorem 2 and eqs. (3)–(7): certified simulation functions.

The property tests integrate Σ1 driven by the interface (4) together with Σ2
driven by a random smooth bounded v(t) and check, along the whole trajectory,

* the bound (7):  ‖y(t) − η(t)‖ ≤ max{V(z0, ξ0), γ(‖v‖∞)};
* Lemma 1's decay, in the exact comparison form we can derive:
  with e = ξ − Pz, ė = (A+BK)e + (BR − PG)v, so V = ‖√M e‖ obeys
  V̇ ≤ −λV + ‖√M(BR − PG)‖‖v(t)‖ = −λV + λγ(‖v(t)‖).  Hence V(t) ≤ w(t), where
  ẇ = −λw + λγ(‖v(t)‖), w(0) = V(0) (integrated alongside), and therefore
  V(t) ≤ e^{−λt}V(0) + (1 − e^{−λt})γ(‖v‖∞) ≤ max{V(0), γ(‖v‖∞)}.
  (The shorter "V(t) ≤ max{e^{−λt}V(0), γ(‖v‖∞)}" is false in general: with
  V(0) = 2, γ = 1 and e^{−λt} = ½ the true bound is 1.5 > 1.)
"""

import dataclasses

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from hierflat.abstraction import abstract
from hierflat.errors import InfeasibleLMIError
from hierflat.simfunction import (
    SimulationFunction,
    certify_lemma1,
    default_R_rule,
    min_gamma_R,
    min_gamma_R_range,
    simulation_function,
    zero_lag_R,
)
from hierflat.systems import LinearSystem

# The paper's gains (Section IV) for one 4-chain.
KB_PAPER = {
    3.0: 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025]),
    10.0: 1e5 * np.array([-2.13, -0.41, -0.0281, -0.0007]),
}
R_PAPER = {3.0: 119.868, 10.0: 2.88e3}

SLACK = 1e-6  # relative numerical slack on the inequalities


def random_controllable(seed: int, n: int, m: int) -> LinearSystem:
    """Gaussian (A, B, C) with rank C = m whose controllability matrix is not nearly singular."""
    rng = np.random.default_rng(seed)
    for _ in range(100):
        A, B, C = rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(m, n))
        ctrb = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
        sv = np.linalg.svd(ctrb, compute_uv=False)
        if sv[-1] > 1e-2 * sv[0] and np.linalg.matrix_rank(C) == m:
            return LinearSystem(A, B, C)
    raise AssertionError("no controllable draw")  # pragma: no cover


def smooth_input(rng, k: int, scale: float, omega_max: float):
    """v(t) = a0 + Σ a_j sin(ω_j t + φ_j) and a certified bound on sup_t ‖v(t)‖ (triangle inequality)."""
    a = rng.normal(size=(4, k)) * scale
    om = rng.uniform(0.1, omega_max, size=3)
    ph = rng.uniform(0, 2 * np.pi, size=3)

    def v(t):
        return a[0] + np.sin(om * t + ph) @ a[1:]

    return v, float(np.linalg.norm(a, axis=1).sum())


def simulate(sf: SimulationFunction, v, xi0, z0, T: float, n_eval: int = 600):
    """Integrate Σ1 with the interface (4), Σ2, and the comparison ODE ẇ = −λw + λγ(‖v‖)."""
    sys, ab = sf.system, sf.abstraction
    A, B, F, G = sys.A, sys.B, ab.F, ab.G
    n, p = sys.n, ab.p
    lam, gg = sf.decay, sf.gamma_gain

    def rhs(t, s):
        xi, z = s[:n], s[n : n + p]
        vt = v(t)
        u = sf.interface(vt, z, xi)
        return np.concatenate([A @ xi + B @ u, F @ z + G @ vt, [-lam * s[-1] + lam * gg * np.linalg.norm(vt)]])

    s0 = np.concatenate([xi0, z0, [sf.value(z0, xi0)]])
    t_eval = np.linspace(0, T, n_eval)
    sol = solve_ivp(rhs, (0, T), s0, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert sol.success, sol.message
    xi, z, w = sol.y[:n].T, sol.y[n : n + p].T, sol.y[-1]
    return sol.t, xi, z, w


def check_trajectory(sf: SimulationFunction, v, v_inf, xi0, z0, T):
    t, xi, z, w = simulate(sf, v, xi0, z0, T)
    sys, ab = sf.system, sf.abstraction
    err = np.linalg.norm(xi @ sys.C.T - z @ ab.H.T, axis=1)  # ‖y − η‖
    V = sf.value(z, xi)
    V0, g_inf = sf.value(z0, xi0), sf.gamma(v_inf)
    bound = sf.bound(z0, xi0, v_inf)
    assert bound == max(V0, g_inf)
    abs_slack = 1e-9 * (1 + np.abs(xi).max())
    # eq. (7) along the whole trajectory, and ‖y − η‖ ≤ V (M ≽ CᵀC)
    assert np.all(err <= bound * (1 + SLACK) + abs_slack), (err.max(), bound)
    assert np.all(err <= V * (1 + SLACK) + abs_slack)
    # Lemma 1 decay: V ≤ w (comparison ODE) ≤ e^{−λt}V0 + (1 − e^{−λt})γ(‖v‖∞)
    assert np.all(V <= w * (1 + SLACK) + abs_slack), np.max(V - w)
    decay = np.exp(-sf.decay * t)
    assert np.all(V <= (decay * V0 + (1 - decay) * g_inf) * (1 + SLACK) + abs_slack)
    # the same envelope from the library, evaluated with what the certificate proves
    env = sf.bound_over_time(t, z0, xi0, v_inf)
    assert env[0] == pytest.approx(V0 * max(1.0, np.sqrt(sf.certificate().output_ratio)), rel=1e-12)
    assert np.all(err <= env * (1 + SLACK) + abs_slack) and np.all(V <= env * (1 + SLACK) + abs_slack)
    assert np.all(env <= bound * (1 + 1e-8))
    return err, V, bound


# ----------------------------------------------------------------------------- property tests
@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 6),
    m=st.integers(1, 2),
    lam=st.floats(0.2, 3.0),
    r_rule=st.sampled_from(["min_gamma", "zero_lag"]),
    k_given=st.booleans(),
)
def test_bound7_and_decay_on_random_controllable_systems(seed, n, m, lam, r_rule, k_given):
    m = min(m, n)
    sys = random_controllable(seed, n, m)
    ab = abstract(sys)
    K = simulation_function(sys, ab, decay=1.5 * lam).K if k_given else None
    sf = simulation_function(sys, ab, decay=lam, K=K, R=r_rule)
    assert sf.certificate().passed
    rng = np.random.default_rng(seed)
    v, v_inf = smooth_input(rng, ab.k, scale=float(rng.uniform(0.1, 2.0)), omega_max=3 * lam)
    xi0 = rng.normal(size=n)
    z0 = ab.Pi @ xi0 if rng.random() < 0.5 else rng.normal(size=ab.p)
    # Theorem 1 does not choose F: the abstract system ż = Fz + Gv may be strongly unstable (seed
    # 1247324 gives F = 92). The bound holds for any horizon, but a random open-loop v then drives z to
    # 1e40 and the test would compare rounding errors; keep e^{FT} within three e-folds.
    growth = max(0.0, float(np.max(np.linalg.eigvals(ab.F).real))) if ab.p else 0.0
    T = 6.0 / lam if growth == 0.0 else min(6.0 / lam, 3.0 / growth)
    check_trajectory(sf, v, v_inf, xi0, z0, T=T)


@settings(max_examples=30, deadline=None)
@given(
    rs=st.lists(st.integers(1, 4), min_size=1, max_size=2),
    lam=st.floats(0.5, 12.0),
    seed=st.integers(0, 2**32 - 1),
    r_rule=st.sampled_from(["min_gamma", "zero_lag"]),
)
def test_bound7_and_decay_on_brunovsky_systems(rs, lam, seed, r_rule):
    sys = LinearSystem.brunovsky(rs)
    ab = abstract(sys)
    sf = simulation_function(sys, ab, decay=lam, R=r_rule)
    assert sf.certificate().passed
    assert len(sf.blocks) == len(rs)
    rng = np.random.default_rng(seed)
    v, v_inf = smooth_input(rng, ab.k, scale=float(rng.uniform(0.1, 2.0)), omega_max=2 * lam)
    xi0 = rng.normal(size=sys.n)
    z0 = ab.Pi @ xi0 + (rng.normal(size=ab.p) if rng.random() < 0.5 else 0.0)
    check_trajectory(sf, v, v_inf, xi0, z0, T=6.0 / lam)


def test_gamma_term_is_nearly_reached_with_constant_input():
    """Start on the relation (V0 = 0), v constant: ‖y − η‖ climbs to its steady value ≤ γ‖v‖."""
    sys = LinearSystem.brunovsky([4])
    sf = simulation_function(sys, decay=3.0, R="min_gamma")
    v = np.array([0.25])
    err, V, bound = check_trajectory(sf, lambda t: v, 0.25, np.zeros(4), np.zeros(1), T=6.0)
    assert bound == pytest.approx(sf.gamma(0.25))
    steady = abs(sf.steady_output_error(v)[0])
    assert err[-1] == pytest.approx(steady, rel=1e-6)
    assert 0.3 * bound < steady <= bound  # the bound is not vacuous


# ----------------------------------------------------------------------------- chains, paper
@pytest.mark.parametrize("lam", [1.0, 3.0, 10.0, 20.0])
def test_chain_design_certified(lam):
    sys = LinearSystem.brunovsky([4])
    sf = simulation_function(sys, abstract(sys), decay=lam, R="min_gamma")
    cert = sf.certificate()
    assert cert.passed and cert.output_ratio <= 1 and cert.certified_decay >= lam
    assert cert.min_eig_output >= -1e-9 * np.abs(sf.M).max()
    poles = np.linalg.eigvals(sys.A + sys.B @ sf.K)
    centre, radius = sf.region
    assert (centre, radius) == (-3 * lam, 2 * lam)
    assert np.all(np.abs(poles - centre) <= radius * (1 + 1e-6))  # the default disk
    assert sf.R_rule == "min_gamma"
    np.testing.assert_allclose(sf.R, min_gamma_R(sys, sf.abstraction, sf.M))


def test_chain_designs_are_time_scale_covariant():
    """With the default disk scaled by λ, t ↦ λt maps the λ = 1 design to every other one:
    γ·λ is constant, R ∝ λ³ and k_j ∝ λ^{5−j} (exact for the optimal value, checked to solver accuracy)."""
    sys = LinearSystem.brunovsky([4])
    ab = abstract(sys)
    ref = simulation_function(sys, ab, decay=1.0, R="min_gamma")
    for lam in (3.0, 10.0, 20.0):
        sf = simulation_function(sys, ab, decay=lam, R="min_gamma")
        assert sf.gamma_gain * lam == pytest.approx(ref.gamma_gain, rel=1e-4)
        assert sf.R[0, 0] / lam**3 == pytest.approx(ref.R[0, 0], rel=1e-4)
        # K is not unique at the optimum (γ does not pin every direction of (W, Y)), so the
        # solver's point moves a little between the scaled problems.
        np.testing.assert_allclose(sf.K[0] / lam ** np.arange(4, 0, -1), ref.K[0], rtol=3e-2)


@pytest.mark.parametrize("lam", [3.0, 10.0])
def test_paper_gains_accepted_with_valid_M(lam):
    """The paper's K_b for λ = 3 and λ = 10 certify their decay with some M ≽ CᵀC.

    Measured R (12-state quadrotor, K = diag(K_b, K_b, K_b), M minimising γ with R free):
      λ = 3:  R(6) ≈ 829.41 I3, γ ≈ 0.4236·‖v‖   (paper: R = 119.868 I3)
      λ = 10: R(6) ≈ 17518.6 I3, γ ≈ 0.1457·‖v‖  (paper: R = 2.88e3 I3)
    and the zero-lag R is exactly −k2: 1678 and 41000.  The paper's R is not
    eq. (6) for this M; being different, it gives a larger γ (asserted below).
    """
    sys = LinearSystem.brunovsky([4, 4, 4])
    ab = abstract(sys)
    K = np.kron(np.eye(3), KB_PAPER[lam][None, :])
    assert np.max(np.linalg.eigvals(sys.A + sys.B @ K).real) < -lam
    sf = simulation_function(sys, ab, decay=lam, R="min_gamma", K=K)
    cert = sf.certificate()
    assert cert.passed, cert.message
    assert sf.K_given and sf.region is None
    np.testing.assert_array_equal(sf.K, K)
    assert len(sf.blocks) == 3
    r = np.diag(sf.R)
    assert np.allclose(r, r[0]) and np.allclose(sf.R - np.diag(r), 0)
    assert r[0] > 0
    # eq. (6) is minimal: the paper's R (same M, K) gives a larger γ
    gamma_paper = dataclasses.replace(sf, R=R_PAPER[lam] * np.eye(3))
    X = sys.B @ gamma_paper.R - ab.P @ ab.G
    g_paper = np.sqrt(np.linalg.eigvalsh(X.T @ sf.M @ X).max()) / lam
    assert g_paper > sf.gamma_gain
    zl = simulation_function(sys, ab, decay=lam, K=K, R="zero_lag")
    np.testing.assert_allclose(np.diag(zl.R), -KB_PAPER[lam][1], rtol=1e-12)
    assert zl.certificate().passed and zl.gamma_gain > sf.gamma_gain


@pytest.mark.parametrize("lam", [3.0, 10.0])
def test_the_range_of_eq6_R_over_valid_M_holds_every_valid_M(lam):
    """eq. (6)'s R for the γ-minimising M, and for M of faster decays (valid at λ too), lie in the range;
    the printed R lies inside it too, so it is consistent with *some* valid M."""
    lo, hi = min_gamma_R_range(KB_PAPER[lam], lam)
    assert 0 < lo < hi
    chain = LinearSystem.brunovsky([4])
    fastest = -np.max(np.linalg.eigvals(chain.A + chain.B @ KB_PAPER[lam][None, :]).real)
    for decay in (lam, lam + 0.5 * (fastest - lam), lam + 0.9 * (fastest - lam)):
        sf = simulation_function(chain, decay=decay, K=KB_PAPER[lam][None, :], R="min_gamma")
        assert lo * (1 - 1e-6) <= float(sf.R[0, 0]) <= hi * (1 + 1e-6), (decay, sf.R)
    assert lo < R_PAPER[lam] < hi
    with pytest.raises(InfeasibleLMIError, match="not faster"):
        min_gamma_R_range(KB_PAPER[3.0], 5.0)


def test_bound_over_time_refuses_times_before_the_start():
    sf = simulation_function(LinearSystem.brunovsky([2]), decay=1.0)
    with pytest.raises(ValueError, match="t >= t0"):
        sf.bound_over_time([0.0, -1.0], [0.0], [1.0, 0.0], 1.0)


def test_paper_gain_too_slow_for_larger_decay():
    sys = LinearSystem.brunovsky([4])
    with pytest.raises(InfeasibleLMIError, match="spectral abscissa is -10.49"):
        simulation_function(sys, decay=10.6, K=KB_PAPER[10.0][None, :])


# ----------------------------------------------------------------------------- R choices
def test_min_gamma_R_is_minimal():
    """eq. (6) minimises ‖√M(BR − PG)‖ over R for a fixed M."""
    rng = np.random.default_rng(4)
    for seed in range(5):
        sys = random_controllable(seed, 4, 2)
        sf = simulation_function(sys, decay=1.0, R="min_gamma")
        PG = sf.abstraction.P @ sf.abstraction.G

        def gam(R, B=sys.B, PG=PG, M=sf.M):
            X = B @ R - PG
            return np.sqrt(np.linalg.eigvalsh(X.T @ M @ X).max())

        best = gam(sf.R)
        assert best == pytest.approx(sf.gamma_gain * sf.decay, rel=1e-12)
        for _ in range(20):
            assert gam(sf.R + 1e-3 * rng.normal(size=sf.R.shape)) >= best * (1 - 1e-12)


def test_zero_lag_removes_ramp_lag():
    sys = LinearSystem.brunovsky([4])
    ab = abstract(sys)
    mg = simulation_function(sys, ab, decay=3.0, R="min_gamma")
    zl = simulation_function(sys, ab, decay=3.0, R="zero_lag")
    np.testing.assert_allclose(zl.K, mg.K)  # same K, different R
    assert zl.R[0, 0] == pytest.approx(-mg.K[0, 1], rel=1e-12)  # R = −k2 for a chain
    np.testing.assert_allclose(zl.R, zero_lag_R(sys, ab, zl.K))
    v = np.array([0.25])  # straight-line plan: ż = 0.25
    assert abs(zl.steady_output_error(v)[0]) < 1e-12
    assert abs(mg.steady_output_error(v)[0]) > 0.05
    assert zl.gamma_gain > mg.gamma_gain  # zero lag costs worst-case γ
    for sf, expected in ((zl, 0.0), (mg, mg.steady_output_error(v)[0])):
        t, xi, z, _ = simulate(sf, lambda t: v, np.zeros(4), np.zeros(1), T=8.0)
        final = xi[-1, 0] - z[-1, 0]
        assert final == pytest.approx(expected, abs=1e-7)


def test_default_R_tracks_a_moving_plan_without_lag():
    """R="auto" (the default) is zero_lag where it exists: no steady error behind a ramp."""
    sys = LinearSystem.brunovsky([4, 2])
    sf = simulation_function(sys, decay=2.0)
    assert sf.R_rule == "zero_lag" and sf.certificate().passed
    np.testing.assert_allclose(sf.R, zero_lag_R(sys, sf.abstraction, sf.K))
    v = np.array([0.7, -0.3])
    assert np.abs(sf.steady_output_error(v)).max() < 1e-9
    mg = simulation_function(sys, decay=2.0, R="min_gamma")
    assert np.abs(mg.steady_output_error(v)).max() > 1e-2  # eq. (6) lags: the default is a real change


def test_default_R_falls_back_to_eq6_where_zero_lag_does_not_exist():
    """A zero at s = 0 (or more outputs than inputs) has no zero-lag R: "auto" gives eq. (6)."""
    A = np.array([[0.0, 1.0], [-1.0, -2.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, 1.0]])  # C(sI − A)⁻¹B = s/(s + 1)²: a transmission zero at s = 0
    assert default_R_rule((A, B, C)) == "min_gamma"
    with pytest.raises(ValueError, match="transmission zero at s = 0"):
        zero_lag_R((A, B, C), abstract((A, B, C)), [[-2.0, -3.0]])
    sf = simulation_function((A, B, C), decay=0.5)
    assert sf.R_rule == "min_gamma" and sf.certificate().passed
    assert default_R_rule((np.zeros((2, 2)), np.eye(2)[:, :1], np.eye(2))) == "min_gamma"  # p > m


def test_zero_lag_on_random_system():
    sys = random_controllable(21, 5, 2)
    sf = simulation_function(sys, decay=0.8, R="zero_lag")
    assert sf.certificate().passed
    v = np.array([1.0, -0.5, 0.3, 0.2][: sf.abstraction.k])
    assert np.abs(sf.steady_output_error(v)).max() < 1e-9


def test_given_R_is_used():
    sys = LinearSystem.brunovsky([3])
    sf = simulation_function(sys, decay=2.0, R=[[5.0]])
    assert sf.R_rule == "given" and sf.R[0, 0] == 5.0 and sf.certificate().passed
    X = sys.B * 5.0 - sf.abstraction.P @ sf.abstraction.G
    assert sf.gamma_gain == pytest.approx(np.sqrt(X.T @ sf.M @ X).item() / 2.0)


# ----------------------------------------------------------------------------- structure, API
def test_block_diagonal_quadrotor_design():
    sys = LinearSystem.brunovsky([4, 4, 4])
    ab = abstract(sys)
    sf = simulation_function(sys, ab, decay=3.0, R="min_gamma")
    one = simulation_function(LinearSystem.brunovsky([4]), decay=3.0, R="min_gamma")
    assert sf.blocks == ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11))
    np.testing.assert_allclose(sf.M, np.kron(np.eye(3), one.M))
    np.testing.assert_allclose(sf.K, np.kron(np.eye(3), one.K))
    np.testing.assert_allclose(sf.R, np.kron(np.eye(3), one.R))
    assert sf.gamma_gain == pytest.approx(one.gamma_gain)
    whole = simulation_function(sys, ab, decay=3.0, R="min_gamma", split_blocks=False)
    assert len(whole.blocks) == 1 and whole.certificate().passed
    assert whole.gamma_gain == pytest.approx(sf.gamma_gain, rel=1e-4)  # same optimum


def test_every_design_returned_is_certified():
    designs = []
    for lam in (0.5, 2.0):
        for seed, (n, m) in enumerate([(2, 1), (3, 1), (4, 2), (6, 2)]):
            sys = random_controllable(100 + seed, n, m)
            designs.append(simulation_function(sys, decay=lam))
            designs.append(simulation_function(sys, decay=lam, R="zero_lag"))
            designs.append(simulation_function(sys, abstract(sys, P=np.eye(n)), decay=lam))
        designs.append(simulation_function(LinearSystem.brunovsky([2, 3]), decay=lam, region=(-4 * lam, 3 * lam)))
    for sf in designs:
        cert = sf.certificate()
        assert cert.passed, cert.message
        ev_out = np.linalg.eigvalsh(sf.M - sf.system.C.T @ sf.system.C)
        assert ev_out.min() == pytest.approx(cert.min_eig_output, abs=1e-9 * np.abs(sf.M).max())


def test_trivial_abstraction_gives_zero_gamma():
    """P = I (Σ2 = Σ1): R = I makes BR − PG = 0, so γ = 0 and the bound is V(z0, ξ0)."""
    sys = random_controllable(8, 3, 1)
    sf = simulation_function(sys, abstract(sys, P=np.eye(3)), decay=1.0)
    assert sf.gamma_gain < 1e-9
    np.testing.assert_allclose(sf.R, np.eye(1), atol=1e-9)


def test_interface_value_bound_formulas():
    sys = random_controllable(9, 4, 2)
    sf = simulation_function(sys, decay=1.0)
    ab = sf.abstraction
    rng = np.random.default_rng(0)
    v, z, xi = rng.normal(size=ab.k), rng.normal(size=ab.p), rng.normal(size=4)
    u = sf.interface(v, z, xi)
    np.testing.assert_allclose(u, sf.R @ v + ab.Q @ z + sf.K @ (xi - ab.P @ z))
    e = ab.P @ z - xi
    assert sf.value(z, xi) == pytest.approx(np.sqrt(e @ sf.M @ e))
    assert sf.bound(z, xi, 2.0) == max(sf.value(z, xi), 2.0 * sf.gamma_gain)
    assert sf.gamma(2.0) == pytest.approx(2.0 * sf.gamma_gain)
    # broadcasting over samples
    Z, X, Vv = rng.normal(size=(7, ab.p)), rng.normal(size=(7, 4)), rng.normal(size=(7, ab.k))
    assert sf.value(Z, X).shape == (7,)
    assert sf.interface(Vv, Z, X).shape == (7, 2)
    np.testing.assert_allclose(sf.interface(Vv, Z, X)[3], sf.interface(Vv[3], Z[3], X[3]))
    with pytest.raises(ValueError, match="norm"):
        sf.gamma(-1.0)


def test_accepts_statespace():
    ss = control.ss([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    sf = simulation_function(ss, decay=1.0)
    assert isinstance(sf.system, LinearSystem) and sf.certificate().passed
    assert sf.abstraction.form == "theorem3"


def test_result_frozen_and_read_only():
    sf = simulation_function(LinearSystem.brunovsky([2]), decay=1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sf.decay = 2.0  # type: ignore[misc]
    for name in ("M", "K", "R"):
        with pytest.raises(ValueError):
            getattr(sf, name)[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        sf.certificate().passed = False  # type: ignore[misc]


# ----------------------------------------------------------------------------- certificate
def test_certificate_on_scalar_example():
    """ẋ = u, y = x, K = −3, M = m: decay 3, M ≽ CᵀC ⇔ m ≥ 1."""
    sys = LinearSystem.brunovsky([1])
    c = certify_lemma1(sys, [[1.0]], [[-3.0]], 2.0)
    assert c.passed and c.certified_decay == pytest.approx(3.0) and c.output_ratio == pytest.approx(1.0)
    assert c.min_eig_decay == pytest.approx(2.0) and c.min_eig_output == pytest.approx(0.0)
    c = certify_lemma1(sys, [[0.5]], [[-3.0]], 2.0)
    assert not c.passed and "CᵀC" in c.message and c.output_ratio == pytest.approx(2.0)
    c = certify_lemma1(sys, [[1.0]], [[-1.5]], 2.0)
    assert not c.passed and "decay" in c.message and c.certified_decay == pytest.approx(1.5)
    c = certify_lemma1(LinearSystem.brunovsky([2]), [[1.0, 1.0], [0.0, 1.0]], [[-1.0, -2.0]], 0.1)
    assert not c.passed and not c.positive_definite
    with pytest.raises(ValueError, match="shape"):
        certify_lemma1(sys, np.eye(2), [[-1.0]], 1.0)


def test_certificate_rejects_perturbed_design():
    sys = LinearSystem.brunovsky([4])
    sf = simulation_function(sys, decay=3.0)
    assert sf.certificate().passed
    assert not certify_lemma1(sys, 0.99 * sf.M, sf.K, 3.0).passed  # M ≽ CᵀC is tight
    assert not certify_lemma1(sys, sf.M, sf.K, 3.0 * 1.5).passed


# ----------------------------------------------------------------------------- errors
def test_bad_inputs_raise_clear_errors():
    sys = LinearSystem.brunovsky([2])
    for lam in (0.0, -1.0, float("nan"), float("inf"), "fast"):
        with pytest.raises(ValueError, match="decay"):
            simulation_function(sys, decay=lam)
    with pytest.raises(ValueError, match="K must be a finite 1 x 2"):
        simulation_function(sys, decay=1.0, K=[[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match="R must be a finite 1 x 1"):
        simulation_function(sys, decay=1.0, R=np.ones((2, 2)))
    with pytest.raises(ValueError, match="R must be 'auto', 'min_gamma', 'zero_lag'"):
        simulation_function(sys, decay=1.0, R="eq6")
    with pytest.raises(ValueError, match="lies right of"):
        simulation_function(sys, decay=1.0, region=(-0.5, 0.4))
    with pytest.raises(ValueError, match="region"):
        simulation_function(sys, decay=1.0, region=(-3.0, -1.0))
    with pytest.raises(ValueError, match="cond_bound"):
        simulation_function(sys, decay=1.0, cond_bound=0.5)
    with pytest.raises(TypeError, match="Abstraction"):
        simulation_function(sys, "theorem3", decay=1.0)
    with pytest.raises(ValueError, match="different system"):
        simulation_function(sys, abstract(LinearSystem.brunovsky([3])), decay=1.0)


def test_non_stabilizing_and_slow_K():
    sys = LinearSystem.brunovsky([2])
    with pytest.raises(InfeasibleLMIError, match="not Hurwitz"):
        simulation_function(sys, decay=1.0, K=[[1.0, -1.0]])
    with pytest.raises(InfeasibleLMIError, match="use decay < 1"):
        simulation_function(sys, decay=2.0, K=[[-1.0, -2.0]])  # double pole at −1


def test_infeasible_problems_name_the_constraint():
    # an uncontrollable mode at s = −0.5 cannot be moved: decay 1 is impossible
    A = np.diag([-0.5, 0.0])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 1.0]])
    with pytest.raises(InfeasibleLMIError, match="not controllable.*decay < 0.5"):
        simulation_function((A, B, C), decay=1.0)
    assert simulation_function((A, B, C), decay=0.4).certificate().passed
    # cond(M̃) ≤ 1 is impossible for a chain
    with pytest.raises(InfeasibleLMIError, match="cond_bound"):
        simulation_function(LinearSystem.brunovsky([4]), decay=3.0, cond_bound=1.0)


def test_zero_lag_needs_no_zero_at_origin():
    # C(sI − A)⁻¹B = s/(s + 1)²: a transmission zero at s = 0
    A = np.array([[0.0, 1.0], [-1.0, -2.0]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, 1.0]])
    with pytest.raises(ValueError, match="zero at s = 0"):
        simulation_function((A, B, C), decay=0.5, R="zero_lag")
    assert simulation_function((A, B, C), decay=0.5, R="min_gamma").certificate().passed


def test_bound7_on_a_system_whose_abstraction_is_unstable():
    """The draw hypothesis found (F = 92): the bound holds over the horizon the states stay representable."""
    sys = random_controllable(1247324, 2, 1)
    ab = abstract(sys)
    assert np.max(np.linalg.eigvals(ab.F).real) > 50
    for lam in (0.5, 1.0):
        sf = simulation_function(sys, ab, decay=lam)
        rng = np.random.default_rng(1247324)
        v, v_inf = smooth_input(rng, ab.k, scale=1.0, omega_max=3 * lam)
        xi0 = rng.normal(size=sys.n)
        check_trajectory(sf, v, v_inf, xi0, ab.Pi @ xi0, T=3.0 / float(np.max(np.linalg.eigvals(ab.F).real)))
