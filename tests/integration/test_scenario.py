"""Scenarios as data: the shipped paper file reproduces the code-built runs; bad input is named."""

import copy
import inspect
import io
import json
import sys
import textwrap

import numpy as np
import pytest

from hierflat.controllers import ThreeLevelController, TwoLevelController
from hierflat.models import quadrotor, register_model, registered_models
from hierflat.noise import ConstantBias, UniformNoise
from hierflat.planning import straight_line
from hierflat.scenario import (
    MODELS,
    Scenario,
    ScenarioError,
    cli_run,
    load_scenarios,
    run_file,
    shipped_scenarios,
)
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate


@pytest.fixture(scope="module")
def paper():
    return load_scenarios("paper_quadrotor")


@pytest.fixture(scope="module")
def cache():
    """One cache for the module: the quadrotor is linearized once."""
    return {}


def paper_data() -> dict:
    """The shipped file as a dict (to derive small variants from)."""
    from importlib import resources

    import yaml

    text = (resources.files("hierflat") / "scenarios" / "paper_quadrotor.yaml").read_text()
    return yaml.safe_load(text)


def short(data: dict, tf: float = 2.0) -> dict:
    data = copy.deepcopy(data)
    data["defaults"]["t_span"] = [0.0, tf]
    return data


# --------------------------------------------------------------------------- the shipped file
def test_shipped_file_holds_the_papers_values(paper):
    assert "paper_quadrotor" in shipped_scenarios()
    assert list(paper) == ["two_level", "three_level"]
    two, three = paper["two_level"], paper["three_level"]
    assert two.architecture == "two-level" and three.architecture == "three-level"
    assert two.decay == 3.0 and three.decay == 10.0
    assert two.K["per_chain"] == (-3.129, -1.678, -0.3294, -0.025) and two.K["scale"] == 1000.0
    assert three.K["per_chain"] == (-2.13, -0.41, -0.0281, -0.0007) and three.K["scale"] == 1e5
    assert three.tracking_gains == (40.0, 70.0, 50.0, 12.0)
    np.testing.assert_array_equal(two.x0, quadrotor.PAPER_XE0)
    np.testing.assert_array_equal(three.xi_d0["T_of"], quadrotor.PAPER_X0)
    assert two.model == "quadrotor.full" and two.design_model_name == "quadrotor.simplified"
    assert dict(two.prolong) == {"w1": 2} and two.outputs == ("x", "y", "z")
    assert two.plan["z0"] == (1.0, 2.0, 3.0) and two.plan["zf"] == (5.0, 7.0, 8.0)
    assert two.t_span == (0.0, 20.0) and two.tracking_gains is None
    assert "two_level" in repr(two) and "three-level" in repr(three)


#: The paper's K_b (Section IV-A, λ = 3; IV-B, λ = 10).
KB_PAPER = {
    3.0: 1e3 * np.array([-3.129, -1.678, -0.3294, -0.025]),
    10.0: 1e5 * np.array([-2.13, -0.41, -0.0281, -0.0007]),
}


