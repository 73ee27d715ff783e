"""Theorem 1 (general abstraction), Theorem 3 (Brunovsky form) and Π-relatedness."""

import dataclasses

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from hierflat.abstraction import Abstraction, abstract, brunovsky_chains
from hierflat.systems import LinearSystem

TOL = 1e-9


def random_system(seed: int, n: int, m: int) -> LinearSystem:
    """A random (A, B, C) with rank B = rank C = m (generic Gaussian entries)."""
    rng = np.random.default_rng(seed)
    return LinearSystem(rng.normal(size=(n, n)), rng.normal(size=(n, m)), rng.normal(size=(m, n)))


def subspace_contains(big: np.ndarray, small: np.ndarray, tol: float = 1e-9) -> bool:
    """im(small) ⊆ im(big), tested by projecting onto an orthonormal basis of im(big)."""
    if small.size == 0:
        return True
    U, sv, _ = np.linalg.svd(big, full_matrices=False)
    U = U[:, sv > 1e-12 * max(1.0, sv[0])]
    miss = small - U @ (U.T @ small)
    return np.linalg.norm(miss) <= tol * (1 + np.linalg.norm(small))


def check_theorem1_identities(sys: LinearSystem, ab: Abstraction, tol: float = TOL) -> None:
    """Every identity of Theorem 1, computed here from the matrices (not via verify())."""
    A, B, C = sys.A, sys.B, sys.C
    P, Pi, D, E, F, H, Q = ab.P, ab.Pi, ab.D, ab.E, ab.F, ab.H, ab.Q
    n, p = P.shape
    assert np.linalg.matrix_rank(P) == p  # P injective
    assert p <= n
    assert np.abs(Pi @ P - np.eye(p)).max() < tol
    assert np.abs(P @ Pi + D @ E - np.eye(n)).max() < tol
    assert p + D.shape[1] == n and np.linalg.matrix_rank(np.hstack([P, D])) == n  # im P ⊕ im D = Rⁿ
    assert np.abs(C @ D).max(initial=0.0) < tol  # im D ⊆ ker C
    assert np.abs(A @ P - (P @ F - B @ Q)).max() < tol * (1 + np.abs(A).max())  # AP = PF − BQ
    assert np.abs(P @ F - (A @ P + B @ Q)).max() < tol * (1 + np.abs(A).max())  # Theorem 2's form
    assert np.abs(H - C @ P).max() < tol
    assert np.abs(C - H @ Pi).max() < tol
    # the two hypotheses on P
    assert subspace_contains(np.hstack([B, P]), A @ P)  # im(AP) ⊆ im(B) + im(P)
    null_c = np.linalg.svd(C)[2][np.linalg.matrix_rank(C) :].T
    assert np.linalg.matrix_rank(np.hstack([P, null_c])) == n  # im(P) + ker(C) = Rⁿ


# ----------------------------------------------------------------------------- Theorem 3
@pytest.mark.parametrize("rs", [(1,), (2,), (4,), (4, 4, 4), (2, 3), (1, 3, 2)])
def test_theorem3_brunovsky(rs):
    sys = LinearSystem.brunovsky(rs)
    ab = abstract(sys)
    m = len(rs)
    assert ab.form == "theorem3"
    firsts = np.cumsum((0,) + rs[:-1])
    expected_P = np.zeros((sum(rs), m))
    expected_P[firsts, np.arange(m)] = 1.0
    np.testing.assert_array_equal(ab.P, expected_P)
    np.testing.assert_array_equal(ab.Pi, expected_P.T)
    for name in ("F", "Q"):
        np.testing.assert_array_equal(getattr(ab, name), np.zeros((m, m)))
    for name in ("G", "H"):
        np.testing.assert_array_equal(getattr(ab, name), np.eye(m))
    # D selects the other states, E = Dᵀ
    np.testing.assert_array_equal(ab.E, ab.D.T)
    assert ab.D.shape == (sum(rs), sum(rs) - m)
    rep = ab.verify()
    assert rep.passed, str(rep)
    assert "G = [Pi B, Pi A D]" not in rep.residuals  # G is redefined in Theorem 3
    check_theorem1_identities(sys, ab)


def test_theorem3_paper_quadrotor_matrices():
    """Section IV: F = 0, G = I3, H = I3, Pᵀ = diag(P4, P4, P4), Π = Pᵀ."""
    ab = abstract(LinearSystem.brunovsky([4, 4, 4]))
    P4 = np.array([[1.0, 0, 0, 0]])
    np.testing.assert_array_equal(ab.P.T, np.kron(np.eye(3), P4))
    np.testing.assert_array_equal(ab.Pi, ab.P.T)
    assert ab.abstract_system.n == 3 and ab.k == 3
    assert ab.chains == ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9, 10, 11))


