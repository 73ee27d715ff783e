"""Generated numeric kernels agree with sympy, for one state and for batches."""

import math

import numpy as np
import pytest
import sympy as sp

from hierflat.codegen import compile_exprs, kernel_source
from hierflat.errors import ModelError

a, b, c, p = sp.symbols("a b c p")
EXPRS = sp.Matrix([[sp.sin(a) * b**2 + p, sp.exp(-c) / (1 + a**2)], [sp.cos(a) ** 3 * sp.sqrt(b), 0]])


def reference(point):
    return np.array(EXPRS.subs({a: point[0], b: point[1], c: point[2], p: 0.5}).evalf(), dtype=float)


def test_scalar_kernel_matches_sympy():
    fn = compile_exprs(EXPRS, [[a, b, c]], name="demo", subs={p: 0.5})
    pt = np.array([0.3, 1.7, -0.4])
    out = fn(pt)
    assert out.shape == (2, 2)
    np.testing.assert_allclose(out, reference(pt), rtol=1e-14)


def test_batch_kernel_broadcasts():
    fn = compile_exprs(EXPRS, [[a, b, c]], subs={p: 0.5})
    pts = np.random.default_rng(1).uniform(0.1, 2.0, size=(4, 3, 3))
    out = fn(pts)
    assert out.shape == (4, 3, 2, 2)
    np.testing.assert_allclose(out[2, 1], reference(pts[2, 1]), rtol=1e-13)
    assert np.all(out[..., 1, 1] == 0)


def test_two_argument_groups_and_scalar_output():
    fn = compile_exprs(a * b + c, [[a, b], [c]])
    assert fn([2.0, 3.0], [1.0]) == 7.0


def test_errors():
    with pytest.raises(ValueError, match="neither arguments"):
        compile_exprs(a + p, [[a]])
    fn = compile_exprs([a], [[a]])
    with pytest.raises(ValueError, match="length 1"):
        fn([1.0, 2.0])
    with pytest.raises(TypeError):
        fn([1.0], [2.0])


def test_source_has_no_sympy():
    fn = compile_exprs(EXPRS, [[a, b, c]], subs={p: 0.5})
    assert "sympy" not in fn.source and "math.sin" in fn.source


# ---------------------------------------------------------------- issue 9: pickling
def test_pickle_roundtrip_gives_identical_outputs_and_keeps_the_check():
    import pickle

    fn = compile_exprs(EXPRS, [[a, b, c]], name="demo", subs={p: 0.5})
    back = pickle.loads(pickle.dumps(fn))
    pt = np.array([0.3, 1.7, -0.4])
    pts = np.random.default_rng(3).uniform(0.1, 2.0, size=(5, 3))
    assert back.name == fn.name and back.shape == fn.shape and back.source == fn.source
    np.testing.assert_array_equal(back(pt), fn(pt))
    np.testing.assert_array_equal(back(pts), fn(pts))
    assert back.check == fn.check and back.checked_points == 3
    assert back.verify().against == "recorded"


def test_unpickling_tampered_source_is_refused():
    import pickle

    from hierflat.errors import CodegenMismatchError

    fn = compile_exprs([a * b, a + b], [[a, b]], name="pair")
    ctor, args = fn.__reduce__()
    bad = (args[0], args[1], args[2], args[3].replace("_a0_0 + _a0_1", "_a0_0 - _a0_1"), *args[4:])
    assert bad[3] != args[3]
    payload = pickle.dumps(fn).replace(args[3].encode(), bad[3].encode())
    with pytest.raises(CodegenMismatchError, match="entry 1"):
        pickle.loads(payload)


# ---------------------------------------------------------------- issue 9: printed code equals the model

from hierflat.codegen import CHECK_TOL, check_compiled  # noqa: E402
from hierflat.errors import CodegenMismatchError  # noqa: E402

x, y, d, v, L = sp.symbols("x y d v L")


