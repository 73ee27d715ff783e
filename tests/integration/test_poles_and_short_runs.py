"""A fast plant's short run, a start on a pole of the model, and a loop driven into its singular set (found by
trying a magnetic levitation model as a new user would)."""

import numpy as np
import pytest
import sympy as sp

import hierflat as hf
from hierflat.errors import SingularityError

P, V, I, U = sp.symbols("p v i u", real=True)
I_EQ = float(np.sqrt(9.81 * 0.05 * 0.01**2 / 1e-4))  # the current that holds the ball at p = 0.01


@pytest.fixture(scope="module")
def maglev():
    """A ball under a coil: p' = v, v' = g − (k/m) i²/p², i' = (u − R i)/L (singular where i = 0 or p = 0)."""
    s = hf.ControlAffineSystem(
        states=[P, V, I], inputs=[U], f=[V, 9.81 - 2e-3 * I**2 / P**2, -100.0 * I], g=[0, 0, 100.0], outputs=[P],
        name="maglev",
    )  # fmt: skip
    return s, hf.feedback_linearize(s)


def test_a_short_run_is_judged_at_many_output_times_not_at_its_start():
    # 5 ms without t_eval used to give one output time (100 per unit time), t0: a run pushed off its plan by a
    # disturbance reported its bound held with an error of 0
    q, w, u = sp.symbols("q w u", real=True)
    s = hf.ControlAffineSystem(states=[q, w], inputs=[u], f=[w, 0], g=[0, 1], outputs=[q])
    lin = hf.feedback_linearize(s)
    ctl = hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=1.0),
                                hf.straight_line([0.0], [0.0], 0.0, 0.005))  # fmt: skip
    for method in ("auto", "RK45"):
        r = hf.simulate(s, ctl, [0.0, 0.0], (0.0, 0.005), disturbance=[3e5], method=method)
        assert r.t.size == 101 and r.t[-1] == 0.005
        assert r.max_output_error > 3.0 and not r.bound_held  # (the bound is 0: the plan stands still)
    b = hf.simulate_batch(s, [hf.RunSpec(ctl, [0.0, 0.0], disturbance=[3e5])], (0.0, 0.005))
    assert b.max_output_error[0] == pytest.approx(r.max_output_error, rel=1e-6) and not b.bound_held[0]


def test_a_start_on_a_pole_of_the_model_is_refused_as_singular(maglev):
    s, lin = maglev
    ctl = hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=2.0),
                                hf.straight_line([0.01], [0.012], 0.0, 3.0))  # fmt: skip
    for method in ("auto", "RK45"):  # (was a bare ZeroDivisionError from T(x) at p = 0)
        with pytest.raises(SingularityError, match="undefined at this state"):
            hf.simulate(s, ctl, [0.0, 0.0, I_EQ], (0.0, 3.0), method=method)
    with pytest.raises(SingularityError, match="p = 0"):
        lin.T([0.0, 0.0, I_EQ])
    # in a batch the bad start is its own row, as a start at i = 0 is; the other runs go on
    runs = [hf.RunSpec(ctl, x) for x in ([0.0, 0.0, I_EQ], [0.01, 0.0, 0.0], [0.01, 0.0, I_EQ])]
    b = hf.simulate_batch(s, runs, (0.0, 3.0))
    assert [st.value for st in b.status] == ["singular", "singular", "ok"]
    assert "start state is on the singular set" in b.message[0] and np.isnan(b.bound[0])


def test_a_start_just_off_the_singular_set_is_integrated_as_scipy_does(maglev):
    # i = 1e-8: the commands are huge at first and the first steps tiny; the engine gave up at h < 1e-14
    # (integrator_failed at t = 0) where scipy's floor, ten spacings of the doubles at t, let RK45 through
    s, lin = maglev
    ctl = hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=2.0),
                                hf.straight_line([0.01], [0.012], 0.0, 3.0))  # fmt: skip
    a = hf.simulate(s, ctl, [0.01, 0.0, 1e-8], (0.0, 3.0))
    b = hf.simulate(s, ctl, [0.01, 0.0, 1e-8], (0.0, 3.0), method="RK45")
    assert a.ok and b.ok and a.bound_held == b.bound_held
    np.testing.assert_allclose(a.x[-1], b.x[-1], rtol=1e-6)


def test_a_loop_driven_into_its_singular_set_says_so_whatever_the_last_output(maglev):
    # a plan that asks for a downward acceleration above g drives the current to 0 within 2 ms; the last output
    # time (i = 0.3) is far from the set, the state where the integration stopped (i ~ 1e-8) is not
    s, lin = maglev
    ctl = hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=20.0),
                                hf.straight_line([0.01], [0.05], 0.0, 0.05))  # fmt: skip
    for method in ("auto", "RK45"):
        r = hf.simulate(s, ctl, [0.01, 0.0, I_EQ], (0.0, 0.05), method=method)
        assert r.status.value == "integrator_failed" and r.x[-1, 2] > 0.1
        assert "where it stopped the state was near the singular set (i had fallen to" in r.message, r.message
        assert "says nothing about the closed loop" not in r.message
