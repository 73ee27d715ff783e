"""Parse mathematical expressions from text without evaluating Python.

``sympy.sympify`` on a string runs ``eval`` on it, so a model equation read
from a file or typed by someone else can run any code
(``"__import__('os').system(...)"``).  :func:`parse_expression` reads the text
with :func:`ast.parse` (``mode="eval"``) and builds the sympy expression from a
whitelist of node types: numbers, names (the caller's symbols and a fixed
table of math functions and constants), ``+ - * / **``, unary ``±`` and
parentheses, and calls of the whitelisted functions.  Nothing else is
accepted: no attributes, subscripts, lambdas, comprehensions, strings,
keywords or starred arguments.  Text length, nesting depth and the size of
exact integer powers are bounded, so hostile text fails fast with a clear
message instead of exhausting memory.
"""

from __future__ import annotations

import ast
import math
from collections.abc import Callable, Mapping
from types import MappingProxyType

import sympy as sp

from .errors import ModelError

__all__ = ["ExpressionError", "parse_expression", "FUNCTIONS", "CONSTANTS", "MAX_LENGTH", "MAX_DEPTH"]

#: Longest text accepted (characters).
MAX_LENGTH = 10_000
#: Deepest nesting of operations accepted (parentheses, operators, calls).
MAX_DEPTH = 64
#: Largest exact integer power computed from two numbers (bits of the result).
_MAX_POWER_BITS = 4096


class ExpressionError(ModelError):
    """A text expression is not accepted by :func:`parse_expression`.

    Attributes
    ----------
    text : str
        The text that was parsed.
    token : str
        The offending part of it (a name, an operator, a construct).
    """

    def __init__(self, message: str, *, text: str = "", token: str = ""):
        super().__init__(message)
        self.text = text
        self.token = token


#: Functions callable from text: name -> (sympy function, allowed numbers of arguments).
FUNCTIONS: Mapping[str, tuple[Callable[..., sp.Expr], tuple[int, ...]]] = MappingProxyType(
    {
        "sin": (sp.sin, (1,)),
        "cos": (sp.cos, (1,)),
        "tan": (sp.tan, (1,)),
        "asin": (sp.asin, (1,)),
        "acos": (sp.acos, (1,)),
        "atan": (sp.atan, (1,)),
        "atan2": (sp.atan2, (2,)),
        "sinh": (sp.sinh, (1,)),
        "cosh": (sp.cosh, (1,)),
        "tanh": (sp.tanh, (1,)),
        "exp": (sp.exp, (1,)),
        "log": (sp.log, (1, 2)),
        "sqrt": (sp.sqrt, (1,)),
        "Abs": (sp.Abs, (1,)),
        "sign": (sp.sign, (1,)),
    }
)

#: Constants usable in text (a symbol of the same name given by the caller takes precedence).
CONSTANTS: Mapping[str, sp.Expr] = MappingProxyType({"pi": sp.pi, "E": sp.E})

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_UNARY = {ast.UAdd: "+", ast.USub: "-"}
_CHAIN = (ast.Add, ast.Sub, ast.Mult, ast.Div)
_CONSTRUCTS = {
    ast.Attribute: "attribute access ('.')",
    ast.Subscript: "indexing ('[...]')",
    ast.Lambda: "lambda",
    ast.ListComp: "a comprehension",
    ast.SetComp: "a comprehension",
    ast.DictComp: "a comprehension",
    ast.GeneratorExp: "a comprehension",
    ast.List: "a list",
    ast.Tuple: "a tuple",
    ast.Dict: "a dict",
    ast.Set: "a set",
    ast.Compare: "a comparison",
    ast.BoolOp: "'and'/'or'",
    ast.IfExp: "'if ... else'",
    ast.NamedExpr: "':='",
    ast.Starred: "'*' unpacking",
    ast.JoinedStr: "an f-string",
    ast.Await: "'await'",
    ast.Yield: "'yield'",
    ast.YieldFrom: "'yield from'",
}


def _short(text: str, limit: int = 80) -> str:
    r = repr(text)
    return r if len(r) <= limit else r[: limit - 3] + "..."


