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
