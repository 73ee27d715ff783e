"""Compile sympy expressions into fast numeric callables.

Symbolic work happens once, at construction.  This module turns the resulting
expressions into plain Python functions (common subexpressions shared via
:func:`sympy.cse`) so that nothing symbolic runs in the hot path:

* a *scalar* kernel that unpacks one state into Python floats and uses the
  :mod:`math` module (a few microseconds per call for the quadrotor), and
* a *batch* kernel that uses NumPy on arrays of shape ``(..., n)`` and
  broadcasts over the leading axes.

The generated source is kept on the returned object (``.source``) so it can be
read, tested, or handed to a compiler later.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import sympy as sp
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

__all__ = ["CompiledFunction", "compile_exprs", "kernel_source"]


class _MathPrinter(PythonCodePrinter):
    """Python printer using :mod:`math`, with integer powers written as products."""

    def _print_Pow(self, expr, rational=False):
        base, exp = expr.as_base_exp()
        if exp.is_Integer and 1 < int(exp) <= 4:
            b = self.parenthesize(base, 100)
            return "*".join([b] * int(exp))
        return super()._print_Pow(expr, rational=rational)


def _arg_dummies(groups: Sequence[Sequence[sp.Symbol]]) -> list[list[sp.Symbol]]:
    return [[sp.Symbol(f"_a{g}_{i}") for i in range(len(grp))] for g, grp in enumerate(groups)]


@dataclass(frozen=True, eq=False)
class CompiledFunction:
    """A numeric function generated from sympy expressions.

    Call it with one array per argument group.  One-dimensional arguments use
    the scalar kernel and return an array of ``shape``; arguments with leading
    batch axes, ``(..., n_k)``, use the NumPy kernel and return
    ``(..., *shape)``.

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
    """

    name: str
    shape: tuple[int, ...]
    arg_sizes: tuple[int, ...]
    source: str
    batch_source: str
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


def compile_exprs(
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    name: str = "f",
    subs: dict | None = None,
) -> CompiledFunction:
    """Compile a sympy expression, vector or matrix into a :class:`CompiledFunction`.

    Parameters
    ----------
    exprs : sympy expression, Matrix, or sequence of expressions
        What to compute.  The output shape follows the input (a Matrix keeps
        its shape; a flat sequence gives a vector; a scalar gives shape ``()``).
    arg_groups : sequence of sequences of sympy.Symbol
        The arguments of the generated function, one vector per group, for
        example ``[states]`` or ``[states, inputs]``.
    name : str
        Name for messages and generated code.
    subs : dict, optional
        Substitutions applied before compiling (numeric parameter values).

    Returns
    -------
    CompiledFunction

    Examples
    --------
    >>> import sympy as sp
    >>> x, y = sp.symbols("x y")
    >>> fn = compile_exprs([sp.sin(x) * y, x + y], [[x, y]])
    >>> fn([0.0, 2.0]).tolist()
    [0.0, 2.0]
    """
    shape, dummies, replacements, reduced = _prepare(exprs, arg_groups, subs, name)
    sizes = tuple(len(g) for g in arg_groups)
    argnames = [f"_x{g}" for g in range(len(arg_groups))]

    scalar_src = _emit(_MathPrinter(), name, argnames, dummies, replacements, reduced, shape, batch=False)
    batch_src = _emit(NumPyPrinter(), name, argnames, dummies, replacements, reduced, shape, batch=True)
    ns_s = {"math": math, "numpy": np, "_np": np, "inf": math.inf, "nan": math.nan}
    ns_b = {"math": math, "numpy": np, "_np": np}
    exec(compile(scalar_src, f"<hierflat:{name}>", "exec"), ns_s)
    exec(compile(batch_src, f"<hierflat:{name}:batch>", "exec"), ns_b)
    return CompiledFunction(
        name=name,
        shape=shape,
        arg_sizes=sizes,
        source=scalar_src,
        batch_source=batch_src,
        _scalar=ns_s["_kernel"],
        _batch=ns_b["_kernel"],
    )


def _prepare(exprs, arg_groups, subs, name):
    """Shape, argument dummies and the CSE of ``exprs`` (parameters substituted)."""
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
    repl = {}
    for grp, dgrp in zip(arg_groups, dummies):
        for s, d in zip(grp, dgrp):
            repl[s] = d
    flat = [sp.sympify(e).xreplace(subs or {}).xreplace(repl) for e in flat]
    allowed = set(repl.values())
    for i, e in enumerate(flat):
        extra = e.free_symbols - allowed
        if extra:
            names = ", ".join(sorted(str(s) for s in extra))
            raise ValueError(
                f"{name}: entry {i} depends on symbols that are neither arguments nor given numeric values: {names}"
            )

    replacements, reduced = sp.cse(flat, symbols=sp.numbered_symbols("_c"), optimizations="basic")
    return shape, dummies, replacements, reduced


def kernel_source(
    exprs,
    arg_groups: Sequence[Sequence[sp.Symbol]],
    *,
    name: str,
    subs: dict | None = None,
) -> tuple[str, tuple[int, ...]]:
    """Source of a scalar kernel ``name(arg0, ..., out)`` that writes the flattened result into ``out``.

    The code uses only :mod:`math` and indexing, so it compiles with numba
    (``@njit``) as well as running as plain Python.  Returns the source and the
    output shape.
    """
    shape, dummies, replacements, reduced = _prepare(exprs, arg_groups, subs, name)
    printer = _MathPrinter()
    argnames = [f"_x{g}" for g in range(len(arg_groups))]
    lines = [f"def {name}({', '.join(argnames + ['out'])}):"]
    for an, dgrp in zip(argnames, dummies):
        for i, d in enumerate(dgrp):
            lines.append(f"    {d} = {an}[{i}]")
    for sym, expr in replacements:
        lines.append(f"    {sym} = {printer.doprint(expr)}")
    for i, e in enumerate(reduced):
        lines.append(f"    out[{i}] = {printer.doprint(e)}")
    lines.append("    return 0")
    return "\n".join(lines) + "\n", shape


def _emit(printer, name, argnames, dummies, replacements, reduced, shape, *, batch):
    lines = [f"def _kernel({', '.join(argnames)}):", f'    """{name} (generated by hierflat.codegen)"""']
    for an, dgrp in zip(argnames, dummies):
        if not dgrp:
            continue
        if batch:
            for i, d in enumerate(dgrp):
                lines.append(f"    {d} = {an}[..., {i}]")
        else:
            lhs = ", ".join(str(d) for d in dgrp)
            lines.append(f"    {lhs}{',' if len(dgrp) == 1 else ''} = {an}.tolist()")
    for sym, expr in replacements:
        lines.append(f"    {sym} = {printer.doprint(expr)}")
    size = int(np.prod(shape)) if shape else 1
    if batch:
        bshape = (
            " + ".join([f"_np.broadcast_shapes({', '.join(f'{an}.shape[:-1]' for an in argnames)})"])
            if argnames
            else "()"
        )
        lines.append(f"    _bs = {bshape}")
        lines.append(f"    _out = _np.empty(_bs + ({size},))")
        for i, e in enumerate(reduced):
            lines.append(f"    _out[..., {i}] = {printer.doprint(e)}")
        lines.append(f"    return _out.reshape(_bs + {tuple(shape)!r})")
    else:
        if size == 1 and shape == ():
            lines.append(f"    return float({printer.doprint(reduced[0])})")
        else:
            items = ", ".join(printer.doprint(e) for e in reduced)
            lines.append(f"    return _np.array([{items}], dtype=float).reshape({tuple(shape)!r})")
    return "\n".join(lines) + "\n"
