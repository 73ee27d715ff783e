"""Property tests: random strict-feedback models (never seen before) linearize exactly."""

import numpy as np
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hierflat.linearization import feedback_linearize
from hierflat.systems import ControlAffineSystem

FUNCS = [sp.sin, sp.cos, sp.tanh, lambda e: e**2, lambda e: e**3 / 3, lambda e: sp.exp(-(e**2))]

coef = st.floats(min_value=-2.0, max_value=2.0, allow_nan=False).filter(lambda c: abs(c) > 1e-3)


@st.composite
def strict_feedback_system(draw):
    """One or two chains in strict-feedback form, coupled through the drift.

    The coupling enters only the last row of each chain: anywhere else it would
    put one chain's input into the other's lower derivatives, and the model
    would (correctly) be refused as not static feedback linearizable.
    """
    dims = [draw(st.integers(1, 3))]
    if draw(st.booleans()):
        dims.append(draw(st.integers(1, 3)))
    k = sp.Symbol("k")
    states, f, g_rows, outputs, inputs = [], [], [], [], []
    for c_idx, d in enumerate(dims):
        xs = sp.symbols(f"x{c_idx}_0:{d}")
        states.extend(xs)
        outputs.append(xs[0])
        inputs.append(sp.Symbol(f"u{c_idx}"))
    m = len(dims)
    offset = 0
    for c_idx, d in enumerate(dims):
        xs = states[offset : offset + d]
        for i in range(d):
            fn = FUNCS[draw(st.integers(0, len(FUNCS) - 1))]
            drift = draw(coef) * fn(xs[i])
            if i + 1 == d and m == 2:  # last rows couple the chains (keeps the triangular form)
                other = states[dims[0]] if c_idx == 0 else states[0]
                drift += k * other * xs[i]
            if i + 1 < d:
                f.append(xs[i + 1] + drift)
                g_rows.append([0] * m)
            else:
                f.append(drift)
                row = [0] * m
                row[c_idx] = 2 + sp.sin(xs[0])  # never zero
                g_rows.append(row)
        offset += d
    sys_ = ControlAffineSystem(states, inputs, f, g_rows, outputs, params={k: draw(coef)}, name="random")
    return sys_, tuple(dims)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(strict_feedback_system())
def test_random_strict_feedback_systems_linearize_exactly(case):
    system, dims = case
    lin = feedback_linearize(system)
    assert lin.relative_degrees == dims
    check = lin.verify(symbolic=True, points=10)
    assert check.symbolic is True and check.max_residual < 1e-9
    x = np.random.default_rng(0).uniform(-1, 1, system.n)
    a, b = lin.input_map(x)
    # w = a + b u really produces ξ^(r) = u at this state: compare with the drift of ξ
    u = np.arange(1.0, lin.m + 1)
    xdot = system.dynamics(x, a + b @ u)
    J = np.array(
        lin.T_expr.jacobian(sp.Matrix(system.states)).subs(dict(zip(system.states, x))).subs(dict(system.params)),
        dtype=float,
    )
    ls = lin.linear_system
    np.testing.assert_allclose(J @ xdot, ls.A @ lin.T(x) + ls.B @ u, rtol=1e-9, atol=1e-9)
