"""System classes: the user's nonlinear model and linear systems.

:class:`ControlAffineSystem` is the paper's Σ0, eq. (8)::

    ẋ = f(x) + g(x) w,     y = h(x)

written with sympy symbols.  :class:`LinearSystem` holds (A, B, C) of eq. (1)
and converts to and from python-control's ``StateSpace``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import sympy as sp

from ._frozen import FrozenMap, ReadOnlyArrays
from ._safe_expr import parse_expression
from .codegen import CompiledFunction, check_double_range, compile_exprs, out_of_double_range
from .errors import ModelError

__all__ = ["ControlAffineSystem", "LinearSystem", "as_linear_system"]


#: Longest name accepted for a system, a state, an input or a parameter.
_MAX_NAME = 1000


def _check_name(name, what: str, *, in_code: bool = False) -> str:
    """Refuse names that could break generated source, reports or CSV headers.

    Every name is refused when it holds a control or format character (a
    newline, a tab, NUL, U+2028, ...) or is longer than ``_MAX_NAME``; a name
    written into generated code (``in_code``: the system's name, in kernel
    docstrings and comments) may also not hold a double quote or a backslash.
    """
    import unicodedata

    name = str(name)
    if len(name) > _MAX_NAME:
        raise ModelError(f"{what} is {len(name)} characters long ({name[:40]!r}...); use a name of at most {_MAX_NAME}")
    for i, ch in enumerate(name):
        cat = unicodedata.category(ch)
        if cat[0] == "C" or cat in ("Zl", "Zp"):
            raise ModelError(
                f"{what} {name!r} contains the control character U+{ord(ch):04X} at position {i}; names are "
                f"written into generated code, reports and CSV files: use printable characters only"
            )
        if in_code and ch in '"\\':
            raise ModelError(
                f"{what} {name!r} contains {ch!r} at position {i}; the name is written into generated code: "
                f"use letters, digits, spaces and punctuation other than double quotes and backslashes"
            )
    return name


def _as_symbols(items, what: str) -> tuple[sp.Symbol, ...]:
    if isinstance(items, str):
        _check_name(items, what)
        items = sp.symbols(items, seq=True)
    if isinstance(items, sp.Symbol):
        items = [items]
    try:
        items = list(items)
    except TypeError:
        raise ModelError(f"{what} must be a sequence of sympy Symbols, got {type(items).__name__}") from None
    out = []
    for i, s in enumerate(items):
        if isinstance(s, str):
            s = sp.Symbol(_check_name(s, f"{what}[{i}]"))
        if not isinstance(s, sp.Symbol):
            raise ModelError(f"{what}[{i}] = {s!r} is not a sympy Symbol; declare it with sympy.symbols(...)")
        _check_name(s.name, f"{what}[{i}]")
        out.append(s)
    if len(set(out)) != len(out):
        dup = sorted({str(s) for s in out if out.count(s) > 1})
        raise ModelError(f"{what} has repeated symbols: {', '.join(dup)}")
    return tuple(out)


def _free_symbols(items) -> set[sp.Symbol]:
    """Free symbols of the sympy entries of a (nested) list or matrix; strings are skipped."""
    if isinstance(items, sp.Basic):
        return set(items.free_symbols)
    if isinstance(items, (list, tuple)):
        out: set[sp.Symbol] = set()
        for e in items:
            out |= _free_symbols(e)
        return out
    return set()


def _symbol_table(states, inputs, params, *exprs) -> dict[str, sp.Symbol]:
    """The names text entries may use: states, inputs, parameters and the symbols of sympy entries."""
    table: dict[str, sp.Symbol] = {}
    for k in dict(params or {}):
        if isinstance(k, str):
            table.setdefault(k, sp.Symbol(_check_name(k, "params key")))
    for e in exprs:
        for s_ in _free_symbols(e):
            table[s_.name] = s_
    for k in dict(params or {}):
        if isinstance(k, sp.Symbol):
            table[k.name] = k
    for s_ in (*states, *inputs):
        table[s_.name] = s_
    return table


def _sympify_entry(e, where: str, symbols: Mapping[str, sp.Symbol] | None = None) -> sp.Expr:
    if isinstance(e, str):  # text is parsed, never evaluated (sympify would run it through eval)
        return parse_expression(e, symbols or {}, what=where)
    try:
        ex = sp.sympify(e, strict=True)  # strict: no fallback through str() and eval for unknown objects
    except (sp.SympifyError, TypeError) as exc:
        raise ModelError(f"{where} = {e!r} is not a sympy expression ({exc})") from None
    if not isinstance(ex, sp.Expr):
        raise ModelError(f"{where} = {e!r} is not a scalar sympy expression")
    return ex


def _check_real(e: sp.Expr, where: str, real_subs: dict) -> None:
    """Refuse an entry that is complex-valued: it contains ``I`` or is provably non-real for all real states.

    Entries sympy cannot decide (``is_extended_real`` None, as for ``sqrt(x)``)
    are accepted: they may be real on the region the model is used in.
    """
    hint = (
        "hierflat simulates real models in double precision.  Write the entry in real form: "
        "for a cube (or other odd) root of a quantity that may be negative use sympy.real_root(x, 3) "
        "instead of x**(1/3) or sympy.cbrt(x); for exp(I*x) use cos(x) and sin(x) "
        "(expr.rewrite(sympy.cos) or sympy.expand_complex(expr) often does it)"
    )
    if e.has(sp.I):
        raise ModelError(f"{where} = {e} contains the imaginary unit I.  {hint}.")
    if e.xreplace(real_subs).is_extended_real is False:
        raise ModelError(f"{where} = {e} is not real for any real value of the states.  {hint}.")


def _as_column(items, n: int | None, what: str, symbols: Mapping[str, sp.Symbol] | None = None) -> sp.ImmutableMatrix:
    if isinstance(items, sp.MatrixBase):
        if 1 not in items.shape:
            raise ModelError(f"{what} must be a vector, got a {items.shape[0]}x{items.shape[1]} matrix")
        items = list(items)
    elif isinstance(items, (sp.Expr, int, float, str)):
        items = [items]
    items = [_sympify_entry(e, f"{what}[{i}]", symbols) for i, e in enumerate(items)]
    if n is not None and len(items) != n:
        raise ModelError(f"{what} has {len(items)} entries; expected {n} (one per state)")
    return sp.ImmutableMatrix(len(items), 1, items)


def _as_matrix(items, n: int, m: int, what: str, symbols: Mapping[str, sp.Symbol] | None = None) -> sp.ImmutableMatrix:
    if isinstance(items, sp.MatrixBase):
        mat = items
    else:
        rows = list(items)
        if m == 1 and rows and not isinstance(rows[0], (list, tuple, sp.MatrixBase)):
            rows = [[r] for r in rows]
        # convert entries before sp.Matrix, which would sympify (eval) text entries itself
        rows = [
            [_sympify_entry(e, f"{what}[{i}, {j}]", symbols) for j, e in enumerate(r)]
            if isinstance(r, (list, tuple))
            else r
            for i, r in enumerate(rows)
        ]
        try:
            mat = sp.Matrix(rows)
        except Exception as exc:  # sympy raises several types for ragged input
            raise ModelError(f"{what} must be an n x m nested list or sympy Matrix ({exc})") from None
    if mat.shape != (n, m):
        raise ModelError(
            f"{what} has shape {mat.shape[0]}x{mat.shape[1]}; expected {n}x{m} "
            f"(one row per state, one column per input)"
        )
    entries = [_sympify_entry(mat[i, j], f"{what}[{i}, {j}]", symbols) for i in range(n) for j in range(m)]
    return sp.ImmutableMatrix(n, m, entries)


@dataclass(frozen=True, eq=False)
class ControlAffineSystem:
    """A control-affine nonlinear system, the paper's Σ0 (eq. 8).

    ``ẋ = f(x) + g(x) w``, ``y = h(x)``, with every expression in sympy.

    Parameters
    ----------
    states : sequence of sympy.Symbol (or names)
        State variables x, in order.
    inputs : sequence of sympy.Symbol (or names)
        Input variables w, in order.  They must not appear in ``f`` or ``g``.
    f : sequence of expressions, length n
        Drift vector field.
    g : n x m matrix of expressions
        Input vector fields, one column per input (a length-n vector if m = 1).
    outputs : sequence of expressions
        Outputs h(x) (the candidate flat outputs).
    params : mapping of Symbol (or name) to float, optional
        Numeric values of the constant parameters used in the expressions.
        Expressions keep the parameter symbols; values are substituted when
        compiling.
    name : str
        A name for messages and reports.
    output_names : sequence of str, optional
        Defaults to the output expression when it is a symbol, else ``y{i}``.
    units : mapping of name to str, optional
        Units of states, inputs and outputs by name (``{"x": "m", "theta": "rad", "v": "m/s"}``), for plots
        and messages; they do not change what the model computes (nor its fingerprint).

    Examples
    --------
    >>> import sympy as sp
    >>> th, om, u = sp.symbols("theta omega u")
    >>> pend = ControlAffineSystem(
    ...     states=[th, om], inputs=[u], f=[om, -sp.sin(th)], g=[0, 1], outputs=[th])
    >>> pend.n, pend.m
    (2, 1)
    """

    states: tuple[sp.Symbol, ...]
    inputs: tuple[sp.Symbol, ...]
    f: sp.ImmutableMatrix
    g: sp.ImmutableMatrix
    outputs: sp.ImmutableMatrix
    params: Mapping[sp.Symbol, float] = field(default_factory=dict)
    name: str = "system"
    output_names: tuple[str, ...] | None = None
    units: Mapping[str, str] | None = None

    def __post_init__(self):
        set_ = object.__setattr__
        states = _as_symbols(self.states, "states")
        inputs = _as_symbols(self.inputs, "inputs")
        if not states:
            raise ModelError("states is empty; a system needs at least one state")
        if not inputs:
            raise ModelError("inputs is empty; a control system needs at least one input")
        n, m = len(states), len(inputs)
        table = _symbol_table(states, inputs, self.params, self.f, self.g, self.outputs)
        f = _as_column(self.f, n, "f", table)
        g = _as_matrix(self.g, n, m, "g", table)
        h = _as_column(self.outputs, None, "outputs", table)
        # a parameter given by name refers to the symbol of that name in the
        # expressions, whatever its assumptions (real=True, positive=True, ...)
        by_name = {str(s_): s_ for mat in (f, g, h) for s_ in mat.free_symbols}
        params = {}
        for k, v in dict(self.params or {}).items():
            sym = by_name.get(k, sp.Symbol(_check_name(k, "params key"))) if isinstance(k, str) else k
            if not isinstance(sym, sp.Symbol):
                raise ModelError(f"params key {k!r} is not a sympy Symbol or a name")
            try:
                val = float(v)
            except OverflowError:  # (an integer beyond the double range)
                val = math.inf
            except (TypeError, ValueError):
                raise ModelError(f"params[{sym}] = {v!r} is not a real number") from None
            if not math.isfinite(val):
                text = repr(v) if len(repr(v)) <= 40 else (out_of_double_range(sp.sympify(v)) or repr(v)[:40] + "...")
                raise ModelError(
                    f"params[{sym}] = {text} is not finite (a double holds magnitudes up to about "
                    f"{sys.float_info.max:.2g}): give a finite value, or rescale the model (other units)"
                )
            params[sym] = val
        clash = (set(states) & set(inputs)) | ((set(states) | set(inputs)) & set(params))
        if clash:
            raise ModelError(
                "symbols declared twice (as state, input or parameter): " + ", ".join(sorted(str(s) for s in clash))
            )
        allowed = set(states) | set(params)
        inputs_set = set(inputs)
        # states as real symbols and parameters as their values: what the numeric code sees
        real_subs = {x: sp.Dummy(str(x), real=True) for x in states} | {k: sp.Float(v) for k, v in params.items()}
        for label, mat in (("f", f), ("g", g), ("outputs", h)):
            rows, cols = mat.shape
            for i in range(rows):
                for j in range(cols):
                    e = mat[i, j]
                    where = f"{label}[{i}]" if cols == 1 else f"{label}[{i}, {j}]"
                    syms = e.free_symbols
                    bad_in = syms & inputs_set
                    if bad_in:
                        names = ", ".join(sorted(str(s) for s in bad_in))
                        raise ModelError(
                            f"{where} = {e} contains input(s) {names}: inputs must enter affinely, "
                            f"through g only.  Move the term to g, or build the system with "
                            f"ControlAffineSystem.from_equations(states, inputs, rhs, outputs), "
                            f"which splits rhs = f + g w for you."
                        )
                    unknown = syms - allowed
                    if unknown:
                        names = ", ".join(sorted(str(s) for s in unknown))
                        raise ModelError(
                            f"{where} = {e} depends on undeclared symbol(s) {names}; "
                            f"declare them as states or give their values in params={{...}}"
                        )
                    if e.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
                        raise ModelError(f"{where} = {e} is not finite")
                    check_double_range(e, where)
                    _check_real(e, where, real_subs)
        if self.output_names is None:
            onames = tuple(str(e) if isinstance(e, sp.Symbol) else f"y{i}" for i, e in enumerate(h))
        else:
            onames = tuple(_check_name(s, f"output_names[{i}]") for i, s in enumerate(self.output_names))
            if len(onames) != h.shape[0]:
                raise ModelError(f"output_names has {len(onames)} names for {h.shape[0]} outputs")
        set_(self, "states", states)
        set_(self, "inputs", inputs)
        set_(self, "f", f)
        set_(self, "g", g)
        set_(self, "outputs", h)
        set_(self, "params", FrozenMap(params))
        set_(self, "output_names", onames)
        set_(self, "name", _check_name(self.name, "name", in_code=True))
        known = {str(x) for x in (*states, *inputs)} | set(onames)
        units = {}
        for k, v in dict(self.units or {}).items():
            if str(k) not in known:
                raise ModelError(
                    f"units names {k!r}, which is not a state, input or output of {self.name}; the names are "
                    f"{sorted(known)}"
                )
            if not isinstance(v, str) or not v.strip():
                raise ModelError(f"units[{k!r}] = {v!r}: a unit is a non-empty text such as 'm', 'rad' or 'm/s'")
            units[str(k)] = v.strip()
        set_(self, "units", FrozenMap(units))

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_equations(
        cls,
        states,
        inputs,
        rhs,
        outputs,
        *,
        params: Mapping | None = None,
        name: str = "system",
        output_names: Sequence[str] | None = None,
    ) -> ControlAffineSystem:
        """Build a system from ``ẋ = F(x, w)``, splitting ``F = f(x) + g(x) w``.

        Raises :class:`~hierflat.errors.ModelError` naming the entry of ``rhs``
        in which an input does not enter affinely.

        Examples
        --------
        >>> import sympy as sp
        >>> x, v, u = sp.symbols("x v u")
        >>> s = ControlAffineSystem.from_equations([x, v], [u], [v, -x + u], [x])
        >>> list(s.g)
        [0, 1]
        """
        st = _as_symbols(states, "states")
        ins = _as_symbols(inputs, "inputs")
        F = _as_column(rhs, len(st), "rhs", _symbol_table(st, ins, params, rhs, outputs))
        f_list, g_rows = [], []
        zero_in = {w: 0 for w in ins}
        for i, e in enumerate(F):
            row = []
            for w in ins:
                gij = sp.diff(e, w)
                if gij.free_symbols & set(ins):
                    raise ModelError(
                        f"rhs[{i}] = {e} is not affine in input {w} "
                        f"(d/d{w} = {gij} still depends on inputs); the method needs a "
                        f"control-affine model: prolong the input or rewrite the model"
                    )
                row.append(gij)
            f_list.append(sp.expand(e).xreplace(zero_in) if e.has(*ins) else e)
            g_rows.append(row)
        return cls(
            states=st,
            inputs=ins,
            f=f_list,
            g=g_rows,
            outputs=outputs,
            params=params or {},
            name=name,
            output_names=output_names,
        )

    def with_params(self, **values: float) -> ControlAffineSystem:
        """A copy with some parameter values replaced (by name)."""
        by_name = {str(k): k for k in self.params}
        new = dict(self.params)
        for key, val in values.items():
            if key not in by_name:
                known = ", ".join(sorted(by_name)) or "none"
                raise ModelError(f"{self.name} has no parameter {key!r}; its parameters are: {known}")
            new[by_name[key]] = val
        return ControlAffineSystem(
            self.states, self.inputs, self.f, self.g, self.outputs, new, self.name, self.output_names
        )

    # ----------------------------------------------------------------- properties
    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of inputs."""
        return len(self.inputs)

    @property
    def p(self) -> int:
        """Number of outputs."""
        return self.outputs.shape[0]

    @cached_property
    def state_names(self) -> tuple[str, ...]:
        """Names of the states, in order."""
        return tuple(str(s) for s in self.states)

    @cached_property
    def input_names(self) -> tuple[str, ...]:
        """Names of the inputs, in order."""
        return tuple(str(s) for s in self.inputs)

    @property
    def rhs(self) -> sp.ImmutableMatrix:
        """The symbolic right-hand side ``f(x) + g(x) w``."""
        return sp.ImmutableMatrix(self.f + self.g * sp.Matrix(self.inputs))

    def unit(self, name: str) -> str | None:
        """The unit of a state, input or output by name, or None when the model does not give one."""
        return self.units.get(str(name))

    @cached_property
    def fingerprint(self) -> str:
        """A hash of what the model computes (names, equations, parameter values).

        Two systems with the same fingerprint generate the same code; compiled
        kernels are cached under it.
        """
        import hashlib

        parts = [
            self.state_names,
            self.input_names,
            self.output_names,
            str(self.rhs),
            str(self.outputs),
            sorted((str(k), repr(v)) for k, v in self.params.items()),
        ]
        return hashlib.sha256(repr(parts).encode()).hexdigest()

    @cached_property
    def dynamics(self) -> CompiledFunction:
        """Compiled ``ẋ = dynamics(x, w)`` (parameters substituted)."""
        return compile_exprs(self.rhs, [self.states, self.inputs], name=f"{self.name}.dynamics", subs=dict(self.params))

    @cached_property
    def output(self) -> CompiledFunction:
        """Compiled ``y = output(x)``."""
        return compile_exprs(self.outputs, [self.states], name=f"{self.name}.output", subs=dict(self.params))

    def __repr__(self) -> str:
        return (
            f"ControlAffineSystem(name={self.name!r}, states={list(self.state_names)}, "
            f"inputs={list(self.input_names)}, outputs={list(self.output_names)})"
        )


