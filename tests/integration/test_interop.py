"""Export to python-control: the same closed loop, the same answer."""

import numpy as np
import pytest

from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.interop import closed_loop_iosystem, controller_iosystem, plant_iosystem
from hierflat.models import quadrotor
from hierflat.planning import straight_line
from hierflat.simulation import simulate

ct = pytest.importorskip("control")
PLAN = straight_line([1, 2, 3], [5, 7, 8], 0.0, 2.0)
TOL = dict(rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("three", [False, True])
def test_closed_loop_iosystem_matches_simulate(three, quad_design, paper_sf3, paper_sf10):
    if three:
        ctl = ThreeLevelController(quad_design, paper_sf10, PLAN, [40, 70, 50, 12])
    else:
        ctl = TwoLevelController(quad_design, paper_sf3, PLAN)
    plant = quadrotor.full_model()
    x0 = quadrotor.PAPER_XE0
    cl = closed_loop_iosystem(plant, ctl)
    assert cl.ninputs == 0 and cl.nstates == 14 + ctl.n_states
    T = np.linspace(0, 2.0, 21)
    resp = ct.input_output_response(
        cl, T, 0, np.concatenate([x0, ctl.initial_state(x0)]), solve_ivp_method="DOP853", solve_ivp_kwargs=TOL
    )
    res = simulate(plant, ctl, x0, (0.0, 2.0), t_eval=T, **TOL)
    np.testing.assert_allclose(resp.outputs.T, res.x, atol=1e-7)


def test_controller_and_plant_blocks_interconnect(quad_design, paper_sf3):
    ctl = TwoLevelController(quad_design, paper_sf3, PLAN)
    plant = quadrotor.full_model()
    C = controller_iosystem(ctl)
    P = plant_iosystem(plant, quad_design)
    assert C.ninputs == 14 and C.noutputs == 4 and C.nstates == 0
    assert P.ninputs == 4 and P.nstates == 14
    cl = ct.interconnect([P, C], inplist=[], outlist=list(P.output_labels))
    T = np.linspace(0, 1.0, 11)
    resp = ct.input_output_response(cl, T, 0, quadrotor.PAPER_XE0, solve_ivp_method="DOP853", solve_ivp_kwargs=TOL)
    res = simulate(plant, ctl, quadrotor.PAPER_XE0, (0.0, 1.0), t_eval=T, **TOL)
    np.testing.assert_allclose(resp.outputs.T, res.x, atol=1e-7)
