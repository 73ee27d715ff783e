"""The dynamic extension algorithm with input transformations: textbook flat systems whose raw inputs cannot be
prolonged into a linearization (a car pulling a trailer, the PVTOL with ε ≠ 0), linearized from their textbook
form by ``prolong="auto"`` and tracked by both hierarchies; the single-input rule."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from hierflat.abstraction import abstract
from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.errors import NotLinearizableError
from hierflat.linearization import _analyze, _search_prolongation, _ZeroTester, feedback_linearize
from hierflat.models import car_trailer, car_trailers, flexible_joint, pvtol
from hierflat.planning import straight_line
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate
from hierflat.systems import ControlAffineSystem


@pytest.fixture(scope="module")
def trailer():
    return feedback_linearize(car_trailer(), prolong="auto")


@pytest.fixture(scope="module")
def vtol():
    return feedback_linearize(pvtol(0.1, outputs="flat"), prolong="auto")


def fly_both(lin, plant, x0, z0, zf, gains):
    """Both hierarchies on ``plant`` along a straight line in 20 s; returns the two results."""
    sf = simulation_function(lin.linear_system, abstract(lin.linear_system), decay=1.0)
    plan = straight_line(z0, zf, 0.0, 20.0)
    return [
        simulate(plant, ctl, x0, (0.0, 20.0))
        for ctl in (TwoLevelController(lin, sf, plan), ThreeLevelController(lin, sf, plan, gains))
    ]


def test_prolonging_the_cars_speed_fails_and_the_trailers_speed_works(trailer):
    sys_ = car_trailer()
    raw = _search_prolongation(sys_, _analyze(sys_, _ZeroTester(sys_)), 8)
    assert raw.spec is None  # no prolongation of v, ω alone linearizes it
    tr = trailer.input_transform
    assert tr is not None and tr.kind == "scaling"
    (w, e), (w2, e2) = tr.equations()
    th0, th1 = sp.symbols("theta0 theta1", real=True)
    assert str(w) == "v" and sp.simplify(e * sp.cos(th0 - th1) - tr.new_inputs[0]) == 0  # v = v_t / cos(θ0 − θ1)
    assert str(w2) == "omega" and e2 == w2
    assert dict(trailer.prolongation) == {"v_t": 2} and trailer.relative_degrees == (3, 3)
    assert trailer.original_system is not None and trailer.original_system.input_names == ("v", "omega")
    assert "v = v_t/cos(theta0 - theta1)" in repr(trailer)
    # exact: ξ̇ = Aξ + Bu under w = a(x) + b(x)u on random states, and the singular set is simplified
    check = trailer.verify()
    assert check.ok and check.max_residual < 1e-9
    assert trailer.singular_condition == "v_t = 0 or cos(theta0 - theta1) = 0"
    # the trailer's speed is a speed: its unit, and its derivative's, come from the car's
    assert trailer.extended_system.unit("v_t") == "m/s" and trailer.extended_system.unit("v_t_dot") == "m/s²"


def test_the_trailer_is_tracked_by_both_hierarchies_on_its_textbook_model(trailer):
    x0 = np.array([0.2, -0.1, 0.3, 0.2, 0.5, 0.0])  # (x1, y1, θ0, θ1) and the compensator states v_t, v_t'
    two, three = fly_both(trailer, car_trailer(), x0, [0.0, 0.0], [10.0, 5.0], [4.0, 6.0, 4.0])
    for res in (two, three):
        assert res.ok and res.method.startswith("compiled") and res.bound_held
        assert res.input_names == ("v_t", "omega")
        assert res.final_output_error < 1e-6  # the plan's lag vanishes with the default R for chains
    assert three.tracking_error[-1] < 1e-6
    # the inputs reaching the car, in the model's own terms: v = v_t / cos(θ0 − θ1) and ω
    for res in (two, three):
        assert res.model_input_names == ("v", "omega")
        hitch = np.cos(res.state("theta0") - res.state("theta1"))
        np.testing.assert_allclose(res.model_inputs[:, 0] * hitch, res.w[:, 0], rtol=1e-12, atol=1e-14)
        np.testing.assert_array_equal(res.model_inputs[:, 1], res.w[:, 1])
        assert "model_w_v" in res.to_pandas().columns


def test_pvtol_with_epsilon_and_its_flat_outputs(vtol):
    tr = vtol.input_transform
    assert tr is not None and tr.kind.startswith("partial linearization")
    assert dict(vtol.prolongation) == {tr.new_inputs[0].name: 2} and vtol.relative_degrees == (4, 4)
    assert vtol.verify().max_residual < 1e-9
    assert "cos(theta) = 0" in vtol.singular_condition  # where the transformation is undefined
    x0 = np.array([0.1, -0.1, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0])  # 6 states, then ν and ν' (hover: ν = 0)
    two, three = fly_both(vtol, pvtol(0.1, outputs="flat"), x0, [0.0, 0.0], [2.0, 1.0], [1.0, 4.0, 6.0, 4.0])
    for res in (two, three):
        assert res.ok and res.bound_held and res.final_output_error < 1e-4, res.summary()


def test_the_transformation_keeps_the_designs_parameters_on_another_plant(trailer):
    """A plant with another trailer length is transformed with the design's α, β (the controller's)."""
    plant = car_trailer(trailer_length=1.3)
    moved = trailer.input_transform.apply(plant)
    d1 = next(p for p in plant.params if str(p) == "d1")
    assert moved.params[d1] == 1.3
    x = np.array([0.0, 0.0, 0.4, 0.1])
    # the car's speed column of the transformed plant is the plant's own, divided by the design's cos(θ0 − θ1)
    f_moved = moved.dynamics(x, np.array([1.0, 0.0]))
    f_own = plant.dynamics(x, np.array([1.0 / np.cos(0.3), 0.0]))
    np.testing.assert_allclose(f_moved, f_own, rtol=1e-12)


def test_a_single_input_system_is_refused_with_the_single_input_rule():
    fj = flexible_joint()
    motor = ControlAffineSystem(states=fj.states, inputs=fj.inputs, f=fj.f, g=fj.g, outputs=[fj.states[2]],
                                params=fj.params, name="flexible joint, motor angle out")  # fmt: skip
    with pytest.raises(NotLinearizableError) as exc:
        feedback_linearize(motor, prolong="auto")
    msg = str(exc.value)
    assert "one input" in msg and "flat only if it is static feedback linearizable" in msg
    assert "relative degree 4" in msg and "prolonging its input never helps" in msg
    with pytest.raises(NotLinearizableError, match="prolonging its input never helps"):
        feedback_linearize(motor, prolong={motor.input_names[0]: 1})  # the same rule for an explicit prolongation


def test_two_trailers_scale_to_the_last_trailers_speed_and_prolong_it_three_times():
    lin = feedback_linearize(car_trailers((1.0, 0.8)), prolong="auto")
    tr = lin.input_transform
    assert tr is not None and tr.kind == "scaling"
    assert dict(lin.prolongation) == {tr.new_inputs[0].name: 3} and lin.relative_degrees == (4, 4)
    assert lin.verify().ok
    assert lin.singular_condition.count("cos(theta") == 2  # the two hitch angles at ±90°


def test_a_check_says_proved_only_with_a_proof():
    lin = feedback_linearize(car_trailer(), prolong="auto")
    proved = lin.verify(symbolic=True)
    assert proved.summary().startswith("exact: proved symbolically")
    numeric = lin.verify()
    assert numeric.symbolic is None and "no symbolic proof attempted" in numeric.summary()
    # no time for the proof: nothing is called proved, the numerical result is still given
    rushed = lin.verify(symbolic=True, symbolic_budget=0.0)
    assert rushed.symbolic is False and not rushed.ok
    assert rushed.summary().startswith("not proved symbolically") and "holds numerically to" in rushed.summary()


def test_a_transformed_design_pickles_and_round_trips_through_a_design_file(trailer, vtol, tmp_path):
    import copy
    import json
    import pickle

    import hierflat as hf
    from hierflat.design_file import DesignVerificationError

    back = pickle.loads(pickle.dumps(trailer))
    assert back.input_transform.describe() == trailer.input_transform.describe()
    assert copy.deepcopy(trailer).input_transform.kind == "scaling"
    for lin, three in ((trailer, False), (vtol, True)):
        sf = simulation_function(lin.linear_system, abstract(lin.linear_system), decay=1.0)
        plan = straight_line([0.0, 0.0], [1.0, 1.0], 0.0, 5.0)
        if three:
            ctl = ThreeLevelController(lin, sf, plan, tracking_poles=[-2.0] * 4)
        else:
            ctl = TwoLevelController(lin, sf, plan)
        path = hf.save_design(ctl, tmp_path / "d.json")
        doc = json.loads(path.read_text())
        assert doc["model"]["inputs"] == list(lin.original_system.input_names)  # (the model as given)
        assert doc["linearization"]["input_transform"]["kind"] == lin.input_transform.kind
        loaded = hf.load_design(path)  # (the transformation found again by the search and compared)
        assert type(loaded) is type(ctl)
        assert loaded.linearization.input_transform.describe() == lin.input_transform.describe()
        x0 = np.full(lin.n, 0.1)
        a = simulate(lin.original_system, ctl, x0, (0.0, 2.0), t_eval=21)
        b = simulate(loaded.linearization.original_system, loaded, x0, (0.0, 2.0), t_eval=21)
        np.testing.assert_array_equal(a.x, b.x)
        assert a.bound == b.bound
    # a file whose transformation was edited is refused: the loader compares it with what it finds
    w = next(k for k, e in doc["linearization"]["input_transform"]["equations"].items() if e != k)
    for edit in ("kind", "equation"):
        bad = json.loads(json.dumps(doc))
        if edit == "kind":
            bad["linearization"]["input_transform"]["kind"] = "scaling"
        else:
            bad["linearization"]["input_transform"]["equations"][w] += " + 1/10"
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(DesignVerificationError, match="input transformation") as info:
            hf.load_design(tmp_path / "bad.json")
        assert info.value.check == "input transformation"
    # damaged records are named by their path in the file
    from hierflat.design_file import DesignFileError

    def damaged(edit):
        bad = json.loads(json.dumps(doc))
        edit(bad["linearization"])
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(DesignFileError) as info:
            hf.load_design(tmp_path / "bad.json")
        return str(info.value)

    assert "linearization.input_transform" in damaged(lambda li: li.pop("input_transform"))  # (its fix says so)
    new = doc["linearization"]["input_transform"]["new_inputs"]
    assert "names " in damaged(lambda li: li["input_transform"].update(new_inputs=[new[0], new[0]]))
    assert "linearization.singular_tol: must be a number in [0, 1)" in damaged(lambda li: li.update(singular_tol=10.0))


def test_the_common_factor_is_found_whatever_the_trigonometry_looks_like():
    """A front-wheel-drive car written with cos(θ + φ): the rear axle's speed v cos φ is the input to prolong."""
    xf, yf, th, phi, v, om = sp.symbols("xf yf theta phi v omega", real=True)
    L = sp.Symbol("L", positive=True)
    car = ControlAffineSystem(states=[xf, yf, th, phi], inputs=[v, om], f=[0] * 4,
                              g=[[sp.cos(th + phi), 0], [sp.sin(th + phi), 0], [sp.sin(phi) / L, 0], [0, 1]],
                              outputs=[xf - L * sp.cos(th), yf - L * sp.sin(th)], params={L: 2.5},
                              output_names=["xr", "yr"], name="front-drive car")  # fmt: skip
    lin = feedback_linearize(car, prolong="auto")
    assert lin.input_transform.kind == "scaling" and "v = v_t/cos(phi)" in lin.input_transform.describe()
    assert lin.singular_condition == "v_t = 0 or cos(phi) = 0"
    assert lin.verify().ok


