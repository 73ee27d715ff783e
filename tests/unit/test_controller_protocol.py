"""The controller protocol: the hierarchies follow it, and a user's own controller class runs through simulate."""

import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import hierflat as hf
from hierflat.noise import ConstantBias
from hierflat.sim.protocol import Controller, check_controller


def _double_integrator():
    p, v, f = sp.symbols("p v f")
    return hf.ControlAffineSystem(states=[p, v], inputs=[f], f=[v, 0], g=[[0], [1]], outputs=[p], name="cart")


class PID:
    """A PID on the position of a cart, written as a user would: one integrator state."""

    n_states = 1

    def __init__(self, target=1.0, kp=4.0, kd=3.0, ki=1.0):
        self.target, self.kp, self.kd, self.ki = target, kp, kd, ki

    def initial_state(self, x):
        return np.zeros(1)

    def output(self, t, x, c):
        return np.array([-self.kp * (x[0] - self.target) - self.kd * x[1] - self.ki * c[0]])

    def derivative(self, t, x, c):
        return np.array([x[0] - self.target])

    def reference(self, t):
        return np.array([self.target])


def test_hierarchies_follow_the_protocol(quad_design, paper_sf3):
    plan = hf.straight_line(np.zeros(3), np.ones(3), 0.0, 5.0)
    two = hf.TwoLevelController(quad_design, paper_sf3, plan)
    three = hf.ThreeLevelController(quad_design, paper_sf3, plan, [40, 70, 50, 12])
    x0 = np.zeros(quad_design.n)
    x0[12] = 9.81  # thrust w1 > 0: off the singular set
    for ctl in (two, three):
        assert isinstance(ctl, Controller)
        check_controller(ctl, n_measured=quad_design.n, n_commands=quad_design.m, t0=0.0, x0=x0)
        c0 = ctl.initial_state(x0)
        assert c0.shape == (ctl.n_states,)
        assert ctl.derivative(0.0, x0, c0).shape == (ctl.n_states,)
    np.testing.assert_array_equal(two.output(0.3, x0, np.zeros(0)), two(0.3, x0))
    c0 = three.initial_state(x0)
    np.testing.assert_array_equal(three.output(0.3, x0, c0), three(0.3, x0, c0))
    np.testing.assert_array_equal(three.derivative(0.3, x0, c0), three.reference_derivative(0.3, c0))
    assert (two.architecture, three.architecture) == ("two-level", "three-level")


def test_user_controller_runs_through_simulate_and_matches_an_independent_integration():
    plant = _double_integrator()
    ctl = PID()
    res = hf.simulate(plant, ctl, [0.0, 0.0], (0.0, 8.0), rtol=1e-10, atol=1e-12)
    assert res.status is hf.Status.OK and res.architecture == "PID"
    assert res.controller_states.shape == (res.t.size, 1)

    def closed(t, s):
        p, v, i = s
        return [v, -4.0 * (p - 1.0) - 3.0 * v - 1.0 * i, p - 1.0]

    ref = solve_ivp(closed, (0.0, 8.0), [0.0, 0.0, 0.0], t_eval=res.t, rtol=1e-12, atol=1e-14, method="DOP853")
    np.testing.assert_allclose(res.x, ref.y[:2].T, atol=1e-7)
    np.testing.assert_allclose(res.controller_states[:, 0], ref.y[2], atol=1e-7)
    np.testing.assert_allclose(res.output_error, np.abs(ref.y[0] - 1.0), atol=1e-7)
    # no bound is claimed for a controller that is not a hierarchy
    assert math.isnan(res.bound) and res.bound_held is False and res.xi is None
    assert "no bound" in res.summary()
    assert "output_error" in res.to_pandas().columns


def test_user_controller_with_noise_sees_the_measured_state():
    plant = _double_integrator()
    res = hf.simulate(plant, PID(), [0.0, 0.0], (0.0, 30.0), noise=ConstantBias([0.2, 0.0]))
    # integral action drives the *measured* position to the target: the true one settles 0.2 short
    assert res.x[-1, 0] == pytest.approx(0.8, abs=1e-3)


def test_a_class_that_is_not_a_controller_is_refused_with_what_it_lacks():
    plant = _double_integrator()

    class Half:
        n_states = 0

        def output(self, t, x, c):
            return np.zeros(1)

    with pytest.raises(TypeError, match="lacks initial_state, derivative"):
        hf.simulate(plant, Half(), [0.0, 0.0], (0.0, 1.0))