def test_shipped_scenarios_reproduce_the_code_built_runs(paper, cache, quad_design, chains12):
    """Loading the file and running both gives exactly the runs built in code with the paper's design (its
    printed K_b and R = 119.868 I3, 2880 I3)."""
    sys12, ab = chains12
    paper_sf3 = simulation_function(sys12, ab, decay=3.0, K=np.kron(np.eye(3), KB_PAPER[3.0][None, :]),
                                    R=119.868 * np.eye(3))  # fmt: skip
    paper_sf10 = simulation_function(sys12, ab, decay=10.0, K=np.kron(np.eye(3), KB_PAPER[10.0][None, :]),
                                     R=2880.0 * np.eye(3))  # fmt: skip
    plan = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0)
    plant = quadrotor.full_model()
    refs = {
        "two_level": simulate(
            plant, TwoLevelController(quad_design, paper_sf3, plan), quadrotor.PAPER_XE0, (0.0, 20.0)
        ),
        "three_level": simulate(
            plant,
            ThreeLevelController(
                quad_design, paper_sf10, plan, [40, 70, 50, 12], xi_d0=quad_design.T(quadrotor.PAPER_X0)
            ),
            quadrotor.PAPER_XE0,
            (0.0, 20.0),
        ),
    }
    for name, ref in refs.items():
        built = paper[name].build(cache)
        res = built.run()
        assert res.ok and res.bound_held, name
        assert res.method.startswith("compiled"), name
        assert res.architecture == ref.architecture
        assert res.bound == ref.bound, name
        np.testing.assert_allclose(res.x[-1], ref.x[-1], rtol=0, atol=1e-9)
        sf = paper_sf3 if name == "two_level" else paper_sf10
        np.testing.assert_allclose(built.simulation_function.K, sf.K)
        np.testing.assert_array_equal(built.simulation_function.R, sf.R)
    assert paper["two_level"].build(cache).linearization is paper["three_level"].build(cache).linearization


def test_solver_defaults_are_those_of_simulate(paper):
    sig = inspect.signature(simulate).parameters
    solver = paper["two_level"].solver
    for k in ("method", "rtol", "atol", "t_eval", "divergence_limit"):
        assert solver[k] == sig[k].default, k
    assert solver["max_step"] is None and sig["max_step"].default == np.inf


def test_model_registry_names_resolve(paper):
    assert set(MODELS) == {
        "quadrotor.full",
        "quadrotor.simplified",
        "unicycle",
        "pvtol",
        "flexible_joint",
        "car_trailer",
        "car_trailers",
        "bicycle",
        "maglev",
        "planar_arm",
        "hovercraft",
    }
    for name in MODELS:
        data = paper["two_level"].to_dict()
        data.update(model=name, design_model=None, model_params=None)
        Scenario.from_dict("m", data)  # validates (imports the function, checks no params)


# --------------------------------------------------------------------------- with_changes
def test_with_changes_round_trip(paper, cache):
    base = paper["two_level"]
    assert Scenario.from_dict(base.name, base.to_dict()) == base
    json.dumps(base.to_dict())  # data form is JSON-ready
    swept = base.with_changes(decay=2.0, noise={"kind": "uniform", "magnitude": 0.01, "rate": 20, "seed": 1})
    assert swept.decay == 2.0 and swept.noise["kind"] == "uniform" and swept.noise["seed"] == 1
    assert swept != base and swept.with_changes(decay=3.0, noise=None) == base
    assert base.with_changes(noise=UniformNoise(0.01, rate=20.0, seed=1), decay=2) == swept
    renamed = base.with_changes(name="lam2", decay=2.0)
    assert renamed.name == "lam2"
    # a sweep point runs: noise changes the run, the bias is recorded
    quick = base.with_changes(t_span=[0.0, 2.0])
    noisy = quick.with_changes(noise=ConstantBias(0.05))
    assert noisy.noise == {"kind": "constant", "value": 0.05}
    r0 = quick.build(cache).run()
    r1 = noisy.build(cache).run()
    assert r0.ok and r1.ok and "bias" in r1.noise
    assert np.max(np.abs(r1.x - r0.x)) > 1e-4
    # run() overrides, checked by name
    built = quick.build(cache)
    assert built.run(t_eval=11).t.size == 11
    with pytest.raises(TypeError, match="did you mean 't_eval'"):
        built.run(teval=11)
    with pytest.raises(ScenarioError, match="unknown field 'lamda'.*fields:"):
        base.with_changes(lamda=2.0)
    with pytest.raises(ScenarioError, match=r"scenarios\.two_level\.decay: expected a positive number"):
        base.with_changes(decay=-1.0)