@pytest.mark.parametrize("bad", [-1, True, 1.5, "3"])
def test_max_prolongation_must_be_a_whole_number(bad):
    with pytest.raises(ValueError, match="max_prolongation must be a whole number of integrators"):
        feedback_linearize(car_trailer(), prolong="auto", max_prolongation=bad)


def test_where_the_transformation_is_undefined_is_singular(trailer):
    from hierflat.errors import SingularityError

    jackknife = np.array([0.0, 0.0, np.pi / 2, 0.0, 1.0, 0.0])  # hitch angle 90°: v = v_t / cos(θ0 − θ1) is undefined
    assert trailer.is_singular(jackknife) and not trailer.is_singular(np.array([0.0, 0.0, 0.3, 0.2, 1.0, 0.0]))
    with pytest.raises(SingularityError, match=r"the input transformation .* is undefined at this state: cos\(theta0"):
        trailer.input_map(jackknife)
    batch = np.array([[0.0, 0.0, 0.3, 0.2, 1.0, 0.0], jackknife])
    with pytest.raises(SingularityError):
        trailer.input_map(batch)


def test_the_guard_changes_sign_where_the_determinant_does_not(trailer, vtol):
    # the trailer's det D = v_t²(tan²(θ0 − θ1) + 1)/d1 keeps its sign across v_t = 0 and cos(θ0 − θ1) = 0;
    # its guards (the singular set's factors, each followed on its own) do not
    g = trailer.kernels["guard"]
    assert [str(e) for e in trailer.guard_exprs] == ["v_t", "cos(theta0 - theta1)"]
    for a, b, k in (
        ([0, 0, 0.3, 0.2, 0.1, 0], [0, 0, 0.3, 0.2, -0.1, 0], 0),
        ([0, 0, 1.5, 0, 1, 0], [0, 0, 1.65, 0, 1, 0], 1),
    ):
        a, b = np.array(a, float), np.array(b, float)
        det_a, det_b = trailer.kernels["input"](a)[0], trailer.kernels["input"](b)[0]
        assert det_a * det_b > 0 and np.flatnonzero(g(a) * g(b) < 0).tolist() == [k]
    assert trailer.transform_guards == (1,) and vtol.transform_guards == (1,)  # cos(·) of the transformation