def test_wrong_shapes_are_refused_with_the_expected_shape():
    plant = _double_integrator()

    class TwoCommands(PID):
        def output(self, t, x, c):
            return np.zeros(2)

    with pytest.raises(ValueError, match=r"expected \(1,\); return one command per plant input"):
        hf.simulate(plant, TwoCommands(), [0.0, 0.0], (0.0, 1.0))

    class BadStates(PID):
        n_states = -1

    with pytest.raises(ValueError, match="non-negative integer"):
        hf.simulate(plant, BadStates(), [0.0, 0.0], (0.0, 1.0))
    with pytest.raises(ValueError, match="plant's 2 initial states"):
        hf.simulate(plant, PID(), [0.0, 0.0, 0.0], (0.0, 1.0))


def test_compiled_method_refuses_a_user_controller_and_says_why():
    with pytest.raises(ValueError, match="controller of the user's own"):
        hf.simulate(_double_integrator(), PID(), [0.0, 0.0], (0.0, 1.0), method="compiled")


def test_a_user_controller_is_checked_at_every_call_and_its_errors_are_its_own():
    plant = _double_integrator()

    class Complex(PID):
        def output(self, t, x, c):
            return np.array([1.0 + (1j if t > 0.5 else 0.0)])

    complex_msg = r"Complex.output\(t, x_measured, c\) returned complex values \[1\.\+1\.j\] at t = "
    with pytest.raises(TypeError, match=complex_msg):
        hf.simulate(plant, Complex(), [0.0, 0.0], (0.0, 2.0))

    class Buggy(PID):
        def output(self, t, x, c):
            if t > 0.5:
                raise ZeroDivisionError("user bug")
            return np.zeros(1)

    with pytest.raises(ZeroDivisionError, match="user bug") as info:  # not a "diverged" run
        hf.simulate(plant, Buggy(), [0.0, 0.0], (0.0, 2.0))
    assert any("raised by the controller Buggy" in note for note in info.value.__notes__)

    class NaN(PID):
        def derivative(self, t, x, c):
            return np.array([np.nan if t > 1.0 else 0.0])

    with pytest.raises(ValueError, match=r"NaN.derivative\(t, x_measured, c\) returned non-finite values"):
        hf.simulate(plant, NaN(), [0.0, 0.0], (0.0, 2.0))

    class Grows(PID):
        def output(self, t, x, c):
            return np.zeros(2 if t > 1.0 else 1)

    with pytest.raises(ValueError, match=r"Grows.output.* returned shape \(2,\) at t = .* expected \(1,\)"):
        hf.simulate(plant, Grows(), [0.0, 0.0], (0.0, 2.0))

    class NaNStart(PID):
        def initial_state(self, x):
            return np.array([np.nan])

    with pytest.raises(ValueError, match="NaNStart.initial_state.* non-finite"):
        hf.simulate(plant, NaNStart(), [0.0, 0.0], (0.0, 2.0))

    class BadReference(PID):
        reference = 1.0

    with pytest.raises(TypeError, match="reference is float, not a method"):
        hf.simulate(plant, BadReference(), [0.0, 0.0], (0.0, 1.0))


def test_options_that_do_not_apply_to_a_user_controller_are_refused():
    plant = _double_integrator()
    with pytest.raises(ValueError, match="runs on scipy: choose its method"):
        hf.simulate(plant, PID(), [0.0, 0.0], (0.0, 1.0), integrator="tsit5")
    with pytest.raises(TypeError, match="x0 has complex entries"):
        hf.simulate(plant, PID(), [0.0, 1j], (0.0, 1.0))
    with pytest.raises(TypeError, match="x0 must be real numbers"):
        hf.simulate(plant, PID(), ["a", "b"], (0.0, 1.0))
    with pytest.raises(TypeError, match="simulate .*on the scipy backend.* or hierflat.sweep"):
        hf.simulate_batch(plant, [hf.RunSpec(PID(), [0.0, 0.0])], (0.0, 1.0))


def test_a_user_controller_runs_through_python_control():
    import control as ct

    from hierflat.interop import closed_loop_iosystem

    plant = _double_integrator()
    cl = closed_loop_iosystem(plant, PID())
    T = np.linspace(0.0, 8.0, 81)
    resp = ct.input_output_response(cl, T, 0, [0.0, 0.0, 0.0], solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    res = hf.simulate(plant, PID(), [0.0, 0.0], (0.0, 8.0), t_eval=T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(resp.states[:2].T, res.x, atol=1e-7)
