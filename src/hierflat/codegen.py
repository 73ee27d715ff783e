"""Compile sympy expressions into fast numeric callables, proven against the expressions.

Symbolic work happens once, at construction.  This module turns the resulting
expressions into plain Python functions (common subexpressions shared via
:func:`sympy.cse`) so that nothing symbolic runs in the hot path:

* a *scalar* kernel that unpacks one state into Python floats and uses the
  :mod:`math` module (a few microseconds per call for the quadrotor),
* a *batch* kernel that uses NumPy on arrays of shape ``(..., n)`` and
  broadcasts over the leading axes, and
* the source of a buffer kernel (:func:`kernel_source`) that
  :mod:`hierflat.engine` compiles with numba.

The generated source is kept on the returned object (``.source``) so it can be
read, tested, or handed to a compiler later.

Every piece of generated code is checked when it is built: each code path is
evaluated at a few pseudo-random points and compared with a 30-digit
evaluation of the sympy expressions themselves (not of the printed code), and a
disagreement raises :class:`~hierflat.errors.CodegenMismatchError` naming the
function, the entry and the printed code (see :func:`check_compiled`).  The
record of that check is kept on the function (:attr:`CompiledFunction.check`).
"""

from __future__ import annotations

import functools
import hashlib
import keyword
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import mpmath
import numpy as np
import scipy.constants
import scipy.special
import sympy as sp
from sympy.core.function import AppliedUndef
from sympy.printing.codeprinter import PrintMethodNotImplementedError
from sympy.printing.numpy import SciPyPrinter
from sympy.printing.pycode import PythonCodePrinter

from ._provenance import import_digest
from .errors import CodegenMismatchError, ModelError

#: The digest of this file as imported (part of the kernel cache's key: :mod:`hierflat._provenance`).
SOURCE_DIGEST = import_digest(__file__)

__all__ = ["CodeCheck", "CompiledFunction", "check_compiled", "compile_exprs", "kernel_source"]

# ---------------------------------------------------------------------------- check constants
#: |code - reference| <= CHECK_TOL * (1 + |reference|) passes.  Double precision
#: rounds each operation to 1.1e-16 (relative); a few hundred operations at the
#: moderate check points accumulate well under 1e-12, so 1e-9 leaves three
#: orders of magnitude for cancellation in intermediate sums, while any
#: printing error (lost parentheses, a wrong power, integer division, a dropped
#: factor) changes a value by a relative O(1) at a generic point.  The absolute
#: part covers entries whose value is (near) zero, such as residuals.
CHECK_TOL = 1e-9
#: Number of check points per compiled function.
CHECK_POINTS = 3
#: Bounded number of draws to find points where the model is real and finite.
_MAX_DRAWS = 40
#: After this many draws, coordinates are drawn positive (domains such as sqrt(x), log(x)).
_POSITIVE_AFTER = 12
#: Digits of the reference evaluation.
_REF_DIGITS = 30
#: Telling an ill-conditioned point from a bug (Monte Carlo arithmetic): where
#: the code disagrees with the model, the model is evaluated again with every
#: intermediate result multiplied by (1 + u * 1e-14), u uniform in [-1, 1] --
#: about 100 times the rounding of one double operation.  If that moves the
#: value by more than a tenth of the tolerance, rounding in double precision
#: can legitimately reach the tolerance there (sin(x + 1e20), tan near a pole,
#: cancellation of large terms), and the point is re-drawn instead of reported.
#: A printing error at a point whose evaluation condition number is below
#: about 1e4 is always reported.
_MC_NOISE = 1e-14
_ILL_CONDITIONED = 0.1 * CHECK_TOL
#: Magnitudes of reference values (final and intermediate) double precision
#: represents without overflow or loss to underflow; points outside are re-drawn.
_MAX_MAGNITUDE = 1e300
_MIN_MAGNITUDE = 1e-300
#: Integers beyond this (and rationals with such a numerator or denominator) are
#: printed as float literals: numba cannot type larger integer literals, and
#: Python converts them to the same (correctly rounded) double anyway.
_MAX_INT_LITERAL = 2**53


def _int_literal(p: int) -> str | None:
    if abs(p) <= _MAX_INT_LITERAL:
        return None
    try:
        return repr(float(p))
    except OverflowError:  # beyond the double range: keep it exact, Python raises where it is used
        return None


class _LiteralsMixin:
    """Float literals that round-trip exactly, and large integers as floats."""

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Integer(self, expr):
        return _int_literal(int(expr.p)) or super()._print_Integer(expr)

    def _print_Rational(self, expr):
        if abs(expr.p) > _MAX_INT_LITERAL or expr.q > _MAX_INT_LITERAL:
            return repr(float(expr))
        return super()._print_Rational(expr)


def _product(printer, base, k: int) -> str:
    """``base**k`` as a product for a small k, wrapped in parentheses: it replaces one operand of ``**``,
    which binds tighter than ``/`` (``3/p**2`` must not become ``3/p*p``)."""
    b = printer.parenthesize(base, 100)
    return "(" + "*".join([b] * k) + ")"


class _MathPrinter(_LiteralsMixin, PythonCodePrinter):
    """Python printer using :mod:`math`, with integer powers written as products."""

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < int(exp) <= 4:
            return _product(self, base, int(exp))
        if exp.is_Integer and int(exp) < 0:
            # 1/(p**k), not p**-k: numba's integer power raises ZeroDivisionError at p = 0 whatever the
            # error model, where a division gives inf (and the run reports the pole instead of crashing)
            return (
                f"(1.0/{self._print(sp.Pow(base, -exp, evaluate=False))})"
                if int(exp) < -1
                else (f"(1.0/{self.parenthesize(base, 100)})")
            )
        return super()._print_Pow(expr, rational=rational)

    def _print_factorial(self, expr):
        # math.factorial takes integers only (and numba lacks it); x! = gamma(x + 1) for real x.
        return f"math.gamma({self._print(expr.args[0] + 1)})"


class _NumPyPrinter(_LiteralsMixin, SciPyPrinter):
    """Batch printer: NumPy, with special functions (erf, gamma, ...) vectorized through :mod:`scipy.special`.

    NumPy's own printer falls back to :mod:`math` for special functions,
    which accepts only scalars; scipy's ufuncs broadcast like the rest.
    """

    def _print_factorial(self, expr):
        return f"scipy.special.gamma({self._print(expr.args[0] + 1)})"


#: The :mod:`math` names numba compiles (nopython mode).  The scalar printer
#: emits only these; :func:`kernel_source` refuses anything else by name.
_NUMBA_MATH = frozenset(
    "acos acosh asin asinh atan atan2 atanh ceil copysign cos cosh degrees e erf erfc exp expm1 fabs floor "
    "fmod gamma hypot inf isfinite isinf isnan lgamma log log10 log1p log2 nan pi pow radians sin sinh sqrt "
    "tan tanh trunc".split()
)