def test_polynomial_and_constrained_plans(paper, cache):
    """The other plan kinds, on the exact design (design_model: null = the plant)."""
    base = paper["two_level"].with_changes(design_model=None, K=None, decay=2.0, t_span=[0.0, 20.0])
    xf = quadrotor.PAPER_XF.tolist()
    poly = base.with_changes(plan={"kind": "polynomial_from_states", "xf": xf}).build(cache)
    assert type(poly.plan).__name__ == "PolynomialPlan" and poly.plan.names == ("x", "y", "z")
    np.testing.assert_allclose(poly.plan.z(0.0), quadrotor.PAPER_XE0[:3])  # x0 defaults to the scenario's
    res = poly.run()
    assert res.ok and res.bound_held
    cons = base.with_changes(
        plan={
            "kind": "constrained",
            "xf": xf,
            "grid": 21,
            "constraints": [{"bounds": "w1", "lo": 0.5, "hi": 20}, {"tilt": 0.3}],
        }
    ).build(cache)
    assert cons.plan.report.feasible and cons.plan.fixed.keys() == {"phi"}  # yaw held at its auxiliary reference
    assert cons.run().ok
    assert hash(base) == hash(Scenario.from_dict(base.name, base.to_dict()))


# --------------------------------------------------------------------------- user models
USER_MODEL = """
import sympy as sp
import hierflat as hf

def point_mass(drag=0.5):
    px, py, vx, vy, ax, ay = sp.symbols("px py vx vy ax ay", real=True)
    c = sp.Symbol("c", positive=True)
    return hf.ControlAffineSystem(
        states=[px, py, vx, vy], inputs=[ax, ay],
        f=[vx, vy, -c * vx * sp.sqrt(1 + vx**2), -c * vy], g=[[0, 0], [0, 0], [1, 0], [0, 1]],
        outputs=[px, py], params={c: drag}, name="point mass with drag")

def not_a_model():
    return 42
"""


def test_user_model_from_module_function(tmp_path, monkeypatch):
    """'module:function' needs the caller's opt-in; with it, the function is imported and called."""
    (tmp_path / "my_models_for_hierflat.py").write_text(USER_MODEL)
    monkeypatch.syspath_prepend(str(tmp_path))
    data = {
        "scenarios": {
            "mass": {
                "model": "my_models_for_hierflat:point_mass",
                "model_params": {"drag": 0.3},
                "architecture": "two-level",
                "decay": 1.0,
                "x0": [0.2, -0.1, 0.0, 0.0],
                "t_span": [0.0, 3.0],
                "plan": {"kind": "straight_line", "z0": [0, 0], "zf": [1, 2]},
            }
        }
    }
    with pytest.raises(
        ScenarioError, match=r"scenarios\.mass\.model: .*refused by default.*register_model.*--allow-import"
    ):
        load_scenarios(data)
    assert "my_models_for_hierflat" not in sys.modules  # refused before anything was imported
    sc = load_scenarios(data, allow_import=True)["mass"]
    assert sc.allow_import and sc.with_changes(decay=2.0).allow_import  # the opt-in travels with the scenario
    built = sc.build()
    assert built.plant.name == "point mass with drag" and built.linearization.relative_degrees == (2, 2)
    res = built.run()
    assert res.ok and res.bound_held
    bad = copy.deepcopy(data)
    bad["scenarios"]["mass"]["model_params"] = {"dragg": 0.3}
    with pytest.raises(ScenarioError, match=r"scenarios\.mass\.model_params\.dragg: .*did you mean 'drag'"):
        load_scenarios(bad, allow_import=True)
    bad["scenarios"]["mass"]["model"] = "my_models_for_hierflat:point_mas"
    with pytest.raises(
        ScenarioError, match=r"scenarios\.mass\.model: .*no function 'point_mas'; did you mean 'point_mass'"
    ):
        load_scenarios(bad, allow_import=True)
    bad["scenarios"]["mass"]["model"] = "no_such_module_hierflat:f"
    with pytest.raises(ScenarioError, match="cannot import module 'no_such_module_hierflat'.*sys.path"):
        load_scenarios(bad, allow_import=True)
    with pytest.raises(ScenarioError, match=r"scenarios\.mass\.model: .*returned int.*ControlAffineSystem"):
        sc.with_changes(model="my_models_for_hierflat:not_a_model", model_params=None).build()


