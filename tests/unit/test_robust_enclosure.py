"""Sound enclosures by interval arithmetic (hierflat.robust.enclosure): random expressions on random boxes
never take a value outside their enclosure, and the bisected sup bound is never below a sampled value."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierflat.robust.enclosure import enclose, sup_norm

X, Y, Z = sp.symbols("x y z", real=True)
VARS = (X, Y, Z)

leaves = st.one_of(
    st.sampled_from(VARS), st.integers(-3, 3).map(sp.Integer), st.sampled_from([sp.Rational(1, 3), sp.pi])
)


def _combine(children):
    unary = st.sampled_from([sp.sin, sp.cos, sp.exp, sp.atan, sp.tanh, sp.Abs, lambda e: e**2, lambda e: e**3,
                             lambda e: 1 / (1 + e**2), lambda e: sp.sqrt(1 + e**2),
                             lambda e: sp.log(2 + sp.sin(e))])  # fmt: skip
    binary = st.sampled_from([sp.Add, sp.Mul, lambda a, b: a - b, lambda a, b: a / (2 + sp.cos(b))])
    return st.one_of(
        st.tuples(unary, children).map(lambda t: t[0](t[1])),
        st.tuples(binary, children, children).map(lambda t: t[0](t[1], t[2])),
    )


expressions = st.recursive(leaves, _combine, max_leaves=8)
boxes = st.lists(st.tuples(st.floats(-3, 3), st.floats(0, 2)), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(exprs=st.lists(expressions, min_size=1, max_size=3), box=boxes, seed=st.integers(0, 2**31 - 1))
def test_random_expressions_stay_in_their_enclosure(exprs, box, seed):
    lo = np.array([c for c, _ in box])
    hi = lo + np.array([w for _, w in box])
    enc = enclose(exprs, VARS, lo, hi)
    rng = np.random.default_rng(seed)
    pts = lo + (hi - lo) * rng.uniform(size=(200, 3))
    f = sp.lambdify(VARS, exprs, modules="numpy")
    vals = np.array([np.broadcast_to(np.asarray(v, dtype=float), (200,)) for v in f(*pts.T)]).T
    assert np.all(vals >= enc.lower - 1e-12 * (1 + np.abs(vals)))
    assert np.all(vals <= enc.upper + 1e-12 * (1 + np.abs(vals)))
    sup = sup_norm(exprs, VARS, lo, hi, max_boxes=40)
    assert sup.lower <= sup.upper
    assert np.max(np.linalg.norm(vals, axis=1)) <= sup.upper * (1 + 1e-12) + 1e-300


def test_bisection_tightens_to_the_true_supremum():
    # sup over [0, 3] × [-1, 1] of ‖(sin x · y, y² / (1 + x²))‖: attained at x = π/2, y = ±1 → √2 ... or x = 0
    e = [sp.sin(X) * Y, Y**2 / (1 + X**2)]
    one = sup_norm(e, (X, Y), [0, -1], [3, 1], max_boxes=1)
    many = sup_norm(e, (X, Y), [0, -1], [3, 1], max_boxes=400, rtol=0.01)
    grid = np.linspace(0, 3, 601)[:, None], np.linspace(-1, 1, 401)[None, :]
    true = float(np.max(np.hypot(np.sin(grid[0]) * grid[1], grid[1] ** 2 / (1 + grid[0] ** 2))))
    assert many.upper >= true and many.upper <= 1.01 * many.lower + 1e-12
    assert one.upper >= many.upper and many.lower <= true * (1 + 1e-12)
    assert many.gap <= 1.01


def test_unbounded_and_undefined_expressions_give_an_infinite_bound():
    assert sup_norm([1 / X], (X,), [-1], [1], max_boxes=30).upper == np.inf
    assert sup_norm([sp.sqrt(X)], (X,), [-1], [1], max_boxes=30).upper == np.inf
    assert sup_norm([sp.tan(X)], (X,), [1.0], [2.0], max_boxes=30).upper == np.inf  # (π/2 is inside)


@pytest.mark.parametrize(
    "exprs, lo, hi, match",
    [
        ([sp.Min(X, Y)], [0, 0], [1, 1], "cannot enclose Min"),
        ([sp.sign(X)], [0], [1], "cannot enclose sign"),
        ([X * sp.Symbol("k")], [0], [1], r"use \['k'\], which are neither variables"),
        ([X], [1], [0], "the box is empty"),
        ([X], [0], [np.inf], "the box must be finite"),
        ([X], [0, 1], [1, 2], "needs 1 lower and 1 upper"),
    ],
)
def test_what_cannot_be_enclosed_is_refused_by_name(exprs, lo, hi, match):
    syms = (X, Y) if any(Y in e.free_symbols for e in exprs) else (X,)
    with pytest.raises(ValueError, match=match):
        sup_norm(exprs, syms, lo, hi)


def test_a_weight_and_parameters():
    k = sp.Symbol("k")
    W = np.array([[2.0, 0.0], [0.0, 0.5]])
    s = sup_norm([k * X, X], (X,), [0], [1], weight=W, params={k: 3.0})
    assert s.upper == pytest.approx(np.hypot(6.0, 0.5), rel=1e-9) and s.upper >= np.hypot(6.0, 0.5)
    with pytest.raises(ValueError, match="weight must have 2 columns"):
        sup_norm([X, X], (X,), [0], [1], weight=np.eye(3))
