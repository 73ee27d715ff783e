"""Designs persist: pickle for trusted transport (notebooks, Dask), the design file for safe exchange."""

import json
import pickle

import numpy as np
import pytest
import sympy as sp

import hierflat
from hierflat import codegen, linearization
from hierflat._frozen import FrozenMap
from hierflat._safe_expr import ExpressionError
from hierflat.controllers import ThreeLevelController, TrackingLoop, TwoLevelController
from hierflat.design_file import (
    FORMAT,
    VERSION,
    DesignFileError,
    DesignVerificationError,
    load_design,
    save_design,
)
from hierflat.errors import ModelError
from hierflat.linearization import feedback_linearize
from hierflat.models import catalog, quadrotor
from hierflat.planning import (
    bounds_constraint,
    constrained,
    flat_inverse,
    polynomial,
    polynomial_from_states,
    straight_line,
)
from hierflat.simfunction import simulation_function
from hierflat.simulation import simulate
from hierflat.systems import ControlAffineSystem, LinearSystem

PROTOCOLS = [pickle.DEFAULT_PROTOCOL, pickle.HIGHEST_PROTOCOL]
PAPER_PLAN = straight_line([1, 2, 3], [5, 7, 8], 0.0, 20.0, names=("x", "y", "z"))
UNI_X0 = np.array([0.0, 0.0, 0.0, 1.0])
UNI_XF = np.array([5.0, 3.0, np.pi / 2, 1.0])
UNI_START = np.array([0.05, -0.05, 0.02, 1.0])  # started off the plan


def roundtrip(obj, protocol=pickle.HIGHEST_PROTOCOL):
    return pickle.loads(pickle.dumps(obj, protocol=protocol))


def regular_states(lin, count=6, seed=0):
    """Random extended states away from the singular set (a nonzero thrust / speed)."""
    rng = np.random.default_rng(seed)
    xs = []
    while len(xs) < count:
        x = rng.uniform(-1.0, 1.0, lin.n)
        if not lin.is_singular(x):
            xs.append(x)
    return np.array(xs)


def assert_same_linearization(a, b, seed=0):
    assert b.relative_degrees == a.relative_degrees and dict(b.prolongation) == dict(a.prolongation)
    assert b.system.fingerprint == a.system.fingerprint
    assert b.extended_system.fingerprint == a.extended_system.fingerprint
    rng = np.random.default_rng(seed)
    xs = regular_states(a, seed=seed)
    for x in xs:
        w = rng.normal(size=a.system.m)
        np.testing.assert_array_equal(b.T(x), a.T(x))
        for got, want in zip(b.input_map(x), a.input_map(x)):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(b.system.dynamics(x[: a.system.n], w), a.system.dynamics(x[: a.system.n], w))
    np.testing.assert_array_equal(b.T(xs), a.T(xs))  # the batch kernels too


def assert_same_run(plant, a, b, x0, t_span, method):
    ra = simulate(plant, a, x0, t_span, method=method, t_eval=21)
    rb = simulate(plant, b, x0, t_span, method=method, t_eval=21)
    assert rb.status == ra.status and ra.ok
    np.testing.assert_allclose(rb.x, ra.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rb.y, ra.y, rtol=1e-12, atol=1e-12)
    assert rb.bound == pytest.approx(ra.bound, rel=1e-12)
    return ra, rb


@pytest.fixture(scope="module")
def uni():
    return feedback_linearize(catalog.unicycle(), prolong={"v": 1})


@pytest.fixture(scope="module")
def uni_sf():
    return simulation_function(LinearSystem.brunovsky([2, 2]), decay=1.0)


@pytest.fixture(scope="module")
def uni_plan(uni):
    return constrained(uni, UNI_X0, UNI_XF, 0.0, 10.0, constraints=[bounds_constraint("v", 0.2, 1.5)], grid=21)


@pytest.fixture(scope="module")
def uni_two(uni, uni_sf, uni_plan):
    return TwoLevelController(uni, uni_sf, uni_plan)


@pytest.fixture(scope="module")
def uni_file(tmp_path_factory, uni_two):
    path = tmp_path_factory.mktemp("design") / "unicycle.design.json"
    save_design(uni_two, path)
    return path


def tampered(path, tmp_path, edit):
    doc = json.loads(path.read_text())
    edit(doc)
    out = tmp_path / "tampered.json"
    out.write_text(json.dumps(doc))
    return out