def _three_paths(exprs, syms, point):
    """Values of the scalar kernel, the batch kernel (a 3-row batch) and the kernel_source text run as Python."""
    fn = compile_exprs(list(exprs), [syms], name="t")
    src, _ = kernel_source(list(exprs), [syms], name="t")
    ns = {"math": math}
    exec(src, ns)
    out = np.empty(len(exprs))
    ns["t"](np.asarray(point, dtype=float), out)
    batch = fn(np.tile(np.asarray(point, dtype=float), (3, 1)))
    return fn(point), batch[2], out


def _sympy_value(e, syms, point):
    return float(sp.sympify(e).evalf(30, subs={s: sp.Float(float(val), 30) for s, val in zip(syms, point)}))


def test_maglev_dynamics_divides_by_the_square():
    from hierflat.systems import ControlAffineSystem

    u = sp.Symbol("u")
    sys_ = ControlAffineSystem(states=[p, v], inputs=[u], f=[v, 3 / p**2], g=[0, 1], outputs=[p])
    np.testing.assert_allclose(sys_.dynamics([0.1, 0], [0]), [0.0, 300.0], rtol=1e-14)
    np.testing.assert_allclose(
        sys_.dynamics(np.array([[0.1, 0.0], [2.0, 1.0]]), np.zeros((2, 1))), [[0, 300], [1, 0.75]]
    )
    for vals in _three_paths([v, 3 / p**2], [p, v], [0.1, 0.0]):
        np.testing.assert_allclose(vals, [0.0, 300.0], rtol=1e-14)


BICYCLE_TERMS = {
    "1/cos^2": (1 / sp.cos(d) ** 2, lambda vv, dd, LL: 1 / math.cos(dd) ** 2),
    "dtan/dd": (sp.diff(sp.tan(d), d), lambda vv, dd, LL: 1 / math.cos(dd) ** 2),
    "d(theta_dot)/dd": (sp.diff(v * sp.tan(d) / L, d), lambda vv, dd, LL: vv / (LL * math.cos(dd) ** 2)),
    "theta_dot": (v * sp.tan(d) / L, lambda vv, dd, LL: vv * math.tan(dd) / LL),
}


@pytest.mark.parametrize("term", list(BICYCLE_TERMS))
def test_bicycle_terms_through_every_path(term):
    expr, closed_form = BICYCLE_TERMS[term]
    for point in ([10.0, 0.3, 3.0], [4.0, -1.2, 2.5]):
        want = closed_form(*point)
        assert _sympy_value(expr, [v, d, L], point) == pytest.approx(want, rel=1e-13)
        for vals in _three_paths([expr], [v, d, L], point):
            assert vals[0] == pytest.approx(want, rel=1e-13)


PRECEDENCE_CASES = [
    3 / p**2, p**-3, -(x**3) / p**4, 1 / (x**2 * p**3), x**2 / (p**3 / (x + 1) ** 2), 1 / (1 / (1 / p**2 + x) ** 3),
    sp.sqrt(p), p ** sp.Rational(-1, 2), p ** sp.Rational(3, 2), x ** sp.Rational(-3, 2), x ** sp.Rational(2, 3),
    sp.sqrt(x**2 + p**2) ** 3, sp.exp(x) ** 2, sp.exp(-(x**2) / p**2), sp.sin(x) ** -2, 1 / sp.cos(d) ** 2,
    (sp.sin(x) / sp.cos(p)) ** -3, sp.cos(x) ** 4 / sp.sin(p) ** 4, -(x**2), -1 / (x + p) ** 2, (-x) ** 3,
    sp.Rational(1, 3) * x, sp.Rational(1, 3) + 0 * x, sp.Integer(10**30) * x, sp.Rational(10**30, 7) * x,
    sp.Float(0.123456789012345678) * x, sp.Abs(x) / p**2, sp.sign(x) * p**2, sp.Piecewise((x, x > 0), (p**2, True)),
    sp.atan2(x, p) ** 2, sp.tan(x) / p**3, 2**x, p**x, p ** sp.Float(2.5), sp.pi * x / p**2, sp.log(p**2),
    sp.Max(x, p**2), sp.Min(x, p) ** 2,
]  # fmt: skip


