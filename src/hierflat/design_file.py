"""Save a design to a file and load it back, safely: :func:`save_design`, :func:`load_design`.

A *design* is what the pipeline builds before anything runs: the model Σ0,
its feedback linearization (eq. 9), the certified simulation function of
Theorem 2 (M, K, λ, R, γ), the plan in the abstract space and the two- or
three-level controller that ties them together.  Two ways to move one:

**pickle, for trusted transport.**  Every design object pickles (``pickle``,
``cloudpickle``, and so Dask): a notebook, a worker process or a Dask worker
gets the object with its compiled T, a, b without re-deriving anything.
Unpickling runs whatever the pickle says, so only unpickle data you produced
yourself.

**the design file, for exchange.**  :func:`save_design` writes a JSON document
(``format: "hierflat-design"``, ``version: 1``; the fields are documented in
``docs/design_file_format.md``) that holds data only: names, expressions as
text, numbers.  :func:`load_design` never runs code from the file: the JSON is
parsed by :mod:`json`, expressions by :func:`hierflat._safe_expr.parse_expression`
(arithmetic and a fixed table of math functions, no ``eval``), and every
object is rebuilt through its public constructor and validated.  The file is
not trusted: the linearization is re-derived from the model, Theorem 1's
identities of the abstraction and Lemma 1's certificate of (M, K, λ) are
re-checked with numpy, and γ is recomputed; a file that fails a check is
refused with :class:`DesignVerificationError` naming the check.

Examples
--------
>>> import numpy as np, hierflat as hf                              # doctest: +SKIP
>>> hf.save_design(controller, "quadrotor.design.json")            # doctest: +SKIP
>>> ctrl = hf.load_design("quadrotor.design.json")                 # doctest: +SKIP
>>> hf.simulate(plant, ctrl, x0, (0.0, 20.0)).status               # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp
from sympy.printing.precedence import precedence
from sympy.printing.str import StrPrinter

from ._frozen import FrozenMap
from ._safe_expr import parse_expression
from .abstraction import Abstraction
from .controllers import ThreeLevelController, TrackingLoop, TwoLevelController
from .errors import NotLinearizableError
from .linearization import Linearization, feedback_linearize
from .planning import ConstrainedPlan, Plan, PlanReport, PolynomialPlan, StraightLinePlan
from .simfunction import SimulationFunction, certify_lemma1, gamma_gain, min_gamma_R, zero_lag_R
from .systems import ControlAffineSystem, LinearSystem

__all__ = [
    "FORMAT",
    "VERSION",
    "MAX_FILE_BYTES",
    "MAX_CERTIFICATE_TOL",
    "DesignFileError",
    "DesignVerificationError",
    "save_design",
    "load_design",
    "design_to_dict",
    "design_from_dict",
]

#: Value of the ``format`` field of every design file.
FORMAT = "hierflat-design"
#: Version of the format this module writes; it reads every version up to this one.
VERSION = 1
#: Largest design file :func:`load_design` reads (bytes).
MAX_FILE_BYTES = 64 * 2**20
#: Largest relative tolerance a file may ask the Lemma 1 certificate to use.
MAX_CERTIFICATE_TOL = 1e-6

_KINDS = (
    "system",
    "linearization",
    "simulation_function",
    "plan",
    "two_level_controller",
    "three_level_controller",
)
_R_RULES = ("min_gamma", "zero_lag", "given")
_FORMS = ("theorem1", "theorem3")


class DesignFileError(ValueError):
    """A design file cannot be written or read: not a design file, a newer version, malformed fields.

    The message names the file, the field (as a JSON path such as
    ``simulation_function.M[3]``) and how to fix it.
    """


class DesignVerificationError(DesignFileError):
    """A design file was read, but the design in it fails a check (certificate, abstraction, γ, ...).

    Attributes
    ----------
    check : str
        The check that failed, e.g. ``"Lemma 1 certificate (eq. 3)"``.
    """

    def __init__(self, message: str, *, check: str = ""):
        super().__init__(message)
        self.check = check


# =========================================================================== writing
class _ExactPrinter(StrPrinter):
    """``str`` of an expression, with floats written exactly (``repr``) so they read back bit for bit."""

    def _print_Float(self, expr):
        return repr(float(expr))

    def _print_Mul(self, expr):
        # a fractional coefficient is written in front, "(3/2)*x/(y + 1)": str's "3*x/(2*(y + 1))" would
        # read back as 3*x/(2*y + 2), because sympy distributes a number over a sum it multiplies alone
        coeff, rest = expr.as_coeff_Mul()
        if coeff.is_Rational and not coeff.is_Integer and rest is not sp.S.One:
            return f"({coeff.p}/{coeff.q})*{self.parenthesize(rest, precedence(expr))}"
        return super()._print_Mul(expr)


def _symbol_doc(s: sp.Symbol, where: str) -> dict:
    if type(s) is not sp.Symbol:
        raise DesignFileError(
            f"{where}: {s!r} is a {type(s).__name__}, not a plain sympy Symbol; a design file can hold only "
            f"plain Symbols. Build the model with sympy.symbols(...), or use pickle for trusted transport."
        )
    if not s.name.isidentifier() or s.name.startswith("_"):
        raise DesignFileError(
            f"{where}: the symbol name {s.name!r} cannot be written to a design file (it must be a Python-style "
            f"identifier not starting with '_'). Rename the symbol, or use pickle for trusted transport."
        )
    orig = getattr(s, "_assumptions_orig", None)
    assumptions = dict(orig) if orig is not None else dict(s.assumptions0)
    return {k: bool(v) for k, v in sorted(assumptions.items()) if v is not None}


def _expr_text(e: sp.Expr, symbols: Mapping[str, sp.Symbol], where: str) -> str:
    text = _ExactPrinter().doprint(e)
    try:
        back = parse_expression(text, symbols, what=where)
    except ValueError as exc:
        raise DesignFileError(
            f"{where} = {e} cannot be written to a design file: its text {text!r} is not accepted by the safe "
            f"expression reader ({exc}). Use only arithmetic, powers and the functions of "
            f"hierflat._safe_expr.FUNCTIONS, or use pickle for trusted transport."
        ) from None
    if back != e:
        raise DesignFileError(
            f"{where} = {e} does not read back exactly from its text {text!r} (read back as {back}); "
            f"a design file stores only expressions that round-trip. Write the expression with exact numbers "
            f"(sympy.Rational) or standard-precision floats, or use pickle for trusted transport."
        )
    return text


def _matrix(a) -> list:
    arr = np.asarray(a, dtype=float)
    return arr.tolist()


def _num(v) -> float | str | None:
    """A float, with non-finite values written as the strings "nan", "inf", "-inf" (strict JSON)."""
    if v is None:
        return None
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _array_nonfinite(a) -> Any:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 0:
        return _num(arr)
    return [_array_nonfinite(x) for x in arr]


def _model_doc(sys: ControlAffineSystem) -> dict:
    table: dict[str, sp.Symbol] = {}
    sym_docs: dict[str, dict] = {}
    for group, syms in (("states", sys.states), ("inputs", sys.inputs), ("params", tuple(sys.params))):
        for s in syms:
            if s.name in table and table[s.name] != s:
                raise DesignFileError(
                    f"model {sys.name!r}: two different symbols are named {s.name!r} (different assumptions); "
                    f"a design file identifies symbols by name. Rename one of them."
                )
            sym_docs[s.name] = _symbol_doc(s, f"model.{group}")
            table[s.name] = s
    n, m = sys.n, sys.m
    return {
        "name": sys.name,
        "symbols": sym_docs,
        "states": [s.name for s in sys.states],
        "inputs": [s.name for s in sys.inputs],
        "params": {s.name: float(v) for s, v in sys.params.items()},
        "f": [_expr_text(sys.f[i], table, f"model.f[{i}]") for i in range(n)],
        "g": [[_expr_text(sys.g[i, j], table, f"model.g[{i}][{j}]") for j in range(m)] for i in range(n)],
        "outputs": [_expr_text(e, table, f"model.outputs[{i}]") for i, e in enumerate(sys.outputs)],
        "output_names": list(sys.output_names),
    }


def _given_model(lin: Linearization) -> ControlAffineSystem:
    """The model as the user gave it (before an input transformation, which the loader finds again)."""
    return lin.system if lin.original_system is None else lin.original_system


def _linearization_doc(lin: Linearization) -> dict:
    doc = {
        "prolongation": {str(k): int(v) for k, v in lin.prolongation.items()},
        "singular_tol": float(lin.singular_tol),
        "relative_degrees": [int(r) for r in lin.relative_degrees],
    }
    tr = lin.input_transform
    if tr is not None:  # (a record: the loader finds the transformation again and compares it with this)
        doc["input_transform"] = {
            "kind": tr.kind,
            "new_inputs": [str(w) for w in tr.new_inputs],
            "equations": {str(w): _ExactPrinter().doprint(e) for w, e in tr.equations()},
        }
    return doc


def _linear_system_doc(sys: LinearSystem) -> dict:
    return {"A": _matrix(sys.A), "B": _matrix(sys.B), "C": _matrix(sys.C)}


def _sf_doc(sf: SimulationFunction) -> dict:
    ab = sf.abstraction
    return {
        "system": _linear_system_doc(sf.system),
        "abstraction": {
            "form": ab.form,
            "P": _matrix(ab.P),
            "Pi": _matrix(ab.Pi),
            "D": _matrix(ab.D),
            "E": _matrix(ab.E),
            "F": _matrix(ab.F),
            "G": _matrix(ab.G),
            "H": _matrix(ab.H),
            "Q": _matrix(ab.Q),
            "chains": None if ab.chains is None else [[int(i) for i in c] for c in ab.chains],
        },
        "M": _matrix(sf.M),
        "K": _matrix(sf.K),
        "R": _matrix(sf.R),
        "decay": float(sf.decay),
        "gamma_gain": float(sf.gamma_gain),
        "R_rule": str(sf.R_rule),
        "K_given": bool(sf.K_given),
        "region": None if sf.region is None else [float(v) for v in sf.region],
        "blocks": [[int(i) for i in b] for b in sf.blocks],
        "lmi_margin": float(sf.lmi_margin),
        "tol": float(sf.tol),
        "solve_time": float(sf.solve_time),
    }


def _report_doc(rep: PlanReport) -> dict:
    return {
        "feasible": bool(rep.feasible),
        "worst": _num(rep.worst),
        "worst_constraint": str(rep.worst_constraint),
        "worst_time": _num(rep.worst_time),
        "constraint_max": {str(k): _num(v) for k, v in rep.constraint_max.items()},
        "min_singular_margin": _num(rep.min_singular_margin),
        "min_singular_margin_time": _num(rep.min_singular_margin_time),
        "grid": _array_nonfinite(rep.grid),
        "x": _array_nonfinite(rep.x),
        "w": _array_nonfinite(rep.w),
        "x_min": _array_nonfinite(rep.x_min),
        "x_max": _array_nonfinite(rep.x_max),
        "w_min": _array_nonfinite(rep.w_min),
        "w_max": _array_nonfinite(rep.w_max),
        "state_names": list(rep.state_names),
        "input_names": list(rep.input_names),
        "boundary_error_t0": None if rep.boundary_error_t0 is None else _array_nonfinite(rep.boundary_error_t0),
        "boundary_error_tf": None if rep.boundary_error_tf is None else _array_nonfinite(rep.boundary_error_tf),
        "tolerance": _num(rep.tolerance),
        "cost": _num(rep.cost),
        "iterations": None if rep.iterations is None else int(rep.iterations),
        "solve_time": _num(rep.solve_time),
        "message": str(rep.message),
    }


def _plan_doc(plan) -> dict:
    common = {
        "t0": float(plan.t0),
        "tf": float(plan.tf),
        "names": None if plan.names is None else list(plan.names),
        "hold": bool(plan.hold),
    }
    if type(plan) is StraightLinePlan:
        return {"kind": "straight_line", **common, "z0": _matrix(plan.z0), "zf": _matrix(plan.zf)}
    if type(plan) is PolynomialPlan:
        return {"kind": "polynomial", **common, "coeffs": _matrix(plan.coeffs)}
    if type(plan) is ConstrainedPlan:
        fixed = {}
        for k, v in plan.fixed.items():
            if isinstance(v, Plan):
                fixed[str(k)] = {"plan": _plan_doc(v)}
            else:
                try:
                    fixed[str(k)] = {"value": float(v)}
                except (TypeError, ValueError):
                    raise DesignFileError(
                        f"plan.fixed[{k!r}] = {v!r} is neither a number nor a hierflat plan; it cannot be "
                        f"written to a design file (use pickle for trusted transport)"
                    ) from None
        return {
            "kind": "constrained",
            **common,
            "coeffs": _matrix(plan.coeffs),
            "fixed": fixed,
            "report": _report_doc(plan.report),
        }
    raise DesignFileError(
        f"a {type(plan).__name__} cannot be written to a design file: only the plans of hierflat.planning "
        f"(straight_line, polynomial, polynomial_from_states, constrained) are data. Fit your plan with "
        f"hierflat.planning.polynomial(...), or use pickle for trusted transport."
    )


def _aux_doc(ctrl) -> dict:
    out = {}
    for i, loop in ctrl.auxiliary.items():
        name = ctrl.layout.names[i]
        if callable(loop.reference):
            raise DesignFileError(
                f"the auxiliary loop for output {name!r} follows a callable reference {loop.reference!r}; code "
                f"cannot be written to a design file. Give it a constant reference, or use pickle for trusted "
                f"transport."
            )
        out[name] = {"gains": _matrix(loop.gains), "reference": float(loop.reference)}
    return out


def _controller_doc(ctrl) -> dict:
    lay = ctrl.layout
    doc: dict[str, Any] = {
        "outputs": [lay.names[i] for i in lay.abstracted],
        "auxiliary": _aux_doc(ctrl),
    }
    if isinstance(ctrl, ThreeLevelController):
        doc["tracking_gains"] = {lay.names[i]: _matrix(g) for i, g in zip(lay.abstracted, ctrl.tracking_gains)}
        doc["xi_d0"] = "measured" if isinstance(ctrl.xi_d0, str) else _matrix(ctrl.xi_d0)
    return doc


def design_to_dict(obj) -> dict:
    """The design-file document (a JSON-compatible dict) of ``obj``; see :func:`save_design`."""
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION}
    from . import __version__

    doc["hierflat_version"] = __version__
    if isinstance(obj, (TwoLevelController, ThreeLevelController)):
        three = isinstance(obj, ThreeLevelController)
        doc["kind"] = "three_level_controller" if three else "two_level_controller"
        lin = obj.linearization
        doc["model"] = _model_doc(_given_model(lin))
        doc["linearization"] = _linearization_doc(lin)
        doc["simulation_function"] = _sf_doc(obj.simulation_function)
        doc["plan"] = _plan_doc(obj.plan)
        doc["controller"] = _controller_doc(obj)
    elif isinstance(obj, Linearization):
        doc["kind"] = "linearization"
        doc["model"] = _model_doc(_given_model(obj))
        doc["linearization"] = _linearization_doc(obj)
    elif isinstance(obj, ControlAffineSystem):
        doc["kind"] = "system"
        doc["model"] = _model_doc(obj)
    elif isinstance(obj, SimulationFunction):
        doc["kind"] = "simulation_function"
        doc["simulation_function"] = _sf_doc(obj)
    elif isinstance(obj, Plan):
        doc["kind"] = "plan"
        doc["plan"] = _plan_doc(obj)
    else:
        raise TypeError(
            f"save_design takes a TwoLevelController, ThreeLevelController, Linearization, ControlAffineSystem, "
            f"SimulationFunction or plan; got {type(obj).__name__}"
        )
    return doc


_LEAF_LIST = re.compile(r"\[\s+([^\[\]{}]*?)\s+\]")


def _dumps(doc: dict) -> str:
    """Indented JSON with innermost lists (matrix rows, name lists) on one line each."""
    text = json.dumps(doc, indent=1, allow_nan=False, ensure_ascii=False)
    # JSON strings cannot hold a raw newline, so every newline matched here lies between tokens
    return _LEAF_LIST.sub(lambda mo: "[" + re.sub(r"\s*\n\s*", " ", mo.group(1)) + "]", text) + "\n"


def save_design(obj, path: str | os.PathLike) -> Path:
    """Write a design to a JSON design file (data only; see ``docs/design_file_format.md``).

    Parameters
    ----------
    obj : TwoLevelController, ThreeLevelController, Linearization, ControlAffineSystem, SimulationFunction or Plan
        A controller saves the whole design: model, linearization settings,
        simulation function, plan and controller settings.
    path : str or path-like
        Where to write; the file is replaced atomically (written beside it,
        then renamed).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    DesignFileError
        If part of the design is code rather than data (a callable reference,
        a custom plan class) or an expression does not read back exactly.
        Pickle such designs instead (trusted transport only).
    """
    doc = design_to_dict(obj)
    text = _dumps(doc)
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


# =========================================================================== reading
class _Reader:
    """Typed access to the untrusted document, with the JSON path in every message."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, problem: str, fix: str = "") -> DesignFileError:
        tail = f" {fix}" if fix else ""
        return DesignFileError(f"{self.source}: {path}: {problem}.{tail}")

    def obj(self, doc, path: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> dict:
        if not isinstance(doc, dict):
            raise self.fail(path, f"must be a JSON object, got {type(doc).__name__}")
        missing = [k for k in required if k not in doc]
        if missing:
            raise self.fail(path, f"missing field(s) {', '.join(missing)}", "The file is incomplete or damaged.")
        unknown = sorted(set(doc) - set(required) - set(optional))
        if unknown:
            raise self.fail(
                path,
                f"unknown field(s) {', '.join(map(repr, unknown))}",
                f"A version-{VERSION} design file has exactly the documented fields; the file was edited or "
                f"written by a newer hierflat.",
            )
        return doc

    def str_(self, v, path: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(v, str):
            raise self.fail(path, f"must be a string, got {type(v).__name__}")
        if choices is not None and v not in choices:
            raise self.fail(path, f"is {v!r}; expected one of {', '.join(map(repr, choices))}")
        return v

    def bool_(self, v, path: str) -> bool:
        if not isinstance(v, bool):
            raise self.fail(path, f"must be true or false, got {v!r}")
        return v

    def int_(self, v, path: str, minimum: int = 0) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise self.fail(path, f"must be an integer >= {minimum}, got {v!r}")
        return v

    def float_(self, v, path: str, *, nonfinite: bool = False, optional: bool = False) -> float | None:
        if v is None and optional:
            return None
        if nonfinite and v in ("nan", "inf", "-inf"):
            return float(v)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(path, f"must be a number, got {v!r}")
        out = float(v)
        if not math.isfinite(out):
            raise self.fail(path, f"must be finite, got {v!r}")
        return out

    def array(self, v, path: str, ndim: int, *, shape: tuple | None = None, nonfinite: bool = False) -> np.ndarray:
        def walk(x, p, depth):
            if depth == ndim:
                return self.float_(x, p, nonfinite=nonfinite)
            if not isinstance(x, list):
                raise self.fail(p, f"must be a {ndim - depth}-d list of numbers, got {type(x).__name__}")
            return [walk(e, f"{p}[{k}]", depth + 1) for k, e in enumerate(x)]

        data = walk(v, path, 0)
        try:
            arr = np.array(data, dtype=float)
        except ValueError:
            raise self.fail(path, "is ragged (rows of different lengths)") from None
        if arr.ndim != ndim:
            raise self.fail(path, f"must be a {ndim}-d array (rows of equal length), got shape {arr.shape}")
        if shape is not None:
            want = tuple(arr.shape[k] if s is None else s for k, s in enumerate(shape))
            if arr.shape != want:
                raise self.fail(path, f"has shape {arr.shape}; expected {want}")
        return arr

    def names(self, v, path: str) -> list[str]:
        if not isinstance(v, list):
            raise self.fail(path, f"must be a list of names, got {type(v).__name__}")
        return [self.str_(s, f"{path}[{k}]") for k, s in enumerate(v)]


def _symbol_table(rd: _Reader, doc: dict, path: str) -> dict[str, sp.Symbol]:
    from sympy.core.assumptions import _assume_defined

    if not isinstance(doc, dict):
        raise rd.fail(path, "must be an object {name: {assumption: true/false}}")
    table = {}
    for name, assumptions in doc.items():
        p = f"{path}.{name}"
        if not name.isidentifier() or name.startswith("_"):
            raise rd.fail(p, f"{name!r} is not a valid symbol name (an identifier not starting with '_')")
        if not isinstance(assumptions, dict):
            raise rd.fail(p, 'must be an object of assumptions, e.g. {"real": true}')
        kw = {}
        for key, val in assumptions.items():
            if key not in _assume_defined:
                raise rd.fail(
                    f"{p}.{key}", "is not a sympy assumption", f"Known: {', '.join(sorted(_assume_defined))}."
                )
            kw[key] = rd.bool_(val, f"{p}.{key}")
        try:
            table[name] = sp.Symbol(name, **kw)
        except (ValueError, TypeError) as exc:  # inconsistent assumptions, e.g. positive and negative
            raise rd.fail(p, f"inconsistent assumptions ({exc})") from None
    return table


def _read_model(rd: _Reader, doc) -> ControlAffineSystem:
    keys = ("name", "symbols", "states", "inputs", "params", "f", "g", "outputs", "output_names")
    doc = rd.obj(doc, "model", keys)
    table = _symbol_table(rd, doc["symbols"], "model.symbols")

    def lookup(names, path):
        out = []
        for k, nm in enumerate(rd.names(names, path)):
            if nm not in table:
                raise rd.fail(f"{path}[{k}]", f"{nm!r} is not declared in model.symbols")
            out.append(table[nm])
        return out

    states = lookup(doc["states"], "model.states")
    inputs = lookup(doc["inputs"], "model.inputs")
    pdoc = doc["params"]
    if not isinstance(pdoc, dict):
        raise rd.fail("model.params", "must be an object {name: value}")
    params = {}
    for nm, v in pdoc.items():
        if nm not in table:
            raise rd.fail(f"model.params.{nm}", f"{nm!r} is not declared in model.symbols")
        params[table[nm]] = rd.float_(v, f"model.params.{nm}")

    def expr(text, path):
        return parse_expression(rd.str_(text, path), table, what=f"{rd.source}: {path}")

    n, m = len(states), len(inputs)
    if not isinstance(doc["f"], list) or len(doc["f"]) != n:
        raise rd.fail("model.f", f"must be a list of {n} expressions (one per state)")
    f = [expr(t, f"model.f[{i}]") for i, t in enumerate(doc["f"])]
    if not isinstance(doc["g"], list) or len(doc["g"]) != n:
        raise rd.fail("model.g", f"must be {n} rows (one per state) of {m} expressions (one per input)")
    g = []
    for i, row in enumerate(doc["g"]):
        if not isinstance(row, list) or len(row) != m:
            raise rd.fail(f"model.g[{i}]", f"must be a list of {m} expressions (one per input)")
        g.append([expr(t, f"model.g[{i}][{j}]") for j, t in enumerate(row)])
    if not isinstance(doc["outputs"], list):
        raise rd.fail("model.outputs", "must be a list of expressions")
    outputs = [expr(t, f"model.outputs[{i}]") for i, t in enumerate(doc["outputs"])]
    return ControlAffineSystem(
        states=states,
        inputs=inputs,
        f=f,
        g=g,
        outputs=outputs,
        params=params,
        name=rd.str_(doc["name"], "model.name"),
        output_names=rd.names(doc["output_names"], "model.output_names"),
    )


def _read_linearization(rd: _Reader, doc, model: ControlAffineSystem) -> Linearization:
    doc = rd.obj(doc, "linearization", ("prolongation", "singular_tol", "relative_degrees"), ("input_transform",))
    pro = doc["prolongation"]
    if not isinstance(pro, dict):
        raise rd.fail("linearization.prolongation", "must be an object {input name: number of integrators}")
    spec = {
        rd.str_(k, "linearization.prolongation"): rd.int_(v, f"linearization.prolongation.{k}") for k, v in pro.items()
    }
    tol = rd.float_(doc["singular_tol"], "linearization.singular_tol")
    if not 0.0 <= tol < 1.0:
        raise rd.fail("linearization.singular_tol", f"must be a number in [0, 1), got {tol!r}")
    rs = doc["relative_degrees"]
    if not isinstance(rs, list):
        raise rd.fail("linearization.relative_degrees", "must be a list of integers")
    recorded = tuple(rd.int_(r, f"linearization.relative_degrees[{k}]", 1) for k, r in enumerate(rs))
    # re-derived from the model: the file's own T, a, b are never used
    if "input_transform" in doc:
        lin = _read_transformed(rd, doc["input_transform"], model, spec, tol)
    else:
        foreign = sorted(set(spec) - set(model.input_names))
        if foreign:
            raise rd.fail(
                "linearization.prolongation",
                f"names {', '.join(map(repr, foreign))}, which {'is' if len(foreign) == 1 else 'are'} not an input "
                f"of the model {list(model.input_names)}",
                "A design found after an input transformation prolongs its new inputs and records the "
                "transformation in linearization.input_transform; the file lacks it (edited or damaged).",
            )
        lin = feedback_linearize(model, prolong=spec or None, singular_tol=tol)
    if tuple(lin.relative_degrees) != recorded:
        raise DesignVerificationError(
            f"{rd.source}: the model's linearization has relative degrees {lin.relative_degrees}, but the file "
            f"records {recorded}: the model or the prolongation was changed after the design was saved. "
            f"Save the design again from its source.",
            check="relative degrees",
        )
    return lin


def _read_transformed(rd: _Reader, doc, model: ControlAffineSystem, spec: dict, tol: float) -> Linearization:
    """The linearization of a design found after an input transformation, found again and compared with the file.

    The file records the transformation (its kind, new inputs and equations ``w = α(x) + β(x) w̃``) and the
    prolongation of its new inputs; the loader runs the same search (``prolong="auto"``) on the file's model
    and accepts the design only if it finds that transformation (the equations equal at sample points) and
    that prolongation.
    """
    doc = rd.obj(doc, "linearization.input_transform", ("kind", "new_inputs", "equations"))
    kind = rd.str_(doc["kind"], "linearization.input_transform.kind")
    new_inputs = rd.names(doc["new_inputs"], "linearization.input_transform.new_inputs")
    eqs = doc["equations"]
    if not isinstance(eqs, dict) or sorted(eqs) != sorted(model.input_names):
        raise rd.fail(
            "linearization.input_transform.equations",
            f"must be an object with one expression per model input {list(model.input_names)}",
        )
    table = {str(s_): s_ for s_ in (*model.states, *model.params)}
    own_inputs = {str(w): w for w in model.inputs}  # (an input the transformation keeps keeps its name)
    twice = sorted({nm for nm in new_inputs if new_inputs.count(nm) > 1})
    if twice:
        raise rd.fail("linearization.input_transform.new_inputs", f"names {', '.join(map(repr, twice))} twice")
    for nm in new_inputs:
        if nm in table:
            what = "state" if nm in model.state_names else "parameter"
            raise rd.fail("linearization.input_transform.new_inputs", f"{nm!r} is a {what} of the model")
        table[nm] = own_inputs.get(nm) or sp.Symbol(nm, real=True)
    recorded = {
        w: parse_expression(
            rd.str_(t, f"linearization.input_transform.equations.{w}"), table,
            what=f"{rd.source}: linearization.input_transform.equations.{w}",
        )
        for w, t in eqs.items()
    }  # fmt: skip
    saved = f"{'; '.join(f'{w} = {e}' for w, e in recorded.items())} ({kind}), prolonging {spec}"
    try:
        lin = feedback_linearize(model, prolong="auto", singular_tol=tol, max_prolongation=max(1, sum(spec.values())))
    except NotLinearizableError as exc:
        raise DesignVerificationError(
            f"{rd.source}: the file's design was linearized after the input transformation {saved}, but its model "
            f"is no longer linearizable that way ({str(exc).splitlines()[0]}); the model was changed after the "
            f"design was saved. Save the design again from its source.",
            check="input transformation",
        ) from None
    found = lin.input_transform
    same = (
        found is not None
        and found.kind == kind
        and [str(w) for w in found.new_inputs] == list(new_inputs)
        and {str(k): int(v) for k, v in lin.prolongation.items()} == spec
        and _same_equations(found, recorded, model)
    )
    if not same:
        now = "no transformation" if found is None else f"{found.describe()}, prolonging {dict(lin.prolongation)}"
        raise DesignVerificationError(
            f"{rd.source}: the file records the input transformation {saved}, but its model gives {now}: the "
            f"model or the file was changed after the design was saved (or it was saved by another version of "
            f"hierflat's search). Save the design again from its source.",
            check="input transformation",
        )
    return lin


def _same_equations(found, recorded: dict, model: ControlAffineSystem, points: int = 8) -> bool:
    """Whether ``found``'s equations equal the recorded ones at sample points (states, new inputs by name)."""
    rng = np.random.default_rng(0)
    mine = dict((str(w), e) for w, e in found.equations())
    names = [*model.state_names, *(str(w) for w in found.new_inputs)]
    params = {str(k): float(v) for k, v in model.params.items()}
    good = 0
    for _ in range(points):
        at = dict(zip(names, rng.uniform(0.1, 0.9, len(names)), strict=True)) | params
        for w, e in recorded.items():
            a, b = (x.subs({s_: at[str(s_)] for s_ in x.free_symbols if str(s_) in at}).evalf(30) for x in (e, mine[w]))
            if a.free_symbols or b.free_symbols:  # (a name the other side does not have)
                return False
            a, b = complex(a), complex(b)
            if not (math.isfinite(abs(a)) and math.isfinite(abs(b))):
                continue
            if abs(a - b) > 1e-9 * max(1.0, abs(a)):
                return False
            good += 1
    return good > 0


#: Agreement of R with its rule: R solves a linear system of condition number
#: κ; double precision gives it to about κ·ε relatively (ε = 2.2e-16), so
#: ‖R − rule(M, K)‖ ≤ (1e-9 + 1e3·κ·ε)·‖rule(M, K)‖ passes whenever the file
#: holds what the design computed, while an R of another rule differs by O(1).
_R_REL_TOL = 1e-9
#: Closed-loop poles of a synthesized K may lie outside the recorded disk by
#: this much relative to (radius + |centre|): the LMI solver meets the disk
#: constraint to about 1e-8 relatively.
_REGION_REL_TOL = 1e-6


def _check_R_rule(rd: _Reader, system: LinearSystem, ab: Abstraction, M, K, R, rule: str) -> None:
    """``R`` must be what its rule gives for the file's M (min_gamma) or K (zero_lag)."""
    if rule == "given":
        return
    try:
        if rule == "min_gamma":
            expected = min_gamma_R(system, ab, M)
            kappa = np.linalg.cond(system.B.T @ M @ system.B)
            how = "(BᵀMB)⁻¹BᵀMPG from the file's M (eq. 6)"
        else:
            expected = zero_lag_R(system, ab, K)
            Acl = system.A + system.B @ K
            kappa = np.linalg.cond(Acl) * np.linalg.cond(system.C @ np.linalg.solve(Acl, system.B))
            how = "(C(A+BK)⁻¹B)⁻¹C(A+BK)⁻¹PG from the file's K"
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignVerificationError(
            f"{rd.source}: simulation_function.R_rule = {rule!r}, but that rule cannot be evaluated for the "
            f"file's matrices ({exc}): the file was damaged or edited. Save the design again from its source.",
            check="R rule",
        ) from None
    scale = float(np.linalg.norm(expected))
    err = float(np.linalg.norm(R - expected))
    tol = (_R_REL_TOL + 1e3 * np.finfo(float).eps * float(kappa)) * scale
    if not err <= tol:
        raise DesignVerificationError(
            f"{rd.source}: simulation_function.R does not follow R_rule = {rule!r}: {how} differs from the "
            f"recorded R by {err:.3g} (allowed {tol:.3g}, relative to ‖R‖ = {scale:.3g}): the file was damaged "
            f"or edited. Save the design again from its source.",
            check="R rule",
        )


def _check_region(rd: _Reader, system: LinearSystem, K, region: tuple[float, float]) -> None:
    """The closed-loop poles of a synthesized K must lie in the recorded disk ``|s - centre| <= radius``."""
    centre, radius = region
    if not (math.isfinite(centre) and math.isfinite(radius) and radius > 0):
        raise rd.fail("simulation_function.region", f"needs a finite centre and a radius > 0, got {list(region)}")
    poles = np.linalg.eigvals(system.A + system.B @ K)
    dist = np.abs(poles - centre)
    slack = _REGION_REL_TOL * (radius + abs(centre))
    worst = int(np.argmax(dist - radius))
    if not dist[worst] <= radius + slack:
        raise DesignVerificationError(
            f"{rd.source}: simulation_function.region = [{centre!r}, {radius!r}] says the closed-loop poles "
            f"of A+BK lie in the disk |s - ({centre:g})| <= {radius:g}, but the pole {poles[worst]:.6g} is at "
            f"distance {dist[worst]:.6g}: the file was damaged or edited. Save the design again from its source.",
            check="pole region",
        )


def _read_sf(rd: _Reader, doc) -> SimulationFunction:
    keys = (
        "system", "abstraction", "M", "K", "R", "decay", "gamma_gain", "R_rule",
        "K_given", "region", "blocks", "lmi_margin", "tol", "solve_time",
    )  # fmt: skip
    doc = rd.obj(doc, "simulation_function", keys)
    sd = rd.obj(doc["system"], "simulation_function.system", ("A", "B", "C"))
    A = rd.array(sd["A"], "simulation_function.system.A", 2)
    n = A.shape[0]
    B = rd.array(sd["B"], "simulation_function.system.B", 2, shape=(n, None))
    C = rd.array(sd["C"], "simulation_function.system.C", 2, shape=(None, n))
    system = LinearSystem(A, B, C)
    m = B.shape[1]
    ad = rd.obj(
        doc["abstraction"],
        "simulation_function.abstraction",
        ("form", "P", "Pi", "D", "E", "F", "G", "H", "Q", "chains"),
    )
    pa = "simulation_function.abstraction"
    P = rd.array(ad["P"], f"{pa}.P", 2, shape=(n, None))
    p = P.shape[1]
    G = rd.array(ad["G"], f"{pa}.G", 2, shape=(p, None))
    k = G.shape[1]
    mats = {
        "P": P,
        "Pi": rd.array(ad["Pi"], f"{pa}.Pi", 2, shape=(p, n)),
        "D": rd.array(ad["D"], f"{pa}.D", 2, shape=(n, None)),
        "E": rd.array(ad["E"], f"{pa}.E", 2, shape=(None, n)),
        "F": rd.array(ad["F"], f"{pa}.F", 2, shape=(p, p)),
        "G": G,
        "H": rd.array(ad["H"], f"{pa}.H", 2, shape=(C.shape[0], p)),
        "Q": rd.array(ad["Q"], f"{pa}.Q", 2, shape=(m, p)),
    }
    chains = ad["chains"]
    if chains is not None:
        if not isinstance(chains, list):
            raise rd.fail(f"{pa}.chains", "must be null or a list of lists of state indices")
        chains = tuple(
            tuple(rd.int_(i, f"{pa}.chains[{a}][{b}]") for b, i in enumerate(c if isinstance(c, list) else [None]))
            for a, c in enumerate(chains)
        )
    ab = Abstraction(system=system, form=rd.str_(ad["form"], f"{pa}.form", _FORMS), chains=chains, **mats)
    rep = ab.verify()
    if not rep.passed:
        raise DesignVerificationError(
            f"{rd.source}: the abstraction in simulation_function.abstraction fails Theorem 1's identities "
            f"({', '.join(rep.failed)}; largest residual {rep.max_residual:.3g}): the file was damaged or "
            f"edited. Save the design again from its source.",
            check="abstraction (Theorem 1)",
        )
    M = rd.array(doc["M"], "simulation_function.M", 2, shape=(n, n))
    K = rd.array(doc["K"], "simulation_function.K", 2, shape=(m, n))
    R = rd.array(doc["R"], "simulation_function.R", 2, shape=(m, k))
    decay = rd.float_(doc["decay"], "simulation_function.decay")
    if not decay > 0:
        raise rd.fail("simulation_function.decay", f"λ must be positive, got {decay!r}")
    tol = rd.float_(doc["tol"], "simulation_function.tol")
    if not 0 < tol <= MAX_CERTIFICATE_TOL:
        raise DesignVerificationError(
            f"{rd.source}: simulation_function.tol = {tol!r} is outside (0, {MAX_CERTIFICATE_TOL:g}]: a design "
            f"file cannot loosen the Lemma 1 certificate. Redesign with a tighter tol.",
            check="certificate tolerance",
        )
    cert = certify_lemma1(system, M, K, decay, tol=tol)
    if not cert.passed:
        raise DesignVerificationError(
            f"{rd.source}: the simulation function fails the Lemma 1 certificate (eq. 3) re-checked with "
            f"numpy: {cert.message}. The file was damaged or edited; its bound (7) cannot be trusted. Save the "
            f"design again from its source.",
            check="Lemma 1 certificate (eq. 3)",
        )
    gain = gamma_gain(M, B, R, P @ G, decay)
    recorded = rd.float_(doc["gamma_gain"], "simulation_function.gamma_gain")
    if not abs(recorded - gain) <= 1e-9 * max(abs(gain), 1e-300):
        raise DesignVerificationError(
            f"{rd.source}: simulation_function.gamma_gain = {recorded!r}, but ‖√M (BR − PG)‖₂/λ recomputed "
            f"from the file's M, R, P, G, λ is {gain!r} (eq. 5): the file was damaged or edited. Save the design "
            f"again from its source.",
            check="gamma (eq. 5)",
        )
    region = doc["region"]
    if region is not None:
        if not isinstance(region, list) or len(region) != 2:
            raise rd.fail("simulation_function.region", "must be null or [centre, radius]")
        region = tuple(rd.float_(v, f"simulation_function.region[{i}]") for i, v in enumerate(region))
    R_rule = rd.str_(doc["R_rule"], "simulation_function.R_rule", _R_RULES)
    K_given = rd.bool_(doc["K_given"], "simulation_function.K_given")
    _check_R_rule(rd, system, ab, M, K, R, R_rule)
    if region is not None and not K_given:
        _check_region(rd, system, K, region)
    blocks = doc["blocks"]
    if not isinstance(blocks, list) or not all(isinstance(b, list) for b in blocks):
        raise rd.fail("simulation_function.blocks", "must be a list of lists of state indices")
    blocks = tuple(
        tuple(rd.int_(i, f"simulation_function.blocks[{a}][{b}]") for b, i in enumerate(blk))
        for a, blk in enumerate(blocks)
    )
    return SimulationFunction(
        system=system,
        abstraction=ab,
        M=M,
        K=K,
        R=R,
        decay=decay,
        gamma_gain=gain,
        R_rule=R_rule,
        K_given=K_given,
        region=region,
        blocks=blocks,
        lmi_margin=rd.float_(doc["lmi_margin"], "simulation_function.lmi_margin"),
        tol=tol,
        solve_time=rd.float_(doc["solve_time"], "simulation_function.solve_time"),
    )


def _read_report(rd: _Reader, doc, path: str) -> PlanReport:
    keys = (
        "feasible", "worst", "worst_constraint", "worst_time", "constraint_max", "min_singular_margin",
        "min_singular_margin_time", "grid", "x", "w", "x_min", "x_max", "w_min", "w_max", "state_names",
        "input_names", "boundary_error_t0", "boundary_error_tf", "tolerance", "cost", "iterations",
        "solve_time", "message",
    )  # fmt: skip
    doc = rd.obj(doc, path, keys)

    def arr(key, ndim):
        return rd.array(doc[key], f"{path}.{key}", ndim, nonfinite=True)

    def opt_arr(key):
        return None if doc[key] is None else arr(key, 1)

    def num(key, optional=False):
        return rd.float_(doc[key], f"{path}.{key}", nonfinite=True, optional=optional)

    cmax = doc["constraint_max"]
    if not isinstance(cmax, dict):
        raise rd.fail(f"{path}.constraint_max", "must be an object {label: value}")
    msg = rd.str_(doc["message"], f"{path}.message")
    note = "(restored from a design file; not re-checked against the constraints)"
    return PlanReport(
        feasible=rd.bool_(doc["feasible"], f"{path}.feasible"),
        worst=num("worst"),
        worst_constraint=rd.str_(doc["worst_constraint"], f"{path}.worst_constraint"),
        worst_time=num("worst_time"),
        constraint_max=FrozenMap(
            {str(k): rd.float_(v, f"{path}.constraint_max.{k}", nonfinite=True) for k, v in cmax.items()}
        ),
        min_singular_margin=num("min_singular_margin"),
        min_singular_margin_time=num("min_singular_margin_time"),
        grid=arr("grid", 1),
        x=arr("x", 2),
        w=arr("w", 2),
        x_min=arr("x_min", 1),
        x_max=arr("x_max", 1),
        w_min=arr("w_min", 1),
        w_max=arr("w_max", 1),
        state_names=tuple(rd.names(doc["state_names"], f"{path}.state_names")),
        input_names=tuple(rd.names(doc["input_names"], f"{path}.input_names")),
        boundary_error_t0=opt_arr("boundary_error_t0"),
        boundary_error_tf=opt_arr("boundary_error_tf"),
        tolerance=num("tolerance"),
        cost=num("cost", optional=True),
        iterations=None if doc["iterations"] is None else rd.int_(doc["iterations"], f"{path}.iterations"),
        solve_time=num("solve_time", optional=True),
        message=f"{msg} {note}".strip() if note not in msg else msg,
    )


def _read_plan(rd: _Reader, doc, path: str = "plan"):
    if not isinstance(doc, dict):
        raise rd.fail(path, "must be a JSON object")
    kind = rd.str_(doc.get("kind"), f"{path}.kind", ("straight_line", "polynomial", "constrained"))
    common = ("kind", "t0", "tf", "names", "hold")
    extra = {"straight_line": ("z0", "zf"), "polynomial": ("coeffs",), "constrained": ("coeffs", "fixed", "report")}
    doc = rd.obj(doc, path, common + extra[kind])
    kw = {
        "t0": rd.float_(doc["t0"], f"{path}.t0"),
        "tf": rd.float_(doc["tf"], f"{path}.tf"),
        "names": None if doc["names"] is None else tuple(rd.names(doc["names"], f"{path}.names")),
        "hold": rd.bool_(doc["hold"], f"{path}.hold"),
    }
    if kind == "straight_line":
        return StraightLinePlan(z0=rd.array(doc["z0"], f"{path}.z0", 1), zf=rd.array(doc["zf"], f"{path}.zf", 1), **kw)
    coeffs = rd.array(doc["coeffs"], f"{path}.coeffs", 2)
    if kind == "polynomial":
        return PolynomialPlan(coeffs=coeffs, **kw)
    fdoc = doc["fixed"]
    if not isinstance(fdoc, dict):
        raise rd.fail(f"{path}.fixed", 'must be an object {output name: {"value": number} or {"plan": {...}}}')
    fixed = {}
    for name, item in fdoc.items():
        p = f"{path}.fixed.{name}"
        if isinstance(item, dict) and set(item) == {"value"}:
            fixed[name] = rd.float_(item["value"], f"{p}.value")
        elif isinstance(item, dict) and set(item) == {"plan"}:
            fixed[name] = _read_plan(rd, item["plan"], f"{p}.plan")
        else:
            raise rd.fail(p, 'must be {"value": number} or {"plan": {...}}')
    report = _read_report(rd, doc["report"], f"{path}.report")
    return ConstrainedPlan(coeffs=coeffs, fixed=fixed, report=report, **kw)


def _read_controller(rd: _Reader, doc, kind: str, lin, sf, plan):
    three = kind == "three_level_controller"
    keys = ("outputs", "auxiliary") + (("tracking_gains", "xi_d0") if three else ())
    doc = rd.obj(doc, "controller", keys)
    outputs = rd.names(doc["outputs"], "controller.outputs")
    adoc = doc["auxiliary"]
    if not isinstance(adoc, dict):
        raise rd.fail("controller.auxiliary", "must be an object {output name: {gains, reference}}")
    aux = {}
    for name, item in adoc.items():
        p = f"controller.auxiliary.{name}"
        item = rd.obj(item, p, ("gains", "reference"))
        aux[name] = TrackingLoop(
            gains=rd.array(item["gains"], f"{p}.gains", 1), reference=rd.float_(item["reference"], f"{p}.reference")
        )
    if not three:
        return TwoLevelController(lin, sf, plan, outputs=outputs, auxiliary=aux)
    tdoc = doc["tracking_gains"]
    if not isinstance(tdoc, dict):
        raise rd.fail("controller.tracking_gains", "must be an object {output name: [c0, c1, ...]}")
    gains = {name: rd.array(g, f"controller.tracking_gains.{name}", 1) for name, g in tdoc.items()}
    xi_d0 = doc["xi_d0"]
    if isinstance(xi_d0, str):
        xi_d0 = rd.str_(xi_d0, "controller.xi_d0", ("measured",))
    else:
        xi_d0 = rd.array(xi_d0, "controller.xi_d0", 1)
    return ThreeLevelController(lin, sf, plan, gains, outputs=outputs, auxiliary=aux, xi_d0=xi_d0)


def design_from_dict(doc, *, source: str = "design") -> Any:
    """Rebuild and verify the design of a design-file document (see :func:`load_design`)."""
    rd = _Reader(source)
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise DesignFileError(
            f"{source}: not a hierflat design file (format is {got!r}, expected {FORMAT!r}). "
            f"Pass a file written by hierflat.save_design."
        )
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise DesignFileError(f"{source}: the field 'version' must be a positive integer, got {version!r}")
    if version > VERSION:
        raise DesignFileError(
            f"{source}: design file version {version} is newer than this hierflat reads (up to version {VERSION}). "
            f"Upgrade hierflat, or save the design again with this version."
        )
    kind = rd.str_(doc.get("kind"), "kind", _KINDS)
    parts = {
        "system": ("model",),
        "linearization": ("model", "linearization"),
        "simulation_function": ("simulation_function",),
        "plan": ("plan",),
        "two_level_controller": ("model", "linearization", "simulation_function", "plan", "controller"),
        "three_level_controller": ("model", "linearization", "simulation_function", "plan", "controller"),
    }[kind]
    doc = rd.obj(doc, "(top level)", ("format", "version", "kind") + parts, ("hierflat_version",))
    model = _read_model(rd, doc["model"]) if "model" in parts else None
    if kind == "system":
        return model
    lin = _read_linearization(rd, doc["linearization"], model) if "linearization" in parts else None
    if kind == "linearization":
        return lin
    sf = _read_sf(rd, doc["simulation_function"]) if "simulation_function" in parts else None
    if kind == "simulation_function":
        return sf
    plan = _read_plan(rd, doc["plan"])
    if kind == "plan":
        return plan
    return _read_controller(rd, doc["controller"], kind, lin, sf, plan)


def _reject_constant(name: str):
    raise ValueError(f"the non-standard JSON constant {name} is not allowed")


class _DuplicateKey(ValueError):
    """A JSON object with a repeated key (json keeps the last one silently)."""


def _no_duplicate_keys(pairs: list) -> dict:
    """``object_pairs_hook`` refusing repeated keys; the path is filled in by :func:`_duplicate_path`."""
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


def _duplicate_path(text: str, key: str) -> str:
    """JSON path of the first object holding ``key`` twice (objects are parsed innermost first)."""

    def walk(node, path):
        if isinstance(node, list):
            for i, item in enumerate(node):
                found = walk(item, f"{path}[{i}]")
                if found:
                    return found
            return None
        if not isinstance(node, tuple):  # a scalar (objects are parsed as tuples of pairs)
            return None
        keys = [k for k, _ in node]
        if keys.count(key) > 1:
            return path or "(top level)"
        for k, v in node:
            found = walk(v, f"{path}.{k}" if path else k)
            if found:
                return found
        return None

    doc = json.loads(text, object_pairs_hook=tuple, parse_constant=_reject_constant)
    return walk(doc, "") or "(unknown)"


def load_design(path: str | os.PathLike) -> Any:
    """Read a design file written by :func:`save_design`, rebuild the design and verify it.

    No code from the file runs (no pickle, no ``eval``).  The linearization
    is re-derived from the model; the abstraction (Theorem 1), the Lemma 1
    certificate (eq. 3) and γ (eq. 5) are re-checked with numpy.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    object
        The saved object, of the kind recorded in the file: a controller,
        Linearization, ControlAffineSystem, SimulationFunction or plan.

    Raises
    ------
    DesignFileError
        Not a design file, a newer version, truncated or malformed JSON, a
        missing, unknown or ill-typed field (the message names it).
    DesignVerificationError
        The design fails a check (the message and ``.check`` name it).
    hierflat.ModelError
        The model in the file is malformed (an expression the safe reader
        refuses, undeclared symbols, ...).
    """
    p = Path(path)
    try:
        size = p.stat().st_size
    except FileNotFoundError:
        raise FileNotFoundError(f"design file {str(p)!r} does not exist; check the path") from None
    if size > MAX_FILE_BYTES:
        raise DesignFileError(
            f"{p}: {size} bytes is larger than the {MAX_FILE_BYTES} bytes a design file may have; "
            f"this is not a design file written by hierflat.save_design"
        )
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DesignFileError(
            f"{p}: not a text file (invalid UTF-8 at byte {exc.start}); pass a JSON file written by "
            f"hierflat.save_design"
        ) from None
    try:
        doc = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as exc:
        hint = "the file is truncated" if exc.pos >= len(text.rstrip()) else "the file is not valid JSON"
        raise DesignFileError(
            f"{p}: {hint} ({exc.msg} at line {exc.lineno}, column {exc.colno}). Save the design again "
            f"with hierflat.save_design."
        ) from None
    except _DuplicateKey as exc:
        key = exc.args[0]
        raise DesignFileError(
            f"{p}: the key {key!r} appears twice in the JSON object at {_duplicate_path(text, key)}; JSON keeps "
            f"only one of them silently, so the file was edited by hand or damaged. Remove the duplicate or save "
            f"the design again with hierflat.save_design."
        ) from None
    except ValueError as exc:
        raise DesignFileError(f"{p}: {exc}; a design file is strict JSON") from None
    except RecursionError:
        raise DesignFileError(f"{p}: the JSON is nested absurdly deep; this is not a design file") from None
    return design_from_dict(doc, source=str(p))
