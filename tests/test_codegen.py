"""Generated numeric kernels agree with sympy, for one state and for batches."""

import numpy as np
import pytest
import sympy as sp

from hierflat.codegen import compile_exprs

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