def _unsupported(exprs, printers) -> list[str]:
    """Names of the function classes in ``exprs`` that one of ``printers`` cannot print."""
    bad: list[str] = []
    seen: set = set()  # function classes already tried (each is named once)
    for e in exprs:
        for sub in sp.preorder_traversal(e):
            if not isinstance(sub, sp.Function) or sub.func in seen:
                continue
            seen.add(sub.func)
            for printer in printers:
                try:
                    printer.doprint(sub)
                except PrintMethodNotImplementedError:
                    label = sub.func.__name__
                    if isinstance(sub, AppliedUndef):
                        label = f"the undefined function {label} (give it an explicit formula)"
                    bad.append(label)
                    break
    return bad


def _refuse_unsupported(name: str, flat, printers, paths: str) -> None:
    """Raise :class:`ModelError` naming the functions in ``flat`` that the ``printers`` cannot print."""
    bad = _unsupported(flat, printers)
    if not bad:
        return
    raise ModelError(
        f"{name}: the model uses {', '.join(bad)}, which hierflat cannot compile to {paths} code (no "
        f"double-precision implementation in math/numba and numpy/scipy).  Supported are the elementary "
        f"functions, their inverses, erf, erfc, gamma, loggamma, factorial, Heaviside, floor, ceiling, Mod, "
        f"Abs, sign, Min, Max and Piecewise; rewrite the model with these (for example a series or a "
        "piecewise approximation)."
    )


def _doprint_all(name: str, flat, replacements, reduced, printer, paths: str):
    """Print the CSE ``replacements`` and ``reduced`` entries, refusing unsupported functions by name."""
    try:
        return [(str(s), printer.doprint(e)) for s, e in replacements], [printer.doprint(e) for e in reduced]
    except PrintMethodNotImplementedError:
        _refuse_unsupported(name, flat, [printer], paths)
        raise  # not a function we can name (a printer gap elsewhere): sympy's own message


def _arg_dummies(groups: Sequence[Sequence[sp.Symbol]]) -> list[list[sp.Symbol]]:
    return [[sp.Symbol(f"_a{g}_{i}") for i in range(len(grp))] for g, grp in enumerate(groups)]


def _safe_label(name: str) -> str:
    """``name`` for a file name label: printable, one line, bounded length."""
    text = "".join(ch if ch.isprintable() else "?" for ch in str(name))
    return text[:80]


# ---------------------------------------------------------------------------- check record
@dataclass(frozen=True)
class CodeCheck:
    """Record of the check of generated code against the expressions it came from.

    Attributes
    ----------
    function : str
        Name of the compiled function.
    paths : tuple of str
        The code paths compared (``"scalar"``, ``"batch"``, ``"kernel"``).
    points : tuple
        The check points: ``points[k][g]`` is the tuple of values of argument
        group ``g`` at point ``k``.  Empty when no point was found where the
        model is real and finite; then nothing was checked (``checked`` is False).
    reference : tuple
        ``reference[k]`` is the flattened value of the expressions at point
        ``k`` (30-digit evaluation, rounded to double).
    max_error : float
        Largest ``|code - reference| / (1 + |reference|)`` over paths, points
        and entries.
    tolerance : float
        The bound ``max_error`` had to stay below (:data:`CHECK_TOL`).
    rejected : int
        Draws rejected because the model was complex, infinite or undefined
        there, or the code could not evaluate it in double precision.
    against : str
        ``"expressions"`` (compared with a fresh high-precision evaluation of
        the sympy expressions) or ``"recorded"`` (compared with the reference
        values recorded when the function was built, as after unpickling).
    unchecked_entries : tuple of int
        Entries compared at no point: where an entry is so ill-conditioned at
        a point that double rounding may reach the tolerance, it is left out
        there (its ``reference`` is nan) and the other entries are still
        compared.
    """

    function: str
    paths: tuple[str, ...]
    points: tuple[tuple[tuple[float, ...], ...], ...]
    reference: tuple[tuple[float, ...], ...]
    max_error: float
    tolerance: float
    rejected: int
    against: str
    unchecked_entries: tuple[int, ...] = ()

    @property
    def checked(self) -> bool:
        """True when the code was compared with the model, for one entry or more at one point or more."""
        return any(not math.isnan(v) for ref in self.reference for v in ref)

    def __str__(self) -> str:
        if not self.checked:
            why = (
                f"every entry is ill-conditioned at the {len(self.points)} point(s) found"
                if self.points
                else f"no point found in {self.rejected} draws where the model is real and finite"
            )
            return f"{self.function}: generated code NOT checked: {why}"
        left = (
            f"; entries {list(self.unchecked_entries)} NOT checked (ill-conditioned)" if self.unchecked_entries else ""
        )
        return (
            f"{self.function}: {'/'.join(self.paths)} code equals the model at {len(self.points)} point(s) "
            f"(max error {self.max_error:.1e} <= {self.tolerance:.0e}, against {self.against}){left}"
        )


# ---------------------------------------------------------------------------- compiled function
@dataclass(frozen=True, eq=False)
class CompiledFunction:
    """A numeric function generated from sympy expressions.

    Call it with one array per argument group.  One-dimensional arguments use
    the scalar kernel and return an array of ``shape``; arguments with leading
    batch axes, ``(..., n_k)``, use the NumPy kernel and return
    ``(..., *shape)``.

    It pickles: the kernels are rebuilt from their source texts and re-checked
    against the reference values recorded when the function was built (the
    sympy expressions themselves are not stored).  As with any pickle, loading
    one runs code: load only pickles you trust.

    Attributes
    ----------
    name : str
        Name used in error messages and in the generated source.
    shape : tuple of int
        Shape of one output.
    arg_sizes : tuple of int
        Length of each argument vector.
    source : str
        The generated Python source of the scalar kernel.
    batch_source : str
        The generated Python source of the batch kernel.
    check : CodeCheck
        The check of both kernels against the expressions, made when the
        function was built.
    """

    name: str
    shape: tuple[int, ...]
    arg_sizes: tuple[int, ...]
    source: str
    batch_source: str
    check: CodeCheck = field(repr=False)
    _scalar: object = field(repr=False)
    _batch: object = field(repr=False)

    def __call__(self, *args):
        if len(args) != len(self.arg_sizes):
            raise TypeError(
                f"{self.name}() takes {len(self.arg_sizes)} argument(s) of sizes {self.arg_sizes}, got {len(args)}"
            )
        arrs = []
        batch = False
        for k, (a, size) in enumerate(zip(args, self.arg_sizes)):
            a = np.asarray(a, dtype=float)
            if a.ndim == 0 or a.shape[-1] != size:
                raise ValueError(
                    f"{self.name}(): argument {k} must have length {size} (last axis), got shape {a.shape}"
                )
            batch = batch or a.ndim > 1
            arrs.append(a)
        if batch:
            return self._batch(*arrs)
        return self._scalar(*arrs)

    @property
    def scalar_kernel(self):
        """The raw scalar kernel: no argument checks, 1-d float arrays only."""
        return self._scalar

    @property
    def checked_points(self) -> int:
        """Number of points at which the generated code was compared with the model."""
        return len(self.check.points)

    def verify(self) -> CodeCheck:
        """Re-run both kernels at the recorded check points against the recorded model values.

        Returns
        -------
        CodeCheck
            With ``against="recorded"``.

        Raises
        ------
        CodegenMismatchError
            If a kernel no longer gives the recorded values.
        """
        return _check_recorded(self)

    def __reduce__(self):
        return (
            _rebuild,
            (self.name, self.shape, self.arg_sizes, self.source, self.batch_source, self.check),
        )


