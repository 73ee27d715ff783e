"""Feedback linearization: the paper's quadrotor, other systems, errors, exactness."""

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from hierflat.errors import ModelError, NotLinearizableError, SingularityError
from hierflat.linearization import feedback_linearize, prolong, relative_degrees
from hierflat.models import catalog, quadrotor
from hierflat.systems import ControlAffineSystem


@pytest.fixture(scope="module")
def simplified(quad_design):
    """The small-yaw model prolonged {"w1": 2} (shared session fixture, see conftest)."""
    return quad_design


@pytest.fixture(scope="module")
def full(quad_exact):
    """The full model (13) prolonged {"w1": 2}."""
    return quad_exact


# ------------------------------------------------------------------ the paper's quadrotor
def test_simplified_quadrotor_relative_degrees(simplified):
    assert simplified.relative_degrees == (4, 4, 4, 2)
    assert sum(simplified.relative_degrees) == 14 == simplified.n
    assert simplified.extended_system.state_names[12:] == ("w1", "w1_dot")
    assert simplified.compensator_states == ("w1", "w1_dot")
    assert simplified.extended_system.input_names == ("w1_ddot", "w2", "w3", "w4")
    assert dict(simplified.prolongation) == {"w1": 2}
    A, B, C = simplified.linear_system.A, simplified.linear_system.B, simplified.linear_system.C
    assert A.shape == (14, 14) and B.shape == (14, 4) and C.shape == (4, 14)


@pytest.mark.parametrize(
    "x, xi_paper", [(quadrotor.PAPER_X0, quadrotor.PAPER_XI0), (quadrotor.PAPER_XF, quadrotor.PAPER_XIF)]
)
def test_T_reproduces_paper_xi(simplified, x, xi_paper):
    # The paper prints xi for the x, y, z blocks (12 components; it omits yaw) with
    # truncated digits; the guide measured agreement to about 0.01.
    xi = simplified.T(x)
    assert xi.shape == (14,)
    np.testing.assert_allclose(xi[:12], xi_paper, atol=0.01)
    assert xi[12] == x[3] and xi[13] == x[9]  # yaw block: phi, phi_dot


def test_singular_set_of_quadrotor(simplified, full):
    for lin in (simplified, full):
        names = {str(f) for f in lin.singular_set}
        assert names == {"w1", "cos(psi)"}
        assert "w1 = 0" in lin.singular_condition
    x = quadrotor.PAPER_X0.copy()
    x[12] = 0.0  # zero thrust
    with pytest.raises(SingularityError) as exc:
        simplified.b(x)
    assert "w1 = 0" in str(exc.value) and "w1 = 0" in exc.value.condition
    x = quadrotor.PAPER_X0.copy()
    x[5] = np.pi / 2  # roll of 90 degrees
    assert simplified.is_singular(x)
    assert not simplified.is_singular(quadrotor.PAPER_X0)


def test_b_inverts_decoupling_matrix(full):
    x = quadrotor.PAPER_XE0
    a, b = full.input_map(x)
    D = np.array(
        full.decoupling_matrix.subs(dict(zip(full.extended_system.states, x))).subs(dict(full.system.params)),
        dtype=float,
    )
    np.testing.assert_allclose(D @ b, np.eye(4), atol=1e-12)
    lfr = np.array(
        full.lfr_expr.subs(dict(zip(full.extended_system.states, x))).subs(dict(full.system.params)), dtype=float
    ).ravel()
    np.testing.assert_allclose(D @ a, -lfr, atol=1e-12)


def test_full_model_is_not_static_linearizable_and_message_suggests_prolongation():
    with pytest.raises(NotLinearizableError) as exc:
        feedback_linearize(quadrotor.full_model())
    msg = str(exc.value)
    assert "prolong={'w1': 2}" in msg and "prolong='auto'" in msg and "rank 2 < 4" in msg


def test_full_model_auto_prolongation_finds_the_paper_choice():
    lin = feedback_linearize(quadrotor.full_model(), prolong="auto")
    assert dict(lin.prolongation) == {"w1": 2}
    assert lin.relative_degrees == (4, 4, 4, 2)


def test_full_and_simplified_agree_at_zero_yaw(simplified, full):
    x = quadrotor.PAPER_XE0  # zero yaw: the simplification is exact
    np.testing.assert_allclose(full.T(x), simplified.T(x), atol=1e-14)
    x = quadrotor.PAPER_XE0.copy()
    x[3] = 0.3
    assert np.max(np.abs(full.T(x) - simplified.T(x))) > 1e-2