def test_theorem3_pi_related_with_explicit_v():
    """For all ξ, u: Π(Aξ + Bu) = FΠξ + Gv with v = Π(Aξ + Bu) (G = I), and C = HΠ."""
    sys = LinearSystem.brunovsky([1, 3, 2])
    ab = abstract(sys)
    rng = np.random.default_rng(0)
    for _ in range(20):
        xi, u = rng.normal(size=sys.n), rng.normal(size=sys.m)
        lhs = ab.Pi @ (sys.A @ xi + sys.B @ u)
        v = lhs.copy()
        np.testing.assert_allclose(lhs, ab.F @ ab.Pi @ xi + ab.G @ v, atol=1e-14)
    np.testing.assert_array_equal(sys.C, ab.H @ ab.Pi)


def test_theorem1_form_on_brunovsky_keeps_original_G():
    sys = LinearSystem.brunovsky([4, 4, 4])
    ab = abstract(sys, form="theorem1")
    assert ab.form == "theorem1" and ab.p == 3 and ab.k == 3 + 9
    np.testing.assert_allclose(ab.P, abstract(sys).P, atol=1e-15)  # the same P as Theorem 3
    np.testing.assert_allclose(ab.G, np.hstack([ab.Pi @ sys.B, ab.Pi @ sys.A @ ab.D]), atol=1e-15)
    assert ab.verify().passed
    check_theorem1_identities(sys, ab)


# ----------------------------------------------------------------------------- Theorem 1
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), m=st.integers(1, 2))
def test_theorem1_identities_on_random_systems(seed, n, m):
    m = min(m, n)
    sys = random_system(seed, n, m)
    ab = abstract(sys)
    assert ab.form == "theorem1"
    check_theorem1_identities(sys, ab)
    rep = ab.verify()
    assert rep.passed and rep.max_residual < TOL, str(rep)
    # Π-relatedness with the v of the proof: v = (u − QΠξ, Eξ)
    rng = np.random.default_rng(seed ^ 0xABCDEF)
    for _ in range(5):
        xi, u = rng.normal(size=n), rng.normal(size=m)
        v = np.concatenate([u - ab.Q @ ab.Pi @ xi, ab.E @ xi])
        lhs = ab.Pi @ (sys.A @ xi + sys.B @ u)
        rhs = ab.F @ ab.Pi @ xi + ab.G @ v
        assert np.abs(lhs - rhs).max() < TOL * (1 + np.abs(lhs).max())


def test_theorem1_dimension_generic():
    """Generic systems: S grows from im Cᵀ by m directions per step until S + im B = Rⁿ."""
    for (n, m), p in {(3, 1): 2, (4, 1): 3, (6, 1): 5, (4, 2): 2, (5, 2): 3, (6, 2): 4}.items():
        ab = abstract(random_system(7, n, m))
        assert ab.p == p and ab.k == m + n - p


def test_pi_related_trajectories():
    """Simulate Σ1 under an arbitrary u(t); z = Πξ solves Σ2 with v = (u − QΠξ, Eξ) and η = y."""
    sys = random_system(3, 5, 2)
    ab = abstract(sys)
    A, B = sys.A, sys.B

    def u_of(t):
        return np.array([np.sin(1.3 * t), np.cos(0.7 * t) + 0.2 * t])

    def rhs(t, s):
        xi, z = s[: sys.n], s[sys.n :]
        u = u_of(t)
        v = np.concatenate([u - ab.Q @ ab.Pi @ xi, ab.E @ xi])
        return np.concatenate([A @ xi + B @ u, ab.F @ z + ab.G @ v])

    xi0 = np.array([1.0, -0.5, 0.3, 0.0, 2.0])
    sol = solve_ivp(rhs, (0, 2), np.concatenate([xi0, ab.Pi @ xi0]), rtol=1e-11, atol=1e-12)
    xi, z = sol.y[: sys.n], sol.y[sys.n :]
    scale = 1 + np.abs(xi).max()
    assert np.abs(z - ab.Pi @ xi).max() < 1e-7 * scale
    assert np.abs(sys.C @ xi - ab.H @ z).max() < 1e-7 * scale