# =========================================================================== pickle
def test_frozen_map_is_read_only_and_pickles():
    fm = FrozenMap({"w1": 2})
    with pytest.raises(TypeError):
        fm["w1"] = 3
    with pytest.raises(AttributeError):
        fm._data = {}
    assert fm == {"w1": 2} and roundtrip(fm) == fm and isinstance(roundtrip(fm), FrozenMap)
    src = {"a": 1}
    fm2 = FrozenMap(src)
    src["a"] = 5  # a private copy: later changes do not show through
    assert fm2["a"] == 1
    with pytest.raises(TypeError, match="read-only"):
        fm2.__init__({"a": 7})  # (a mapping proxy ignores this; a FrozenMap refuses it)
    assert fm2["a"] == 1 and list(reversed(FrozenMap({"x": 1, "y": 2}))) == ["y", "x"]


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_linearization_pickles_without_rederivation(protocol, quad_exact, paper_sf3, monkeypatch):
    ctl = TwoLevelController(quad_exact, paper_sf3, PAPER_PLAN)
    simulate(quadrotor.full_model(), ctl, quadrotor.PAPER_XE0, (0.0, 0.2), method="compiled")
    assert quad_exact._engine_memo  # filled by the run: it must not travel
    data = pickle.dumps(quad_exact, protocol=protocol)

    def forbidden(*args, **kwargs):
        raise AssertionError("unpickling ran symbolic work")

    # unpickling must not derive (Lie derivatives, decoupling matrix) nor run sympy's cse of code generation
    monkeypatch.setattr(linearization, "_analyze", forbidden)
    monkeypatch.setattr(linearization, "feedback_linearize", forbidden)
    monkeypatch.setattr(sp, "cse", forbidden)
    monkeypatch.setattr(codegen, "compile_exprs", forbidden)
    monkeypatch.setattr(codegen, "_prepare", forbidden)
    lin = pickle.loads(data)
    monkeypatch.undo()
    assert lin._engine_memo == {} and lin._engine_memo is not quad_exact._engine_memo
    assert_same_linearization(quad_exact, lin)
    assert lin.T_expr == quad_exact.T_expr and lin.singular_condition == quad_exact.singular_condition
    with pytest.raises(TypeError):
        lin.prolongation["w1"] = 3
    with pytest.raises(TypeError):
        lin.system.params["L"] = 1.0
    # the compiled kernels came back as generated code, re-checked against their recorded values
    assert lin.kernels["T"].source == quad_exact.kernels["T"].source


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_systems_and_design_parts_pickle(protocol, quad_exact, paper_sf3):
    sys_ = roundtrip(quadrotor.full_model(), protocol)
    x, w = quadrotor.PAPER_XE0[:12], np.array([9.0, 0.1, -0.2, 0.05])
    np.testing.assert_array_equal(sys_.dynamics(x, w), quadrotor.full_model().dynamics(x, w))
    assert sys_.fingerprint == quadrotor.full_model().fingerprint
    lsys = roundtrip(LinearSystem.brunovsky([4, 2]), protocol)
    np.testing.assert_array_equal(lsys.A, LinearSystem.brunovsky([4, 2]).A)
    sf = roundtrip(paper_sf3, protocol)
    for name in ("M", "K", "R"):
        np.testing.assert_array_equal(getattr(sf, name), getattr(paper_sf3, name))
    assert sf.certificate().passed and sf.gamma_gain == paper_sf3.gamma_gain
    ab = roundtrip(paper_sf3.abstraction, protocol)
    assert ab.verify().passed and roundtrip(ab.verify(), protocol).residuals == ab.verify().residuals
    inv = roundtrip(flat_inverse(quad_exact), protocol)
    np.testing.assert_allclose(
        inv.solve(quad_exact.T(quadrotor.PAPER_X0), quadrotor.PAPER_X0 + 0.02), quadrotor.PAPER_X0
    )


@pytest.mark.parametrize("protocol", PROTOCOLS)
def test_every_plan_kind_pickles(protocol, uni, uni_plan):
    plans = [
        straight_line([0, 0], [4, 3], 0.0, 3.0, names=("x", "y"), hold=True),
        polynomial([[0, 0], [1, 0]], [[4, 3], [0, 0]], 0.0, 3.0),
        polynomial_from_states(uni, UNI_X0, UNI_XF, 0.0, 10.0),
        uni_plan,
    ]
    t = np.linspace(0.0, 3.0, 13)
    for plan in plans:
        back = roundtrip(plan, protocol)
        assert type(back) is type(plan) and back.names == plan.names and back.hold == plan.hold
        np.testing.assert_array_equal(back.derivatives(t, 3), plan.derivatives(t, 3))
    back = roundtrip(uni_plan, protocol)
    assert back.report.feasible and dict(back.report.constraint_max) == dict(uni_plan.report.constraint_max)
    np.testing.assert_array_equal(back.report.x, uni_plan.report.x)