def test_user_model_registered_by_name(tmp_path, monkeypatch):
    """A function registered with register_model is usable by name, without any opt-in."""
    (tmp_path / "my_registered_models_for_hierflat.py").write_text(
        USER_MODEL + '\nhf.models.register_model("test.point_mass", point_mass, replace=True)\n'
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    import my_registered_models_for_hierflat as mod

    assert registered_models()["test.point_mass"].endswith("point_mass")
    sc = Scenario.from_dict(
        "mass",
        {
            "model": "test.point_mass",
            "model_params": {"drag": 0.3},
            "architecture": "two-level",
            "decay": 1.0,
            "x0": [0.2, -0.1, 0.0, 0.0],
            "t_span": [0.0, 1.0],
            "plan": {"kind": "straight_line", "z0": [0, 0], "zf": [1, 2]},
        },
    )
    assert not sc.allow_import
    assert sc.build().plant.name == "point mass with drag"
    with pytest.raises(ScenarioError, match=r"model_params\.dragg: .*did you mean 'drag'"):
        sc.with_changes(model_params={"dragg": 1.0})
    with pytest.raises(ScenarioError, match=r"unknown model 'test.point_mas'; did you mean 'test.point_mass'"):
        sc.with_changes(model="test.point_mas")
    with pytest.raises(ValueError, match="already registered"):
        register_model("test.point_mass", mod.not_a_model)
    with pytest.raises(ValueError, match="shipped model"):
        register_model("pvtol", mod.point_mass)
    with pytest.raises(ValueError, match="not accepted"):
        register_model("bad name\n", mod.point_mass)


# --------------------------------------------------------------------------- bad input
def base_entry() -> dict:
    return {
        "model": "quadrotor.full",
        "model_params": {"L": 3.0, "g": 9.81},
        "design_model": "quadrotor.simplified",
        "prolong": {"w1": 2},
        "outputs": ["x", "y", "z"],
        "architecture": "two-level",
        "decay": 3.0,
        "x0": list(quadrotor.PAPER_XE0),
        "t_span": [0.0, 2.0],
        "plan": {"kind": "straight_line", "z0": [1, 2, 3], "zf": [5, 7, 8]},
    }


def with_entry(**changes) -> dict:
    e = base_entry()
    for k, v in changes.items():
        if v is KeyError:
            del e[k]
        else:
            e[k] = v
    return {"scenarios": {"s": e}}


@pytest.mark.parametrize(
    "data, match",
    [
        (with_entry(decay="three"), r"scenarios\.s\.decay: expected a positive number.*got 'three'"),
        (with_entry(decay=True), r"scenarios\.s\.decay: expected a positive number.*got True"),
        (with_entry(decay=KeyError), r"scenarios\.s\.decay: missing required field; expected a positive number"),
        (with_entry(plan=KeyError), r"scenarios\.s\.plan: missing required field"),
        (with_entry(decy=3.0), r"scenarios\.s\.decy: unknown field; did you mean 'decay'\?"),
        (with_entry(solver={"rtol": 0.5}), r"scenarios\.s\.solver: rtol = 0.5 is outside .* <= rtol <= 0.01"),
        (with_entry(solver={"rtol": 1e-20}), r"scenarios\.s\.solver: rtol = 1e-20 is outside"),
        (
            with_entry(tracking_gains=[40, 70, 50, 12]),
            r"scenarios\.s\.tracking_gains: applies only to architecture: three-level",
        ),
        (with_entry(xi_d0="measured"), r"scenarios\.s\.xi_d0: applies only to architecture: three-level"),
        (with_entry(architecture="three-level"), r"scenarios\.s\.tracking_gains: missing required field"),
        (
            with_entry(architecture="two_level"),
            r"scenarios\.s\.architecture: expected one of 'two-level', 'three-level'.*did you mean 'two-level'",
        ),
        (
            with_entry(plan={"kind": "straight", "z0": [1], "zf": [2]}),
            r"scenarios\.s\.plan\.kind: expected a plan kind.*did you mean 'straight_line'",
        ),
        (
            with_entry(plan={"kind": "straight_line", "z0": [1, 2, 3]}),
            r"scenarios\.s\.plan\.zf: missing required field",
        ),
        (
            with_entry(plan={"kind": "straight_line", "z0": [1, 2, 3], "zf": [5, 7]}),
            r"scenarios\.s\.plan\.zf: expected a list of 3 numbers",
        ),
        (
            with_entry(plan={"kind": "straight_line", "z0": [1, 2, 3], "zf": [5, 7, 8], "xf": [1]}),
            r"scenarios\.s\.plan\.xf: unknown field for plan kind 'straight_line'",
        ),
        (
            with_entry(plan={"kind": "constrained", "xf": [0.0] * 14, "constraints": [{"bound": "w1"}]}),
            r"scenarios\.s\.plan\.constraints\[0\]\.bound: unknown constraint kind; did you mean 'bounds'",
        ),
        (
            with_entry(noise={"kind": "white", "std": 0.1}),
            r"scenarios\.s\.noise\.kind: expected a noise kind.*'gaussian'",
        ),
        (
            with_entry(noise={"kind": "gaussian", "sigma": 0.1}),
            r"scenarios\.s\.noise\.sigma: unknown field for noise kind 'gaussian'",
        ),
        (
            with_entry(noise={"kind": "uniform", "magnitude": -0.1}),
            r"scenarios\.s\.noise\.magnitude: expected a number >= 0",
        ),
        (
            with_entry(model="quadrotor.ful"),
            r"scenarios\.s\.model: unknown model 'quadrotor\.ful'; did you mean 'quadrotor\.full'",
        ),
        (
            with_entry(model_params={"LL": 3.0}),
            r"scenarios\.s\.model_params\.LL: model 'quadrotor\.full' has no parameter 'LL'; did you mean 'L'",
        ),
        (with_entry(prolong={"w1": 1.5}), r"scenarios\.s\.prolong\.w1: expected an integer >= 0, got 1\.5"),
        (with_entry(K={"per_chain": "big"}), r"scenarios\.s\.K\.per_chain: expected a list of numbers"),
        (with_entry(K={"gains": [1, 2]}), r"scenarios\.s\.K\.gains: unknown field; allowed: per_chain, scale"),
        (with_entry(R="smallest"), r"scenarios\.s\.R: expected 'auto', 'min_gamma', 'zero_lag'"),
        (with_entry(K=[[1.0, 2.0]], region=[-9, 6]), r"scenarios\.s\.region: .*only when K is synthesized"),
        (with_entry(x0=[0, 1, "two"]), r"scenarios\.s\.x0\[2\]: expected a finite number, got 'two'"),
        (with_entry(t_span=[5.0, 1.0]), r"scenarios\.s\.t_span: expected a pair \[t0, tf\] with tf > t0"),
        (with_entry(solver={"method": "euler"}), r"scenarios\.s\.solver\.method: expected a method.*'RK45'"),
        (with_entry(solver={"rtoll": 1e-6}), r"scenarios\.s\.solver\.rtoll: unknown field; did you mean 'rtol'"),
        (
            with_entry(auxiliary={"phi": {"gains": [1, -1]}}),
            r"scenarios\.s\.auxiliary\.phi\.gains: ValueError: auxiliary gains",
        ),
        (with_entry(noise_on_compensator="yes"), r"scenarios\.s\.noise_on_compensator: expected true or false"),
        ({"scenario": {}}, r"scenario: unknown top-level key; did you mean 'scenarios'"),
        ({"scenarios": {}}, r"scenarios: missing or empty"),
        ({"scenarios": {"bad name": base_entry()}}, r"scenarios\.bad name: scenario names may hold"),
    ],
)
def test_bad_input_names_the_field(data, match):
    with pytest.raises(ScenarioError, match=match):
        load_scenarios(data)


def test_non_hurwitz_tracking_gains_are_refused_with_the_field():
    data = with_entry(architecture="three-level", tracking_gains=[40, -70, 50, 12])
    with pytest.raises(
        ScenarioError, match=r"scenarios\.s\.tracking_gains: ValueError: tracking gains.*not all in the open left"
    ) as info:
        load_scenarios(data)
    assert isinstance(info.value, ValueError) and info.value.path == "scenarios.s.tracking_gains"
    assert isinstance(info.value.__cause__, ValueError)  # the controllers' own message, wrapped
    data = with_entry(architecture="three-level", tracking_gains={"x": [40, 70, 50, 12], "y": [1, 1, 1, 1]})
    with pytest.raises(ScenarioError, match=r"scenarios\.s\.tracking_gains\.y: ValueError"):
        load_scenarios(data)


@pytest.mark.parametrize(
    "changes, match",
    [
        (
            {"x0": list(quadrotor.PAPER_XE0[:12])},
            r"scenarios\.s\.x0: has 12 components; expected 14 .*compensator states \['w1', 'w1_dot'\]",
        ),
        (
            {"x0": [*quadrotor.PAPER_XE0[:12], 0.0, 0.1]},
            r"scenarios\.s\.x0: the start state is on the singular set.*w1 = 0",
        ),
        ({"outputs": ["x", "y", "zz"]}, r"scenarios\.s\.outputs\[2\]: 'zz' is not a flat output; did you mean 'z'"),
        (
            {"K": {"per_chain": [-1.0, -2.0]}},
            r"scenarios\.s\.K\.per_chain: has 2 gains, but the abstracted chains have relative degrees \[4, 4, 4\]",
        ),
        ({"K": [[1.0, 2.0]]}, r"scenarios\.s\.K: must be a 3 x 12 matrix"),
        (
            {"decay": 30.0, "K": {"per_chain": [-3.129, -1.678, -0.3294, -0.025], "scale": 1e3}},
            r"scenarios\.s\.decay: simulation function \(Lemma 1\): InfeasibleLMIError",
        ),
        ({"prolong": {"w9": 2}}, r"scenarios\.s\.prolong: linearizing .*ModelError: prolong names 'w9'"),
        (
            {"auxiliary": {"phi": {"gains": [1, 2, 3]}}},
            r"scenarios\.s\.auxiliary\.phi\.gains: has 3 gains, but the chain of 'phi' has relative degree 2",
        ),
        ({"auxiliary": {"x": {"gains": [1, 2]}}}, r"scenarios\.s\.auxiliary\.x: 'x' is in the abstraction"),
        ({"disturbance": [0.0, 0.1]}, r"scenarios\.s\.disturbance: has 2 entries; expected one per plant input"),
        (
            {"noise": {"kind": "constant", "value": [0.1, 0.2]}},
            r"scenarios\.s\.noise\.value: has 2 entries; expected one number or one per measured state \(12",
        ),
        (
            {"plan": {"kind": "straight_line", "z0": [1, 2, 3], "zf": [5, 7, 8], "tf": 1.0}},
            r"scenarios\.s\.plan: the plan covers \[0, 1\] but t_span is \[0, 2\]",
        ),
        (
            {"architecture": "three-level", "tracking_gains": [[40, 70, 50, 12]] * 2},
            r"scenarios\.s\.tracking_gains: has 2 gain lists for the 3 abstracted outputs",
        ),
        (
            {"architecture": "three-level", "tracking_gains": [1, 2]},
            r"scenarios\.s\.tracking_gains: has 2 gains, but the chain of 'x' has relative degree 4",
        ),
        (
            {"architecture": "three-level", "tracking_gains": [40, 70, 50, 12], "xi_d0": {"T_of": [1.0, 2.0]}},
            r"scenarios\.s\.xi_d0\.T_of: has 2 components; expected the 14 extended states",
        ),
    ],
)
def test_build_errors_name_the_field(changes, match, cache):
    sc = load_scenarios(with_entry(**changes))["s"]
    with pytest.raises(ScenarioError, match=match):
        sc.build(cache)


def test_yaml_files_give_lines_defaults_inheritance_and_floats(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text(
        textwrap.dedent(
            """\
            defaults:
              model: pvtol
              prolong: auto
              architecture: two-level
              decay: 1e0
              x0: [0, 0, 0, 0, 0, 0, 1, 0]
              t_span: [0, 2]
              plan: {kind: straight_line, z0: [0, 0], zf: [1, 1]}
              solver: {rtol: 1e-6}
            scenarios:
              good: {}
              typo:
                decay: 2
                noize: null
            """
        )
    )
    with pytest.raises(
        ScenarioError, match=r"scenarios\.typo\.noize: unknown field; did you mean 'noise'\?.*\(mine\.yaml, line 14\)"
    ):
        load_scenarios(f)
    f.write_text(f.read_text().replace("    noize: null\n", "    plan: {kind: straight_line, z0: [0, 0]}\n"))
    # the scenario's plan is merged with the defaults' (same kind): it inherits zf
    assert load_scenarios(f)["typo"].plan["zf"] == (1.0, 1.0)
    sc = load_scenarios(f)["good"]
    assert sc.decay == 1.0 and sc.solver["rtol"] == 1e-6  # 1e0, 1e-6 read as floats (YAML 1.2)
    f.write_text(f.read_text().replace("decay: 1e0", "decay: -1"))
    with pytest.raises(
        ScenarioError, match=r"scenarios\.good\.decay: .*\(inherited from defaults\.decay, mine\.yaml line 5\)"
    ):
        load_scenarios(f)
    f.write_text("scenarios:\n  a: {decay: 1}\n  a: {decay: 2}\n")
    with pytest.raises(ScenarioError, match=r"scenarios\.a: duplicate key \(.*lines 2 and 3\)"):
        load_scenarios(f)
    f.write_text("scenarios: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenarios(f)
    with pytest.raises(ScenarioError, match="no scenario file 'paper_quadrotr'.*did you mean 'paper_quadrotor'"):
        load_scenarios("paper_quadrotr")


def test_three_level_fields_in_defaults_are_ignored_by_two_level_scenarios():
    data = {
        "defaults": {**base_entry(), "tracking_gains": [40, 70, 50, 12]},
        "scenarios": {"two": {}, "three": {"architecture": "three-level"}},
    }
    scen = load_scenarios(data)
    assert scen["two"].tracking_gains is None and scen["three"].tracking_gains == (40.0, 70.0, 50.0, 12.0)
    assert scen["three"].xi_d0 == "measured"


# --------------------------------------------------------------------------- run_file and the CLI
def test_run_file_writes_figures_json_and_report(tmp_path, cache):
    out = tmp_path / "out"
    stream = io.StringIO()
    results = run_file(short(paper_data()), out, stream=stream, cache=cache)
    assert set(results) == {"two_level", "three_level"}
    for name in results:
        assert (out / f"{name}.png").stat().st_size > 1000
        rec = json.loads((out / f"{name}.json").read_text())
        assert rec["name"] == name and rec["scenario"]["t_span"] == [0.0, 2.0]
        r = rec["result"]
        assert r["status"] == "ok" and r["bound_held"] is True and r["bound"] == results[name].bound
        assert r["max_output_error"] == results[name].max_output_error
        assert r["method"].startswith("compiled") and r["wall_time"] > 0
        assert rec["design"]["abstracted_outputs"] == ["x", "y", "z"]
    rec3 = json.loads((out / "three_level.json").read_text())["result"]
    assert rec3["max_tracking_error"] == results["three_level"].max_tracking_error
    assert json.loads((out / "two_level.json").read_text())["result"]["max_tracking_error"] is None
    report = (out / "report.md").read_text()
    assert "| [two_level](two_level.png) | two-level | ok |" in report and "three_level" in report
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("[1/2] two_level: ok, bound (7) =") and lines[1].startswith("[2/2] three_level: ok")
    # one scenario by name; unknown names are refused with a suggestion
    only = run_file(short(paper_data()), tmp_path / "one", names=["three_level"], stream=None, cache=cache)
    assert list(only) == ["three_level"] and not (tmp_path / "one" / "two_level.png").exists()
    with pytest.raises(ScenarioError, match="no scenario 'two-level'.*did you mean 'two_level'"):
        run_file(short(paper_data()), tmp_path / "x", names=["two-level"], stream=None)


def test_run_file_keep_going_records_failures(tmp_path, cache):
    data = short(paper_data())
    data["scenarios"]["broken"] = {"architecture": "two-level", "decay": 3.0, "x0": [0.0] * 14}  # w1 = 0: singular
    with pytest.raises(ScenarioError, match="singular set"):
        run_file(data, tmp_path / "a", stream=None, cache=cache)
    stream = io.StringIO()
    results = run_file(data, tmp_path / "b", stream=stream, cache=cache, keep_going=True)
    assert set(results) == {"two_level", "three_level"}
    rec = json.loads((tmp_path / "b" / "broken.json").read_text())
    assert rec["result"]["status"] == "error" and "singular set" in rec["result"]["message"]
    assert "**error**" in (tmp_path / "b" / "report.md").read_text()
    assert "[3/3] broken: error: ScenarioError" in stream.getvalue()


def test_cli_run(tmp_path, capsys):
    import yaml

    f = tmp_path / "quick.yaml"
    f.write_text(yaml.safe_dump(short(paper_data(), tf=1.0)))
    out = tmp_path / "cli"
    assert cli_run([str(f), "--scenario", "two_level", "--out", str(out)]) == 0
    assert (out / "two_level.png").exists() and not (out / "three_level.json").exists()
    cap = capsys.readouterr()
    assert "[1/1] two_level: ok" in cap.err and "report.md" in cap.out
    f.write_text("scenarios: {a: {decay: 1}}\n")
    assert cli_run([str(f), "--out", str(out), "--quiet"]) == 2
    assert "scenarios.a.model: missing required field" in capsys.readouterr().err


def test_scenarios_and_their_builds_pickle():
    """A scenario (and what it builds) goes to a worker process: its read-only mappings must pickle."""
    import pickle

    scs = load_scenarios("paper_quadrotor")
    for name, sc in scs.items():
        back = pickle.loads(pickle.dumps(sc))
        assert back.name == sc.name and dict(back.model_params) == dict(sc.model_params), name
    built = pickle.loads(pickle.dumps(scs["two_level"].build()))
    assert built.controller.simulation_function.certificate().passed
    with pytest.raises(TypeError):
        back.model_params["m"] = 1.0  # still read-only


def test_every_shipped_scenario_round_trips_through_its_data_form():
    """to_dict gives back what from_dict reads, obstacles and reach-avoid workspaces included (sweeps need it)."""
    n = 0
    for f in shipped_scenarios():
        for k, sc in load_scenarios(f).items():
            assert Scenario.from_dict(k, sc.to_dict()) == sc, (f, k)
            assert sc.with_changes(decay=2.0).decay == 2.0
            n += 1
    maze = load_scenarios("unicycle_maze")["two_level"]
    assert maze.obstacles and maze.plan["kind"] == "reach_avoid" and n >= 20