@pytest.mark.parametrize("method", ["compiled", "RK45"])
def test_two_factors_that_cross_zero_together_are_a_crossing(method):
    # climbing at 4 m/s, the PVTOL with ε = 0.3 (flat outputs) rolls through 90° while g + ν changes sign:
    # the product (g + ν)·cos θ keeps its sign, each factor does not (the compiled engine used to fly on, "ok")
    pv = pvtol(0.3, outputs="flat")
    lin = feedback_linearize(pv, prolong="auto")
    ctl = TwoLevelController(
        lin, simulation_function(lin.linear_system, decay=1.0), straight_line([0, 0], [5, 0], 0, 10)
    )
    r = simulate(pv, ctl, np.array([0, 0, 0, 0, 4.0, 0, 0, 0]), (0.0, 10.0), method=method)
    # (located as a crossing, or met by a stage of the step that reaches it: the same place either way)
    assert r.status.value == "singular" and "g + nu_y_c = 0 or cos(theta) = 0" in r.message, r.message
    assert r.t_stop == pytest.approx(0.0929, abs=1e-3) and not r.bound_held


@pytest.mark.parametrize("method", ["compiled", "RK45"])
def test_noise_across_the_transformations_singular_set_is_a_located_crossing(vtol, method):
    # tilted to 1.53 rad with noise of 0.1 rad on the measured state: the measured θ crosses π/2, where the
    # transformed PVTOL's u1 = (…)/cos θ is undefined; the run must say so (it used to end "integrator_failed")
    from hierflat.noise import UniformNoise

    sf = simulation_function(vtol.linear_system, abstract(vtol.linear_system), decay=1.0)
    ctl = TwoLevelController(vtol, sf, straight_line([0, 0], [2, 1], 0.0, 10.0))
    x0 = np.array([0.1, -0.1, 1.53, 0.0, 0.0, 0.0, 0.0, 0.0])
    for seed in (1, 4):
        r = simulate(pvtol(0.1, outputs="flat"), ctl, x0, (0.0, 10.0), noise=UniformNoise(0.1, rate=50.0, seed=seed),
                     method=method)  # fmt: skip
        assert r.status.value == "singular", r.message
        assert "crossed the singular set" in r.message and "cos(theta) = 0" in r.message


