"""Property test: every code path of random generated models equals sympy's 30-digit evaluation.

Random expression trees over three symbols (sums, products, nested quotients,
division by powers, negative and fractional exponents, powers of trig and exp
functions, Abs, sign, atan2, rational and float constants) are put in random
small models (vectors and matrices, one or two argument groups), compiled, and
each code path -- the scalar kernel, the batch kernel on a ``(k, n)`` array and
the :func:`~hierflat.codegen.kernel_source` text (what numba compiles) run as
plain Python -- is compared with sympy's 30-digit value of the expression at random
points where the model is real and finite.

The reference here is sympy's own arithmetic (substitution of 30-digit Floats,
then ``evalf``), independent of the evaluator hierflat uses for its build-time
check.

``derandomize=True`` and no example database: CI runs the same 200 models on
every run and machine, so a failure is reproducible from the log alone (the
seeded sequence is fixed by hypothesis's version); exploring further is a
local matter of raising ``max_examples`` or dropping ``derandomize``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hierflat.codegen import compile_exprs, kernel_source

X, Y, Z = sp.symbols("x y z")
EXPONENTS = [
    *(sp.Integer(k) for k in (-4, -3, -2, -1, 2, 3, 4, 5)),
    *(sp.Rational(p, q) for p, q in ((1, 2), (-1, 2), (3, 2), (-3, 2), (1, 3), (2, 3))),
    sp.Float(2.5),
]
FUNCS = [sp.sin, sp.cos, sp.tan, sp.exp, sp.sqrt, sp.Abs, sp.sign, sp.log, sp.atan]
POWERED = [sp.sin, sp.cos, sp.tan, sp.exp]

constants = st.one_of(
    st.integers(-5, 5).map(sp.Integer),
    st.tuples(st.integers(-7, 7), st.integers(2, 9)).map(lambda t: sp.Rational(*t)),
    st.sampled_from([sp.pi, sp.E, sp.Integer(10**20), sp.Rational(1, 10**18)]),
    st.floats(-3, 3, allow_nan=False, allow_infinity=False).map(sp.Float),
)


def _safe(build):
    """``build`` for ``map``; a construction sympy refuses (Float 0.0 divisor, nan comparison) gives nan, filtered."""

    def run(t):
        try:
            return build(t)
        except (ZeroDivisionError, OverflowError, ValueError, TypeError):
            return sp.nan

    return run


def _extend(children):
    two = st.tuples(children, children)
    return st.one_of(
        two.map(_safe(lambda t: t[0] + t[1])),
        two.map(_safe(lambda t: t[0] - t[1])),
        two.map(_safe(lambda t: t[0] * t[1])),
        two.map(_safe(lambda t: t[0] / t[1])),
        st.tuples(children, st.sampled_from(EXPONENTS)).map(_safe(lambda t: t[0] ** t[1])),
        st.tuples(children, children, st.sampled_from(EXPONENTS)).map(_safe(lambda t: t[0] / t[1] ** t[2])),
        st.tuples(st.sampled_from(FUNCS), children).map(_safe(lambda t: t[0](t[1]))),
        st.tuples(st.sampled_from(POWERED), children, st.sampled_from([-3, -2, -1, 2, 3, 4])).map(
            _safe(lambda t: t[0](t[1]) ** t[2])
        ),
        two.map(_safe(lambda t: -(t[0] ** 2) / (1 + t[1] ** 2))),
        two.map(_safe(lambda t: sp.atan2(t[0], t[1]))),
    )


def _expressions(symbols):
    return st.recursive(
        st.one_of(st.sampled_from(symbols), st.sampled_from(symbols), constants), _extend, max_leaves=10
    )


EXPRESSIONS = {2: _expressions([X, Y]), 3: _expressions([X, Y, Z])}
GROUPS = {2: [[[X, Y]], [[X], [Y]]], 3: [[[X, Y, Z]], [[X, Y], [Z]], [[X], [Y, Z]]]}


@st.composite
def models(draw):
    """(what compile_exprs gets, the flat entries, argument groups): 2 or 3 symbols, scalar, vector or matrix."""
    nsym = draw(st.sampled_from([2, 3]))
    groups = draw(st.sampled_from(GROUPS[nsym]))
    expressions = EXPRESSIONS[nsym]
    kind = draw(st.sampled_from(["scalar", "vector", "matrix"]))
    if kind == "scalar":
        exprs = draw(expressions)
        entries = [exprs]
    elif kind == "vector":
        exprs = draw(st.lists(expressions, min_size=1, max_size=4))
        entries = list(exprs)
    else:
        exprs = sp.Matrix(2, 2, draw(st.lists(expressions, min_size=4, max_size=4)))
        entries = list(exprs)
    return exprs, [sp.sympify(e) for e in entries], groups


def _real_model(entries) -> bool:
    """No infinite or complex constants (a real model; (-2)**(1/3) is complex in sympy and in Python)."""
    for e in entries:
        if e.has(sp.zoo, sp.nan, sp.oo, -sp.oo, sp.I, sp.re, sp.im):  # re/im: sympy's complex parts, not printed
            return False
        for node in sp.preorder_traversal(e):
            if isinstance(node, sp.Expr) and not node.free_symbols and _real_finite(node.evalf(30)) is None:
                return False
    return True


def _real_finite(value) -> float | None:
    """``value`` (a sympy number) as a float; None unless real and within what double precision represents."""
    try:
        c = complex(value)
        magnitude = abs(sp.re(value)) if c.imag == 0.0 else None
    except (TypeError, ValueError):
        return None
    if magnitude is None or not math.isfinite(c.real) or magnitude > 1e300 or 0 < magnitude < 1e-300:
        return None
    return c.real


def _sympy_value(expr, sub):
    """sympy's value of ``expr`` at ``sub`` (30-digit Floats): exact substitution, then ``evalf(30)``.

    Substituting first makes a vanishing denominator ``zoo`` (``evalf(subs=...)``
    can return a finite number at an exact pole such as x/(x - 1) at x = 1).
    """
    return expr.xreplace(sub).evalf(30)


def _subs(groups, point):
    return {s: sp.Float(float(v), 30) for grp, vals in zip(groups, point) for s, v in zip(grp, vals)}


def _magnitudes(expr, sub) -> tuple[float, float] | None:
    """Largest and smallest |value| of a subexpression at the point; None when one is not real and finite."""
    biggest, smallest = 0.0, math.inf
    for node in sp.preorder_traversal(expr):
        if isinstance(node, sp.Basic) and node.is_Boolean:
            continue
        val = _real_finite(_sympy_value(node, sub))
        if val is None:
            return None
        biggest, smallest = max(biggest, abs(val)), min(smallest, abs(val))
    return biggest, smallest


def _scale(expr, sub) -> float | None:
    """Largest |value| of a subexpression at the point; None when one is not real and finite there."""
    mags = _magnitudes(expr, sub)
    return None if mags is None else mags[0]


def _cannot_evaluate_in_double(expr, sub) -> bool:
    """A subexpression is complex, out of double range, or smaller than the rounding of the largest one."""
    mags = _magnitudes(expr, sub)
    return mags is None or mags[1] < 1e-12 * mags[0]


_LARGEST_EXACT = 1e12  # intermediates beyond this keep < 1e-4 absolute precision in double


def _agrees(code: float, ref: float, scale: float = 0.0) -> bool:
    # 1e-9 (1 + |ref|) as the build check; plus double rounding of the largest intermediate
    # (cancellation of big terms is the expression's conditioning, not a printing error)
    return math.isfinite(code) and abs(code - ref) <= 1e-9 * (1 + abs(ref)) + 1e-12 * scale


def _kernel_values(src, name, point, size):
    ns = {"math": math}
    exec(src, ns)
    out = np.empty(size)
    ns[name](*[np.array(g, dtype=float) for g in point], out)
    return out


coords = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False).filter(lambda v: abs(v) > 1e-3)


@settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)
@given(model=models(), raw_points=st.lists(st.lists(coords, min_size=3, max_size=3), min_size=3, max_size=3))
def test_every_code_path_equals_sympy(model, raw_points):
    exprs, entries, groups = model
    assume(_real_model(entries))
    sizes = [len(g) for g in groups]
    offsets = np.cumsum([0, *sizes])
    points = [tuple(tuple(raw[offsets[g] : offsets[g + 1]]) for g in range(len(groups))) for raw in raw_points]

    fn = compile_exprs(exprs, groups, name="random")  # raises CodegenMismatchError if its own check fails
    src, shape = kernel_source(exprs, groups, name="random_kernel")
    assert shape == fn.shape
    with np.errstate(all="ignore"):
        batch = fn(*[np.array([pt[g] for pt in points]) for g in range(len(groups))])
    batch = np.asarray(batch, dtype=float).reshape(len(points), -1)

    compared = 0
    for k, point in enumerate(points):
        sub = _subs(groups, point)
        refs = [_real_finite(_sympy_value(e, sub)) for e in entries]
        if any(r is None for r in refs):
            continue
        try:
            scalar = np.asarray(fn(*[np.array(g) for g in point]), dtype=float).ravel()
            kern = _kernel_values(src, "random_kernel", point, len(entries))
        except (ValueError, ZeroDivisionError, OverflowError, TypeError):
            # double-precision code cannot evaluate here: only acceptable where an intermediate value
            # is complex, not finite, or lost in the rounding of a larger one (the model's result is real)
            assert any(_cannot_evaluate_in_double(e, sub) for e in entries), f"code failed at {point}: {entries}"
            continue
        for i, (e, ref) in enumerate(zip(entries, refs)):
            for path, val in (("scalar", scalar[i]), ("batch", batch[k, i]), ("kernel", kern[i])):
                if _agrees(float(val), ref):
                    compared += 1
                    continue
                scale = _scale(e, sub)
                if scale is None or scale > _LARGEST_EXACT:
                    # a complex or overflowing intermediate (double code may give nan there), or one so
                    # large that double rounding leaves under 1e-4 of absolute precision (sin(y + 1e20))
                    continue
                assert _agrees(float(val), ref, scale), (
                    f"{path} code of entry {i} = {e} at {point}: {val!r}, sympy: {ref!r}\n{fn.source}"
                )
                compared += 1
    _COMPARED.append(compared)


_COMPARED: list[int] = []  # values compared per example (read by the test below, never by the property)


def test_the_property_compared_values():
    """The property above is not vacuous: most examples compare values (run after it; pytest keeps file order)."""
    if not _COMPARED:
        pytest.skip("run together with test_every_code_path_equals_sympy")
    assert len(_COMPARED) >= 200
    assert sum(c > 0 for c in _COMPARED) >= 0.5 * len(_COMPARED)


def test_the_property_check_detects_the_old_printer(monkeypatch):
    """The comparison above fails for the printer bug of issue 9 (3/p**2 printed 3/p*p)."""
    from sympy.printing.pycode import PythonCodePrinter

    from hierflat import codegen

    def old_pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < int(exp) <= 4:
            return "*".join([self.parenthesize(base, 100)] * int(exp))
        return PythonCodePrinter._print_Pow(self, expr, rational=rational)

    monkeypatch.setattr(codegen._MathPrinter, "_print_Pow", old_pow)
    monkeypatch.setattr(codegen, "_check_model", lambda *a, **k: None)  # only the property's own comparison
    expr = 3 / X**2
    src, _ = kernel_source([expr], [[X]], name="k")
    point = ((0.5,),)
    ref = _real_finite(_sympy_value(expr, _subs([[X]], point)))
    val = _kernel_values(src, "k", point, 1)[0]
    assert val == pytest.approx(3.0) and ref == pytest.approx(12.0)
    assert not _agrees(float(val), ref, _scale(expr, _subs([[X]], point)))


# ---------------------------------------------------------------------------- the C printer (hierflat.export)
def _c_values(fn, point, tmp_path):
    """Build ``fn`` (a CFunction) with the system compiler and evaluate it at ``point``."""
    import ctypes
    import subprocess

    from hierflat.export import C_FLAGS, find_compiler

    src = tmp_path / f"{fn.name}.c"
    src.write_text("#include <math.h>\n" + fn.source)
    lib = tmp_path / f"lib{fn.name}.so"
    subprocess.run([find_compiler(), *C_FLAGS, "-fPIC", "-shared", str(src), "-o", str(lib), "-lm"], check=True)
    f = getattr(ctypes.CDLL(str(lib)), fn.name)
    dp = ctypes.POINTER(ctypes.c_double)
    args = [np.ascontiguousarray(g, dtype=float) for g in point]
    out = np.empty(fn.size)
    f.argtypes, f.restype = [dp] * (len(args) + 1), ctypes.c_int
    f(*[a.ctypes.data_as(dp) for a in args], out.ctypes.data_as(dp))
    return out


_C_COMPARED: list[int] = []

_needs_cc = pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler (cc) on this machine")


def _c_property(examples: int):
    """The settings of the properties that build C: fixed examples (reproducible from the log), no database."""
    return settings(
        max_examples=examples,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large,
                               HealthCheck.function_scoped_fixture],
    )  # fmt: skip


@_needs_cc
@_c_property(40)
@given(model=models(), raw_points=st.lists(st.lists(coords, min_size=3, max_size=3), min_size=2, max_size=2))
def test_c_code_equals_sympy(model, raw_points, tmp_path_factory):
    """The C export's printer: random models built with -Werror -pedantic equal sympy's 30-digit values."""
    from hierflat.codegen import c_function

    exprs, entries, groups = model
    assume(_real_model(entries))
    sizes = [len(g) for g in groups]
    offsets = np.cumsum([0, *sizes])
    points = [tuple(tuple(raw[offsets[g] : offsets[g + 1]]) for g in range(len(groups))) for raw in raw_points]
    fn = c_function(exprs, groups, name="random_c", qualifier="")  # (extern: the test calls it)
    tmp = tmp_path_factory.mktemp("c")
    compared = 0
    for point in points:
        sub = _subs(groups, point)
        refs = [_real_finite(_sympy_value(e, sub)) for e in entries]
        if any(r is None for r in refs):
            continue
        vals = _c_values(fn, point, tmp)
        for i, (e, ref) in enumerate(zip(entries, refs)):
            if _agrees(float(vals[i]), ref):
                compared += 1
                continue
            scale = _scale(e, sub)
            if scale is None or scale > _LARGEST_EXACT or _cannot_evaluate_in_double(e, sub):
                continue  # (as above: double code cannot evaluate this point faithfully)
            assert _agrees(float(vals[i]), ref, scale), (
                f"C code of entry {i} = {e} at {point}: {vals[i]!r}, sympy: {ref!r}\n{fn.source}"
            )
            compared += 1
    _C_COMPARED.append(compared)


def test_the_c_property_compared_values():
    """The C property is not vacuous (run after it)."""
    if not _C_COMPARED:
        pytest.skip("run together with test_c_code_equals_sympy")
    assert len(_C_COMPARED) >= 40
    assert sum(c > 0 for c in _C_COMPARED) >= 0.5 * len(_C_COMPARED)


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler (cc) on this machine")
def test_c_constants_are_strict_c99_literals(tmp_path):
    """sympy's C printer writes pi/2 as M_PI_2, sqrt(2) as M_SQRT2 (POSIX, undefined under -std=c99)."""
    from hierflat.codegen import c_function

    exprs = [sp.pi / 2, sp.sqrt(2) * X, 1 / sp.pi, sp.log(2) * X, sp.E * X, 2 / sp.sqrt(sp.pi), sp.pi / 4 + X**-2]
    fn = c_function(exprs, [[X]], name="consts", qualifier="")
    assert "M_" not in fn.source
    vals = _c_values(fn, ((0.7,),), tmp_path)
    ref = [float(e.subs(X, 0.7)) for e in exprs]
    assert np.allclose(vals, ref, rtol=1e-15, atol=0)