@pytest.mark.parametrize("expr", PRECEDENCE_CASES, ids=[str(e) for e in PRECEDENCE_CASES])
def test_printed_precedence_in_every_path(expr):
    syms = [p, x, d]
    checked = 0
    for point in ([0.7, -1.3, 0.4], [0.7, 1.3, 0.4], [2.1, 0.35, -0.8]):
        ref = sp.sympify(expr).evalf(30, subs={s: sp.Float(val, 30) for s, val in zip(syms, point)})
        if not ref.is_real:
            continue
        want = float(ref)
        for vals in _three_paths([expr], syms, point):
            assert vals[0] == pytest.approx(want, rel=1e-13, abs=1e-300)
        checked += 1
    assert checked >= 1


def test_rationals_are_true_division_and_big_integers_print_as_floats():
    fn = compile_exprs([sp.Rational(1, 3) * x, sp.Integer(10**30) * x], [[x]])
    assert fn([3.0]).tolist() == pytest.approx([1.0, 3e30], rel=1e-15)
    src, _ = kernel_source([sp.Integer(10**30) * x], [[x]], name="big")
    assert "1000000000000000000000000000000" not in src and "1e+30" in src  # numba cannot type the integer


def _old_print_pow(self, expr, rational=False):
    """The printer before issue 9: a product without parentheses."""
    from sympy.printing.pycode import PythonCodePrinter

    base, exp = expr.as_base_exp()
    if exp.is_Integer and 1 < int(exp) <= 4:
        return "*".join([self.parenthesize(base, 100)] * int(exp))
    return PythonCodePrinter._print_Pow(self, expr, rational=rational)


def test_the_build_check_catches_the_original_printer_bug(monkeypatch):
    from hierflat import codegen

    monkeypatch.setattr(codegen._MathPrinter, "_print_Pow", _old_print_pow)
    model = sp.Matrix([[v, 3 / p**2], [p, v**2]])
    with pytest.raises(CodegenMismatchError) as info:
        compile_exprs(model, [[p, v]], name="maglev.dynamics")
    err = info.value
    assert isinstance(err, ArithmeticError)
    assert err.function == "maglev.dynamics" and err.path == "scalar"
    assert err.entry == 1 and err.position == (0, 1)
    assert "3/" in err.code and "(" not in err.code  # the bad printed code is named
    pv = dict(zip(["p", "v"], err.point[0]))
    assert err.reference_value == pytest.approx(3 / pv["p"] ** 2, rel=1e-12)
    assert err.code_value == pytest.approx(3.0)  # 3/p*p
    assert "maglev.dynamics" in str(err) and "entry 1 (position (0, 1))" in str(err)
    with pytest.raises(CodegenMismatchError, match="kernel code of 'plant_f'"):
        kernel_source([v, 3 / p**2], [[p, v]], name="plant_f")


def test_check_record_and_recheck():
    fn = compile_exprs(EXPRS, [[a, b, c]], name="demo", subs={p: 0.5})
    chk = fn.check
    assert chk.checked and fn.checked_points == 3 and chk.paths == ("scalar", "batch")
    assert chk.against == "expressions" and chk.max_error <= CHECK_TOL
    for point, ref in zip(chk.points, chk.reference):
        np.testing.assert_allclose(np.ravel(reference(np.array(point[0]))), ref, rtol=1e-14)
    again = check_compiled(fn, EXPRS, [[a, b, c]], subs={p: 0.5})
    assert again.points == chk.points  # default: the build points (deterministic)
    other = check_compiled(fn, EXPRS, [[a, b, c]], subs={p: 0.5}, seed=7)
    assert other.checked and other.points != chk.points
    with pytest.raises(ValueError, match="shape"):
        check_compiled(fn, EXPRS[:, 0], [[a, b, c]], subs={p: 0.5})
    # a kernel that no longer matches is named
    object.__setattr__(fn, "_scalar", lambda x0: np.zeros((2, 2)))
    with pytest.raises(CodegenMismatchError, match="scalar code of 'demo'"):
        fn.verify()
    with pytest.raises(CodegenMismatchError, match="scalar code of 'demo'"):
        check_compiled(fn, EXPRS, [[a, b, c]], subs={p: 0.5})