def test_a_crossing_of_an_even_factor_of_the_determinant_is_located():
    # det D = x1²: the relative test |det D| / Π‖rows‖ = 1 never flags it and det D never changes sign, but
    # w2 = u2 / x1² does not exist at x1 = 0; the plan drives x1 through 0
    x1, x2, w1, w2 = sp.symbols("x1 x2 w1 w2", real=True)
    sys_ = ControlAffineSystem(states=[x1, x2], inputs=[w1, w2], f=[0, 0], g=[[1, 0], [0, x1**2]], outputs=[x1, x2],
                               name="even factor")  # fmt: skip
    lin = feedback_linearize(sys_)
    assert lin.singular_condition == "x1 = 0"
    sf = simulation_function(lin.linear_system, abstract(lin.linear_system), decay=1.0)
    ctl = TwoLevelController(lin, sf, straight_line([1.0, 0.0], [-1.0, 1.0], 0.0, 4.0))
    for method in ("compiled", "RK45"):
        r = simulate(sys_, ctl, np.array([1.0, 0.0]), (0.0, 4.0), method=method)
        assert r.status.value == "singular" and "crossed the singular set" in r.message, (method, r.message)
        assert abs(r.x[-1, 0]) < 1e-6 and 1.5 < r.t[-1] < 2.5, (method, r.x[-1], r.t[-1])
