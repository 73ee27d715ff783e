"""The C emitter of a hierarchy's control law: self-contained C99 from its :class:`LawDescription`.

Beside the numba emitter (:mod:`hierflat.sim.emit_numba`) it reads the same
description of the law and the same symbolic design (T, the input map and the
guards of the singular set, from the model's expressions), but writes a
controller for an embedded target rather than a closed loop to integrate:

* the design's values (gains, λ, the interface, the plan's coefficients, the
  model's parameters) are literals: the export is one design, compiled once by
  the user's compiler;
* the controller's state ``c`` holds what runs on the target: the
  compensators of the prolonged inputs (the extended state's last entries,
  integrated by the controller instead of the plant) and, for the three-level
  hierarchy, the flat reference system's ξ_d;
* its output is the plant's own inputs: the compensator states where an input
  is prolonged, the command otherwise, and the model's inputs through
  ``w = α(x) + β(x) w̃`` when the design found an input transformation.

:func:`c_controller` returns the header and source text; :mod:`hierflat.export`
writes, builds and checks them.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..codegen import C_PRECISIONS, CFunction, c_function
from ..controllers import ThreeLevelController, TwoLevelController
from ..linearization import TRANSFORM_TOL
from .kernels import model_parameters, plan_pieces

__all__ = ["CController", "c_controller", "RETURN_CODES", "C_KEYWORDS"]

#: What the generated functions return.
RETURN_CODES = {
    0: "ok",
    1: "singular: the decoupling matrix is singular at this state (or the input transformation undefined); "
    "outputs untouched",
    2: "t is outside the plan's time span [t0, tf] (a plan built with hold=True is held after tf)",
    3: "bad argument: dt is not a positive finite number",
    4: "undefined: a measured state is not finite, or the model is undefined there (a result would not be "
    "finite); outputs untouched",
}

#: Of a float export: numbers single precision holds (beyond them a literal would be inf or flush to zero).
FLOAT_RANGE = (1.1754943508222875e-38, 3.4028234663852886e38)

#: C99's keywords (and names of its standard library a generated identifier must not take).
C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if inline int long "
    "register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while "
    "_Bool _Complex _Imaginary main".split()
)


@dataclass(frozen=True)
class CController:
    """The generated C of one exported controller and the meaning of its arrays.

    Attributes
    ----------
    name : str
    precision : str
    header, source : str
        ``NAME.h`` and ``NAME.c``.
    state_names, input_names, controller_state_names : tuple of str
        The entries of ``x`` (NX), ``w`` (NW) and ``c`` (NC), in order.
    units : dict
        Units of those names where the model gives them.
    kernels : tuple of CFunction
        The functions generated from the model's expressions (checked against them by the export).
    t0, tf : float
        The plan's time span; ``hold`` whether it is held after tf.
    compensator_start : tuple of float
        The compensators' start values ``NAME_init`` writes.
    """

    name: str
    precision: str
    header: str
    source: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    controller_state_names: tuple[str, ...]
    units: dict
    kernels: tuple[CFunction, ...]
    t0: float
    tf: float
    hold: bool
    compensator_start: tuple[float, ...]
    architecture: str
    reference_start: object = None  # (three-level: "measured" or the constant xi_d0)


def check_c_name(name) -> str:
    """``name`` if it can prefix the exported C identifiers, else a ValueError stating the rule."""
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]{0,30}", name) or name in C_KEYWORDS:
        raise ValueError(
            f"name must be a C identifier that can prefix the exported functions, got {name!r}: a letter, then "
            f"letters, digits or _ (at most 31 characters; not starting with _, which C reserves), and not a C "
            f"keyword, e.g. 'quad_ctl'"
        )
    return name


def _lit(value: float, precision: str) -> str:
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"the design holds a non-finite number ({v}); it cannot be exported")
    if precision == "float" and v != 0.0 and not (FLOAT_RANGE[0] <= abs(v) <= FLOAT_RANGE[1]):
        raise ValueError(
            f"the design holds {v:.6g}, outside single precision's range [{FLOAT_RANGE[0]:.3g}, "
            f"{FLOAT_RANGE[1]:.3g}]: export it with precision='double' (or rescale the model's units)"
        )
    text = format(float(np.float32(v)), ".9g") if precision == "float" else repr(v)
    if not any(ch in text for ch in ".e"):
        text += ".0"
    return text + C_PRECISIONS[precision][1]


#: The methods whose law the export writes: a subclass that overrides one flies another law.
_LAW_METHODS = (
    "output",
    "derivative",
    "initial_state",
    "__call__",
    "flat_input",
    "describe",
    "abstract_input",
    "abstract_state",
    "reference_input",
    "reference_derivative",
    "_aux_inputs",
    "_law_matrices",
)


def unsupported_export(controller) -> str | None:
    """Why ``controller`` cannot be exported to C (None if it can)."""
    if not isinstance(controller, (TwoLevelController, ThreeLevelController)):
        return (
            f"a controller of class {type(controller).__name__}: the C export writes the two- and three-level "
            f"hierarchies (TwoLevelController, ThreeLevelController), whose law it can describe"
        )
    base = TwoLevelController if isinstance(controller, TwoLevelController) else ThreeLevelController
    changed = [m for m in _LAW_METHODS if hasattr(base, m) and getattr(type(controller), m) is not getattr(base, m)]
    if changed:
        return (
            f"a controller of class {type(controller).__name__}, a subclass of {base.__name__} that overrides "
            f"{', '.join(changed)}: the C export writes {base.__name__}'s law, not the override; export a "
            f"{base.__name__} (or keep the law and change only what it does not read)"
        )
    for nm, loop in controller.auxiliary.items():
        if callable(loop.reference):
            return f"a time-varying auxiliary reference (output {controller.layout.names[nm]}); give a constant"
    if plan_pieces(controller.plan) is None:
        return (
            f"a plan of class {type(controller.plan).__name__}, which is not polynomial; the C export writes "
            f"straight-line, polynomial, constrained and piecewise-polynomial (reach_avoid) plans"
        )
    return None


def _feed(lin) -> tuple[list[int], list[int], int]:
    """For each design input: -1 or its compensator chain's first and last extended-state index; plant n."""
    n0 = lin.system.n
    src, ends, k = [], [], n0
    for w in lin.system.input_names:
        kj = dict(lin.prolongation).get(w, 0)
        src.append(k if kj else -1)
        ends.append(k + kj - 1 if kj else -1)
        k += kj
    return src, ends, n0