@pytest.mark.parametrize("method", ["RK45", "compiled"])
def test_pickled_controllers_simulate_identically(method, quad_exact, quad_design, paper_sf3, paper_sf10):
    plant = quadrotor.full_model()
    two = TwoLevelController(quad_exact, paper_sf3, PAPER_PLAN, auxiliary={"phi": TrackingLoop([2, 1], 0.1)})
    three = ThreeLevelController(
        quad_design, paper_sf10, PAPER_PLAN, [40, 70, 50, 12], xi_d0=quad_design.T(quadrotor.PAPER_X0)
    )
    for ctl in (two, three):
        for protocol in PROTOCOLS:
            back = roundtrip(ctl, protocol)
            assert type(back) is type(ctl) and back.linearization._engine_memo == {}
            assert_same_run(plant, ctl, back, quadrotor.PAPER_XE0, (0.0, 0.2), method)
    back = roundtrip(three)
    np.testing.assert_array_equal(back.xi_d0, three.xi_d0)
    assert [g.tolist() for g in back.tracking_gains] == [g.tolist() for g in three.tracking_gains]


def test_cloudpickle_round_trip(uni_two):
    cloudpickle = pytest.importorskip("cloudpickle")
    back = cloudpickle.loads(cloudpickle.dumps(uni_two))
    assert_same_linearization(uni_two.linearization, back.linearization)
    assert_same_run(catalog.unicycle(), uni_two, back, UNI_START, (0.0, 2.0), "RK45")


def test_dask_worker_runs_a_shipped_design(uni_two):
    """A real round trip: the design is serialized to a separate worker process and simulated there."""
    distributed = pytest.importorskip("distributed")

    def run_on_worker(controller, x0):
        import os

        from hierflat.models import catalog as cat
        from hierflat.simulation import simulate as sim

        memo_empty = controller.linearization._engine_memo == {}
        res = sim(cat.unicycle(), controller, x0, (0.0, 2.0), method="RK45", t_eval=21)
        return os.getpid(), memo_empty, res.status.value, res.x

    import os

    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        pid, memo_empty, status, x = client.submit(run_on_worker, uni_two, UNI_START).result()
    assert pid != os.getpid()  # it really ran in another process, from the serialized design
    assert memo_empty
    ref = simulate(catalog.unicycle(), uni_two, UNI_START, (0.0, 2.0), method="RK45", t_eval=21)
    assert status == ref.status.value
    np.testing.assert_allclose(x, ref.x, rtol=1e-12, atol=1e-12)


# =========================================================================== design file
def test_paper_quadrotor_design_round_trips(tmp_path, quad_exact, paper_sf3):
    ctl = TwoLevelController(quad_exact, paper_sf3, PAPER_PLAN)
    path = save_design(ctl, tmp_path / "quad.design.json")
    doc = json.loads(path.read_text())
    assert doc["format"] == FORMAT and doc["version"] == VERSION and doc["kind"] == "two_level_controller"
    assert doc["model"]["symbols"]["L"] == {"positive": True}  # assumptions kept: the derivation depends on them
    assert "pickle" not in path.read_text()
    back = load_design(path)
    assert isinstance(back, TwoLevelController)
    assert_same_linearization(quad_exact, back.linearization)
    for name in ("M", "K", "R"):
        np.testing.assert_array_equal(getattr(back.simulation_function, name), getattr(paper_sf3, name))
    assert back.simulation_function.gamma_gain == paper_sf3.gamma_gain
    assert back.simulation_function.R_rule == paper_sf3.R_rule
    for method in ("RK45", "compiled"):
        assert_same_run(quadrotor.full_model(), ctl, back, quadrotor.PAPER_XE0, (0.0, 0.2), method)


def test_three_level_design_round_trips(tmp_path, quad_design, paper_sf10):
    xi_d0 = quad_design.T(quadrotor.PAPER_X0)
    ctl = ThreeLevelController(quad_design, paper_sf10, PAPER_PLAN, [40, 70, 50, 12], xi_d0=xi_d0)
    back = load_design(save_design(ctl, tmp_path / "three.json"))
    assert isinstance(back, ThreeLevelController)
    np.testing.assert_array_equal(back.xi_d0, ctl.xi_d0)
    assert [g.tolist() for g in back.tracking_gains] == [g.tolist() for g in ctl.tracking_gains]
    assert_same_run(quadrotor.full_model(), ctl, back, quadrotor.PAPER_XE0, (0.0, 0.2), "compiled")