# ----------------------------------------------------------------------------- options, errors
def test_given_P_identity_is_valid():
    sys = random_system(11, 4, 2)
    ab = abstract(sys, P=np.eye(4))
    assert ab.p == 4 and ab.D.shape == (4, 0)
    np.testing.assert_allclose(ab.G, sys.B, atol=1e-14)  # Σ2 is Σ1 itself
    check_theorem1_identities(sys, ab)


def test_given_P_violating_theorem1_raises():
    sys = random_system(11, 4, 1)
    with pytest.raises(ValueError, match="im\\(AP\\) is not contained"):
        abstract(sys, P=sys.C.T)  # generic: A Cᵀ ∉ im B + im Cᵀ
    with pytest.raises(ValueError, match="ker\\(C\\)"):
        # a P inside ker C cannot see the output
        null_c = np.linalg.svd(sys.C)[2][1:].T
        abstract(sys, P=null_c[:, :1])
    with pytest.raises(ValueError, match="injective"):
        abstract(sys, P=np.ones((4, 2)))
    with pytest.raises(ValueError, match="x p matrix"):
        abstract(sys, P=np.ones((3, 2)))


def test_rank_and_form_errors():
    with pytest.raises(ValueError, match="rank\\(B\\)"):
        abstract((np.eye(3), np.ones((3, 2)), np.eye(3)[:2]))
    with pytest.raises(ValueError, match="rank\\(C\\)"):
        abstract((np.eye(3), np.eye(3)[:, :2], np.ones((2, 3))))
    with pytest.raises(ValueError, match="Brunovsky"):
        abstract(random_system(0, 3, 1), form="theorem3")
    with pytest.raises(ValueError, match="form must be"):
        abstract(random_system(0, 3, 1), form="thm1")
    with pytest.raises(ValueError, match="cannot be given"):
        abstract(LinearSystem.brunovsky([2]), form="theorem3", P=[[1.0], [0.0]])


def test_accepts_statespace_and_tuple():
    sys = random_system(5, 4, 2)
    ab_ss = abstract(control.ss(sys.A, sys.B, sys.C, np.zeros((2, 2))))
    ab_tuple = abstract((sys.A, sys.B, sys.C))
    np.testing.assert_allclose(ab_ss.P, ab_tuple.P)
    assert ab_ss.verify().passed


def test_result_is_frozen_and_read_only():
    ab = abstract(LinearSystem.brunovsky([2, 2]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        ab.P = np.eye(4)  # type: ignore[misc]
    for name in ("P", "Pi", "D", "E", "F", "G", "H", "Q"):
        with pytest.raises(ValueError):
            getattr(ab, name)[...] = 0.0
    rep = ab.verify()
    with pytest.raises(TypeError):
        rep.residuals["Pi P = I"] = 1.0  # type: ignore[index]


def test_verify_detects_broken_identities():
    sys = random_system(2, 4, 1)
    ab = abstract(sys)
    bad_F = dataclasses.replace(ab, F=ab.F + 1e-3)
    rep = bad_F.verify()
    assert not rep.passed and "A P = P F - B Q" in rep.failed
    bad_G = dataclasses.replace(ab, G=np.zeros_like(ab.G))
    rep = bad_G.verify()
    assert "Pi-related" in rep.failed and "G = [Pi B, Pi A D]" in rep.failed
    bad_D = dataclasses.replace(ab, D=ab.D + 0.1)
    assert {"C D = 0", "P Pi + D E = I"} <= set(bad_D.verify().failed)


def test_brunovsky_chains_detection():
    assert brunovsky_chains(LinearSystem.brunovsky([3, 1])) == ((0, 1, 2), (3,))
    # permuted states: chain 0 → 2 → 1
    A = np.zeros((3, 3))
    A[0, 2] = A[2, 1] = 1.0
    B = np.array([[0.0], [1.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    assert brunovsky_chains((A, B, C)) == ((0, 2, 1),)
    ab = abstract((A, B, C))
    assert ab.form == "theorem3" and ab.verify().passed
    # not Brunovsky: a nonzero drift entry, a scaled input, a driven middle state
    A2 = LinearSystem.brunovsky([3]).A.copy()
    A2[2, 0] = -1.0
    assert brunovsky_chains((A2, B[[0, 2, 1]], C)) is None
    sys = LinearSystem.brunovsky([3])
    assert brunovsky_chains((sys.A, 2 * sys.B, sys.C)) is None
    assert brunovsky_chains((sys.A, np.array([[0.0], [1.0], [0.0]]), sys.C)) is None