def _load_kernels(name: str, scalar_src: str, batch_src: str):
    label = _safe_label(name)
    ns_s = {"math": math, "numpy": np, "_np": np, "functools": functools, "inf": math.inf, "nan": math.nan}
    # Max/Min print as functools.reduce; special functions as scipy.special ufuncs.
    ns_b = {"math": math, "numpy": np, "_np": np, "functools": functools, "scipy": scipy}
    exec(compile(scalar_src, f"<hierflat:{label}>", "exec"), ns_s)
    exec(compile(batch_src, f"<hierflat:{label}:batch>", "exec"), ns_b)
    return ns_s["_kernel"], ns_b["_kernel"]


def _rebuild(name, shape, arg_sizes, source, batch_source, check) -> CompiledFunction:
    """Unpickle a :class:`CompiledFunction`: exec its sources, then re-check them against the recorded values."""
    scalar, batch = _load_kernels(name, source, batch_source)
    fn = CompiledFunction(
        name=name,
        shape=tuple(shape),
        arg_sizes=tuple(arg_sizes),
        source=source,
        batch_source=batch_source,
        check=check,
        _scalar=scalar,
        _batch=batch,
    )
    _check_recorded(fn)
    return fn


def compile_exprs(
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    name: str = "f",
    subs: dict | None = None,
) -> CompiledFunction:
    """Compile a sympy expression, vector or matrix into a :class:`CompiledFunction`.

    Both kernels are checked against a 30-digit evaluation of the expressions
    at :data:`CHECK_POINTS` pseudo-random points before they are returned (see
    :func:`check_compiled`).

    Parameters
    ----------
    exprs : sympy expression, Matrix, or sequence of expressions
        What to compute.  The output shape follows the input (a Matrix keeps
        its shape; a flat sequence gives a vector; a scalar gives shape ``()``).
    arg_groups : sequence of sequences of sympy.Symbol
        The arguments of the generated function, one vector per group, for
        example ``[states]`` or ``[states, inputs]``.
    name : str
        Name for messages; it is embedded in the generated code only as an
        escaped string literal.
    subs : dict, optional
        Substitutions applied before compiling (numeric parameter values).

    Returns
    -------
    CompiledFunction

    Raises
    ------
    CodegenMismatchError
        If the generated code disagrees with the expressions (a bug in this
        module; please report it with the model).
    ModelError
        If the expressions use a function that has no implementation in
        one of the code paths (for example ``LambertW`` or ``besselj``); the
        message names it.

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> fn = compile_exprs([sp.sin(x) * y, x + y], [[x, y]])
    >>> fn([0.0, 2.0]).tolist()
    [0.0, 2.0]
    >>> fn.checked_points
    3
    """
    name = str(name)
    shape, dummies, replacements, reduced, flat = _prepare(exprs, arg_groups, subs, name)
    sizes = tuple(len(g) for g in arg_groups)
    argnames = [f"_x{g}" for g in range(len(arg_groups))]

    mp, npp = _MathPrinter(), _NumPyPrinter()
    # Refuse, by name, a function either path cannot print: both paths must compute the same model.
    _refuse_unsupported(name, flat, [mp, npp], "scalar (math) and batch (numpy/scipy)")
    rep_s, ent_s = _doprint_all(name, flat, replacements, reduced, mp, "scalar (math)")
    rep_b, ent_b = _doprint_all(name, flat, replacements, reduced, npp, "batch (numpy/scipy)")
    scalar_src = _emit(name, argnames, dummies, rep_s, ent_s, shape, batch=False)
    batch_src = _emit(name, argnames, dummies, rep_b, ent_b, shape, batch=True)
    scalar, batch = _load_kernels(name, scalar_src, batch_src)
    check = _check_model(
        name,
        flat,
        dummies,
        shape,
        point_paths={"scalar": _scalar_path(scalar)},
        batch_paths={"batch": _batch_path(batch, sizes)},
        entry_code={"scalar": ent_s, "batch": ent_b},
        seed_text=scalar_src,
        arg_groups=arg_groups,
    )
    return CompiledFunction(
        name=name,
        shape=shape,
        arg_sizes=sizes,
        source=scalar_src,
        batch_source=batch_src,
        check=check,
        _scalar=scalar,
        _batch=batch,
    )


def _flatten(exprs, arg_groups, subs, name: str = "kernel"):
    """Shape, argument dummies and the flat expressions (parameters substituted, arguments replaced)."""
    if isinstance(exprs, sp.MatrixBase):
        shape = tuple(int(s) for s in exprs.shape)
        flat = list(exprs)
    elif isinstance(exprs, (list, tuple)):
        shape = (len(exprs),)
        flat = [sp.sympify(e) for e in exprs]
    else:
        shape = ()
        flat = [sp.sympify(exprs)]
    if len(shape) == 2 and shape[1] == 1 and not isinstance(exprs, (list, tuple)):
        shape = (shape[0],)
    dummies = _arg_dummies(arg_groups)
    repl = {s: d for grp, dgrp in zip(arg_groups, dummies) for s, d in zip(grp, dgrp)}
    subs = {k: sp.sympify(v) for k, v in (subs or {}).items()}  # (a bare parameter becomes a sympy number, not a float)
    flat = [sp.sympify(e).xreplace(subs) for e in flat]
    _check_constants(flat, name)
    flat = [_plain_logic(e.xreplace(repl)) for e in flat]
    return shape, dummies, flat


