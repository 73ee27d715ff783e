"""Textbook models whose terms the code printer once got wrong, through every code path.

A magnetic levitation (force ∝ u/p²) and a kinematic car (tan δ; its linearization holds 1/cos²δ):
the generated dynamics equal a hand-written numpy model, and the closed loop gives the same run on
the compiled engine and on scipy.

Defaults that do not mislead: on python-control's lane change for the car (from (0, −2) heading 0
at 10 m/s to (40, 2) in 4 s, wheelbase 3, started 0.36 m off the plan), eq. (6)
(``R="min_gamma"``) lags behind the plan and ends metres from the goal although the bound (7)
holds; the default (``R="auto"``, which is ``zero_lag`` here) ends within centimetres.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

import hierflat as hf

K_MAG, MASS, G = 1e-4, 0.05, 9.81
WHEELBASE = 3.0


def maglev():
    p, v, u = sp.symbols("p v u", real=True)
    return hf.ControlAffineSystem(
        states=[p, v], inputs=[u], f=[v, G], g=[0, -K_MAG / (MASS * p**2)], outputs=[p], name="maglev"
    )


def car():
    x, y, th, d, v, s = sp.symbols("x y theta delta v sigma", real=True)
    return hf.ControlAffineSystem(
        states=[x, y, th, d],
        inputs=[v, s],
        f=[0, 0, 0, 0],
        g=[[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(d) / WHEELBASE, 0], [0, 1]],
        outputs=[x, y],
        name="kinematic_car",
    )


def maglev_numpy(x, w):
    return np.array([x[1], G - K_MAG * w[0] / (MASS * x[0] ** 2)])


def car_numpy(x, w):
    return np.array([w[0] * np.cos(x[2]), w[0] * np.sin(x[2]), w[0] * np.tan(x[3]) / WHEELBASE, w[1]])


@pytest.mark.parametrize(("build", "reference"), [(maglev, maglev_numpy), (car, car_numpy)])
def test_generated_dynamics_equal_the_hand_written_model(build, reference):
    sys = build()
    rng = np.random.default_rng(7)
    X = rng.uniform(0.005, 1.2, size=(50, sys.n))  # gaps > 0, |δ| < π/2
    W = rng.uniform(-3.0, 3.0, size=(50, sys.m))
    expected = np.array([reference(x, w) for x, w in zip(X, W)])
    np.testing.assert_allclose(np.array([sys.dynamics(x, w) for x, w in zip(X, W)]), expected, rtol=1e-13)
    np.testing.assert_allclose(sys.dynamics(X, W), expected, rtol=1e-13)  # the batch kernel


def test_car_linearization_holds_the_secant_squared_term():
    """T of the car (prolonged speed) maps exactly: ξ̇ = Aξ + Bu, checked on the generated code."""
    lin = hf.feedback_linearize(car(), prolong="auto")
    check = lin.verify()
    assert check.ok and check.code_verified


@pytest.mark.parametrize(
    ("build", "x0", "plan", "t_end"),
    [
        (maglev, [0.02, 0.0], ([0.02], [0.01]), 3.0),
        (car, [0.0, -1.64, 0.0, 0.0, 10.0, 0.0], ([0.0, -2.0], [40.0, 2.0]), 4.0),
    ],
    ids=["maglev", "car"],
)
def test_compiled_and_scipy_engines_agree(build, x0, plan, t_end):
    sys = build()
    lin = hf.feedback_linearize(sys, prolong="auto")
    sf = hf.simulation_function(lin.linear_system, decay=2.0)
    ctl = hf.TwoLevelController(lin, sf, hf.straight_line(plan[0], plan[1], 0.0, t_end))
    runs = {m: hf.simulate(sys, ctl, x0, (0.0, t_end), method=m) for m in ("compiled", "RK45")}
    for res in runs.values():
        assert res.status == "ok" and res.bound_held
    np.testing.assert_allclose(runs["compiled"].x[-1], runs["RK45"].x[-1], rtol=1e-5, atol=1e-7)
    assert abs(runs["compiled"].final_output_error - runs["RK45"].final_output_error) < 1e-5


@pytest.fixture(scope="module")
def car_design():
    sys = car()
    return sys, hf.feedback_linearize(sys, prolong="auto")


def _lane_change(car_design, R):
    sys, lin = car_design
    plan = hf.straight_line([0.0, -2.0], [40.0, 2.0], 0.0, 4.0)
    sf = hf.simulation_function(lin.linear_system, decay=1.0, R=R)
    ctl = hf.TwoLevelController(lin, sf, plan)
    x0 = [0.0, -2.0 + 0.36, 0.0, 0.0, 10.0, 0.0]  # x, y, θ, δ, then the prolonged speed v = 10 and v̇ = 0
    res = hf.simulate(sys, ctl, x0, (0.0, 4.0), method="RK45")
    assert res.status == "ok"
    return sf, res, float(np.linalg.norm(res.y[-1] - [40.0, 2.0]))


def test_prolongation_found_for_the_car(car_design):
    _, lin = car_design
    assert dict(lin.prolongation) == {"v": 2} and tuple(lin.relative_degrees) == (3, 3)


def test_default_R_reaches_the_goal_where_eq6_lags(car_design):
    sf_default, res_default, miss_default = _lane_change(car_design, None)
    sf_eq6, res_eq6, miss_eq6 = _lane_change(car_design, "min_gamma")
    assert sf_default.R_rule == "zero_lag" and sf_eq6.R_rule == "min_gamma"
    # both runs keep their certified bound: the bound alone does not reveal the lag
    assert res_default.bound_held and res_eq6.bound_held
    assert miss_eq6 > 1.0  # eq. (6): metres of steady lag behind a plan moving at ≈ 10 m/s
    assert miss_default < 0.05
    assert miss_default < 0.01 * miss_eq6
