"""The gallery: every shipped model is linearized by ``prolong="auto"`` and proved exact, and every shipped
scenario file of a gallery system runs both hierarchies to its plan."""

from __future__ import annotations

import pytest

from hierflat.linearization import feedback_linearize
from hierflat.models import SHIPPED_MODELS, get_model
from hierflat.scenario import load_scenarios

#: The gallery's scenario files (one per system; the paper's quadrotor has its own study).
GALLERY = ("bicycle", "car_trailer", "planar_arm", "maglev", "hovercraft", "pvtol", "unicycle", "flexible_joint")


@pytest.mark.parametrize("name", sorted(SHIPPED_MODELS))
def test_every_shipped_model_is_linearized_and_proved_exact(name):
    lin = feedback_linearize(get_model(name)(), prolong="auto")
    check = lin.verify(symbolic=True)
    assert check.ok and check.symbolic is True, (name, check.unproved_rows, check.max_residual)
    assert sum(lin.relative_degrees) == lin.extended_system.n
    # the singular set is printed in the model's own names, simplified ("nowhere" when it is empty)
    assert "= 0" in lin.singular_condition or lin.singular_condition.startswith("nowhere")


@pytest.mark.parametrize("file", GALLERY)
def test_every_gallery_scenario_runs_both_hierarchies_to_its_plan(file):
    scenarios = load_scenarios(file)
    archs = {s.architecture for s in scenarios.values()}
    assert archs == {"two-level", "three-level"}, file
    for name, sc in scenarios.items():
        # scipy's RK45 here (the compiled engine of these loops is tested on the trailer and the PVTOL)
        res = sc.with_changes(solver={"method": "RK45", "rtol": 1e-8, "atol": 1e-10}).build().run()
        assert res.ok and res.bound_held, (file, name, res.summary())
        assert res.final_output_error < 1e-6, (file, name, res.final_output_error)
        if res.tracking_error is not None:
            assert res.tracking_error[-1] < 1e-6, (file, name)


def test_units_of_a_model_reach_its_prolongation_results_and_plots():
    from hierflat.errors import ModelError
    from hierflat.models import bicycle

    lin = feedback_linearize(bicycle(), prolong="auto")
    ext = lin.extended_system
    assert ext.unit("x") == "m" and ext.unit("v") == "m/s" and ext.unit("v_dot") == "m/s²"
    assert ext.unit("v_ddot") is None  # the new input: no unit given
    res = load_scenarios("bicycle")["two_level"].with_changes(solver={"method": "RK45"}).build().run()
    assert res.units["theta"] == "rad" and res.units["v"] == "m/s"
    fig = res.plot()
    assert [a.get_ylabel() for a in fig.axes[:3]] == ["x (m)", "y (m)", "θ (rad)"]
    assert fig.axes[-1].get_xlabel() == "t (s)"
    with pytest.raises(ModelError, match="units names 'speed'"):
        ControlAffineSystem = type(bicycle())
        b = bicycle()
        ControlAffineSystem(states=b.states, inputs=b.inputs, f=b.f, g=b.g, outputs=b.outputs, params=b.params,
                            units={"speed": "m/s"})  # fmt: skip


def test_where_the_model_is_undefined_is_reported_and_guarded():
    import numpy as np
    import sympy as sp

    from hierflat.errors import SingularityError
    from hierflat.systems import ControlAffineSystem

    # the bicycle's tan δ: undefined where cos δ = 0, beside the singular set v = 0
    bike = feedback_linearize(get_model("bicycle")(), prolong="auto")
    assert bike.singular_condition == "v = 0 or cos(delta) = 0 (the model is undefined where cos(delta) = 0)"
    assert [str(g) for g in bike.guard_exprs] == ["v", "cos(delta)"]
    # a 1/p² force: det D = p⁻³ never vanishes, but the input map does not exist at p = 0
    p, pd, th, u1, u2 = sp.symbols("p p_dot theta u1 u2", real=True)
    radial = ControlAffineSystem(states=[p, pd, th], inputs=[u1, u2], f=[pd, -1 / p**2, 0],
                                 g=[[0, 0], [1 / p**2, 0], [0, 1 / p]], outputs=[p, th], name="radial")  # fmt: skip
    lin = feedback_linearize(radial)
    assert lin.singular_condition.startswith("p = 0 (where the model is undefined")
    with pytest.raises(SingularityError, match="the input map is undefined at this state"):
        lin.input_map(np.array([0.0, 0.0, 0.0]))


def test_commands_are_named_after_the_extended_inputs_and_poles_per_output_are_explained():
    import numpy as np

    from hierflat import ThreeLevelController, abstract, simulation_function
    from hierflat.planning import straight_line

    res = load_scenarios("unicycle")["two_level"].build().run()
    assert res.command_names == ("v_dot", "omega")
    assert {"command_v_dot", "command_omega"} <= set(res.to_pandas().columns)
    # unequal relative degrees (the bicycle's x, y have 3, 3; a maglev-like chain 3): one list per output
    lin = feedback_linearize(get_model("bicycle")(), prolong="auto")
    sf = simulation_function(lin.linear_system, abstract(lin.linear_system), decay=1.0)
    plan = straight_line([0, 0], [1, 1], 0, 5)
    with pytest.raises(TypeError, match=r"relative degree of each output \(here \[3, 3\]"):
        ThreeLevelController(lin, sf, plan)
    with pytest.raises(ValueError, match="give 3 poles"):
        ThreeLevelController(lin, sf, plan, tracking_poles=np.array([-2.0, -2.0]))


def test_a_run_that_fails_near_the_singular_set_says_so():
    # a hovercraft told to stop (a held plan) drives its thrust u1 to 0, where it cannot steer: the run ends
    # with the integrator failing, and the message names the factor of the singular set it approached
    import hierflat as hf

    h = hf.models.hovercraft()
    lin = feedback_linearize(h, prolong="auto")
    ctl = hf.TwoLevelController(lin, hf.simulation_function(lin.linear_system, decay=1.0),
                                hf.planning.straight_line([0, 0], [10, 5], 0, 10, hold=True))  # fmt: skip
    for method in ("compiled", "RK45"):
        res = hf.simulate(h, ctl, [0.2, -0.1, 0.4, 0.3, 0.1, 0, 0.5, 0], (0, 30), method=method)
        assert not res.ok and "but where it stopped the state was near the singular set (u1 had fallen to" in (
            res.message), (method, res.message)  # fmt: skip
        assert "says nothing about the closed loop" not in res.message  # (it does: the loop reached the set)