def test_no_valid_point_is_reported_not_claimed():
    fn = compile_exprs([sp.sqrt(-(x**2) - 1)], [[x]], name="never_real")
    assert not fn.check.checked and fn.checked_points == 0 and fn.check.rejected > 0
    assert "NOT checked" in str(fn.check)


def test_ill_conditioned_points_are_told_apart_from_bugs():
    from hierflat.codegen import _ill_conditioned, _Reference

    ref = _Reference()
    dummies = [[x]]
    rng = np.random.default_rng(0)
    pt = ((0.75,),)
    lost = sp.sin(x + 10**20)  # in double, x + 1e20 == 1e20: no code can match the model here
    fine = sp.sin(x + 1) / (x - 1) ** 2
    assert _ill_conditioned(ref, lost, dummies, pt, ref.point([lost], dummies, pt)[0], rng)
    assert not _ill_conditioned(ref, fine, dummies, pt, ref.point([fine], dummies, pt)[0], rng)
    # such a model builds; its record says that nothing could be checked instead of raising or claiming a check
    fn = compile_exprs([lost], [[x]], name="lost")
    assert not fn.check.checked and fn.check.unchecked_entries == (0,)
    assert "NOT checked: every entry is ill-conditioned" in str(fn.check)
    both = compile_exprs([lost, fine], [[x]], name="both")  # the other entries are still checked
    assert both.check.checked and both.check.unchecked_entries == (0,)
    assert all(math.isnan(r[0]) and math.isfinite(r[1]) for r in both.check.reference)
    assert "entries [0] NOT checked" in str(both.check)


def test_reference_rejects_complex_and_infinite_points():
    from hierflat.codegen import _Reference

    ref = _Reference()
    assert ref.point([sp.sqrt(x)], [[x]], ((-1.0,),)) is None
    assert ref.point([1 / x], [[x]], ((0.0,),)) is None
    assert ref.point([sp.log(x)], [[x]], ((-2.0,),)) is None
    assert ref.point([sp.sqrt(x)], [[x]], ((2.0,),)) == [pytest.approx(math.sqrt(2.0), rel=1e-16)]


# ---------------------------------------------------------------- issue 9: names never become code
def test_name_with_newline_and_quotes_does_not_run_code():
    import builtins

    evil = 'x"""\n    import builtins; builtins._hierflat_pwned = True\n    """\'\'\'\nimport os'
    fn = compile_exprs([x * y, x + y], [[x, y]], name=evil)
    assert fn([2.0, 3.0]).tolist() == [6.0, 5.0]
    assert fn(np.array([[2.0, 3.0]])).tolist() == [[6.0, 5.0]]
    assert not hasattr(builtins, "_hierflat_pwned")
    assert fn.name == evil and fn.scalar_kernel.__doc__.startswith(evil)
    assert "import builtins" not in fn.source.replace(repr(f"{evil} (generated by hierflat.codegen)"), "")
    for bad in (evil, "plant f", "def", "1x"):
        with pytest.raises(ValueError, match="identifier"):
            kernel_source([x], [[x]], name=bad)


# ---------------------------------------------------------------- issue 9: verify checks the code
def test_linearization_verify_checks_the_generated_code():
    from hierflat import feedback_linearize
    from hierflat.models import flexible_joint

    lin = feedback_linearize(flexible_joint())
    chk = lin.verify()
    assert chk.ok and chk.code_verified and not chk.code_errors
    assert [c.function.rsplit(".", 1)[1] for c in chk.code_checks] == ["T", "input_map", "guard", "residual"]
    assert all(c.checked and c.max_error <= CHECK_TOL for c in chk.code_checks)
    # generated code that differs from the model is found by verify (and makes it fail)
    T = lin.kernels["T"]
    good = T.scalar_kernel
    object.__setattr__(T, "_scalar", lambda x0: good(x0) * 1.001)
    bad = lin.verify()
    assert not bad.ok and not bad.code_verified
    assert len(bad.code_errors) == 1 and ".T'" in bad.code_errors[0] and "scalar" in bad.code_errors[0]


