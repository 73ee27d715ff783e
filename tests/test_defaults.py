"""Defaults that do not mislead: the default interface R follows a moving plan without a steady lag.

A kinematic car (python-control's lane change: from (0, −2) heading 0 at 10 m/s to (40, 2) in 4 s,
wheelbase 3), written control-affine with the steering angle δ as a state and its rate as an input,
started 0.36 m off the plan.  With eq. (6) (``R="min_gamma"``) the two-level run lags behind the
plan and ends metres from the goal although the bound (7) holds; the default (``R="auto"``, which
is ``zero_lag`` here) ends within centimetres.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

import hierflat as hf


@pytest.fixture(scope="module")
def car():
    x, y, th, d, v, s = sp.symbols("x y theta delta v sigma")
    wheelbase = 3.0
    sys = hf.ControlAffineSystem(
        states=[x, y, th, d],
        inputs=[v, s],
        f=[0, 0, 0, 0],
        g=[[sp.cos(th), 0], [sp.sin(th), 0], [sp.tan(d) / wheelbase, 0], [0, 1]],
        outputs=[x, y],
        name="kinematic_car",
    )
    lin = hf.feedback_linearize(sys, prolong="auto")
    return sys, lin


def _lane_change(car, R):
    sys, lin = car
    plan = hf.straight_line([0.0, -2.0], [40.0, 2.0], 0.0, 4.0)
    sf = hf.simulation_function(lin.linear_system, decay=1.0, R=R)
    ctl = hf.TwoLevelController(lin, sf, plan)
    x0 = [0.0, -2.0 + 0.36, 0.0, 0.0, 10.0, 0.0]  # x, y, θ, δ, then the prolonged speed v = 10 and v̇ = 0
    res = hf.simulate(sys, ctl, x0, (0.0, 4.0), method="RK45")
    assert res.status == "ok"
    return sf, res, float(np.linalg.norm(res.y[-1] - [40.0, 2.0]))


def test_prolongation_found_for_the_car(car):
    _, lin = car
    assert dict(lin.prolongation) == {"v": 2} and tuple(lin.relative_degrees) == (3, 3)


def test_default_R_reaches_the_goal_where_eq6_lags(car):
    sf_default, res_default, miss_default = _lane_change(car, None)
    sf_eq6, res_eq6, miss_eq6 = _lane_change(car, "min_gamma")
    assert sf_default.R_rule == "zero_lag" and sf_eq6.R_rule == "min_gamma"
    # both runs keep their certified bound: the bound alone does not reveal the lag
    assert res_default.bound_held and res_eq6.bound_held
    assert miss_eq6 > 1.0  # eq. (6): metres of steady lag behind a plan moving at ≈ 10 m/s
    assert miss_default < 0.05
    assert miss_default < 0.01 * miss_eq6