def test_user_model_design_round_trips(tmp_path, uni, uni_sf, uni_plan, uni_two, uni_file):
    back = load_design(uni_file)
    assert_same_linearization(uni, back.linearization)
    plan = back.plan
    assert type(plan) is type(uni_plan) and dict(plan.fixed) == dict(uni_plan.fixed)
    np.testing.assert_array_equal(plan.coeffs, uni_plan.coeffs)
    np.testing.assert_array_equal(plan.report.x, uni_plan.report.x)
    assert "not re-checked" in plan.report.message  # the constraints were code: the report is information
    for method in ("RK45", "compiled"):
        assert_same_run(catalog.unicycle(), uni_two, back, UNI_START, (0.0, 3.0), method)
    three = ThreeLevelController(uni, uni_sf, uni_plan, {"x": [2, 3], "y": [6, 5]})
    back3 = load_design(save_design(three, tmp_path / "uni3.json"))
    assert back3.xi_d0 == "measured"
    assert_same_run(catalog.unicycle(), three, back3, UNI_START, (0.0, 3.0), "compiled")


def test_parts_round_trip_on_their_own(tmp_path, uni, uni_sf, uni_plan):
    # a model with parameters, assumptions, floats, rationals, sqrt, exp, tan and a division by a power
    p, v, u = sp.symbols("p v u", real=True)
    k, m = sp.symbols("k m", positive=True)
    f = [v, -k / m * p + sp.Rational(3, 2) * sp.exp(-p) * sp.tan(v) / (1 + p**2) + 0.30000000000000004 * v]
    g = [0, sp.sqrt(m + p**2) / m]
    model = ControlAffineSystem(states=[p, v], inputs=[u], f=f, g=g, outputs=[p], params={k: 2.0, m: 0.1}, name="toy")
    back = load_design(save_design(model, tmp_path / "model.json"))
    assert back.f == model.f and back.g == model.g and back.fingerprint == model.fingerprint
    assert [s.assumptions0 for s in back.states] == [s.assumptions0 for s in model.states]
    x, w = np.array([0.3, -0.7]), np.array([1.2])
    np.testing.assert_array_equal(back.dynamics(x, w), model.dynamics(x, w))
    lin = load_design(save_design(uni, tmp_path / "lin.json"))
    assert_same_linearization(uni, lin)
    sf = load_design(save_design(uni_sf, tmp_path / "sf.json"))
    np.testing.assert_array_equal(sf.M, uni_sf.M)
    assert sf.certificate().passed and sf.gamma_gain == uni_sf.gamma_gain
    plan = load_design(save_design(uni_plan, tmp_path / "plan.json"))
    t = np.linspace(0, 10, 7)
    np.testing.assert_array_equal(plan.derivatives(t, 2), uni_plan.derivatives(t, 2))
    line = straight_line([0, 1], [2, 3], 0.0, 1.0, hold=True)
    back_line = load_design(save_design(line, tmp_path / "line.json"))
    assert back_line.hold and np.array_equal(back_line.z(2.0), line.z(2.0))


def test_code_cannot_be_saved(tmp_path, quad_design, paper_sf3):
    moving = TrackingLoop([2, 1], reference=lambda t: [0.0, 0.0, 0.0])
    ctl = TwoLevelController(quad_design, paper_sf3, PAPER_PLAN, auxiliary={"phi": moving})
    with pytest.raises(DesignFileError, match="callable reference.*pickle"):
        save_design(ctl, tmp_path / "x.json")
    x, u = sp.symbols("x u")
    odd = ControlAffineSystem(states=[x], inputs=[u], f=[sp.floor(x)], g=[1], outputs=[x])
    with pytest.raises(DesignFileError, match="safe expression reader"):
        save_design(odd, tmp_path / "odd.json")
    with pytest.raises(TypeError, match="save_design takes"):
        save_design(object(), tmp_path / "obj.json")
    assert not list(tmp_path.iterdir())  # nothing half-written