def c_controller(
    controller, *, name: str, precision: str = "double", compensator_start=None, extra_units=None
) -> CController:
    """The C99 text of ``controller`` (a two- or three-level hierarchy) as :class:`CController`.

    Parameters
    ----------
    controller : TwoLevelController or ThreeLevelController
    name : str
        Prefix of every exported identifier (see :func:`check_c_name`).
    precision : {"double", "float"}
    compensator_start : array_like, optional
        Start values of the prolonged inputs' compensators (for the quadrotor: thrust and its rate).
        Required when the design prolongs inputs.
    extra_units : mapping, optional
        Units of the plant's states and inputs (the model's inputs of a transformed design) for the README.

    Raises
    ------
    TypeError
        For a controller the export does not write (the message names it).
    ValueError
        For a bad name, precision or compensator start, or an unsupported plan or reference.
    """
    check_c_name(name)
    if precision not in C_PRECISIONS:
        raise ValueError(f"precision must be 'double' or 'float', got {precision!r}")
    why = unsupported_export(controller)
    if why is not None:
        raise (TypeError if "a controller of class" in why else ValueError)(f"cannot export {why}")
    lin = controller.linearization
    ext = lin.extended_system
    n, m = lin.n, lin.m
    src, ends, n0 = _feed(lin)
    n_prol = n - n0
    comp_names = tuple(ext.state_names[n0:])
    if n_prol:
        if compensator_start is None:
            raise ValueError(
                f"the design prolongs inputs: give compensator_start, the start values of {list(comp_names)} "
                f"(or the extended start state x0 of {n} entries), e.g. the hover thrust"
            )
        cs = np.asarray(compensator_start, dtype=float).ravel()
        if cs.size == n:
            cs = cs[n0:]
        if cs.size != n_prol or not np.all(np.isfinite(cs)):
            raise ValueError(
                f"compensator_start must be {n_prol} finite numbers (the start values of {list(comp_names)}) or "
                f"the extended start state of {n}; got {np.asarray(compensator_start).ravel().tolist()}"
            )
    else:
        cs = np.zeros(0)
    desc = controller.describe()
    n_ref = desc.n_states
    nc = n_prol + n_ref
    T = C_PRECISIONS[precision][0]
    L = lambda v: _lit(v, precision)  # noqa: E731

    # --- kernels from the model's expressions (parameter values substituted: literals)
    guards = list(lin.guard_exprs)
    tin = list(lin.T_expr) + list(lin._input_exprs) + guards
    subs = {s: ext.params[s] for s in model_parameters(ext)}
    qual = f"{name.upper()}_KERNEL"
    design = c_function(tin, [ext.states], name=f"{name}_design", subs=subs, precision=precision, qualifier=qual)
    kernels = [design]
    tr = getattr(lin, "input_transform", None)
    transform = None
    if tr is not None:
        rhs = list(tr.alpha + tr.beta * sp.Matrix(tr.new_inputs))
        tsubs = dict(tr.params)
        transform = c_function(
            rhs, [lin.system.states, tr.new_inputs], name=f"{name}_transform", subs=tsubs, precision=precision,
            qualifier=qual,
        )  # fmt: skip
        kernels.append(transform)
        input_names = tuple(str(w) for w in tr.inputs)
    else:
        input_names = tuple(lin.system.input_names)
    nw = len(input_names)
    nd = design.size
    GUARD = n + 1 + 2 * m * m + m

    # --- the plan's pieces
    pieces = plan_pieces(controller.plan)
    plan = controller.plan
    pz = controller.simulation_function.abstraction.p
    ncf = max(c.shape[1] for _, _, _, c in pieces)
    rows = []
    for ts, tc, hw, coef in pieces:
        block = np.zeros((pz, ncf))
        block[:, : coef.shape[1]] = coef
        rows.append([ts, tc, hw, *block.ravel()])
    t0, tf, hold = float(plan.t0), float(plan.tf), bool(getattr(plan, "hold", False))
    tol = 1e-9 * max(1.0, tf - t0, abs(t0), abs(tf))

    # --- names of the arrays
    xi_abs = controller.layout.abstract_xi
    ref_names = tuple(f"xi_d[{lin.xi_names[i]}]" for i in xi_abs) if n_ref else ()
    state_names = tuple(lin.system.state_names)
    cnames = comp_names + ref_names
    units = {k: v for k, v in dict(ext.units).items() if k in set(state_names) | set(comp_names) | set(input_names)}
    units.update({k: str(v) for k, v in dict(extra_units or {}).items() if k in set(input_names) | set(state_names)})

    up = name.upper()
    H = [
        f"/* {name}.h: the {controller.architecture} hierarchy exported by hierflat (C99, {precision}). */",
        f"#ifndef {up}_H",
        f"#define {up}_H",
        "",
        f"#define {up}_NX {n0}  /* measured plant states */",
        f"#define {up}_NW {nw}  /* plant inputs */",
        f"#define {up}_NC {nc}  /* controller states: compensators of prolonged inputs, reference system */",
        f"#define {up}_T0 {L(t0)}  /* the plan's time span */",
        f"#define {up}_TF {L(tf)}",
        "",
        "/* Return codes: " + "; ".join(f"{k} {v.split(':')[0]}" for k, v in RETURN_CODES.items()) + ". */",
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
    ]
    carr = f"{T} c[{up}_NC]" if nc else f"{T} *c"
    H += [
        f"int {name}_init(const {T} x0[{up}_NX], {carr});",
        f"int {name}_output({T} t, const {T} x[{up}_NX], const {carr}, {T} w[{up}_NW]);",
        f"int {name}_derivative({T} t, const {T} x[{up}_NX], const {carr}, "
        + (f"{T} dc[{up}_NC]);" if nc else f"{T} *dc);"),
        f"int {name}_step({T} t, {T} dt, const {T} x[{up}_NX], {carr}, {T} w[{up}_NW]);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {up}_H */",
        "",
    ]
    header = "\n".join(H)

    S = [
        f"/* {name}.c: generated by hierflat from the design's symbolic model; do not edit.",
        f" * {controller.architecture} hierarchy, {precision} precision; C99, only math.h, no allocation,",
        " * no mutable globals: every function is reentrant. See README.md for the arrays. */",
        "#include <math.h>",
        f'#include "{name}.h"',
        "",
        f"#ifdef {up}_CHECK_KERNELS  /* (the export's own check calls the kernels) */",
        f"#define {qual}",
        "#else",
        f"#define {qual} static",
        "#endif",
        f"#define {up}_FINITE(v) ((v) - (v) == 0)  /* false for NaN and inf (do not build with -ffast-math) */",
        "",
        f"/* the plan: {len(rows)} piece(s), each [start time, centre, half-width, then {pz} rows of {ncf}",
        "   coefficients in s = (t - centre) / half-width, constant term first] */",
        f"static const {T} {name}_plan_data[{len(rows)}][{len(rows[0])}] = {{",
    ]
    for r in rows:
        S.append("    {" + ", ".join(L(v) for v in r) + "},")
    S += ["};", ""]
    for k in kernels:
        S.append(k.source)
    # plan evaluation
    S += [
        f"static int {name}_plan({T} t, {T} z[{pz}], {T} zd[{pz}])",
        "{",
        "    int lo = 0, hi, j, k, held = 0;",
        f"    {T} s, hw, acc, dacc;",
        f"    const {T} *p;",
        f"    if (!(t >= {L(t0 - tol)}))",
        "        return 2;",
    ]
    if hold:
        S += [f"    if (t > {L(tf)}) {{", f"        t = {L(tf)};", "        held = 1;", "    }"]
    else:
        S += [f"    if (!(t <= {L(tf + tol)}))", "        return 2;", f"    if (t > {L(tf)})", f"        t = {L(tf)};"]
    S += [
        f"    if (t < {L(t0)})",
        f"        t = {L(t0)};",
        f"    hi = {len(rows) - 1};",
        "    while (lo < hi) {",
        "        const int mid = (lo + hi + 1) / 2;",
        f"        if ({name}_plan_data[mid][0] <= t)",
        "            lo = mid;",
        "        else",
        "            hi = mid - 1;",
        "    }",
        f"    p = {name}_plan_data[lo];",
        "    hw = p[2];",
        "    s = (t - p[1]) / hw;",
        f"    for (j = 0; j < {pz}; ++j) {{",
        f"        acc = {L(0)};",
        f"        dacc = {L(0)};",
        f"        for (k = {ncf - 1}; k >= 0; --k) {{",
        f"            const {T} cf = p[3 + j * {ncf} + k];",
        "            acc = acc * s + cf;",
        "            if (k > 0)",
        f"                dacc = dacc * s + ({T})k * cf;",
        "        }",
        "        z[j] = acc;",
        f"        zd[j] = held ? {L(0)} : dacc / hw;",
        "    }",
        "    return 0;",
        "}",
        "",
    ]

    # the law
    def src_of(vec: str, j: int) -> str:
        return {"xi": f"d[{j}]", "c": f"c[{n_prol + j}]", "z": f"z[{j}]", "zd": f"zd[{j}]"}.get(vec, f"{vec}_{j}")

    S += [
        "/* the law at (t, x, c): the command wext of the extended system and the reference system's rate */",
        f"static int {name}_law({T} t, const {T} *x, const {T} *c, {T} *wext, {T} *dref)",
        "{",
        f"    {T} xe[{n}], d[{nd}], z[{pz}], zd[{pz}];",
        "    int code;",
        "    (void)c;",
        f"    code = {name}_plan(t, z, zd);",
        "    if (code)",
        "        return code;",
    ]
    S += [f"    xe[{i}] = x[{i}];" for i in range(n0)]
    S += [f"    xe[{n0 + k}] = c[{k}];" for k in range(n_prol)]
    S += [f"    for (code = 0; code < {n}; ++code)", f"        if (!{up}_FINITE(xe[code]))", "            return 4;"]
    if n_ref:
        S += [f"    for (code = {n_prol}; code < {nc}; ++code)", f"        if (!{up}_FINITE(c[code]))",
              "            return 4;"]  # fmt: skip
    S.append(f"    {name}_design(xe, d);")
    S += [f"    for (code = 0; code < {nd}; ++code)  /* the model is undefined here (a pole, a root of a negative) */",
          f"        if (!{up}_FINITE(d[code]))", "            return 4;"]  # fmt: skip
    # singular where |det D| <= tol * prod_i ||row_i D|| (compared squared), as the simulators decide
    rsq = []
    for i in range(m):
        rsq.append("(" + " + ".join(f"d[{n + 1 + i * m + j}] * d[{n + 1 + i * m + j}]" for j in range(m)) + ")")
    stol = L(lin.singular_tol**2)
    S.append(f"    if (!(d[{n}] * d[{n}] > {stol} * {' * '.join(rsq)}))")
    S.append("        return 1;")
    for k in lin.transform_guards:
        S.append(f"    if (!(fabs{'f' if precision == 'float' else ''}(d[{GUARD + int(k)}]) > {L(TRANSFORM_TOL)}))")
        S.append("        return 1;")
    for op in desc.ops:
        if op.observe:
            continue
        for i in range(op.size):
            terms = []
            for mname, sname in op.terms:
                a = desc.matrices[mname]
                for j in np.flatnonzero(desc.patterns[mname][i]):
                    v = float(a[i, j])
                    if v == 0.0:
                        continue
                    s = src_of(sname, int(j))
                    terms.append(s if v == 1.0 else f"-{s}" if v == -1.0 else f"{L(v)} * {s}")
            if op.const is not None and desc.patterns[op.const][i, 0] and desc.matrices[op.const][i, 0] != 0.0:
                terms.append(L(desc.matrices[op.const][i, 0]))
            expr = " + ".join(terms).replace("+ -", "- ") if terms else L(0)
            S.append(f"    const {T} {op.dst}_{i} = {expr};")
    for i in range(m):
        adj = " + ".join(f"d[{n + 1 + m * m + i * m + j}] * u_{j}" for j in range(m))
        S.append(f"    wext[{i}] = ({adj} - d[{n + 1 + 2 * m * m + i}]) / d[{n}];")
    for i in range(n_ref):
        S.append(f"    dref[{i}] = dc_{i};")
    if not n_ref:
        S.append("    (void)dref;")
    fin = [f"wext[{i}]" for i in range(m)] + [f"dref[{i}]" for i in range(n_ref)]
    S.append("    if (!(" + " && ".join(f"{up}_FINITE({v})" for v in fin) + "))")
    S.append("        return 4;")
    used = "\n".join(S)
    for op in desc.ops:  # (-Wunused-variable: a vector the commands do not read)
        if not op.observe:
            for i in range(op.size):
                if not re.search(rf"\b{op.dst}_{i}\b", used.split(f"const {T} {op.dst}_{i} =", 1)[1]):
                    S.append(f"    (void){op.dst}_{i};")
    S += ["    return 0;", "}", ""]

    cparam = f"const {T} c[{up}_NC]" if nc else f"const {T} *c"
    # init
    S += [f"int {name}_init(const {T} x0[{up}_NX], {carr})", "{", "    int i;"]
    S += [f"    for (i = 0; i < {up}_NX; ++i)", f"        if (!{up}_FINITE(x0[i]))", "            return 4;"]
    if not nc:
        S += ["    (void)c;"]
    else:
        S += [f"    {T} cn[{nc}];"]
        S += [f"    cn[{k}] = {L(v)};" for k, v in enumerate(cs)]
        xd0 = getattr(controller, "xi_d0", "measured")
        if n_ref and isinstance(xd0, str):
            S += [f"    {T} xe[{n}], d[{nd}];", f"    for (i = 0; i < {up}_NX; ++i)", "        xe[i] = x0[i];"]
            S += [f"    xe[{n0 + k}] = cn[{k}];" for k in range(n_prol)]
            S.append(f"    {name}_design(xe, d);")
            S += [f"    cn[{n_prol + i}] = d[{int(j)}];" for i, j in enumerate(xi_abs)]
        else:
            if n_ref:
                S += [f"    cn[{n_prol + i}] = {L(v)};" for i, v in enumerate(np.asarray(xd0, dtype=float))]
        S += [f"    for (i = 0; i < {nc}; ++i)", f"        if (!{up}_FINITE(cn[i]))",
              "            return 4;  /* c untouched */"]  # fmt: skip
        S += [f"    for (i = 0; i < {nc}; ++i)", "        c[i] = cn[i];"]
    S += ["    return 0;", "}", ""]
    # output
    S += [
        f"int {name}_output({T} t, const {T} x[{up}_NX], {cparam}, {T} w[{up}_NW])",
        "{",
        f"    {T} wext[{m}], dref[{max(n_ref, 1)}], wt[{m}];",
        "    int j;",
        f"    const int code = {name}_law(t, x, c, wext, dref);",
        "    if (code)",
        "        return code;",
    ]
    for j in range(m):
        S.append(f"    wt[{j}] = " + (f"c[{src[j] - n0}];" if src[j] >= 0 else f"wext[{j}];"))
    if transform is not None:
        S.append(f"    {T} wm[{nw}];")
        S.append(f"    {name}_transform(x, wt, wm);")
        S.append(f"    for (j = 0; j < {nw}; ++j)")
        S.append("        w[j] = wm[j];")
    else:
        S.append(f"    for (j = 0; j < {nw}; ++j)")
        S.append("        w[j] = wt[j];")
    S += ["    return 0;", "}", ""]
    # derivative
    dcarr = f"{T} dc[{up}_NC]" if nc else f"{T} *dc"
    S += [
        f"int {name}_derivative({T} t, const {T} x[{up}_NX], {cparam}, {dcarr})",
        "{",
        f"    {T} wext[{m}], dref[{max(n_ref, 1)}];",
        f"    const int code = {name}_law(t, x, c, wext, dref);",
        "    if (code)",
        "        return code;",
    ]
    for j in range(m):
        if src[j] >= 0:
            for k in range(src[j], ends[j]):
                S.append(f"    dc[{k - n0}] = c[{k + 1 - n0}];")
            S.append(f"    dc[{ends[j] - n0}] = wext[{j}];")
    for i in range(n_ref):
        S.append(f"    dc[{n_prol + i}] = dref[{i}];")
    if not nc:
        S.append("    (void)dc;")
    S += ["    return 0;", "}", ""]
    # step: w at t, c advanced to t + dt by classical Runge-Kutta 4 with the measurement x held
    S += [
        "/* a fixed-rate tick: w at t; c advanced to t + dt (classical Runge-Kutta 4, x held over the tick).",
        "   On a nonzero return neither w nor c is changed. */",
        f"int {name}_step({T} t, {T} dt, const {T} x[{up}_NX], {carr}, {T} w[{up}_NW])",
        "{",
        f"    {T} wt[{nw}];",
        "    int j, code;",
        f"    if (!(dt > {L(0)} && dt - dt == {L(0)}))",
        "        return 3;",
        f"    code = {name}_output(t, x, c, wt);",
        "    if (code)",
        "        return code;",
    ]
    if nc:
        h = f"{L(0.5)} * dt"
        if not hold:  # a tick that ends after TF reads the plan at TF for its later stages (documented)
            S += [f"    {T} th = t + {h}, t1 = t + dt;", f"    if (th > {L(tf)})", f"        th = {L(tf)};",
                  f"    if (t1 > {L(tf)})", f"        t1 = {L(tf)};"]  # fmt: skip
        else:
            S += [f"    const {T} th = t + {h}, t1 = t + dt;"]
        S += [
            f"    {T} k1[{nc}], k2[{nc}], k3[{nc}], k4[{nc}], ct[{nc}];",
            f"    if ((code = {name}_derivative(t, x, c, k1)))",
            "        return code;",
            f"    for (j = 0; j < {nc}; ++j)",
            f"        ct[j] = c[j] + {h} * k1[j];",
            f"    if ((code = {name}_derivative(th, x, ct, k2)))",
            "        return code;",
            f"    for (j = 0; j < {nc}; ++j)",
            f"        ct[j] = c[j] + {h} * k2[j];",
            f"    if ((code = {name}_derivative(th, x, ct, k3)))",
            "        return code;",
            f"    for (j = 0; j < {nc}; ++j)",
            "        ct[j] = c[j] + dt * k3[j];",
            f"    if ((code = {name}_derivative(t1, x, ct, k4)))",
            "        return code;",
            f"    for (j = 0; j < {nc}; ++j) {{",
            f"        ct[j] = c[j] + dt / {L(6)} * (k1[j] + {L(2)} * k2[j] + {L(2)} * k3[j] + k4[j]);",
            f"        if (!{up}_FINITE(ct[j]))",
            "            return 4;",
            "    }",
            f"    for (j = 0; j < {nc}; ++j)",
            "        c[j] = ct[j];",
        ]
    else:
        S.append("    (void)c;")
    S += [f"    for (j = 0; j < {nw}; ++j)", "        w[j] = wt[j];", "    return 0;", "}", ""]
    return CController(
        name=name,
        precision=precision,
        header=header,
        source="\n".join(S),
        state_names=state_names,
        input_names=input_names,
        controller_state_names=cnames,
        units=units,
        kernels=tuple(kernels),
        t0=t0,
        tf=tf,
        hold=hold,
        compensator_start=tuple(float(v) for v in cs),
        architecture=controller.architecture,
        reference_start=(
            None
            if not n_ref
            else (
                xd
                if isinstance(xd := getattr(controller, "xi_d0", "measured"), str)
                else tuple(float(v) for v in np.asarray(xd, dtype=float))
            )
        ),  # fmt: skip
    )