class _Builder:
    def __init__(self, text: str, symbols: Mapping[str, sp.Symbol], what: str, create_symbols: bool):
        self.text = text
        self.symbols = symbols
        self.what = what
        self.create = create_symbols
        self.created: dict[str, sp.Symbol] = {}

    # ------------------------------------------------------------------ errors
    def fail(self, problem: str, token: str, fix: str) -> ExpressionError:
        return ExpressionError(
            f"{self.what} = {_short(self.text)}: {problem} (at {token!r}); {fix}", text=self.text, token=token
        )

    def segment(self, node: ast.AST) -> str:
        seg = ast.get_source_segment(self.text, node)
        return seg if seg else type(node).__name__

    def allowed_names(self) -> str:
        names = sorted(self.symbols)
        sym = ", ".join(names) if names else "none"
        return f"symbols: {sym}; functions: {', '.join(FUNCTIONS)}; constants: {', '.join(CONSTANTS)}"

    # ------------------------------------------------------------------ walk
    def build(self, node: ast.AST, depth: int) -> sp.Expr:
        if depth > MAX_DEPTH:
            raise self.fail(
                f"nested deeper than {MAX_DEPTH} levels", self.segment(node)[:40], "simplify or split the expression"
            )
        if isinstance(node, ast.Constant):
            return self.number(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            if type(node.op) not in _UNARY:
                raise self.fail("unsupported operator", type(node.op).__name__, "use only + - * / ** and parentheses")
            arg = self.build(node.operand, depth + 1)
            return -arg if isinstance(node.op, ast.USub) else arg
        if isinstance(node, ast.BinOp):
            # a chain a + b - c * d ... along the left spine is one level, however long
            spine = []
            cur: ast.AST = node
            while isinstance(cur, ast.BinOp):
                self.check_op(cur.op)
                spine.append(cur)
                if not isinstance(cur.op, _CHAIN):
                    break
                cur = cur.left
            # fold with one sp.Add / sp.Mul per run of + - or * / (repeated a + b is quadratic in sympy)
            kind = ""
            items = [self.build(spine[-1].left, depth + 1)]

            def collapse() -> sp.Expr:
                return sp.Add(*items) if kind == "+" else sp.Mul(*items) if kind == "*" else items[0]

            for b in reversed(spine):
                right = self.build(b.right, depth + 1)
                if isinstance(b.op, ast.Pow):
                    items, kind = [self.power(b, collapse(), right)], ""
                    continue
                fam = "+" if isinstance(b.op, (ast.Add, ast.Sub)) else "*"
                if fam != kind:
                    items, kind = [collapse()], fam
                if isinstance(b.op, ast.Sub):
                    right = -right
                elif isinstance(b.op, ast.Div):
                    right = sp.Pow(right, -1)
                items.append(right)
            return collapse()
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        what = _CONSTRUCTS.get(type(node), type(node).__name__)
        raise self.fail(f"{what} is not allowed", self.segment(node)[:40], "write plain arithmetic of symbols")

    def number(self, node: ast.Constant) -> sp.Expr:
        v = node.value
        if isinstance(v, bool) or v is None or v is Ellipsis:
            raise self.fail("not a number", repr(v), "write a number or a symbol")
        if isinstance(v, int):
            return sp.Integer(v)
        if isinstance(v, float):
            if not math.isfinite(v):
                raise self.fail("number out of range", self.segment(node), "write a finite number")
            return sp.Float(v)
        if isinstance(v, complex):
            raise self.fail("complex numbers are not allowed", self.segment(node), "models are real-valued")
        raise self.fail("strings and bytes are not allowed", self.segment(node)[:40], "write a number or a symbol")

    def name(self, node: ast.Name) -> sp.Expr:
        n = node.id
        if n in self.symbols:
            return self.symbols[n]
        if n in CONSTANTS:
            return CONSTANTS[n]
        if n in FUNCTIONS:
            raise self.fail(f"function {n} used without arguments", n, f"call it, e.g. {n}(x)")
        if self.create and not n.startswith("_"):
            return self.created.setdefault(n, sp.Symbol(n))
        raise self.fail(
            "unknown name", n, f"declare it (as a state, input or parameter); allowed {self.allowed_names()}"
        )

    def check_op(self, op: ast.operator) -> None:
        if type(op) not in _BINOPS:
            name = {ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.BitXor: "^", ast.BitAnd: "&",
                    ast.BitOr: "|", ast.LShift: "<<", ast.RShift: ">>"}.get(type(op), type(op).__name__)  # fmt: skip
            fix = "write powers as ** (not ^)" if name == "^" else "use only + - * / ** and parentheses"
            raise self.fail("unsupported operator", name, fix)

    def power(self, node: ast.BinOp, base: sp.Expr, exp: sp.Expr) -> sp.Expr:
        if exp.is_Number:
            # sympy computes numeric parts of base**exp exactly ((2*x)**n -> 2**n * x**n): bound their size
            if exp.is_Float and base.is_Number:
                try:
                    val = float(base) ** float(exp)
                except (OverflowError, ZeroDivisionError):
                    val = math.inf
                if isinstance(val, complex) or not math.isfinite(val):
                    raise self.fail(
                        "the power is not a finite real number", self.segment(node)[:40], "check the numbers"
                    )
            else:
                mag = math.ceil(abs(float(exp)))
                bits = max(
                    (max(int(r.p).bit_length(), int(r.q).bit_length()) for r in base.atoms(sp.Rational)
                     if abs(r) != 1 and r != 0),
                    default=0,
                )  # fmt: skip
                if bits * mag > _MAX_POWER_BITS:
                    raise self.fail(
                        f"the exact power is too large (about {float(bits * mag):.3g} bits)",
                        self.segment(node)[:40],
                        "write the number as a float (e.g. 1e300) or keep the exponent small",
                    )
        return base**exp

    def call(self, node: ast.Call, depth: int) -> sp.Expr:
        if not isinstance(node.func, ast.Name):
            raise self.fail(
                "only calls of math functions by name are allowed",
                self.segment(node.func)[:40],
                f"call one of: {', '.join(FUNCTIONS)}",
            )
        fname = node.func.id
        if fname not in FUNCTIONS:
            raise self.fail("call of a function that is not allowed", fname, f"call one of: {', '.join(FUNCTIONS)}")
        if node.keywords:
            kw = node.keywords[0]
            raise self.fail(
                "keyword arguments are not allowed", kw.arg or "**", f"pass the arguments of {fname} by position"
            )
        fn, arities = FUNCTIONS[fname]
        if len(node.args) not in arities:
            want = " or ".join(str(a) for a in arities)
            raise self.fail(
                f"{fname} takes {want} argument(s), got {len(node.args)}", self.segment(node)[:40], "fix the call"
            )
        args = [self.build(a, depth + 1) for a in node.args]
        return fn(*args)


def parse_expression(
    text: str,
    symbols: Mapping[str, sp.Symbol],
    *,
    what: str = "expression",
    create_symbols: bool = False,
) -> sp.Expr:
    """Parse a mathematical expression from text, without evaluating any Python.

    Parameters
    ----------
    text : str
        For example ``"v*cos(theta)"``, ``"3/p**2"`` or ``"-g + u/m"``.
    symbols : mapping of str to sympy.Symbol
        The names the text may use, with the symbols they stand for (so a
        state declared with ``real=True`` is the same symbol in the result).
        A name here takes precedence over the constants ``pi`` and ``E``.
    what : str
        How to name the text in error messages (``"f[1]"``).
    create_symbols : bool
        Make a plain :class:`sympy.Symbol` for a name that is neither in
        ``symbols`` nor a function or constant (default: refuse it).  Names
        starting with ``_`` are refused either way.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ExpressionError
        (a :class:`~hierflat.errors.ModelError`, so a ``ValueError``) naming
        the text and the offending token: syntax errors, unknown names,
        constructs other than arithmetic and calls of the functions in
        :data:`FUNCTIONS`, text longer than :data:`MAX_LENGTH` characters or
        nested deeper than :data:`MAX_DEPTH`, and exact powers too large to
        compute.

    Examples
    --------
    >>> import sympy as sp
    >>> p, v, theta = sp.symbols("p v theta")
    >>> parse_expression("3/p**2", {"p": p})
    3/p**2
    >>> parse_expression("v*cos(theta)", {"v": v, "theta": theta})
    v*cos(theta)
    >>> parse_expression("__import__('os').system('true')", {})
    Traceback (most recent call last):
    ...
    hierflat._safe_expr.ExpressionError: expression = "__import__('os').system('true')": only calls of math \
functions by name are allowed (at "__import__('os').system"); call one of: sin, cos, tan, asin, acos, atan, \
atan2, sinh, cosh, tanh, exp, log, sqrt, Abs, sign
    """
    if not isinstance(text, str):
        raise ExpressionError(
            f"{what} must be a string, got {type(text).__name__}", text=str(text)[:80], token=type(text).__name__
        )
    for k, s in symbols.items():
        if not isinstance(s, sp.Symbol):
            raise TypeError(f"symbols[{k!r}] must be a sympy Symbol, got {type(s).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(
            f"{what}: the text has {len(text)} characters, more than the {MAX_LENGTH} accepted; "
            f"split the model into smaller expressions or build it with sympy",
            text=text[:80],
            token=text[:20],
        )
    if not text.strip():
        raise ExpressionError(f"{what}: the text is empty; write an expression such as 'v*cos(theta)'", text=text)
    # bracket depth before parsing: Python's own parser stops at ~200 levels with a less helpful message
    level = deepest = 0
    for ch in text:
        if ch in "([{":
            level += 1
            deepest = max(deepest, level)
        elif ch in ")]}":
            level -= 1
    if deepest > MAX_DEPTH:
        raise ExpressionError(
            f"{what} = {_short(text)}: nested deeper than {MAX_DEPTH} levels of brackets; simplify the expression",
            text=text,
            token="(" * 3,
        )
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        col = (exc.offset or 1) - 1
        token = text.strip()[max(col - 5, 0) : col + 5] or text[:10]
        raise ExpressionError(
            f"{what} = {_short(text)}: not a valid expression ({exc.msg}, near {token!r}); "
            f"write arithmetic such as '-g + u/m' (powers as **)",
            text=text,
            token=token,
        ) from None
    except (RecursionError, MemoryError, ValueError) as exc:  # absurd nesting of unary operators, NUL bytes
        raise ExpressionError(
            f"{what} = {_short(text)}: cannot be parsed ({type(exc).__name__}); simplify the expression",
            text=text,
            token=text[:10],
        ) from None
    builder = _Builder(text.strip(), symbols, what, create_symbols)
    try:
        expr = builder.build(tree.body, 0)
    except RecursionError:  # pragma: no cover - MAX_DEPTH keeps the walk far below the limit
        raise ExpressionError(f"{what}: nested too deeply; simplify the expression", text=text) from None
    if not isinstance(expr, sp.Expr):  # pragma: no cover - every whitelisted node gives an Expr
        raise ExpressionError(f"{what} = {_short(text)}: is not a scalar expression", text=text)
    return expr