def _check_constants(flat, name: str) -> None:
    """Refuse what double-precision code cannot hold: a complex constant, or a number beyond the double range.

    (The kernel would print ``1j`` or ``inf`` where numba fails to compile, the C build returns NaN, or an
    integer literal numba cannot type.)
    """
    for i, e in enumerate(flat):
        if not isinstance(e, sp.Basic):
            continue
        if e.has(sp.I, sp.zoo):
            raise ModelError(
                f"{name}: entry {i} = {e} is complex (it contains the imaginary unit I, from a square root or "
                f"logarithm of a negative number, say); hierflat computes real models in double precision: write "
                f"it in real form (for exp(I*x), cos(x) and sin(x))"
            )
        check_double_range(e, f"{name}: entry {i}")


def check_double_range(e, where: str) -> None:
    """Refuse (ModelError) an expression with a number a double cannot hold; ``where`` names it in the message."""
    num = out_of_double_range(e)
    if num is not None:
        raise ModelError(
            f"{where} has the constant {num}, beyond the range of double precision (about "
            f"{sys.float_info.max:.2g}): rescale the model (other units) so that its numbers are representable"
        )


def out_of_double_range(e) -> str | None:
    """The first number in ``e`` that a double cannot hold (its magnitude above about 1.8e308), as short text;
    None if there is none.

    Examples
    --------
    >>> x = sp.Symbol("x")
    >>> out_of_double_range(sp.Float("1e400") * x), out_of_double_range(1e300 * x)
    ('1.00e+400', None)
    """
    for num in sp.sympify(e).atoms(sp.Float, sp.Rational):
        try:
            finite = math.isfinite(float(num))
        except OverflowError:  # (an integer beyond the double range)
            finite = False
        if not finite:
            return sp.sstr(num.evalf(3))
    return None


_COMPOUND_LOGIC = (sp.ITE, sp.Xor, sp.Implies, sp.Equivalent)


def _plain_logic(expr):
    """``expr`` with the conditions its printers do not write (ITE, Xor, Implies, Equivalent: sympy makes an ITE
    of nested Piecewise by itself) rewritten with And, Or and Not."""
    if not isinstance(expr, sp.Basic) or not expr.has(*_COMPOUND_LOGIC):
        return expr
    return expr.replace(lambda e: isinstance(e, _COMPOUND_LOGIC), lambda e: e.to_nnf())


def _prepare(exprs, arg_groups, subs, name):
    """Shape, argument dummies, the CSE of ``exprs`` (parameters substituted) and the flat expressions."""
    shape, dummies, flat = _flatten(exprs, arg_groups, subs, name)
    allowed = {d for dgrp in dummies for d in dgrp}
    for i, e in enumerate(flat):
        extra = e.free_symbols - allowed
        if extra:
            names = ", ".join(sorted(str(s) for s in extra))
            raise ValueError(
                f"{name}: entry {i} depends on symbols that are neither arguments nor given numeric values: {names}"
            )
    replacements, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_c"), optimizations="basic")
    replacements, reduced = _name_power_bases(replacements, reduced)
    return shape, dummies, replacements, reduced, flat


def _is_product_power(e) -> bool:
    """Whether the printers write ``e`` as a product of copies of its base (``b**2`` as ``b*b``)."""
    return e.is_Pow and e.exp.is_Integer and 2 <= abs(int(e.exp)) <= 4


def _is_nested_power(e) -> bool:
    """A product power whose base holds another one: its text would hold copies of copies."""
    return _is_product_power(e) and not e.base.is_Atom and any(map(_is_product_power, sp.preorder_traversal(e.base)))


def _name_power_bases(replacements, reduced):
    """The CSE with the base of every nested power printed as a product given its own local (``_p0 = sin(x)**2 + x``).

    A product repeats its base's text, so nested powers (``((sin(x)**2 + x)**2 + x)**2``) would grow the
    code exponentially: twelve levels gave 160 kB.  The values are those of the product of the text (the
    base is computed once either way).
    """
    names = sp.numbered_symbols("_p")
    named: dict = {}
    out: list = []

    def name_bases(e):
        if not isinstance(e, sp.Basic) or not e.has(sp.Pow):
            return e

        def local(p):
            sym = named.get(p.base)
            if sym is None:
                sym = named[p.base] = next(names)
                out.append((sym, p.base))
            return sp.Pow(sym, p.exp, evaluate=False)

        return e.replace(_is_nested_power, local)  # (bottom-up: an inner base is named before the outer one)

    for sym, e in replacements:
        e = name_bases(e)
        out.append((sym, e))
    reduced = [name_bases(e) for e in reduced]
    return out, reduced


def kernel_source(
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    name: str,
    subs: dict | None = None,
) -> tuple[str, tuple[int, ...]]:
    """Source of a scalar kernel ``name(arg0, ..., out)`` that writes the flattened result into ``out``.

    The code uses only :mod:`math` and indexing, so it compiles with numba
    (``@njit``) as well as running as plain Python.  Before it is returned,
    the text is executed as plain Python and checked against a 30-digit
    evaluation of the expressions (see :func:`check_compiled`); numba compiles
    exactly this text.

    Parameters
    ----------
    exprs, arg_groups, subs
        As for :func:`compile_exprs`.
    name : str
        Name of the generated function: a Python identifier.

    Returns
    -------
    source : str
    shape : tuple of int
        The output shape (``out`` holds the flattened output).

    Raises
    ------
    ValueError
        If ``name`` is not a Python identifier.
    CodegenMismatchError
        If the generated code disagrees with the expressions.
    ModelError
        If the expressions use a function the kernel cannot compute or numba
        cannot compile; the message names it.
    """
    if not (isinstance(name, str) and name.isidentifier() and not keyword.iskeyword(name)):
        raise ValueError(f"kernel_source: name must be a Python identifier, got {name!r}; use letters, digits and _")
    shape, dummies, replacements, reduced, flat = _prepare(exprs, arg_groups, subs, name)
    printer = _MathPrinter()
    argnames = [f"_x{g}" for g in range(len(arg_groups))]
    lines = [f"def {name}({', '.join(argnames + ['out'])}):"]
    for an, dgrp in zip(argnames, dummies):
        for i, d in enumerate(dgrp):
            lines.append(f"    {d} = {an}[{i}]")
    reps, entries = _doprint_all(name, flat, replacements, reduced, printer, "kernel (math/numba)")
    used = set(re.findall(r"\bmath\.(\w+)", "\n".join([c for _, c in reps] + entries)))
    if used - _NUMBA_MATH:
        raise ModelError(
            f"{name}: the generated kernel would call math.{', math.'.join(sorted(used - _NUMBA_MATH))}, "
            f"which numba cannot compile; rewrite the model without it (numba compiles math."
            f"{', math.'.join(sorted(_NUMBA_MATH))})"
        )
    for sym, code in reps:
        lines.append(f"    {sym} = {code}")
    for i, code in enumerate(entries):
        lines.append(f"    out[{i}] = {code}")
    lines.append("    return 0")
    source = "\n".join(lines) + "\n"
    ns = {"math": math}
    exec(compile(source, f"<hierflat:kernel:{name}>", "exec"), ns)
    _check_model(
        name,
        flat,
        dummies,
        shape,
        point_paths={"kernel": _kernel_path(ns[name], len(flat))},
        batch_paths={},
        entry_code={"kernel": entries},
        seed_text=source,
        arg_groups=arg_groups,
    )
    return source, shape