# --------------------------------------------------------------------------- untrusted files
def test_a_tampered_certificate_is_refused(tmp_path, uni_file):
    def not_pd(doc):
        doc["simulation_function"]["M"][0][0] = -1.0

    with pytest.raises(DesignVerificationError, match="not symmetric positive definite") as exc:
        load_design(tampered(uni_file, tmp_path, not_pd))
    assert exc.value.check == "Lemma 1 certificate (eq. 3)"

    def faster(doc):  # claim a decay rate M does not certify
        doc["simulation_function"]["decay"] *= 50

    with pytest.raises(DesignVerificationError, match="decay inequality") as exc:
        load_design(tampered(uni_file, tmp_path, faster))
    assert exc.value.check == "Lemma 1 certificate (eq. 3)"

    def weak_gain(doc):  # K = 0: A + BK is not Hurwitz
        doc["simulation_function"]["K"] = [[0.0] * 4 for _ in range(2)]

    with pytest.raises(DesignVerificationError, match="Lemma 1"):
        load_design(tampered(uni_file, tmp_path, weak_gain))

    def smaller_gamma(doc):  # a tighter bound (7) than the design gives
        doc["simulation_function"]["gamma_gain"] *= 0.5

    with pytest.raises(DesignVerificationError, match="gamma_gain") as exc:
        load_design(tampered(uni_file, tmp_path, smaller_gamma))
    assert exc.value.check == "gamma (eq. 5)"

    def loose(doc):
        doc["simulation_function"]["tol"] = 10.0

    with pytest.raises(DesignVerificationError, match="cannot loosen"):
        load_design(tampered(uni_file, tmp_path, loose))

    def bad_abstraction(doc):
        doc["simulation_function"]["abstraction"]["P"][0][0] = 2.0

    with pytest.raises(DesignVerificationError, match="Theorem 1") as exc:
        load_design(tampered(uni_file, tmp_path, bad_abstraction))
    assert exc.value.check == "abstraction (Theorem 1)"

    def degrees(doc):
        doc["linearization"]["relative_degrees"] = [3, 1]

    with pytest.raises(DesignVerificationError, match="relative degrees"):
        load_design(tampered(uni_file, tmp_path, degrees))


def test_controller_checks_run_on_load(tmp_path, uni, uni_sf, uni_plan, uni_file):
    def wider_plan(doc):  # a 3-d plan for an abstraction of 2 outputs
        doc["plan"]["coeffs"] = [row + [0.0] for row in doc["plan"]["coeffs"]]
        doc["plan"]["names"].append("z")

    with pytest.raises(ValueError, match="the plan has 3 components; the abstraction has 2"):
        load_design(tampered(uni_file, tmp_path, wider_plan))
    path = save_design(ThreeLevelController(uni, uni_sf, uni_plan, [2, 3]), tmp_path / "three.json")

    def unstable(doc):
        doc["controller"]["tracking_gains"]["y"] = [2.0, -3.0]

    with pytest.raises(ValueError, match="not all in the open left half-plane"):
        load_design(tampered(path, tmp_path, unstable))


def test_code_in_a_file_is_never_run(tmp_path, uni_file):
    marker = tmp_path / "pwned"

    def inject(doc):
        doc["model"]["g"][0][0] = f"__import__('os').system('touch {marker}')"

    with pytest.raises(ExpressionError, match="only calls of math functions"):
        load_design(tampered(uni_file, tmp_path, inject))
    assert not marker.exists()

    class Payload:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    pkl = tmp_path / "design.pkl"
    pkl.write_bytes(pickle.dumps(Payload()))
    with pytest.raises(DesignFileError, match="not a text file|not valid JSON"):
        load_design(pkl)
    assert not marker.exists()

    def sneaky_symbol(doc):
        doc["model"]["symbols"]["__class__"] = {}

    with pytest.raises(DesignFileError, match="not a valid symbol name"):
        load_design(tampered(uni_file, tmp_path, sneaky_symbol))


