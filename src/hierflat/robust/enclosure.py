"""Sound enclosures of a model's expressions over a box, by interval arithmetic (mpmath's ``iv`` context).

The robust bounds need ``sup ‖W e(x)‖`` over a region of the state space, for expressions e of the model
(the mismatch between a plant and the design model in linearized coordinates).  Sampling gives only a
lower bound on such a supremum.  Interval arithmetic gives an upper bound that is **sound**: evaluating
an expression with intervals in place of its variables gives an interval that contains every value it
takes on the box (each operation returns an interval containing all its results, with outward rounding),
so the supremum over the box cannot exceed the enclosure's end.  The enclosure is loose (a variable that
appears twice is treated as two independent ones); bisecting the box and taking the largest enclosure
over the pieces tightens it, and the pieces always cover the box, so it stays sound.  Sampled points give
a lower bound next to it, which says how tight the upper one is.

Supported: +, −, ×, ÷, powers, sin, cos, tan, sec, csc, cot, exp, log, sqrt, Abs, atan, asin, acos,
atan2, sinh, cosh, tanh, π and e.  Anything else (Min, Max, sign, Piecewise, …) is refused by name rather
than evaluated unsoundly.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import mpmath
import numpy as np
import sympy as sp
from mpmath import iv

__all__ = ["Enclosure", "SupBound", "enclose", "sup_norm"]

_ALLOWED = (
    sp.Add, sp.Mul, sp.Pow, sp.Symbol, sp.Number, type(sp.pi), type(sp.E), sp.sin, sp.cos, sp.tan, sp.sec, sp.csc,
    sp.cot, sp.exp, sp.log, sp.Abs, sp.atan, sp.asin, sp.acos, sp.atan2, sp.sinh, sp.cosh, sp.tanh,
)  # fmt: skip


def _asin(x):
    return iv.atan2(x, iv.sqrt(1 - x**2))


def _acos(x):
    return iv.atan2(iv.sqrt(1 - x**2), x)


_NAMESPACE = {
    "mpf": lambda v: iv.mpf(mpmath.mpf(v)) if isinstance(v, tuple) else iv.mpf(v),
    "sin": iv.sin,
    "cos": iv.cos,
    "tan": iv.tan,
    "exp": iv.exp,
    "log": iv.log,
    "sqrt": iv.sqrt,
    "pi": iv.pi,
    "e": iv.e,
    "E": iv.e,
    "atan": lambda x: iv.atan2(x, iv.mpf(1)),
    "atan2": iv.atan2,
    "asin": _asin,
    "acos": _acos,
    "sinh": lambda x: (iv.exp(x) - iv.exp(-x)) / 2,
    "cosh": lambda x: (iv.exp(x) + iv.exp(-x)) / 2,
    "tanh": lambda x: 1 - 2 / (iv.exp(2 * x) + 1),
}
_NAMESPACE["mpmath"] = SimpleNamespace(**_NAMESPACE)  # (the printer may qualify names)


def _check_supported(exprs: Sequence[sp.Expr]) -> None:
    for e in exprs:
        for node in sp.preorder_traversal(e):
            if not isinstance(node, _ALLOWED):
                raise ValueError(
                    f"cannot enclose {node} soundly (interval arithmetic supports {_supported_names()}); rewrite "
                    f"the model without {type(node).__name__}"
                )


def _supported_names() -> str:
    return (
        "+, -, *, /, powers, sin, cos, tan, sec, csc, cot, exp, log, sqrt, Abs, atan, asin, acos, atan2, sinh, cosh, "
        "tanh"
    )


@dataclass(frozen=True)
class Enclosure:
    """Intervals that contain the values of expressions over a box (:func:`enclose`).

    Attributes
    ----------
    lower, upper : (k,) ndarray
        For each expression, every value it takes on the box lies in ``[lower, upper]`` (±inf where it is
        unbounded there, such as a division by a variable whose interval contains 0).
    boxes : int
        The number of sub-boxes evaluated.
    """

    lower: np.ndarray
    upper: np.ndarray
    boxes: int


@dataclass(frozen=True)
class SupBound:
    """Bounds on ``sup over the box of ‖W e(x)‖`` (:func:`sup_norm`).

    Attributes
    ----------
    upper : float
        Sound: no point of the box gives more (interval arithmetic over sub-boxes that cover it).
    lower : float
        Attained: the largest value at the sampled points (the sub-boxes' centres and corners of the box).
    boxes : int
        Sub-boxes evaluated.
    method : str
        How the bound was obtained, for reports.
    """

    upper: float
    lower: float
    boxes: int
    method: str

    @property
    def gap(self) -> float:
        """``upper / lower`` (inf when the sampled values are all 0 and the upper bound is not)."""
        if self.lower > 0:
            return self.upper / self.lower
        return 1.0 if self.upper == 0 else math.inf


def _compile(exprs: Sequence[sp.Expr], symbols: Sequence[sp.Symbol], params: Mapping | None):
    from sympy.printing.lambdarepr import MpmathPrinter

    exprs = [sp.sympify(e) for e in exprs]
    if params:
        exprs = [e.xreplace({k: sp.Float(float(v)) if not isinstance(v, sp.Basic) else v for k, v in params.items()})
                 for e in exprs]  # fmt: skip
    free = set().union(*(e.free_symbols for e in exprs)) - set(symbols)
    if free:
        names = sorted(map(str, free))
        raise ValueError(
            f"the expressions use {names}, which are neither variables of the box nor parameters with values"
        )
    _check_supported(exprs)
    f_iv = sp.lambdify(list(symbols), exprs, modules=[_NAMESPACE], printer=MpmathPrinter, cse=True)
    f_np = sp.lambdify(list(symbols), exprs, modules="numpy", cse=True)
    return f_iv, f_np


def _check_box(lower, upper, k: int) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lower, dtype=float).reshape(-1)
    hi = np.asarray(upper, dtype=float).reshape(-1)
    if lo.size != k or hi.size != k:
        raise ValueError(f"the box needs {k} lower and {k} upper ends (one per variable), got {lo.size} and {hi.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("the box must be finite")
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        raise ValueError(f"the box is empty: lower > upper for variable {int(bad[0])} ({lo[bad[0]]} > {hi[bad[0]]})")
    return lo, hi


def _eval_box(f_iv, lo, hi) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The intervals of the expressions on one box; (None, None) where they are undefined somewhere in it (the
    square root or logarithm of an interval reaching below 0)."""
    args = [iv.mpf([float(a), float(b)]) for a, b in zip(lo, hi)]
    try:
        vals = f_iv(*args)
    except (ArithmeticError, ValueError):  # (mpmath's ComplexResult is a ValueError)
        return None, None
    ivs = [v if isinstance(v, iv.mpf) else iv.mpf(v) for v in vals]  # (constants: numbers, iv.pi)
    # the ends are doubles already (53-bit working precision, rounded outward), so float() is exact
    return np.array([float(v.a) for v in ivs]), np.array([float(v.b) for v in ivs])


def enclose(exprs, symbols, lower, upper, *, params: Mapping | None = None) -> Enclosure:
    """Intervals containing the values of ``exprs`` over the box ``lower ≤ symbols ≤ upper`` (one evaluation).

    Parameters
    ----------
    exprs : sequence of sympy.Expr
    symbols : sequence of sympy.Symbol
        The box's variables.
    lower, upper : array_like
        The box, one pair of ends per variable.
    params : mapping, optional
        Values of other symbols (model parameters).

    Raises
    ------
    ValueError
        For an unsupported function, a symbol without a value, or an empty or infinite box.
    """
    f_iv, _ = _compile(exprs, symbols, params)
    lo, hi = _check_box(lower, upper, len(symbols))
    a, b = _eval_box(f_iv, lo, hi)
    if a is None:
        k = len(exprs)
        a, b = np.full(k, -np.inf), np.full(k, np.inf)
    return Enclosure(a, b, 1)


def sup_norm(
    exprs, symbols, lower, upper, *, weight=None, params: Mapping | None = None, max_boxes: int = 400,
    rtol: float = 0.05,
) -> SupBound:  # fmt: skip
    """Bounds on ``sup ‖W e(x)‖₂`` over the box, by interval arithmetic with bisection (see the module notes).

    The box is split where its enclosure is largest, along its widest variable (relative to the box), until
    the sound upper bound is within ``rtol`` of the largest sampled value or ``max_boxes`` sub-boxes were
    evaluated.  On a sub-box with intervals ``[l_i, u_i]`` of ``e``, ``‖W e‖ ≤ ‖ |W| max(|l|, |u|) ‖``.

    Parameters
    ----------
    exprs : sequence of sympy.Expr
        The vector e(x).
    symbols : sequence of sympy.Symbol
    lower, upper : array_like
        The box.
    weight : (q, k) array_like, optional
        W (default the identity).
    params : mapping, optional
        Values of other symbols.
    max_boxes : int
        Work limit.
    rtol : float
        Stop when ``upper ≤ (1 + rtol) lower``.

    Returns
    -------
    SupBound
    """
    exprs = list(exprs)
    if not exprs:
        raise ValueError("sup_norm needs at least one expression")
    if not (isinstance(max_boxes, int) and max_boxes >= 1):
        raise ValueError(f"max_boxes must be a whole number >= 1, got {max_boxes!r}")
    f_iv, f_np = _compile(exprs, symbols, params)
    lo, hi = _check_box(lower, upper, len(symbols))
    W = np.eye(len(exprs)) if weight is None else np.asarray(weight, dtype=float)
    if W.ndim != 2 or W.shape[1] != len(exprs):
        raise ValueError(f"weight must have {len(exprs)} columns (one per expression), got shape {W.shape}")
    absW = np.abs(W)
    width = np.where(hi > lo, hi - lo, 1.0)

    def upper_of(a, b) -> float:
        if a is None or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            return math.inf
        return float(np.linalg.norm(absW @ np.maximum(np.abs(a), np.abs(b))))

    def value_at(points: np.ndarray) -> float:
        with np.errstate(all="ignore"):
            vals = f_np(*points.T)
        E = np.array([np.broadcast_to(np.asarray(v, dtype=float), points.shape[:1]) for v in vals]).T
        norms = np.linalg.norm(E @ W.T, axis=1)
        norms = norms[np.isfinite(norms)]
        return float(norms.max()) if norms.size else 0.0

    rng = np.random.default_rng(0)
    corners = lo + (hi - lo) * rng.integers(0, 2, size=(64, lo.size))
    samples = lo + (hi - lo) * rng.uniform(size=(256, lo.size))
    best_low = max(value_at(np.vstack([corners, samples, 0.5 * (lo + hi)[None, :]])), 0.0)
    a, b = _eval_box(f_iv, lo, hi)
    heap = [(-upper_of(a, b), 0, lo, hi)]
    count, serial = 1, 1
    while count < max_boxes:
        top = -heap[0][0]
        if top <= (1.0 + rtol) * best_low or top == 0.0:
            break
        _, _, blo, bhi = heapq.heappop(heap)
        j = int(np.argmax((bhi - blo) / width))
        mid = 0.5 * (blo[j] + bhi[j])
        for part_lo, part_hi in ((blo, np.where(np.arange(lo.size) == j, mid, bhi)),
                                 (np.where(np.arange(lo.size) == j, mid, blo), bhi)):  # fmt: skip
            a, b = _eval_box(f_iv, part_lo, part_hi)
            count += 1
            heapq.heappush(heap, (-upper_of(a, b), serial, part_lo, part_hi))
            serial += 1
            best_low = max(best_low, value_at(0.5 * (part_lo + part_hi)[None, :]))
    up = max(-item[0] for item in heap)
    return SupBound(max(up, best_low), best_low, count, f"interval arithmetic (mpmath iv) on {count} sub-boxes")