def _as_real_matrix(a, what: str, ndim: int = 2) -> np.ndarray:
    try:
        arr = np.array(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a real numeric matrix") from None
    if arr.ndim == 1 and ndim == 2:
        raise ValueError(f"{what} must be 2-D, got shape {arr.shape}; use a nested list or reshape")
    if arr.ndim != ndim:
        raise ValueError(f"{what} must be 2-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite entries")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class LinearSystem(ReadOnlyArrays):
    """A linear system ``ξ̇ = Aξ + Bu, y = Cξ`` (paper eq. 1).

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (p, n) array_like

    Examples
    --------
    >>> sys = LinearSystem.brunovsky([2])
    >>> sys.A.tolist(), sys.B.ravel().tolist(), sys.C.ravel().tolist()
    ([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], [1.0, 0.0])
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray

    def __post_init__(self):
        A = _as_real_matrix(self.A, "A")
        B = _as_real_matrix(self.B, "B")
        C = _as_real_matrix(self.C, "C")
        n = A.shape[0]
        if A.shape != (n, n):
            raise ValueError(f"A must be square, got shape {A.shape}")
        if B.shape[0] != n:
            raise ValueError(f"B has {B.shape[0]} rows; expected {n} (rows of A)")
        if C.shape[1] != n:
            raise ValueError(f"C has {C.shape[1]} columns; expected {n} (columns of A)")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "C", C)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    @classmethod
    def brunovsky(cls, relative_degrees: Sequence[int]) -> LinearSystem:
        """Brunovsky canonical form: one chain of r_i integrators per output (eq. 9)."""
        rs = [int(r) for r in relative_degrees]
        if not rs or any(r < 1 for r in rs):
            raise ValueError(f"relative degrees must be positive integers, got {list(relative_degrees)}")
        n, m = sum(rs), len(rs)
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((m, n))
        k = 0
        for i, r in enumerate(rs):
            for j in range(r - 1):
                A[k + j, k + j + 1] = 1.0
            B[k + r - 1, i] = 1.0
            C[i, k] = 1.0
            k += r
        return cls(A, B, C)

    def to_statespace(self):
        """Convert to a python-control ``StateSpace`` (D = 0)."""
        import control

        return control.ss(self.A, self.B, self.C, np.zeros((self.p, self.m)))

    def __repr__(self) -> str:
        return f"LinearSystem(n={self.n}, m={self.m}, p={self.p})"


def as_linear_system(sys) -> LinearSystem:
    """Accept a :class:`LinearSystem`, a python-control ``StateSpace`` or an ``(A, B, C)`` tuple.

    A python-control system with a nonzero feedthrough D is refused: the
    paper's Σ1 has none.
    """
    if isinstance(sys, LinearSystem):
        return sys
    if hasattr(sys, "A") and hasattr(sys, "B") and hasattr(sys, "C"):
        D = np.asarray(getattr(sys, "D", 0.0), dtype=float)
        if np.any(D != 0):
            raise ValueError("the linear system has a nonzero feedthrough D; hierflat needs y = Cξ (D = 0)")
        if getattr(sys, "dt", 0) not in (0, None):
            raise ValueError("a discrete-time system was given; hierflat needs a continuous-time one (dt = 0)")
        return LinearSystem(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C))
    if isinstance(sys, (tuple, list)) and len(sys) == 3:
        return LinearSystem(*sys)
    raise TypeError(
        f"expected a hierflat.LinearSystem, a python-control StateSpace or an (A, B, C) tuple, got {type(sys).__name__}"
    )