def test_batch_evaluation_matches_single(full):
    rng = np.random.default_rng(3)
    X = quadrotor.PAPER_XE0 + 0.05 * rng.normal(size=(7, 14))
    T = full.T(X)
    a, b = full.input_map(X)
    assert T.shape == (7, 14) and a.shape == (7, 4) and b.shape == (7, 4, 4)
    for i in (0, 4):
        np.testing.assert_allclose(T[i], full.T(X[i]), rtol=1e-14)
        np.testing.assert_allclose(b[i], full.b(X[i]), rtol=1e-13)
    X[5, 12] = 0.0
    with pytest.raises(SingularityError, match="batch index"):
        full.input_map(X)


# ------------------------------------------------------------------ exactness
SYSTEMS = {
    "quadrotor-full": (quadrotor.full_model, {"w1": 2}),
    "quadrotor-simplified": (quadrotor.simplified_model, {"w1": 2}),
    "flexible-joint": (catalog.flexible_joint, None),
    "unicycle": (catalog.unicycle, {"v": 1}),
    "pvtol": (catalog.pvtol, {"u1": 2}),
}


@pytest.mark.parametrize("key", list(SYSTEMS))
def test_time_derivative_of_T_is_brunovsky_identically(key):
    model, spec = SYSTEMS[key]
    lin = feedback_linearize(model(), prolong=spec)
    check = lin.verify(symbolic=True)
    assert check.symbolic is True, f"rows not proved: {check.unproved_rows}"
    assert check.max_residual < 1e-10 and check.points == 20


def _regular_start(key, lin):
    if key.startswith("quadrotor"):
        return quadrotor.PAPER_XE0.copy()
    rng = np.random.default_rng(7)
    x = rng.uniform(-0.5, 0.5, lin.n)
    if key == "unicycle":
        x[3] = 1.0  # forward speed away from the singular v = 0
    if key == "pvtol":
        x[6] = 1.5  # thrust away from u1 = 0
    return x


@pytest.mark.parametrize("key", list(SYSTEMS))
def test_trajectories_satisfy_brunovsky_dynamics(key):
    """Integrate the extended plant under w = a(x) + b(x)u(t) and Σ1 under u(t): ξ(t) = T(x(t))."""
    model, spec = SYSTEMS[key]
    lin = feedback_linearize(model(), prolong=spec)
    ext, A, B = lin.extended_system, lin.linear_system.A, lin.linear_system.B
    rng = np.random.default_rng(11)
    amp = rng.uniform(-0.3, 0.3, (lin.m, 3))
    freq = rng.uniform(0.5, 2.0, (lin.m, 3))
    phase = rng.uniform(0, 2 * np.pi, (lin.m, 3))

    def u(t):
        return np.sum(amp * np.sin(freq * t + phase), axis=1)

    def rhs(t, s):
        x, xi = s[: lin.n], s[lin.n :]
        w = lin.w(x, u(t))
        return np.concatenate([ext.dynamics(x, w), A @ xi + B @ u(t)])

    x0 = _regular_start(key, lin)
    sol = solve_ivp(rhs, (0.0, 2.0), np.concatenate([x0, lin.T(x0)]), rtol=1e-11, atol=1e-12, dense_output=True)
    assert sol.success
    ts = np.linspace(0, 2.0, 41)
    S = sol.sol(ts).T
    err = np.abs(lin.T(S[:, : lin.n]) - S[:, lin.n :])
    scale = 1.0 + np.abs(S[:, lin.n :])
    assert np.max(err / scale) < 1e-7


# ------------------------------------------------------------------ other systems
def test_flexible_joint_is_static_linearizable():
    lin = feedback_linearize(catalog.flexible_joint())
    assert lin.is_static and lin.relative_degrees == (4,)
    assert lin.singular_set == ()
    assert lin.extended_system is lin.system


def test_unicycle_needs_one_integrator_on_speed():
    with pytest.raises(NotLinearizableError, match=r"prolong=\{'v': 1\}"):
        feedback_linearize(catalog.unicycle())
    lin = feedback_linearize(catalog.unicycle(), prolong="auto")
    assert dict(lin.prolongation) == {"v": 1}
    assert lin.relative_degrees == (2, 2)
    assert [str(f) for f in lin.singular_set] == ["v"]