def _emit(name, argnames, dummies, replacements, entries, shape, *, batch):
    # The name enters the code only as an escaped string literal (the docstring).
    doc = repr(f"{name} (generated by hierflat.codegen)")
    lines = [f"def _kernel({', '.join(argnames)}):", f"    {doc}"]
    for an, dgrp in zip(argnames, dummies):
        if not dgrp:
            continue
        if batch:
            for i, d in enumerate(dgrp):
                lines.append(f"    {d} = {an}[..., {i}]")
        else:
            lhs = ", ".join(str(d) for d in dgrp)
            lines.append(f"    {lhs}{',' if len(dgrp) == 1 else ''} = {an}.tolist()")
    for sym, code in replacements:
        lines.append(f"    {sym} = {code}")
    size = int(np.prod(shape)) if shape else 1
    if batch:
        bshape = f"_np.broadcast_shapes({', '.join(f'{an}.shape[:-1]' for an in argnames)})" if argnames else "()"
        lines.append(f"    _bs = {bshape}")
        lines.append(f"    _out = _np.empty(_bs + ({size},))")
        for i, code in enumerate(entries):
            lines.append(f"    _out[..., {i}] = {code}")
        lines.append(f"    return _out.reshape(_bs + {tuple(shape)!r})")
    else:
        if size == 1 and shape == ():
            lines.append(f"    return float({entries[0]})")
        else:
            lines.append(f"    return _np.array([{', '.join(entries)}], dtype=float).reshape({tuple(shape)!r})")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- the check
# A point is a tuple with one tuple of floats per argument group.
_Point = tuple[tuple[float, ...], ...]


def _scalar_path(kernel) -> Callable[[_Point], np.ndarray]:
    def run(point):
        return np.asarray(kernel(*[np.array(g, dtype=float) for g in point]), dtype=float).reshape(-1)

    return run


def _batch_path(kernel, sizes) -> Callable[[list[_Point]], np.ndarray]:
    def run(points):
        k = len(points)
        args = [np.array([p[g] for p in points], dtype=float).reshape(k, n) for g, n in enumerate(sizes)]
        with np.errstate(all="ignore"):
            return np.asarray(kernel(*args), dtype=float).reshape(k, -1)

    return run


def _kernel_path(kernel, size) -> Callable[[_Point], np.ndarray]:
    def run(point):
        out = np.empty(size)
        kernel(*[np.array(g, dtype=float) for g in point], out)
        return out

    return run


def _seed(text: str, salt: str = "") -> int:
    return int.from_bytes(hashlib.sha256((salt + "\0" + text).encode()).digest()[:8], "little")


def _draw(rng: np.random.Generator, sizes: Sequence[int], positive: bool) -> _Point:
    """Coordinates of magnitude in [0.25, 2.5] (log-uniform), signs random unless ``positive``."""
    point = []
    for n in sizes:
        mag = 10.0 ** rng.uniform(math.log10(0.25), math.log10(2.5), n)
        sign = np.ones(n) if positive else rng.choice([-1.0, 1.0], n)
        point.append(tuple(float(v) for v in sign * mag))
    return tuple(point)


class _Invalid(Exception):
    """The model is not real and finite at a point (or cannot be evaluated there)."""


def _relation(op: str, a, b) -> bool:
    return {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b}[op]


class _Reference:
    """30-digit evaluation of sympy expression trees, independent of the code printers.

    It walks the expression tree itself (shared subexpressions once per point)
    in a private :mod:`mpmath` context, so neither mpmath's global precision
    nor any printer is involved.  Node types it does not know are evaluated
    by sympy (``evalf`` with 30 digits) after substitution.  A complex,
    infinite, overflowing or underflowing intermediate value rejects the point
    (double-precision code could not evaluate it either).
    """

    def __init__(self) -> None:
        ctx = mpmath.MPContext()
        ctx.dps = _REF_DIGITS
        self.ctx = ctx
        self.funcs = {
            sp.sin: ctx.sin, sp.cos: ctx.cos, sp.tan: ctx.tan, sp.cot: ctx.cot, sp.sec: ctx.sec,
            sp.csc: ctx.csc, sp.asin: ctx.asin, sp.acos: ctx.acos, sp.atan: ctx.atan, sp.sinh: ctx.sinh,
            sp.cosh: ctx.cosh, sp.tanh: ctx.tanh, sp.asinh: ctx.asinh, sp.acosh: ctx.acosh,
            sp.atanh: ctx.atanh, sp.exp: ctx.exp, sp.log: ctx.log, sp.Abs: ctx.fabs, sp.sign: ctx.sign,
            sp.atan2: ctx.atan2, sp.floor: ctx.floor, sp.ceiling: ctx.ceil, sp.erf: ctx.erf,
            sp.Max: max, sp.Min: min,
        }  # fmt: skip

    def point(self, flat, dummies, point, noise: np.random.Generator | None = None) -> list[float] | None:
        """Values of ``flat`` at ``point`` rounded to double, or None where one is not real and finite.

        With ``noise``, every intermediate result except the arguments and
        integers is multiplied by ``1 + u * _MC_NOISE`` (u uniform in [-1, 1]).
        """
        ctx = self.ctx
        sub = {d: ctx.mpf(v) for dgrp, vals in zip(dummies, point) for d, v in zip(dgrp, vals)}
        memo: dict = {}
        out = []
        try:
            for e in flat:
                v = self._eval(e, sub, memo, noise)
                if isinstance(v, bool) or not isinstance(v, ctx.mpf) or not ctx.isfinite(v):
                    return None
                f = float(v)
                if abs(f) > _MAX_MAGNITUDE:
                    return None
                out.append(f)
        except (_Invalid, ArithmeticError, ValueError, TypeError):
            return None
        return out

    def _eval(self, e, sub, memo, noise=None):
        v = memo.get(e)
        if v is None:
            v = self._node(e, sub, memo, noise)
            if not isinstance(v, bool):
                if isinstance(v, self.ctx.mpc):
                    if v.imag != 0:
                        raise _Invalid
                    v = v.real
                if not self.ctx.isfinite(v) or abs(v) > _MAX_MAGNITUDE or (v and abs(v) < _MIN_MAGNITUDE):
                    raise _Invalid  # double-precision code would overflow, or flush to zero, here
                if noise is not None and not (e.is_Symbol or (e.is_Integer and abs(e.p) <= _MAX_INT_LITERAL)):
                    v = v * (1 + self.ctx.mpf(_MC_NOISE * noise.uniform(-1.0, 1.0)))
            memo[e] = v
        return v

    def _node(self, e, sub, memo, noise):
        ctx = self.ctx
        if e.is_Symbol:
            return sub[e]
        if e.is_Integer:
            return ctx.mpf(int(e))
        if e.is_Rational:
            return ctx.mpf(int(e.p)) / int(e.q)
        if e.is_Float:
            return ctx.mpf(e)
        if e is sp.pi:
            return ctx.pi
        if e is sp.E:
            return ctx.e
        if e is sp.true or e is sp.false:
            return bool(e)
        args = e.args
        if e.is_Add:
            return ctx.fsum([self._eval(a, sub, memo, noise) for a in args])
        if e.is_Mul:
            return ctx.fprod([self._eval(a, sub, memo, noise) for a in args])
        if e.is_Pow:
            return ctx.power(self._eval(args[0], sub, memo, noise), self._eval(args[1], sub, memo, noise))
        f = self.funcs.get(e.func)
        if f is not None:
            return f(*[self._eval(a, sub, memo, noise) for a in args])
        if isinstance(e, sp.Piecewise):
            for value, cond in args:
                if self._eval(cond, sub, memo, noise):
                    return self._eval(value, sub, memo, noise)
            raise _Invalid
        if e.is_Relational:
            return _relation(e.rel_op, self._eval(args[0], sub, memo, noise), self._eval(args[1], sub, memo, noise))
        if isinstance(e, sp.And):
            return all(self._eval(a, sub, memo, noise) for a in args)
        if isinstance(e, sp.Or):
            return any(self._eval(a, sub, memo, noise) for a in args)
        if isinstance(e, sp.Not):
            return not self._eval(args[0], sub, memo, noise)
        return self._sympy(e, sub)

    def _sympy(self, e, sub):
        """Fallback: sympy's own 30-digit evaluation of ``e`` at the point."""
        r = e.xreplace({d: sp.Float(v, _REF_DIGITS) for d, v in sub.items()}).evalf(_REF_DIGITS)
        if r is sp.true or r is sp.false:
            return bool(r)
        c = complex(r)
        if c.imag != 0.0:
            raise _Invalid
        return self.ctx.mpf(r) if r.is_Float else self.ctx.mpf(c.real)


