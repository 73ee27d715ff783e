"""The parts of the hierarchies, used outside simulate()."""

import numpy as np
import pytest

from hierflat.controllers import (
    ChainLayout,
    Interface,
    ThreeLevelController,
    TrackingLoop,
    TwoLevelController,
    hurwitz_gains,
)
from hierflat.models import quadrotor
from hierflat.planning import straight_line


@pytest.fixture(scope="module")
def plan():
    return straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)


def test_hurwitz_check_and_convention():
    hurwitz_gains([40, 70, 50, 12])  # s^4 + 12 s^3 + 50 s^2 + 70 s + 40
    with pytest.raises(ValueError, match="not all in the open left half-plane") as exc:
        hurwitz_gains([40, 70, 50, -12])
    assert "s^4" in str(exc.value) and "poles at -2" in str(exc.value)
    # the order matters: [1, 1, 10] is s^3 + 10 s^2 + s + 1 (Hurwitz), reversed it is not
    hurwitz_gains([1, 1, 10])
    with pytest.raises(ValueError):
        hurwitz_gains([10, 1, 1])


def test_tracking_loop_is_the_papers_yaw_pd():
    loop = TrackingLoop(gains=[2, 1])  # w4 = phi_dd_d - k1 (phi_dot - 0) - k2 (phi - 0)
    assert loop(0.0, [0.3, -0.2]) == pytest.approx(-(2 * 0.3 + 1 * -0.2))
    ref = TrackingLoop(gains=[2, 1], reference=lambda t: [np.sin(t), np.cos(t), -np.sin(t)])
    assert ref(1.0, [np.sin(1.0), np.cos(1.0)]) == pytest.approx(-np.sin(1.0))
    with pytest.raises(ValueError, match="reference"):
        TrackingLoop(gains=[2, 1], reference="zero")


def test_interface_is_equation_4(paper_sf3):
    itf = Interface.from_simulation_function(paper_sf3)
    rng = np.random.default_rng(0)
    v, z, xi = rng.normal(size=3), rng.normal(size=3), rng.normal(size=12)
    ab = paper_sf3.abstraction
    expected = paper_sf3.R @ v + ab.Q @ z + paper_sf3.K @ (xi - ab.P @ z)
    np.testing.assert_allclose(itf(v, z, xi), expected, rtol=1e-13)
    np.testing.assert_allclose(itf(v, z, xi), paper_sf3.interface(v, z, xi), rtol=1e-12)


def test_layout_of_the_quadrotor(quad_design):
    lay = ChainLayout.of(quad_design, None, 12)
    assert lay.abstracted == (0, 1, 2) and lay.auxiliary == (3,)
    assert lay.abstract_xi.tolist() == list(range(12))
    with pytest.raises(ValueError, match="unknown flat output"):
        ChainLayout.of(quad_design, ["x", "yaw"], 12)
    with pytest.raises(ValueError, match="designed for 12"):
        ChainLayout.of(quad_design, ["x", "y"], 12)


def test_two_level_command_linearizes(quad_design, paper_sf3, plan):
    """With w = a + b u, the flat state's top derivatives equal the interface output."""
    ctl = TwoLevelController(quad_design, paper_sf3, plan)
    x = quadrotor.PAPER_XE0
    w = ctl(0.0, x)
    u = ctl.flat_input(0.0, quad_design.T(x))
    D = np.array(
        quad_design.decoupling_matrix.subs(dict(zip(quad_design.extended_system.states, x))).subs(
            dict(quad_design.system.params)
        ),
        dtype=float,
    )
    lfr = np.array(
        quad_design.lfr_expr.subs(dict(zip(quad_design.extended_system.states, x))).subs(
            dict(quad_design.system.params)
        ),
        dtype=float,
    ).ravel()
    np.testing.assert_allclose(lfr + D @ w, u, rtol=1e-10, atol=1e-9)
    assert ctl.n_states == 0 and ctl.auxiliary[3].gains.tolist() == [2.0, 1.0]


def test_three_level_parts(quad_design, paper_sf10, plan):
    ctl = ThreeLevelController(quad_design, paper_sf10, plan, [40, 70, 50, 12], xi_d0=quad_design.T(quadrotor.PAPER_X0))
    assert ctl.n_states == 12
    xi_d = ctl.initial_state(quadrotor.PAPER_XE0)
    np.testing.assert_allclose(xi_d, quad_design.T(quadrotor.PAPER_X0)[:12])
    measured = ThreeLevelController(quad_design, paper_sf10, plan, [40, 70, 50, 12])
    np.testing.assert_allclose(measured.initial_state(quadrotor.PAPER_XE0), quad_design.T(quadrotor.PAPER_XE0)[:12])
    # flat reference system: xi_d' = A xi_d + B u_v
    rs = ctl.reference_system
    uv = ctl.reference_input(0.0, xi_d)
    np.testing.assert_allclose(ctl.reference_derivative(0.0, xi_d), rs.A @ xi_d + rs.B @ uv)
    # eq. (12) with zero tracking error reduces to u_v
    xi = np.concatenate([xi_d, [0.0, 0.0]])
    u = ctl.flat_input(0.0, xi, xi_d)
    np.testing.assert_allclose(u[:3], uv)


def test_controller_input_errors(quad_design, paper_sf3, paper_sf10, plan):
    with pytest.raises(ValueError, match="tracking gains for x"):
        ThreeLevelController(quad_design, paper_sf10, plan, [40, 70, 50, -12])
    with pytest.raises(ValueError, match="relative degree 4"):
        ThreeLevelController(quad_design, paper_sf10, plan, [2, 1])
    with pytest.raises(ValueError, match="xi_d0"):
        ThreeLevelController(quad_design, paper_sf10, plan, [40, 70, 50, 12], xi_d0=np.zeros(5))
    with pytest.raises(ValueError, match="plan has 2 components"):
        TwoLevelController(quad_design, paper_sf3, straight_line([0, 0], [1, 1], 0, 1))
    with pytest.raises(ValueError, match="relative degree 2"):
        TwoLevelController(quad_design, paper_sf3, plan, auxiliary={"phi": [1, 2, 3]})
    with pytest.raises(ValueError, match="in the abstraction"):
        TwoLevelController(quad_design, paper_sf3, plan, auxiliary={"x": [2, 1]})
    with pytest.raises(TypeError):
        TwoLevelController("lin", paper_sf3, plan)