def test_pvtol_with_coupling_is_not_linearizable():
    with pytest.raises(NotLinearizableError, match="internal \\(zero\\) dynamics"):
        feedback_linearize(catalog.pvtol(epsilon=0.1), prolong="auto")
    lin = feedback_linearize(catalog.pvtol(epsilon=0.0), prolong="auto")
    assert dict(lin.prolongation) == {"u1": 2}


def test_output_without_relative_degree():
    x1, x2, x3, u = sp.symbols("x1 x2 x3 u")
    s = ControlAffineSystem([x1, x2, x3], [u], f=[x2, 0, -x3], g=[0, 1, 0], outputs=[x3])
    with pytest.raises(NotLinearizableError, match="relative degree of output x3"):
        feedback_linearize(s)


def test_relative_degree_uses_trig_identities():
    # L_g L_f h = sin^2 + cos^2 - 1 vanishes identically: the relative degree is not 2.
    x1, x2, u = sp.symbols("x1 x2 u")
    s = ControlAffineSystem(
        [x1, x2], [u], f=[x2 * (sp.sin(x1) ** 2 + sp.cos(x1) ** 2) + u * 0, 0], g=[0, 1], outputs=[x1]
    )
    assert relative_degrees(s) == (2,)
    s2 = ControlAffineSystem([x1, x2], [u], f=[x2, 0], g=[sp.sin(x1) ** 2 + sp.cos(x1) ** 2 - 1, 1], outputs=[x1])
    assert relative_degrees(s2) == (2,)


def test_non_square_and_bad_prolongation_arguments():
    x1, x2, u = sp.symbols("x1 x2 u")
    s = ControlAffineSystem([x1, x2], [u], f=[x2, 0], g=[0, 1], outputs=[x1, x2])
    with pytest.raises(NotLinearizableError, match="2 outputs and 1 inputs"):
        feedback_linearize(s)
    q = quadrotor.simplified_model()
    with pytest.raises(ModelError, match="not an input"):
        feedback_linearize(q, prolong={"thrust": 2})
    with pytest.raises(ModelError, match="integer >= 0"):
        feedback_linearize(q, prolong={"w1": 1.5})
    with pytest.raises(ModelError, match="'auto'"):
        feedback_linearize(q, prolong="automatic")
    with pytest.raises(NotLinearizableError, match="rank"):
        feedback_linearize(q, prolong={"w1": 1})
    with pytest.raises(NotLinearizableError, match=r"rank 3 < 4 \(inputs in each row: x: w2, w3"):
        feedback_linearize(q, prolong={"w1": 3})
    # an extra integrator on yaw is a valid (larger) dynamic extension
    assert feedback_linearize(q, prolong={"w1": 2, "w4": 1}).relative_degrees == (4, 4, 4, 3)
    with pytest.raises(TypeError):
        feedback_linearize("quadrotor")


def test_prolong_keys_accept_symbols_and_build_extended_system():
    q = quadrotor.simplified_model()
    ext = prolong(q, {q.inputs[0]: 2})
    assert ext.n == 14 and ext.m == 4
    # w1 is now a state driving the translational accelerations, w1_dot its derivative
    w1, w1_dot = ext.states[12], ext.states[13]
    assert ext.f[12] == w1_dot and ext.f[13] == 0
    assert ext.g[13, 0] == 1 and ext.g[6, 0] == 0
    assert w1 in ext.f[8].free_symbols


@pytest.mark.parametrize("gain", ["-1/(2*p**2)", "-0.5/p**2", "-3/(7*p**2*(1 + v**2))"])
def test_a_numeric_factor_in_the_denominator_of_the_decoupling_matrix_is_kept(gain):
    """-1/(2 p²) was factored as -1/p² (the denominator's coefficient dropped): the input map was off by 2."""
    p, v, u = sp.symbols("p v u", real=True)
    g = sp.sympify(gain, locals={"p": p, "v": v})
    sys_ = ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 9.81], g=[0, g], outputs=[p], name="lev")
    lin = feedback_linearize(sys_)
    assert sp.simplify(lin.decoupling_determinant - g) == 0
    for x in ([1.0, 0.0], [0.4, -1.3], [2.5, 0.7]):
        x = np.array(x)
        for nu in (1.0, -2.5):
            w = lin.a(x) + lin.b(x) @ np.array([nu])
            assert np.asarray(sys_.dynamics(x, w))[1] == pytest.approx(nu, rel=1e-12, abs=1e-12)
    assert lin.verify().max_residual < 1e-9
