"""ControlAffineSystem and LinearSystem: construction, validation, numerics."""

import numpy as np
import pytest
import sympy as sp

from hierflat.errors import ModelError
from hierflat.systems import ControlAffineSystem, LinearSystem, as_linear_system

x1, x2, w, k = sp.symbols("x1 x2 w k")


def pendulum(**kw):
    args = dict(states=[x1, x2], inputs=[w], f=[x2, -k * sp.sin(x1)], g=[0, 1], outputs=[x1], params={k: 2.0})
    args.update(kw)
    return ControlAffineSystem(**args)


def test_basic_attributes():
    s = pendulum()
    assert (s.n, s.m, s.p) == (2, 1, 1)
    assert s.state_names == ("x1", "x2") and s.input_names == ("w",) and s.output_names == ("x1",)
    assert s.g.shape == (2, 1)
    assert s.params[k] == 2.0
    with pytest.raises(TypeError):
        s.params[k] = 3.0  # read-only mapping


def test_numeric_dynamics_match_sympy():
    s = pendulum()
    xv, wv = np.array([0.3, -0.7]), np.array([1.5])
    expected = np.array([float(e) for e in s.rhs.subs({x1: 0.3, x2: -0.7, w: 1.5, k: 2.0})])
    np.testing.assert_allclose(s.dynamics(xv, wv), expected, rtol=1e-14)
    batch = s.dynamics(np.tile(xv, (5, 1)), np.tile(wv, (5, 1)))
    assert batch.shape == (5, 2)
    np.testing.assert_allclose(batch[3], expected, rtol=1e-14)


@pytest.mark.parametrize(
    "kw, fragment",
    [
        (dict(f=[x2]), "f has 1 entries; expected 2"),
        (dict(g=[[0, 1], [1, 0]]), "g has shape 2x2; expected 2x1"),
        (dict(f=[x2, w]), "contains input(s) w"),
        (dict(g=[0, w]), "contains input(s) w"),
        (dict(f=[x2, sp.Symbol("q")]), "undeclared symbol(s) q"),
        (dict(outputs=[x1 + sp.Symbol("c")]), "undeclared symbol(s) c"),
        (dict(states=[x1, x1]), "repeated symbols: x1"),
        (dict(params={k: float("nan")}), "not finite"),
        (dict(params={k: "abc"}), "not a real number"),
        (dict(params={x1: 1.0}), "declared twice"),
        (dict(inputs=[]), "inputs is empty"),
        (dict(f=[x2, 1 / sp.Integer(0)]), "not finite"),
    ],
)
def test_validation_errors_name_the_entry(kw, fragment):
    with pytest.raises(ModelError) as exc:
        pendulum(**kw)
    assert fragment in str(exc.value)


def test_from_equations_splits_affine_part():
    s = ControlAffineSystem.from_equations([x1, x2], [w], [x2, -sp.sin(x1) + x1 * w], [x1])
    assert list(s.f) == [x2, -sp.sin(x1)]
    assert list(s.g) == [0, x1]


def test_from_equations_rejects_non_affine_input():
    with pytest.raises(ModelError, match=r"rhs\[1\].*not affine in input w"):
        ControlAffineSystem.from_equations([x1, x2], [w], [x2, w**2], [x1])


def test_with_params():
    s = pendulum().with_params(k=5.0)
    assert s.params[k] == 5.0
    with pytest.raises(ModelError, match="no parameter 'L'"):
        pendulum().with_params(L=1.0)


def test_compiled_dynamics_argument_checks():
    with pytest.raises(ValueError, match="length 2"):
        pendulum().dynamics([1.0, 2.0, 3.0], [0.0])


def test_linear_system_validation_and_brunovsky():
    sys = LinearSystem.brunovsky([3, 1])
    assert sys.A.shape == (4, 4) and sys.B.shape == (4, 2) and sys.C.shape == (2, 4)
    # chain structure: ξ1' = ξ2, ξ2' = ξ3, ξ3' = u1, ξ4' = u2
    assert sys.A[0, 1] == 1 and sys.A[1, 2] == 1 and sys.A[2, 3] == 0
    assert sys.B[2, 0] == 1 and sys.B[3, 1] == 1
    assert sys.C[0, 0] == 1 and sys.C[1, 3] == 1
    with pytest.raises(ValueError, match="square"):
        LinearSystem(np.zeros((2, 3)), np.zeros((2, 1)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="B has 3 rows"):
        LinearSystem(np.zeros((2, 2)), np.zeros((3, 1)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        LinearSystem([[np.inf]], [[1.0]], [[1.0]])
    with pytest.raises(ValueError):
        sys.A[0, 0] = 5.0  # read-only


def test_python_control_round_trip():
    control = pytest.importorskip("control")
    sys = LinearSystem.brunovsky([2, 2])
    ss = sys.to_statespace()
    back = as_linear_system(ss)
    np.testing.assert_array_equal(back.A, sys.A)
    np.testing.assert_array_equal(back.C, sys.C)
    with pytest.raises(ValueError, match="feedthrough"):
        as_linear_system(control.ss([[0.0]], [[1.0]], [[1.0]], [[1.0]]))
    with pytest.raises(TypeError):
        as_linear_system("not a system")


def test_params_by_name_match_symbols_with_assumptions():
    L = sp.Symbol("L", positive=True)
    s = ControlAffineSystem([x1, x2], [w], f=[x2, -L * x1], g=[0, 1], outputs=[x1], params={"L": 4.0})
    assert s.params[L] == 4.0
    np.testing.assert_allclose(s.dynamics([1.0, 0.0], [0.0]), [0.0, -4.0])


@pytest.mark.parametrize(
    "entry, match",
    [
        (lambda p: sp.I * p, "imaginary unit"),
        (lambda p: (-(p**2) - 1) ** sp.Rational(1, 3), "not real for any real value.*real_root"),
        (lambda p: sp.log(-(p**2) - 1), "not real for any real value"),
    ],
)
def test_complex_valued_model_is_refused(entry, match):
    p, u = sp.symbols("p u", real=True)
    with pytest.raises(ModelError, match=r"f\[0\] = .*" + match):
        ControlAffineSystem(states=[p], inputs=[u], f=[entry(p)], g=[1], outputs=[p])


def test_possibly_real_and_real_root_models_are_accepted():
    p, u = sp.symbols("p u", real=True)
    s = ControlAffineSystem(states=[p], inputs=[u], f=[sp.sqrt(p) + sp.real_root(-(p**2) - 1, 3)], g=[1], outputs=[p])
    got = float(s.dynamics([4.0], [0.0])[0])
    assert got == pytest.approx(2.0 - 17.0 ** (1 / 3), rel=1e-12)