def _errors(values: np.ndarray, ref: Sequence[float]) -> np.ndarray:
    """``|value - ref| / (1 + |ref|)``, infinite where the code gave a non-finite number, 0 where ref is nan."""
    ref = np.asarray(ref, dtype=float)
    with np.errstate(all="ignore"):
        err = np.abs(values - ref) / (1.0 + np.abs(ref))
    err = np.where(np.isfinite(values), err, np.inf)
    return np.where(np.isnan(ref), 0.0, err)  # nan: an entry excluded at this point


def _ill_conditioned(reference: _Reference, expr, dummies, point, ref: float, rng: np.random.Generator) -> bool:
    """Whether rounding-sized changes of the intermediate results of ``expr`` at ``point`` reach the tolerance."""
    for _ in range(2):
        r = reference.point([expr], dummies, point, noise=rng)
        if r is None or abs(r[0] - ref) > _ILL_CONDITIONED * (1.0 + abs(ref)):
            return True
    return False


def _position(shape, i: int) -> tuple[int, ...]:
    return tuple(int(v) for v in np.unravel_index(i, shape)) if shape else ()


def _mismatch(name, path, shape, i, point, value, ref, code, expr=None, names=None) -> CodegenMismatchError:
    pos = _position(shape, i)
    where = f"entry {i}" + (f" (position {pos})" if len(shape) > 1 else "")
    if names is not None:
        at = ", ".join(f"{s} = {v!r}" for grp, vals in zip(names, point) for s, v in zip(grp, vals))
    else:
        at = str([list(g) for g in point])
    expr_txt = ""
    if expr is not None:
        s = str(expr)
        expr_txt = f"; the expression is {s if len(s) <= 300 else s[:300] + ' ...'}"
    code_txt = code if len(code) <= 300 else code[:300] + " ..."
    return CodegenMismatchError(
        f"generated {path} code of {name!r} disagrees with its sympy expression: {where} at the point "
        f"({at}) gives {float(value)!r}, the model gives {float(ref)!r} "
        f"(tolerance {CHECK_TOL:g} * (1 + |model|)).  The printed code of that entry is `{code_txt}` "
        f"(temporaries _c* are defined in the function's source){expr_txt}.  This is a bug in hierflat's "
        f"code generation, not in your model: please report it with the model; rewriting the "
        f"expression (sympy.expand or sympy.simplify) may avoid it meanwhile.",
        function=name,
        path=path,
        entry=i,
        position=pos,
        point=point,
        code_value=float(value),
        reference_value=float(ref),
        code=code,
    )