def test_malformed_files_give_clear_errors(tmp_path, uni_file):
    text = uni_file.read_text()
    cut = tmp_path / "truncated.json"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(DesignFileError, match="truncated.*line \\d+, column \\d+.*save_design"):
        load_design(cut)
    cases = {
        "format": (lambda d: d.update(format="something-else"), "not a hierflat design file"),
        "version": (lambda d: d.update(version=VERSION + 1), "newer than this hierflat reads.*Upgrade"),
        "version type": (lambda d: d.update(version="1"), "positive integer"),
        "kind": (lambda d: d.update(kind="rocket"), "kind: is 'rocket'"),
        "unknown": (lambda d: d["simulation_function"].update(extra=1), "unknown field.*'extra'"),
        "missing": (lambda d: d["simulation_function"].pop("M"), "missing field.*M"),
        "shape": (lambda d: d["simulation_function"]["K"].pop(), r"simulation_function\.K: has shape"),
        "type": (lambda d: d["simulation_function"].update(decay="fast"), "decay: must be a number"),
        "symbol": (lambda d: d["model"]["states"].append("q"), "'q' is not declared"),
        "assumption": (lambda d: d["model"]["symbols"]["x"].update(shiny=True), "not a sympy assumption"),
    }
    for edit, message in cases.values():
        with pytest.raises(DesignFileError, match=message):
            load_design(tampered(uni_file, tmp_path, edit))
    nan = tmp_path / "nan.json"
    nan.write_text(text.replace('"decay": 1.0', '"decay": NaN'))
    assert nan.read_text() != text
    with pytest.raises(DesignFileError, match="NaN"):
        load_design(nan)
    listed = tmp_path / "list.json"
    listed.write_text(json.dumps({"format": FORMAT, "version": 1, "kind": "system", "model": []}))
    with pytest.raises(DesignFileError, match="model: must be a JSON object"):
        load_design(listed)
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DesignFileError, match="nested absurdly deep"):
        load_design(deep)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_design(tmp_path / "missing.json")
    bad_model = tampered(uni_file, tmp_path, lambda d: d["model"].update(f=["theta", "0", "omega"]))
    with pytest.raises(ModelError):  # f may not depend on an input: the constructor's own check
        load_design(bad_model)


def test_design_file_functions_are_exported():
    assert hierflat.save_design is save_design and hierflat.load_design is load_design
    assert issubclass(hierflat.DesignVerificationError, hierflat.DesignFileError)
    assert issubclass(hierflat.DesignFileError, ValueError)
    assert codegen.CompiledFunction.__reduce__ is not object.__reduce__


# =========================================================================== metadata re-checked on load
def test_tampered_R_rule_is_refused(uni_file, tmp_path):
    doc = json.loads(uni_file.read_text())
    assert doc["simulation_function"]["R_rule"] == "zero_lag"

    def relabel(d):
        d["simulation_function"]["R_rule"] = "min_gamma"

    with pytest.raises(DesignVerificationError, match="does not follow R_rule = 'min_gamma'") as exc:
        load_design(tampered(uni_file, tmp_path, relabel))
    assert exc.value.check == "R rule"

    def given(d):
        d["simulation_function"]["R_rule"] = "given"

    assert load_design(tampered(uni_file, tmp_path, given)).simulation_function.R_rule == "given"  # any R is a given R


def test_tampered_region_is_refused(uni_file, tmp_path):
    def move(d):
        c, r = d["simulation_function"]["region"]
        d["simulation_function"]["region"] = [c - 10.0, r]  # the poles are no longer in the disk

    with pytest.raises(DesignVerificationError, match="closed-loop poles") as exc:
        load_design(tampered(uni_file, tmp_path, move))
    assert exc.value.check == "pole region"

    def bad(d):
        d["simulation_function"]["region"] = [-3.0, -1.0]

    with pytest.raises(DesignFileError, match="radius > 0"):
        load_design(tampered(uni_file, tmp_path, bad))


def test_duplicate_json_key_is_refused(uni_file, tmp_path):
    text = uni_file.read_text()
    assert text.count('"R_rule": ') == 1
    out = tmp_path / "dup.json"
    out.write_text(text.replace('"R_rule": ', '"R_rule": "given", "R_rule": ', 1))
    with pytest.raises(DesignFileError, match=r"'R_rule' appears twice .* at simulation_function\b"):
        load_design(out)


def test_read_only_arrays_of_a_design_stay_read_only_through_pickling():
    """numpy unpickles arrays writeable: a design sent to a worker must not become changeable in place."""
    import hierflat as hf

    b = hf.load_scenarios("unicycle")["two_level"].build()
    back = pickle.loads(pickle.dumps(b))
    sf, ctl = back.simulation_function, back.controller
    arrays = {"x0": back.x0, "M": sf.M, "K": sf.K, "R": sf.R, "P": sf.abstraction.P, "A": sf.system.A,
              "z0": ctl.plan.z0, "interface": ctl.interface.K}  # fmt: skip
    for name, a in arrays.items():
        assert isinstance(a, np.ndarray) and not a.flags.writeable, name
        with pytest.raises(ValueError):
            a.flat[0] = 1.0
    r0, r1 = b.run(t_eval=11), back.run(t_eval=11)
    np.testing.assert_array_equal(r0.x, r1.x)
    assert r0.bound == r1.bound