_SPECIAL = [
    sp.erf, sp.erfc, sp.gamma, sp.loggamma, sp.Heaviside, sp.floor, sp.ceiling, lambda x: sp.Mod(x, 2),
    sp.sec, sp.csc, sp.cot, sp.asinh, lambda x: sp.acosh(1 + x**2), lambda x: sp.atanh(x / 3), sp.factorial,
]  # fmt: skip


@pytest.mark.parametrize("fn", _SPECIAL)
def test_special_functions_in_scalar_batch_and_kernel_paths(fn):
    x, y = sp.symbols("x y", real=True)
    exprs = [fn(x) * y, x + y]
    cf = compile_exprs(exprs, [[x, y]], name="special")
    assert cf.check.checked and cf.check.paths == ("scalar", "batch")
    pts = np.array([[0.3, 0.7], [1.7, -2.0], [2.3, 0.5]])
    batch = cf(pts)
    for k, pt in enumerate(pts):
        ref = [float(e.subs({x: pt[0], y: pt[1]}).evalf(30)) for e in exprs]
        np.testing.assert_allclose(cf(pt), ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(batch[k], ref, rtol=1e-12, atol=1e-14)
    src, _ = kernel_source(exprs, [[x, y]], name="special_k")
    assert "factorial" not in src  # numba has no math.factorial


def test_special_function_kernel_compiles_with_numba():
    numba = pytest.importorskip("numba")
    x = sp.Symbol("x", real=True)
    exprs = [sp.erf(x), sp.erfc(x), sp.gamma(x), sp.loggamma(x), sp.factorial(x), sp.Heaviside(x), sp.Mod(x, 2)]
    src, _ = kernel_source(exprs, [[x]], name="spk")
    ns = {"math": math}
    exec(src, ns)
    out = np.empty(len(exprs))
    numba.njit(ns["spk"])(np.array([0.7]), out)
    ref = [float(e.subs(x, 0.7).evalf(30)) for e in exprs]
    np.testing.assert_allclose(out, ref, rtol=1e-12)


@pytest.mark.parametrize(
    "expr, name",
    [(lambda x: sp.LambertW(x), "LambertW"), (lambda x: sp.besselj(0, x), "besselj"),
     (lambda x: sp.Function("h")(x), "the undefined function h")],
)  # fmt: skip
def test_function_without_numeric_code_is_refused_by_name(expr, name):
    x = sp.Symbol("x", real=True)
    with pytest.raises(ModelError, match=f"uses {name}"):
        compile_exprs([expr(x) + x], [[x]], name="unsupported")
    with pytest.raises(ModelError, match=f"uses {name}"):
        kernel_source([expr(x) + x], [[x]], name="unsupported")


def test_each_unsupported_function_is_named_once():
    x = sp.Symbol("x", real=True)
    h = sp.Function("h")
    with pytest.raises(ModelError) as info:
        compile_exprs([h(x) + h(x + 1), sp.besselj(0, x) * sp.besselj(1, x)], [[x]], name="twice")
    msg = str(info.value)
    assert msg.count("the undefined function h") == 1 and msg.count("besselj") == 1


def test_erf_system_dynamics_and_linearization():
    import hierflat as hf

    p, u = sp.symbols("p u", real=True)
    s = hf.ControlAffineSystem(states=[p], inputs=[u], f=[sp.erf(p)], g=[1], outputs=[p])
    assert float(s.dynamics([0.3], [0.0])[0]) == pytest.approx(math.erf(0.3), rel=1e-14)
    np.testing.assert_allclose(
        s.dynamics(np.array([[0.3], [1.2]]), np.zeros((2, 1)))[:, 0], [math.erf(0.3), math.erf(1.2)], rtol=1e-14
    )
    assert hf.feedback_linearize(s) is not None


def test_a_parameter_standing_alone_in_a_model_is_generated():
    """f = [v, g] with g a parameter: the substituted entry is a number, not a Python float."""
    import sympy as sp

    import hierflat as hf

    p, v, u, g = sp.symbols("p v u g")
    sys_ = hf.ControlAffineSystem(
        states=[p, v], inputs=[u], f=[v, g], g=[0, -1e-4 / (0.05 * p**2)], outputs=[p], params={g: 9.81}
    )
    lin = hf.feedback_linearize(sys_)
    x = np.array([0.1, 0.2])
    w = lin.w(x, [1.0])  # v' = g + b(p) w = u: w = (u - g) / b(p)
    assert float(9.81 + (-1e-4 / (0.05 * 0.1**2)) * w[0]) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(
    "cond",
    ["ITE(x < y, y > 0, x > 1)", "Xor(x < 0, y < 0)", "Implies(x < 0, y < 0)", "Equivalent(x < 0, y > 1)"],
)
def test_compound_conditions_of_a_piecewise_are_written_with_and_or_not(cond):
    """An ITE (which sympy makes of nested Piecewise by itself), Xor, Implies or Equivalent condition raised
    AttributeError in the printers' check; it is rewritten with And, Or and Not."""
    x, y = sp.symbols("x y")
    c = sp.sympify(cond, locals={"x": x, "y": y})
    e = sp.Piecewise((x + 1, c), (y * y, True))
    src, _ = kernel_source([e], [[x, y]], name="k")
    ns = {"math": math}
    exec(src, ns)
    for px, py in ((-1.0, 2.0), (0.5, -0.5), (2.0, 3.0), (3.0, 0.5), (-2.0, -3.0)):
        out = np.empty(1)
        ns["k"](np.array([px, py]), out)
        assert out[0] == float(e.subs({x: px, y: py}))
    fn = compile_exprs([e], [[x, y]], name="k")
    assert float(np.asarray(fn(np.array([-1.0, 2.0]))).ravel()[0]) == float(e.subs({x: -1.0, y: 2.0}))


@pytest.mark.parametrize(
    "expr, match",
    [
        (a * sp.Float("1e400"), "beyond the range of double precision"),  # (printed as a bare `inf` before)
        (sp.Piecewise((a * sp.Integer(10) ** 400, a > 1e9), (a, True)), "beyond the range"),  # (numba cannot type it)
        (sp.sqrt(-2) * a + b, "is complex"),  # (numba failed; C returned NaN)
        (sp.exp(sp.I * a) + sp.exp(-sp.I * a), "is complex"),
    ],
)
def test_constants_double_precision_cannot_hold_are_refused(expr, match):
    for make in (kernel_source, compile_exprs):
        with pytest.raises(ModelError, match=match):
            make([expr], [[a, b]], name="k")


def test_a_tiny_constant_that_rounds_to_zero_is_kept():
    src, _ = kernel_source([a + sp.Rational(1, 10**400)], [[a]], name="k")
    assert "out[0]" in src


def test_nested_small_powers_grow_the_text_linearly():
    # (each small integer power is written as a product of copies of its base; nested, the copies were copied:
    # twelve levels of sin(e)**2 + a took 160 kB)
    def nest(k):
        e = a
        for _ in range(k):
            e = sp.sin(e) ** 2 + a
        return (e + b) ** 3 / (e - b) ** 2

    sizes = [len(kernel_source([nest(k)], [[a, b]], name="k")[0]) for k in (4, 8, 12)]
    assert sizes[2] - sizes[1] <= 1.5 * (sizes[1] - sizes[0]) and sizes[2] < 4000
    fn = compile_exprs([nest(6)], [[a, b]], name="k")  # (its kernels are checked against sympy as built)
    pt = np.array([0.7, -0.3])
    np.testing.assert_allclose(fn(pt), [float(nest(6).subs({a: 0.7, b: -0.3}).evalf(30))], rtol=1e-13)