def _check_model(
    name: str,
    flat: Sequence[sp.Expr],
    dummies: Sequence[Sequence[sp.Symbol]],
    shape: tuple[int, ...],
    *,
    point_paths: dict[str, Callable[[_Point], np.ndarray]],
    batch_paths: dict[str, Callable[[list[_Point]], np.ndarray]],
    entry_code: dict[str, Sequence[str]],
    seed_text: str,
    arg_groups: Sequence[Sequence[sp.Symbol]] | None = None,
    npoints: int = CHECK_POINTS,
    seed: int | None = None,
) -> CodeCheck:
    """Compare every code path with a 30-digit evaluation of ``flat``; raise on a mismatch."""
    sizes = [len(d) for d in dummies]
    names = inverse = None
    if arg_groups is not None:
        names = [[str(s) for s in grp] for grp in arg_groups]
        inverse = {d: s for grp, dgrp in zip(arg_groups, dummies) for s, d in zip(grp, dgrp)}

    def fail(path, i, point, value, ref):
        expr = flat[i].xreplace(inverse) if inverse else flat[i]
        return _mismatch(name, path, shape, i, point, value, ref, entry_code[path][i], expr, names)

    rng = np.random.default_rng(_seed(seed_text) if seed is None else [int(seed), _seed(seed_text)])
    reference = _Reference()

    def compare(path: str, values: np.ndarray, point: _Point, ref: list[float]) -> float:
        """Largest error over the compared entries; an ill-conditioned entry is excluded (ref[i] = nan)."""
        err = _errors(values, ref)
        for i in np.flatnonzero(err > CHECK_TOL):
            if not _ill_conditioned(reference, flat[i], dummies, point, ref[i], rng):
                raise fail(path, int(i), point, values[i], ref[i])
            ref[i] = math.nan
            err[i] = 0.0
        return float(err.max(initial=0.0))

    points: list[_Point] = []
    refs: list[list[float]] = []
    worst = 0.0
    rejected = 0
    code_failure: Exception | None = None
    for draw in range(_MAX_DRAWS):
        if len(points) >= npoints:
            break
        point = _draw(rng, sizes, positive=draw >= _POSITIVE_AFTER)
        ref = reference.point(flat, dummies, point)
        if ref is None:
            rejected += 1
            continue
        try:
            outputs = {path: run(point) for path, run in point_paths.items()}
        except (ArithmeticError, ValueError, TypeError) as exc:
            # The code cannot evaluate this point in double precision where the model is finite:
            # legitimate where an entry is ill-conditioned here (log(cos(x)**2 + sin(x)**2 - 1 + 1e-18)
            # takes the log of a rounding error), suspicious otherwise.
            rejected += 1
            if not any(_ill_conditioned(reference, e, dummies, point, r, rng) for e, r in zip(flat, ref)):
                code_failure = exc
            continue
        worst = max([worst] + [compare(path, values, point, ref) for path, values in outputs.items()])
        points.append(point)
        refs.append(ref)
    if not points and code_failure is not None:
        raise CodegenMismatchError(
            f"generated code of {name!r} raised {type(code_failure).__name__}: {code_failure} at every check "
            f"point where its sympy expression and all its intermediate values are real, well-conditioned "
            f"and within the range of double precision ({rejected} draws).  This is a bug in hierflat's "
            f"code generation, not in your model: please report it with the model.",
            function=name,
        )
    for path, run in batch_paths.items():
        if points:
            values = run(points)
            for k, (point, ref) in enumerate(zip(points, refs)):
                worst = max(worst, compare(path, values[k], point, ref))
    return CodeCheck(
        function=name,
        paths=tuple(point_paths) + tuple(batch_paths),
        points=tuple(points),
        reference=tuple(tuple(r) for r in refs),
        max_error=worst,
        tolerance=CHECK_TOL,
        rejected=rejected,
        against="expressions",
        unchecked_entries=_unchecked(refs, len(flat)),
    )


def _unchecked(refs: Sequence[Sequence[float]], size: int) -> tuple[int, ...]:
    """Entries not compared at any point (excluded as ill-conditioned everywhere, or no point at all)."""
    return tuple(i for i in range(size) if all(math.isnan(r[i]) for r in refs))


def _check_recorded(fn: CompiledFunction) -> CodeCheck:
    """Compare both kernels of ``fn`` with the model values recorded at its check points."""
    chk = fn.check
    points = list(chk.points)
    worst = 0.0
    if points:
        scalar = np.array([_scalar_path(fn._scalar)(p) for p in points])
        batch = _batch_path(fn._batch, fn.arg_sizes)(points)
        for path, values in (("scalar", scalar), ("batch", batch)):
            for k, ref in enumerate(chk.reference):
                err = _errors(values[k], ref)
                i = int(np.argmax(err))
                if err[i] > CHECK_TOL:
                    raise _mismatch(
                        fn.name, path, fn.shape, i, points[k], values[k][i], ref[i], "(see the function's source)"
                    )
                worst = max(worst, float(err[i]))
    return CodeCheck(
        function=fn.name,
        paths=("scalar", "batch"),
        points=chk.points,
        reference=chk.reference,
        max_error=worst,
        tolerance=CHECK_TOL,
        rejected=0,
        against="recorded",
        unchecked_entries=chk.unchecked_entries,
    )


def check_compiled(
    fn: CompiledFunction,
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    subs: dict | None = None,
    points: int = CHECK_POINTS,
    seed: int | None = None,
) -> CodeCheck:
    """Check both kernels of ``fn`` against a fresh 30-digit evaluation of ``exprs``.

    Points are drawn pseudo-randomly with coordinates of magnitude 0.25–2.5
    (signs mixed, later draws positive), from ``seed`` or, by default, from a
    hash of the generated source, so the check is reproducible.  Draws where
    the expressions are complex, infinite or undefined, where the code cannot
    evaluate them in double precision, or where an entry is so ill-conditioned
    that double rounding may exceed the tolerance are rejected and re-drawn
    (at most 40 draws).  If no point is found, the returned record says so
    (``checked`` is False) rather than claiming a check.

    Parameters
    ----------
    fn : CompiledFunction
        The function to check.
    exprs, arg_groups, subs
        What ``fn`` was compiled from (as for :func:`compile_exprs`).
    points : int
        Number of check points.
    seed : int, optional
        Seed of the points, mixed with a hash of the source (so functions
        checked with one seed get different points); by default the points
        are those drawn when the function was built.

    Returns
    -------
    CodeCheck
        With ``against="expressions"``.

    Raises
    ------
    CodegenMismatchError
        If a kernel disagrees with the expressions at a check point.
    ValueError
        If ``exprs`` do not match ``fn`` (other shape or argument sizes).
    """
    shape, dummies, flat = _flatten(exprs, arg_groups, subs, fn.name)
    if tuple(shape) != fn.shape or tuple(len(g) for g in arg_groups) != fn.arg_sizes:
        raise ValueError(
            f"check_compiled: {fn.name} has shape {fn.shape} and argument sizes {fn.arg_sizes}, the expressions "
            f"given have shape {shape} and sizes {tuple(len(g) for g in arg_groups)}; pass what it was compiled from"
        )
    code = ["(see the function's source)"] * len(flat)
    return _check_model(
        fn.name,
        flat,
        dummies,
        fn.shape,
        point_paths={"scalar": _scalar_path(fn._scalar)},
        batch_paths={"batch": _batch_path(fn._batch, fn.arg_sizes)},
        entry_code={"scalar": code, "batch": code},
        seed_text=fn.source,
        arg_groups=arg_groups,
        npoints=points,
        seed=seed,
    )


# ---------------------------------------------------------------------------- C
#: The C types of :func:`c_function`'s two precisions, and the suffix of their literals and math functions.
C_PRECISIONS = {"double": ("double", ""), "float": ("float", "F")}