@pytest.mark.skipif(__import__("shutil").which("cc") is None, reason="no C compiler (cc) on this machine")
def test_c_mod_takes_the_divisors_sign_and_float_range_is_refused(tmp_path):
    """C's fmod takes the dividend's sign; sympy's (and Python's) Mod the divisor's."""
    from hierflat.codegen import c_function

    exprs = [sp.Mod(X, 2 * sp.pi), sp.Mod(X + Y, 3), sp.Mod(X, -2)]
    fn = c_function(exprs, [[X, Y]], name="mods", qualifier="")
    for pt in ((-7.3, 0.4), (5.1, -9.0)):
        vals = _c_values(fn, (pt,), tmp_path)
        ref = [float(e.subs({X: pt[0], Y: pt[1]})) for e in exprs]
        assert np.allclose(vals, ref, rtol=1e-14, atol=1e-14)
    with pytest.raises(ValueError, match="outside single precision's range"):
        c_function([X * 1e40], [[X]], name="big", precision="float")
    with pytest.raises(ValueError, match="outside single precision's range"):
        c_function([X * 1e-45], [[X]], name="tiny", precision="float")


_NATIVE_COMPARED: list[int] = []


@_needs_cc
@_c_property(25)
@given(model=models(), raw_points=st.lists(st.lists(coords, min_size=3, max_size=3), min_size=3, max_size=3))
def test_the_kernel_text_built_as_c_equals_numba_to_the_bit(model, raw_points, tmp_path_factory, monkeypatch):
    """The engine's C build (hierflat.sim.emit_native) of a random model's kernel text: numba's values, bit for
    bit, at points of every kind (nan and inf where the model is undefined are compared too)."""
    from numba import njit

    from hierflat.sim.native import native_module

    exprs, entries, groups = model
    assume(_real_model(entries))
    src, _ = kernel_source(exprs, groups, name="random_kernel")
    sig = "int64(" + ", ".join(["float64[::1]"] * (len(groups) + 1)) + ")"
    module = f'import math\nfrom numba import njit\n\n\n@njit("{sig}", error_model="numpy")\n{src}'
    monkeypatch.setenv("HIERFLAT_JIT", "c")
    lib = native_module(module, root=tmp_path_factory.mktemp("native"))
    jitted = njit(sig, error_model="numpy")(_kernel_function(src))
    sizes = [len(g) for g in groups]
    offsets = np.cumsum([0, *sizes])
    compared = 0
    for raw in raw_points:
        args = [np.array(raw[offsets[g] : offsets[g + 1]], dtype=float) for g in range(len(groups))]
        a, b = np.full(len(entries), 7.0), np.full(len(entries), 7.0)
        with np.errstate(all="ignore"):
            try:
                jitted(*args, a)
            except ZeroDivisionError:
                continue  # (numba's integer power of zero; the printer never writes one)
        lib.random_kernel(*args, b)
        assert np.array_equal(a, b, equal_nan=True), f"{entries} at {raw}: numba {a}, C {b}\n{src}"
        compared += int(np.isfinite(a).sum())
    _NATIVE_COMPARED.append(compared)


def _kernel_function(src):
    ns = {"math": math}
    exec(src, ns)
    return ns["random_kernel"]


def test_the_native_property_compared_values():
    """The C build's property is not vacuous (run after it)."""
    if not _NATIVE_COMPARED:
        pytest.skip("run together with test_the_kernel_text_built_as_c_equals_numba_to_the_bit")
    assert len(_NATIVE_COMPARED) >= 25
    assert sum(c > 0 for c in _NATIVE_COMPARED) >= 0.5 * len(_NATIVE_COMPARED)