def _c_printer(precision: str):
    """A C99 printer: exact literals, small integer powers as products, constants as literals (strict C99)."""
    from sympy.codegen.ast import float32, real
    from sympy.printing.c import C99CodePrinter

    ctype, suffix = C_PRECISIONS[precision]

    class _CPrinter(C99CodePrinter):
        def _literal(self, value: float) -> str:
            if precision == "float":
                v = abs(float(value))
                if v != 0.0 and math.isfinite(v) and not (1.1754943508222875e-38 <= v <= 3.4028234663852886e38):
                    raise ValueError(
                        f"the model holds the number {float(value):.6g}, outside single precision's range: generate "
                        f"it with precision='double' (or rescale the model's units)"
                    )
                text = format(float(np.float32(value)), ".9g")
            else:
                text = repr(float(value))
            if not any(ch in text for ch in ".en"):  # (inf/nan are printed by sympy's own methods)
                text += ".0"
            return text + suffix

        def _print_Float(self, expr):
            return self._literal(float(expr))

        def _print_Integer(self, expr):
            return self._literal(float(int(expr.p)))

        def _print_Rational(self, expr):
            return f"({self._literal(float(expr.p))}/{self._literal(float(expr.q))})"

        def _print_Mod(self, expr):  # sympy's (and Python's) Mod takes the divisor's sign; C's fmod the dividend's
            a, b = (f"({self._print(e)})" for e in expr.args)
            return f"({a} - {b}*floor{suffix.lower()}({a}/{b}))"

        def _print_Pi(self, expr):  # M_PI is POSIX, not C99
            return self._literal(math.pi)

        def _print_Exp1(self, expr):
            return self._literal(math.e)

        def _print_Pow(self, expr, rational=False):
            base, exp = expr.as_base_exp()
            if exp.is_Integer and 1 < int(exp) <= 4:
                return _product(self, base, int(exp))
            if exp.is_Integer and int(exp) < 0:
                den = base if int(exp) == -1 else sp.Pow(base, -exp, evaluate=False)
                return f"({self._literal(1.0)}/{self.parenthesize(den, 100)})"
            fn = "sqrt" + suffix.lower()
            if exp == sp.Rational(1, 2):
                return f"{fn}({self._print(base)})"
            if exp == sp.Rational(-1, 2):
                return f"({self._literal(1.0)}/{fn}({self._print(base)}))"
            # pow, not cbrt, for other fractions: NaN below zero, as the model (and Python) is undefined there
            return f"pow{suffix.lower()}({self._print(base)}, {self._print(exp)})"

    settings = {"type_aliases": {real: float32}} if precision == "float" else {}
    printer = _CPrinter(settings)
    printer.math_macros = {}  # (sympy would print pi/2 as M_PI_2, sqrt(2) as M_SQRT2: POSIX, not C99)
    return printer


@dataclass(frozen=True, eq=False)
class CFunction:
    """A C function generated from sympy expressions (:func:`c_function`); ``check`` compares a build of it.

    Attributes
    ----------
    name : str
        The C function's name.
    source : str
        Its C99 text: ``int name(const T *a0, ..., T *out)`` writing the flattened result, returning 0.
    size : int
        Length of ``out``.
    arg_sizes : tuple of int
    precision : str
    """

    name: str
    source: str
    size: int
    arg_sizes: tuple[int, ...]
    precision: str
    _flat: tuple = field(repr=False)
    _dummies: tuple = field(repr=False)
    _arg_groups: tuple = field(repr=False)
    _entries: tuple = field(repr=False)

    def check(self, call: Callable[..., np.ndarray], *, points: int = CHECK_POINTS) -> CodeCheck:
        """Compare a compiled build of this function with a 30-digit evaluation of its expressions.

        Parameters
        ----------
        call : callable
            ``call(*args) -> ndarray``: the compiled function, one float array per argument group.
        points : int

        Raises
        ------
        CodegenMismatchError
            If the build disagrees with the expressions (relative :data:`CHECK_TOL`).
        ValueError
            For a ``float`` build: single precision cannot meet the tolerance; check the double build.
        """
        if self.precision != "double":
            raise ValueError(f"{self.name}: only a double-precision build is checked against the expressions")

        def run(point):
            return np.asarray(call(*[np.array(g, dtype=float) for g in point]), dtype=float).reshape(-1)

        return _check_model(
            self.name,
            list(self._flat),
            [list(d) for d in self._dummies],
            (self.size,),
            point_paths={"C": run},
            batch_paths={},
            entry_code={"C": list(self._entries)},
            seed_text=self.source,
            arg_groups=[list(g) for g in self._arg_groups],
            npoints=points,
        )


def c_function(
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    name: str,
    subs: dict | None = None,
    precision: str = "double",
    qualifier: str = "static",
) -> CFunction:
    """C99 source of ``int name(const T *a0, ..., T *out)`` computing the flattened ``exprs`` (only ``math.h``).

    Common subexpressions are shared (:func:`sympy.cse`), parameter values (``subs``) become literals that
    round-trip exactly, and integer powers up to 4 are products.  Build the text with a C compiler and pass
    the result to :meth:`CFunction.check` to compare it with the expressions.

    Parameters
    ----------
    exprs, arg_groups, subs
        As for :func:`compile_exprs`.
    name : str
        A C identifier.
    precision : {"double", "float"}
    qualifier : str
        Written before the definition (``"static"``, or a macro that expands to it).

    Raises
    ------
    ValueError
        For an unknown precision or a name that is not an identifier.
    ModelError
        If the expressions use a function C's ``math.h`` does not have; the message names it.
    """
    if precision not in C_PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(C_PRECISIONS)}, got {precision!r}")
    if not (isinstance(name, str) and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name)):
        raise ValueError(f"c_function: name must be a C identifier, got {name!r}")
    shape, dummies, replacements, reduced, flat = _prepare(exprs, arg_groups, subs, name)
    ctype = C_PRECISIONS[precision][0]
    printer = _c_printer(precision)
    _refuse_unsupported(name, flat, [printer], "C (math.h)")
    reps, entries = _doprint_all(name, flat, replacements, reduced, printer, "C (math.h)")
    args = [f"const {ctype} *restrict a{g}" for g in range(len(arg_groups))] + [f"{ctype} *restrict out"]
    lines = [f"{qualifier} int {name}({', '.join(args)})".lstrip(), "{"]
    for g, dgrp in enumerate(dummies):
        for i, d in enumerate(dgrp):
            lines.append(f"    const {ctype} {d} = a{g}[{i}];")
    for sym, code in reps:
        lines.append(f"    const {ctype} {sym} = {code};")
    for i, code in enumerate(entries):
        lines.append(f"    out[{i}] = {code};")
    read = set(re.findall(r"\b_[ac]\w*", "\n".join([c for _, c in reps] + entries)))
    for u in [str(d) for dgrp in dummies for d in dgrp] + [s for s, _ in reps]:
        if u not in read:  # (-Wunused-variable under -Werror: a state the expressions do not read)
            lines.append(f"    (void){u};")
    lines += ["    return 0;", "}"]
    return CFunction(
        name=name,
        source="\n".join(lines) + "\n",
        size=len(flat),
        arg_sizes=tuple(len(g) for g in arg_groups),
        precision=precision,
        _flat=tuple(flat),
        _dummies=tuple(tuple(d) for d in dummies),
        _arg_groups=tuple(tuple(g) for g in arg_groups),
        _entries=tuple(entries),
    )
