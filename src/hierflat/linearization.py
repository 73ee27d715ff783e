"""Feedback linearization of control-affine systems (paper Section II-B, eq. 9).

Everything the paper derives by hand for the quadrotor is derived here
symbolically from the user's model:

* Lie derivatives and the vector relative degree of the outputs;
* the decoupling matrix and its singular set (the zeros of its determinant);
* prolongation (dynamic extension) of inputs, chosen by the user or searched;
* the diffeomorphism ξ = T(x) in the ordering of eq. (9), the input map
  w = a(x) + b(x) u of Section III, and the Brunovsky system (A, B, C).

The numeric functions T, a, b are generated code (see :mod:`hierflat.codegen`);
no sympy runs when they are evaluated.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
import sympy as sp

from ._frozen import FrozenMap
from .codegen import CodeCheck, CompiledFunction, check_compiled, compile_exprs
from .errors import CodegenMismatchError, ModelError, NotLinearizableError, SingularityError
from .systems import ControlAffineSystem, LinearSystem

__all__ = [
    "InputTransform",
    "Linearization",
    "LinearizationCheck",
    "feedback_linearize",
    "lie_derivative",
    "relative_degrees",
    "prolong",
]


# --------------------------------------------------------------------------- symbolic helpers
def lie_derivative(h: sp.Expr, field_: sp.MatrixBase, states: Sequence[sp.Symbol]) -> sp.Expr:
    """Lie derivative L_v h = (∂h/∂x) v of a scalar ``h`` along the vector field ``v``.

    Examples
    --------
    >>> import sympy as sp
    >>> x1, x2 = sp.symbols("x1 x2")
    >>> lie_derivative(x1**2, sp.Matrix([x2, 0]), [x1, x2])
    2*x1*x2
    """
    total = sp.Integer(0)
    for xi, vi in zip(states, field_):
        if vi != 0:
            d = sp.diff(h, xi)
            if d != 0:
                total += d * vi
    return total


class _ZeroTester:
    """Decides whether an expression vanishes identically.

    Structural zeros are recognised directly; anything else is evaluated at a
    few fixed pseudo-random points (states drawn generically, parameters at
    their given values), which also catches identities such as
    sin² + cos² − 1.  The generator is seeded locally: results are repeatable
    and no global state is touched.
    """

    def __init__(self, system: ControlAffineSystem, npoints: int = 3, seed: int = 20240611):
        rng = np.random.default_rng(seed)
        self.points = []
        for _ in range(npoints):
            pt = {s: sp.Float(float(v)) for s, v in zip(system.states, rng.uniform(0.3, 1.7, system.n))}
            pt.update({s: sp.Float(v) for s, v in system.params.items()})
            self.points.append(pt)

    def values(self, e: sp.Expr) -> np.ndarray:
        out = []
        for pt in self.points:
            v = complex(sp.N(e.xreplace(pt)))
            out.append(v)
        return np.array(out)

    def is_zero(self, e: sp.Expr) -> bool:
        e = sp.sympify(e)
        if e == 0:
            return True
        if e.is_number:
            return abs(complex(sp.N(e))) < 1e-12
        vals = self.values(e)
        if e.is_Add:
            scale = sum(np.abs(self.values(t)) for t in e.args)
        else:
            scale = np.ones(len(vals))
        return bool(np.all(np.abs(vals) <= 1e-10 * np.maximum(scale, 1.0)))

    def generic_rank(self, mat: sp.MatrixBase) -> int:
        rank = 0
        for pt in self.points:
            num = np.array(
                [[complex(sp.N(mat[i, j].xreplace(pt))) for j in range(mat.shape[1])] for i in range(mat.shape[0])]
            )
            if num.size == 0:
                continue
            s = np.linalg.svd(num, compute_uv=False)
            rank = max(rank, int(np.sum(s > 1e-9 * max(s[0], 1e-300))))
        return rank


@dataclass(frozen=True)
class _Analysis:
    relative_degrees: tuple[int, ...]
    chains: tuple[tuple[sp.Expr, ...], ...]  # h_i, L_f h_i, ..., L_f^{r_i-1} h_i
    lfr: tuple[sp.Expr, ...]  # L_f^{r_i} h_i
    decoupling: sp.ImmutableMatrix
    rank: int


def _analyze(system: ControlAffineSystem, tester: _ZeroTester) -> _Analysis:
    """Vector relative degree and decoupling matrix of ``system``'s outputs."""
    n, m = system.n, system.m
    states = system.states
    gcols = [system.g[:, j] for j in range(m)]
    rs, chains, lfr, rows = [], [], [], []
    for i, hi in enumerate(system.outputs):
        chain = [hi]
        e = hi
        for k in range(1, n + 1):
            row = [lie_derivative(e, gc, states) for gc in gcols]
            if not all(tester.is_zero(v) for v in row):
                rs.append(k)
                rows.append([v if not tester.is_zero(v) else sp.Integer(0) for v in row])
                lfr.append(lie_derivative(e, system.f, states))
                break
            e = lie_derivative(e, system.f, states)
            if k < n:
                chain.append(e)
        else:
            raise NotLinearizableError(
                f"{system.name}: the relative degree of output {system.output_names[i]} = {hi} is not "
                f"defined: none of its first {n} time derivatives depends on the inputs "
                f"{list(system.input_names)}, so no input can steer it.  Choose outputs that the "
                f"inputs influence (flat outputs)."
            )
        chains.append(tuple(chain))
    D = sp.ImmutableMatrix(rows)
    return _Analysis(tuple(rs), tuple(chains), tuple(lfr), D, tester.generic_rank(D))


def relative_degrees(system: ControlAffineSystem) -> tuple[int, ...]:
    """The (generic) vector relative degree of the outputs of ``system``.

    Raises
    ------
    NotLinearizableError
        If some output's relative degree is undefined.
    """
    return _analyze(system, _ZeroTester(system)).relative_degrees


# --------------------------------------------------------------------------- prolongation
def _derivative_name(base: str, j: int) -> str:
    if j == 0:
        return base
    if j == 1:
        return f"{base}_dot"
    if j == 2:
        return f"{base}_ddot"
    return f"{base}_d{j}"


def _normalize_prolongation(system: ControlAffineSystem, spec) -> dict[sp.Symbol, int]:
    if spec is None:
        return {}
    if not isinstance(spec, Mapping):
        raise ModelError(
            f"prolong must be None, 'auto', or a mapping input -> number of integrators "
            f"(for example {{'{system.input_names[0]}': 2}}), got {spec!r}"
        )
    by_name = {str(w): w for w in system.inputs}
    out: dict[sp.Symbol, int] = {}
    for key, val in spec.items():
        sym = by_name.get(str(key)) if isinstance(key, (str, sp.Symbol)) else None
        if sym is None:
            raise ModelError(
                f"prolong names {key!r}, which is not an input of {system.name}; "
                f"its inputs are {list(system.input_names)}"
            )
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 0:
            raise ModelError(f"prolong[{key!r}] = {val!r}: the number of integrators must be an integer >= 0")
        if val:
            out[sym] = int(val)
    return out


def prolong(system: ControlAffineSystem, spec: Mapping) -> ControlAffineSystem:
    """Dynamic extension: put ``k`` integrators in front of chosen inputs.

    ``prolong(sys, {"w1": 2})`` adds the states ``w1, w1_dot`` (appended after
    the original states, prolonged inputs in input order) and replaces the
    input ``w1`` by ``w1_ddot`` at the same position, as in the paper's
    14-component quadrotor state.

    Parameters
    ----------
    system : ControlAffineSystem
    spec : mapping of input (name or Symbol) to int
        Number of integrators per input; inputs not named are left alone.

    Returns
    -------
    ControlAffineSystem
        The extended system (the input symbol itself becomes a state).
    """
    ks = _normalize_prolongation(system, spec)
    if not ks:
        return system
    taken = {str(s) for s in (*system.states, *system.inputs, *system.params)}

    def fresh(name: str) -> sp.Symbol:
        while name in taken:
            name += "_"
        taken.add(name)
        return sp.Symbol(name)

    f = list(system.f)
    g = sp.Matrix(system.g)
    new_states: list[sp.Symbol] = []
    new_f: list[sp.Expr] = []
    new_g_rows: list[list[sp.Expr]] = []
    inputs = list(system.inputs)
    for j, w in enumerate(system.inputs):
        k = ks.get(w, 0)
        if not k:
            continue
        chain = [w] + [fresh(_derivative_name(str(w), d)) for d in range(1, k)]
        new_input = fresh(_derivative_name(str(w), k))
        for i in range(system.n):
            if g[i, j] != 0:
                f[i] = f[i] + g[i, j] * w
                g[i, j] = 0
        for d, s in enumerate(chain):
            new_states.append(s)
            new_f.append(chain[d + 1] if d + 1 < k else sp.Integer(0))
            new_g_rows.append([sp.Integer(1) if (d == k - 1 and jj == j) else sp.Integer(0) for jj in range(system.m)])
        inputs[j] = new_input
    g_ext = g.col_join(sp.Matrix(new_g_rows)) if new_g_rows else g
    desc = ", ".join(f"{w}x{k}" for w, k in ks.items())
    return ControlAffineSystem(
        states=(*system.states, *new_states),
        inputs=tuple(inputs),
        f=f + new_f,
        g=g_ext,
        outputs=system.outputs,
        params=dict(system.params),
        name=f"{system.name} (prolonged {desc})",
        output_names=system.output_names,
        units=_carried_units(system, (*system.states, *new_states, *inputs), ks),
    )


def _per_second(unit: str) -> str:
    """The unit of a time derivative: m → m/s → m/s² → m/s³ (other units get a "/s")."""
    for tail, nxt in (("/s³", "/s⁴"), ("/s²", "/s³"), ("/s", "/s²")):
        if unit.endswith(tail):
            return unit[: -len(tail)] + nxt
    return f"{unit}/s"


def _carried_units(system: ControlAffineSystem, names, ks: Mapping) -> dict:
    """The model's units, with those of the prolonged inputs given to their chain states (w1: m/s², w1_dot:
    m/s²/s, …) and dropped for the inputs that are replaced."""
    out = {k: v for k, v in system.units.items() if k not in {str(w) for w in ks}}
    keep = {str(n) for n in names}
    for w, k in ks.items():
        u = system.units.get(str(w))
        if u is None:
            continue
        for d in range(k):
            nm = _derivative_name(str(w), d)
            if nm in keep:
                out[nm] = u
            u = _per_second(u)
    return {k: v for k, v in out.items() if k in keep or k in set(system.output_names)}


prolong_system = prolong  # alias: feedback_linearize's argument shadows the name


def _candidate_prolongations(system: ControlAffineSystem, analysis: _Analysis, max_total: int):
    """Prolongation vectors in order of total integrators, most promising first.

    Inputs that appear in many rows of the decoupling matrix are the ones that
    make it rank deficient (the quadrotor's thrust appears in the x, y, z rows),
    so they are tried first.
    """
    D = analysis.decoupling
    weight = [sum(1 for i in range(D.shape[0]) if D[i, j] != 0) for j in range(system.m)]
    for total in range(1, max_total + 1):
        cands = []
        for combo in itertools.combinations_with_replacement(range(system.m), total):
            k = [0] * system.m
            for j in combo:
                k[j] += 1
            cands.append(tuple(k))
        cands = sorted(set(cands), key=lambda k: (-sum(kj * wj for kj, wj in zip(k, weight)), max(k), k))
        yield from cands


@dataclass(frozen=True)
class _SearchResult:
    spec: dict | None
    tried: int
    seconds: float


def _search_prolongation(system, analysis, max_total, time_budget: float | None = None) -> _SearchResult:
    start = time.perf_counter()
    tried = 0
    for k in _candidate_prolongations(system, analysis, max_total):
        if time_budget is not None and time.perf_counter() - start > time_budget:
            break
        spec = {w: kj for w, kj in zip(system.inputs, k) if kj}
        ext = prolong(system, spec)
        tried += 1
        try:
            an = _analyze(ext, _ZeroTester(ext))
        except NotLinearizableError:
            continue
        if an.rank == ext.m and sum(an.relative_degrees) == ext.n:
            return _SearchResult({str(w): kj for w, kj in spec.items()}, tried, time.perf_counter() - start)
    return _SearchResult(None, tried, time.perf_counter() - start)


# --------------------------------------------------------------------------- input transformations
@dataclass(frozen=True, eq=False)
class InputTransform:
    """A regular static feedback ``w = α(x) + β(x) w̃`` applied before prolongation.

    The dynamic extension algorithm (Descusse and Moog 1985; Isidori, *Nonlinear Control Systems*, §5.4)
    prolongs not the raw inputs but combinations of them: the car pulling a trailer must prolong the
    trailer's speed ``v cos(θ0 − θ1)``, not the car's ``v``; the PVTOL with ε ≠ 0 the vertical acceleration
    of its flat output.  :func:`feedback_linearize` finds such a transformation when prolonging raw inputs
    fails, and the linearization is then one of the transformed system :meth:`apply` gives.

    Attributes
    ----------
    inputs : tuple of sympy.Symbol
        The model's inputs w.
    new_inputs : tuple of sympy.Symbol
        The new inputs w̃.
    alpha : sympy.ImmutableMatrix
        α(x), shape (m, 1).
    beta : sympy.ImmutableMatrix
        β(x), shape (m, m), invertible away from :attr:`singular_set`.
    singular_set : tuple of sympy.Expr
        Factors whose zeros make the transformation undefined (denominators of α, β) or β singular.
    kind : str
        How it was found: ``"scaling"`` (each input times the common factor of its column of the
        decoupling matrix) or ``"partial linearization of <outputs>"``.
    """

    inputs: tuple[sp.Symbol, ...]
    new_inputs: tuple[sp.Symbol, ...]
    alpha: sp.ImmutableMatrix
    beta: sp.ImmutableMatrix
    singular_set: tuple[sp.Expr, ...]
    kind: str
    params: Mapping = field(default_factory=lambda: FrozenMap({}))

    def _units(self, system: ControlAffineSystem) -> dict:
        return _transform_units(self, system)

    def equations(self) -> tuple[tuple[sp.Symbol, sp.Expr], ...]:
        """``(w_j, α_j(x) + Σ_k β_jk(x) w̃_k)`` for each model input."""
        rhs = self.alpha + self.beta * sp.Matrix(self.new_inputs)
        return tuple((w, sp.simplify(rhs[j])) for j, w in enumerate(self.inputs))

    def describe(self) -> str:
        """The transformation as text, one clause per model input it changes."""
        eqs = [f"{w} = {e}" for w, e in self.equations() if e != w]
        return "; ".join(eqs) + f" ({self.kind})"

    def apply(self, system: ControlAffineSystem) -> ControlAffineSystem:
        """``system`` with the new inputs: ``ẋ = f + gα + gβ w̃`` (same states, outputs and parameters).

        ``system`` is the design model, or a plant with the same state and input names (the full model of a
        design made on a simplified one): α and β are the controller's, so they keep the design's parameter
        values, and their states are matched to ``system``'s by name.

        Raises
        ------
        ModelError
            If ``system``'s inputs are not this transformation's, or a state it uses is missing.
        """
        if tuple(system.input_names) != tuple(str(w) for w in self.inputs):
            raise ModelError(
                f"this input transformation maps the inputs {[str(w) for w in self.inputs]}; {system.name} has "
                f"{list(system.input_names)}"
            )
        by_name = {str(x): x for x in system.states}
        own = {str(k): (k, float(v)) for k, v in system.params.items()}
        reps: dict = {}
        for sym, value in self.params.items():  # the design's values, unless the plant has the same ones
            mine = own.get(str(sym))
            if mine is not None and mine[1] == float(value):
                reps[sym] = mine[0]
            else:
                reps[sym] = sp.Float(float(value))
        for sym in (self.alpha.free_symbols | self.beta.free_symbols) - set(self.params) - set(self.new_inputs):
            if str(sym) not in by_name:
                raise ModelError(
                    f"the input transformation uses {sym}, which is not a state of {system.name} (states "
                    f"{list(system.state_names)}); simulate a plant with the design model's state names"
                )
            reps[sym] = by_name[str(sym)]
        alpha, beta = self.alpha.xreplace(reps), self.beta.xreplace(reps)
        g = sp.Matrix(system.g)
        f = sp.Matrix(system.f) + g * alpha
        return ControlAffineSystem(
            states=system.states,
            inputs=self.new_inputs,
            f=[sp.simplify(e) for e in f],
            g=(g * beta).applyfunc(sp.simplify),
            outputs=system.outputs,
            params=dict(system.params),
            name=f"{system.name} (inputs {', '.join(map(str, self.new_inputs))})",
            output_names=system.output_names,
            units=self._units(system),
        )


def _transform_units(tr: InputTransform, system: ControlAffineSystem) -> dict:
    """The model's units for the transformed system: a scaled input keeps its input's unit (v_t = v cos(…) is a
    speed, like v); a new input of a partial linearization gets none (it is an output's derivative)."""
    out = {k: v for k, v in system.units.items() if k not in {str(w) for w in tr.inputs}}
    for w, wt in zip(tr.inputs, tr.new_inputs):
        unit = system.units.get(str(w))
        if unit is not None and (wt == w or tr.kind == "scaling"):
            out[str(wt)] = unit
    return out


def _denominator_factors(exprs, params) -> list[sp.Expr]:
    out: list[sp.Expr] = []
    for e in exprs:
        den = sp.denom(sp.together(e))
        if den.free_symbols - set(params):
            _, facs = _singular_factors(den, params)
            out += [f for f in facs if all(sp.simplify(f - o) != 0 for o in out)]
    return out


def _fresh_input(system: ControlAffineSystem, base: str, taken: set) -> sp.Symbol:
    name = base
    while name in taken:
        name += "_"
    taken.add(name)
    return sp.Symbol(name, real=True)


def _scaling_transform(system: ControlAffineSystem, an: _Analysis) -> InputTransform | None:
    """Each input times the common factor of its column of the decoupling matrix (``v_t = cos(θ0 − θ1)·v``)."""
    D = an.decoupling
    taken = {str(s) for s in (*system.states, *system.inputs, *system.params)}
    new, scale = [], []
    for j, w in enumerate(system.inputs):
        col = [D[i, j] for i in range(D.shape[0]) if D[i, j] != 0]
        c = sp.Integer(1)
        # the common factor as the entries are written, else with the trigonometry expanded (cos(θ + φ) is
        # written cos θ cos φ − sin θ sin φ in one entry and kept whole in another)
        for form in (col, [sp.factor(sp.expand_trig(e)) for e in col]):
            if not form:
                break
            c = form[0]
            for e in form[1:]:
                c = sp.gcd(c, e)
            c = sp.trigsimp(sp.factor_terms(c))
            if c.free_symbols - set(system.params):
                break
            c = sp.Integer(1)  # a constant factor changes nothing
        scale.append(c)
        new.append(_fresh_input(system, f"{w}_t", taken) if c != 1 else w)
    if all(c == 1 for c in scale):
        return None
    beta = sp.ImmutableMatrix(sp.diag(*[1 / c for c in scale]))
    alpha = sp.ImmutableMatrix.zeros(system.m, 1)
    sing = _denominator_factors(list(beta), system.params)
    return InputTransform(tuple(system.inputs), tuple(new), alpha, beta, tuple(sing), "scaling",
                          FrozenMap(dict(system.params)))  # fmt: skip


def _reference_point(system: ControlAffineSystem) -> dict:
    """Where pivots are judged: the origin of the states (with the model's parameters)."""
    return {**{s: 0.0 for s in system.states}, **dict(system.params)}


def _pivot_transforms(system: ControlAffineSystem, an: _Analysis):
    """Partial linearizations: for ρ independent rows R and ρ columns C of the decoupling matrix D, new inputs
    ``ν_R = y_R^(r_R) = L_f^r h_R + D_R w``, solved for ``w_C``; ordered by |det D_RC| at the origin (largest
    first), so that the transformation is defined where the system is usually flown."""
    D = an.decoupling
    rho = an.rank
    m = system.m
    at0 = _reference_point(system)
    cands = []
    for rows in itertools.combinations(range(D.shape[0]), rho):
        for cols in itertools.combinations(range(m), rho):
            sub = D.extract(list(rows), list(cols))
            det = sp.simplify(sub.det())
            if det == 0:
                continue
            try:
                score = abs(complex(det.subs(at0)))
            except (TypeError, ValueError):
                score = 0.0
            if not math.isfinite(score):
                score = 0.0
            cands.append((-score, rows, cols, sub))
    cands.sort(key=lambda c: c[0])
    taken = {str(s) for s in (*system.states, *system.inputs, *system.params)}
    for _, rows, cols, sub in cands:
        nu = [_fresh_input(system, f"nu_{system.output_names[i]}", set(taken)) for i in rows]
        other = [j for j in range(m) if j not in cols]
        w = sp.Matrix(system.inputs)
        # ν = lfr_R + D_RC w_C + D_RC̄ w_C̄   ⇒   w_C = D_RC⁻¹ (ν − lfr_R − D_RC̄ w_C̄)
        lfr = sp.Matrix([an.lfr[i] for i in rows])
        rest = D.extract(list(rows), other) * sp.Matrix([w[j] for j in other]) if other else sp.zeros(rho, 1)
        inv = sub.inv()
        sol = inv * (sp.Matrix(nu) - lfr - rest)
        new_inputs = list(system.inputs)
        for k, j in enumerate(cols):
            new_inputs[j] = nu[k]
        alpha = sp.zeros(m, 1)
        beta = sp.zeros(m, m)
        for j in range(m):
            expr = sol[list(cols).index(j)] if j in cols else w[j]
            expr = sp.expand(expr)
            for k, v in enumerate(new_inputs):
                beta[j, k] = sp.simplify(sp.diff(expr, v))
            alpha[j] = sp.simplify(expr - sum(beta[j, k] * v for k, v in enumerate(new_inputs)))
        sing = _denominator_factors([*alpha, *beta], system.params)
        kind = "partial linearization of " + ", ".join(system.output_names[i] for i in rows)
        params = FrozenMap(dict(system.params))
        yield InputTransform(tuple(system.inputs), tuple(new_inputs), sp.ImmutableMatrix(alpha),
                             sp.ImmutableMatrix(beta), tuple(sing), kind, params)  # fmt: skip


def _candidate_transforms(system: ControlAffineSystem, an: _Analysis):
    sc = _scaling_transform(system, an)
    if sc is not None:
        yield sc
    yield from _pivot_transforms(system, an)


@dataclass(frozen=True)
class _TransformResult:
    transform: InputTransform | None
    spec: dict | None
    tried: tuple[str, ...]
    out_of_time: bool = False


def _search_with_transforms(system, an, max_total, time_budget: float = 60.0) -> _TransformResult:
    """The dynamic extension algorithm's first step: a regular static feedback, then prolonged inputs."""
    start = time.perf_counter()
    tried = []
    for tr in _candidate_transforms(system, an):
        if time.perf_counter() - start > time_budget:
            return _TransformResult(None, None, tuple(tried), out_of_time=True)
        tried.append(tr.kind)
        sys_t = tr.apply(system)
        try:
            an_t = _analyze(sys_t, _ZeroTester(sys_t))
        except NotLinearizableError:
            continue
        if an_t.rank == sys_t.m and sum(an_t.relative_degrees) == sys_t.n:
            return _TransformResult(tr, {}, tuple(tried))
        res = _search_prolongation(
            sys_t, an_t, max_total, time_budget=max(1.0, time_budget - (time.perf_counter() - start))
        )
        if res.spec is not None:
            return _TransformResult(tr, res.spec, tuple(tried))
    return _TransformResult(None, None, tuple(tried))


# --------------------------------------------------------------------------- result
def _xi_names(output_names: Sequence[str], rs: Sequence[int]) -> tuple[str, ...]:
    names = []
    for nm, r in zip(output_names, rs):
        for k in range(r):
            names.append(nm if k == 0 else f"{nm}^({k})" if k > 3 else nm + "'" * k)
    return tuple(names)


#: |f| at or below which a factor of an input transformation's singular set counts as zero (the transformed
#: inputs do not exist there); shared by :meth:`Linearization.input_map` and the compiled simulators.
TRANSFORM_TOL = 1e-8


def _describe_singular_set(factors: Sequence[sp.Expr], det: sp.Expr | None = None, undefined=(), params=()) -> str:
    where = " or ".join(f"{fac} = 0" for fac in (*factors, *undefined))
    if factors and undefined:
        return f"{where} (the model is undefined where {' or '.join(f'{u} = 0' for u in undefined)})"
    if factors:
        return where
    if undefined:
        return f"{where} (where the model is undefined; det D = {det} does not vanish)"
    if det is None or not (sp.sympify(det).free_symbols - set(params)):
        return "nowhere (constant determinant)"
    return f"nowhere (det D = {det} does not vanish)"


def _factor_pairs(expr: sp.Expr) -> tuple[sp.Expr, list]:
    """``(coefficient, [(factor, multiplicity), …])`` of a ratio: numerator factors positive, denominator negative."""
    num, den = sp.fraction(sp.together(expr))
    try:
        coeff, facs = sp.factor_list(num)
        facs = list(facs)
        if den != 1:
            dcoeff, dfacs = sp.factor_list(den)
            coeff = coeff / dcoeff  # (1/(2 p**2): the 2 is the denominator's coefficient, not a factor)
            facs += [(f, -k) for f, k in dfacs]
    except (sp.PolynomialError, sp.CoercionFailed, NotImplementedError):
        coeff, facs = sp.Integer(1), [(num, 1)] + ([(den, -1)] if den != 1 else [])
    return coeff, facs


def _same_function(a: sp.Expr, b: sp.Expr, params: Mapping, points: int = 4) -> bool:
    """Whether two forms of one expression agree (to 1e-9, relative) at a few random points of its symbols.

    The model's parameters take their values; a point where either form is not a finite real number is
    skipped (a point is drawn again, up to a limit).
    """
    subs = dict(params)
    syms = sorted((a.free_symbols | b.free_symbols) - set(subs), key=str)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(8 * points):
        pt = {**subs, **{x: sp.Float(float(v), 30) for x, v in zip(syms, rng.uniform(0.3, 1.7, len(syms)))}}
        try:
            va, vb = complex(a.evalf(30, subs=pt)), complex(b.evalf(30, subs=pt))
        except (TypeError, ValueError, ZeroDivisionError):
            continue
        if not all(np.isfinite([va.real, va.imag, vb.real, vb.imag])) or abs(vb.imag) > 1e-12 * (1 + abs(vb)):
            continue
        if abs(va - vb) > 1e-9 * (1.0 + abs(vb)):
            return False
        checked += 1
        if checked >= points:
            break
    return True


def _never_zero(fs: sp.Expr) -> bool:
    for form in (fs, sp.simplify(fs.rewrite(sp.cos))):  # (tan² + 1 is 1/cos²: never zero)
        if form.is_positive or form.is_negative or (form.is_Pow and form.exp.is_negative):
            return True
    return False


def _singular_factors(det: sp.Expr, params: Mapping) -> tuple[sp.Expr, tuple[sp.Expr, ...]]:
    """The determinant (factored as written: the input map is built from it) and its state-dependent factors
    that can vanish (the singular set).

    The set comes from the numerator only (a denominator's zeros make the matrix undefined, not singular:
    1/(I1 I2 + …) for an arm is nowhere zero), of the determinant simplified first when it is small (its
    terms may cancel, as a car's v_t_dot terms do), and without factors that cannot vanish (tan² + 1).
    """
    coeff, facs = _factor_pairs(det)
    simple = coeff
    for fac, mult in facs:
        simple *= sp.trigsimp(fac) ** mult
    if not _same_function(simple, det, params):  # (the input map divides by it: never trust a rewriting)
        simple = det
    if sp.count_ops(det) < 400:
        _, facs = _factor_pairs(sp.simplify(det))
    keep: list[sp.Expr] = []
    for fac, mult in facs:
        fs = sp.trigsimp(fac)
        if mult > 0 and fs.free_symbols - set(params) and not _never_zero(fs):
            if all(sp.simplify(fs - k) != 0 and sp.simplify(fs + k) != 0 for k in keep):
                keep.append(fs)
    return simple, tuple(keep)


def _undefined_factors(det: sp.Expr, params: Mapping, known: Sequence[sp.Expr]) -> tuple[sp.Expr, ...]:
    """The state-dependent factors of the determinant's denominator that can vanish (not in ``known``): where
    the decoupling matrix, and the model, are undefined (the bicycle's cos δ of tan δ, a 1/p² force)."""
    # tan as sin/cos, so that its poles show as a denominator; not simplified (simplify invents denominators:
    # cos(a − b) becomes cos a cos b (1 + tan a tan b))
    form = det.replace(sp.tan, lambda a: sp.sin(a) / sp.cos(a)).replace(sp.sec, lambda a: 1 / sp.cos(a))
    _, facs = _factor_pairs(form)
    keep: list[sp.Expr] = []
    for fac, mult in facs:
        fs = sp.trigsimp(fac)
        if mult < 0 and fs.free_symbols - set(params) and not _never_zero(fs):
            if all(sp.simplify(fs - k) != 0 and sp.simplify(fs + k) != 0 for k in (*known, *keep)):
                keep.append(fs)
    return tuple(keep)


def _half_angle(e: sp.Expr) -> sp.Expr:
    """Replace sin, cos by rational functions of tan(arg/2), making trig identities polynomial."""
    reps = {}
    for fn in e.atoms(sp.sin, sp.cos):
        arg = fn.args[0]
        t = sp.Dummy("t")
        reps[sp.sin(arg)] = 2 * t / (1 + t**2)
        reps[sp.cos(arg)] = (1 - t**2) / (1 + t**2)
    return e.xreplace(reps)


def _proves_zero(e: sp.Expr) -> bool:
    """Symbolic proof that ``e`` vanishes identically (trig identities included)."""
    if e == 0:
        return True
    num, _ = sp.fraction(sp.together(_half_angle(e)))
    if sp.expand(num) == 0:
        return True
    return sp.simplify(e) == 0


@dataclass(frozen=True)
class LinearizationCheck:
    """Outcome of :meth:`Linearization.verify`.

    Attributes
    ----------
    max_residual : float
        Largest |d/dt T(x) − (Aξ + Bu)| over the random test points and inputs,
        relative to 1 + |Aξ + Bu|.
    points : int
        Number of random (state, input) pairs evaluated.
    symbolic : bool or None
        True when d/dt T(x) = Aξ + Bu was proved identically with sympy,
        False when the proof failed, None when not attempted.
    unproved_rows : tuple of int
        Rows of ξ for which the symbolic proof failed.
    code_checks : tuple of CodeCheck
        The generated code of T, of the input map (a, b) and of the residual,
        compared with a 30-digit evaluation of their sympy expressions (see
        :func:`hierflat.codegen.check_compiled`).
    code_errors : tuple of str
        Messages of the code checks that found a disagreement (empty when the
        code equals the expressions).
    """

    max_residual: float
    points: int
    symbolic: bool | None
    unproved_rows: tuple[int, ...] = ()
    code_checks: tuple[CodeCheck, ...] = ()
    code_errors: tuple[str, ...] = ()

    @property
    def code_verified(self) -> bool:
        """True when every entry of the generated code was compared with its expression and agreed."""
        return (
            bool(self.code_checks)
            and not self.code_errors
            and all(c.checked and not c.unchecked_entries for c in self.code_checks)
        )

    @property
    def ok(self) -> bool:
        """The residual is below 1e-8, no symbolic proof failed, and no generated code disagrees with the model."""
        return self.max_residual < 1e-8 and self.symbolic is not False and not self.code_errors

    def summary(self) -> str:
        """One line for humans: proved, or how far it holds numerically (never "proved" without a proof)."""
        num = f"holds numerically to {self.max_residual:.1e} at {self.points} random states"
        if self.symbolic is True:
            text = f"exact: proved symbolically; {num}"
        elif self.symbolic is False:
            rows = ", ".join(str(i) for i in self.unproved_rows)
            text = f"not proved symbolically (rows {rows} of ξ: sympy could not show them zero); {num}"
        else:
            text = f"{num} (no symbolic proof attempted: verify(symbolic=True))"
        if self.code_errors:
            text += f"; the generated code DISAGREES with the model: {self.code_errors[0]}"
        return text


@dataclass(frozen=True, eq=False)
class Linearization:
    """Result of :func:`feedback_linearize`: the map from Σ0 to its Brunovsky form Σ1.

    Attributes
    ----------
    system : ControlAffineSystem
        The model linearized: the model as given, or, when the dynamic extension needed an input
        transformation, the model with its inputs transformed (see ``input_transform``).
    extended_system : ControlAffineSystem
        The prolonged model (equal to ``system`` when nothing is prolonged).
        All state-dependent quantities below are functions of its states.
    prolongation : Mapping[str, int]
        Integrators added per input name (empty for static linearization).
    relative_degrees : tuple of int
        Vector relative degree (r_1, ..., r_m); their sum is the state dimension.
    decoupling_matrix : sympy.ImmutableMatrix
        Rows ``L_g L_f^{r_i-1} h_i`` (the matrix inverted in eq. 9).
    decoupling_determinant : sympy.Expr
        Its determinant (simplified); b(x) exists where it is nonzero.
    singular_set : tuple of sympy.Expr
        State-dependent factors of the determinant: b(x) is singular exactly
        where one of them vanishes.
    T_expr : sympy.ImmutableMatrix
        ξ = T(x) in the ordering of eq. (9): y1, ẏ1, …, y1^(r1−1), y2, …
    lfr_expr : sympy.ImmutableMatrix
        The vector ``L_f^{r_i} h_i``.
    a_expr, b_expr : sympy.ImmutableMatrix
        The input map w = a(x) + b(x) u (Section III), symbolic.
    linear_system : LinearSystem
        The Brunovsky system Σ1 (A, B, C), eq. (10).
    xi_names : tuple of str
        Names of the components of ξ (``x``, ``x'``, ``x''``, ...).
    singular_tol : float
        Threshold on |det b⁻¹| / Π‖rows‖ below which a state counts as singular.
    input_transform : InputTransform or None
        The regular static feedback ``w = α(x) + β(x) w̃`` applied before the prolongation (None: the
        inputs are prolonged as they are).  A plant with the model's original inputs is transformed the
        same way when it is simulated (:func:`hierflat.simulate` does it).
    original_system : ControlAffineSystem or None
        The model as given, when ``input_transform`` is set.
    undefined_set : tuple of sympy.Expr
        State-dependent factors of the determinant's denominator that can vanish: where the decoupling
        matrix (and usually the model) is undefined, such as the bicycle's cos δ of tan δ.  The
        simulators stop where a trajectory crosses it, as for the singular set.
    """

    system: ControlAffineSystem
    extended_system: ControlAffineSystem
    prolongation: Mapping[str, int]
    relative_degrees: tuple[int, ...]
    decoupling_matrix: sp.ImmutableMatrix
    decoupling_determinant: sp.Expr
    singular_set: tuple[sp.Expr, ...]
    T_expr: sp.ImmutableMatrix
    lfr_expr: sp.ImmutableMatrix
    a_expr: sp.ImmutableMatrix
    b_expr: sp.ImmutableMatrix
    linear_system: LinearSystem
    xi_names: tuple[str, ...]
    singular_tol: float
    _T: CompiledFunction = field(repr=False)
    _input_kernel: CompiledFunction = field(repr=False)
    _input_exprs: tuple = field(repr=False, default=())
    input_transform: InputTransform | None = None
    original_system: ControlAffineSystem | None = None
    undefined_set: tuple[sp.Expr, ...] = ()
    # generated closed-loop kernels per (plant, layout), filled by hierflat.engine;
    # a memo of deterministic code generation, it never changes results
    _engine_memo: dict = field(repr=False, default_factory=dict, compare=False)

    # ---------------------------------------------------------------- pickling
    def __getstate__(self) -> dict:
        """Everything but the engine memo (weak references to live objects); nothing is re-derived on load."""
        state = dict(self.__dict__)
        state.pop("_engine_memo", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        object.__setattr__(self, "_engine_memo", {})

    # ---------------------------------------------------------------- sizes
    @property
    def n(self) -> int:
        """Dimension of ξ (= number of extended states)."""
        return self.extended_system.n

    @property
    def m(self) -> int:
        """Number of inputs (and flat outputs)."""
        return self.extended_system.m

    @property
    def is_static(self) -> bool:
        """True when no input was prolonged (static feedback linearization)."""
        return not self.prolongation

    @property
    def compensator_states(self) -> tuple[str, ...]:
        """Names of the states added by prolongation, in order."""
        return self.extended_system.state_names[self.system.n :]

    @property
    def singular_condition(self) -> str:
        """The singular set as text, e.g. ``"w1 = 0 or cos(psi) = 0"``."""
        return _describe_singular_set(
            self.singular_set, self.decoupling_determinant, self.undefined_set, self.extended_system.params
        )

    @property
    def guard_exprs(self) -> tuple[sp.Expr, ...]:
        """The factors of the :attr:`singular_set`, each followed on its own by the simulators (the guards).

        A trajectory crosses the singular set where one of them changes sign, also where the determinant
        does not (``v_t²``, the ``1/cos²(θ)`` of a transformed design, or two factors that cross zero
        together); the simulators locate the crossing on that factor.  The determinant itself when the set
        is empty.  The input transformation's own factors (:attr:`transform_guards`) are also where the
        transformed plant is undefined: a state where one of them is below ``TRANSFORM_TOL`` is refused.
        """
        guards = (*self.singular_set, *self.undefined_set)
        return guards if guards else (self.decoupling_determinant,)

    @property
    def transform_guards(self) -> tuple[int, ...]:
        """Indices into :attr:`guard_exprs` of the input transformation's factors (none without one)."""
        hit = self._engine_memo.get(("transform_guards",))
        if hit is None:
            own = () if self.input_transform is None else self.input_transform.singular_set
            guards = self.guard_exprs
            hit = tuple(
                next(i for i, g in enumerate(guards) if sp.simplify(f - g) == 0 or sp.simplify(f + g) == 0) for f in own
            )
            self._engine_memo[("transform_guards",)] = hit
        return hit

    @property
    def kernels(self) -> Mapping[str, CompiledFunction]:
        """The raw compiled kernels (no checks): ``T``, ``input`` ([det, D, adj D, adj D·L_f^r h]) and
        ``guard`` (:attr:`guard_exprs`)."""
        kern = self._engine_memo.get(("guard_kernel",))
        if kern is None:
            ext = self.extended_system
            kern = compile_exprs(
                list(self.guard_exprs), [ext.states], name=f"{self.system.name}.guard", subs=dict(ext.params)
            )
            self._engine_memo[("guard_kernel",)] = kern
        return MappingProxyType({"T": self._T, "input": self._input_kernel, "guard": kern})

    # ---------------------------------------------------------------- numerics
    def T(self, x) -> np.ndarray:
        """ξ = T(x) (eq. 9) for one extended state ``(n,)`` or a batch ``(..., n)``.

        Raises
        ------
        SingularityError
            At a pole of the model (a division by zero, such as 1/p² at p = 0), where T is undefined.
        """
        try:
            return self._T(x)
        except ZeroDivisionError:  # (the scalar kernel; the batch kernel gives inf or NaN, as numpy does)
            raise SingularityError(
                f"{self.system.name}: the flat coordinates T(x) are undefined at this state (a division by zero; "
                f"the model is singular where {self.singular_condition}). Start away from that set.",
                condition=self.singular_condition,
                value=math.nan,
            ) from None

    def input_map(self, x) -> tuple[np.ndarray, np.ndarray]:
        """``(a(x), b(x))`` with w = a(x) + b(x) u, checked against the singular set.

        Raises
        ------
        SingularityError
            If the decoupling matrix is singular (to ``singular_tol``) at ``x``.
        """
        m = self.m
        mm = m * m
        if self.input_transform is not None and self.input_transform.singular_set:
            self._check_transform(x)
        try:
            vals = self._input_kernel(x)
        except ZeroDivisionError:  # (the scalar kernel: a pole of the model, such as 1/p² at p = 0)
            raise SingularityError(
                f"{self.system.name}: the input map is undefined at this state (a division by zero; it is "
                f"singular where {self.singular_condition}). Start away from that set.",
                condition=self.singular_condition,
                value=math.nan,
            ) from None
        if vals.ndim == 1:  # fast path for one state: no errstate, no batched linalg
            det = float(vals[0])
            D = vals[1 : 1 + mm].reshape(m, m)
            scale = math.prod(math.sqrt(r) for r in (D * D).sum(axis=1).tolist())
            if abs(det) > self.singular_tol * scale:
                return vals[1 + 2 * mm :] * (-1.0 / det), vals[1 + mm : 1 + 2 * mm].reshape(m, m) / det
        det = vals[..., 0]
        D = vals[..., 1 : 1 + m * m].reshape(vals.shape[:-1] + (m, m))
        adj = vals[..., 1 + m * m : 1 + 2 * m * m].reshape(vals.shape[:-1] + (m, m))
        adj_lfr = vals[..., 1 + 2 * m * m :]
        scale = np.prod(np.linalg.norm(D, axis=-1), axis=-1)
        bad = ~(np.abs(det) > self.singular_tol * scale)
        if np.any(bad):
            idx = np.argwhere(np.atleast_1d(bad))[0] if np.ndim(bad) else None
            where = "" if idx is None else f" (batch index {tuple(int(i) for i in idx)})"
            d = float(np.atleast_1d(det)[tuple(idx)] if idx is not None else det)
            sc = float(np.atleast_1d(scale)[tuple(idx)] if idx is not None else scale)
            raise SingularityError(
                f"{self.system.name}: the decoupling matrix is singular at this state{where}: "
                f"det = {d:.3g}, not above singular_tol × the product of its rows' norms = "
                f"{self.singular_tol:g} × {sc:.3g}; it vanishes where {self.singular_condition}. Start away "
                f"from that set{self._compensator_hint()} (or, for a state this close to it that you know "
                f"to be regular, linearize with a smaller singular_tol).",
                condition=self.singular_condition,
                value=d,
            )
        with np.errstate(all="ignore"):
            b = adj / det[..., None, None]
            a = -adj_lfr / det[..., None]
        return a, b

    def a(self, x) -> np.ndarray:
        """a(x) of w = a(x) + b(x) u."""
        return self.input_map(x)[0]

    def b(self, x) -> np.ndarray:
        """b(x) of w = a(x) + b(x) u (the inverse decoupling matrix)."""
        return self.input_map(x)[1]

    def w(self, x, u) -> np.ndarray:
        """The input of the (extended) system that makes ξ^(r) = u: w = a(x) + b(x) u."""
        a, b = self.input_map(x)
        u = np.asarray(u, dtype=float)
        if u.shape[-1:] != (self.m,):
            raise ValueError(f"u must have length {self.m} (last axis), got shape {u.shape}")
        return a + np.einsum("...ij,...j->...i", b, u)

    def closed_loop_residual_expr(self) -> tuple[sp.ImmutableMatrix, tuple[sp.Symbol, ...]]:
        """Symbolic ``(∂T/∂x)(f + g(a + b u)) − (A T + B u)`` and the symbols u.

        It vanishes identically exactly when the linearization is correct.
        """
        ext = self.extended_system
        u = sp.symbols(f"_u0:{self.m}")
        uvec = sp.Matrix(u)
        xdot = ext.f + ext.g * (self.a_expr + self.b_expr * uvec)
        J = self.T_expr.jacobian(sp.Matrix(ext.states))
        A = sp.Matrix(self.linear_system.A.astype(int))
        B = sp.Matrix(self.linear_system.B.astype(int))
        return sp.ImmutableMatrix(J * xdot - (A * self.T_expr + B * uvec)), u

    def verify(
        self, *, symbolic: bool = False, points: int = 20, seed: int = 0, symbolic_budget: float = 60.0
    ) -> LinearizationCheck:
        """Check that ξ = T(x) obeys ξ̇ = Aξ + Bu under w = a(x) + b(x) u.

        Numerically at ``points`` random regular states and inputs; with
        ``symbolic=True`` also proved identically with sympy (seconds for the
        quadrotor), row by row for at most ``symbolic_budget`` seconds: rows it
        did not reach or could not prove are reported as not proved
        (:meth:`LinearizationCheck.summary` says so, with the numerical result).
        The generated code is checked too, not only the expressions: the
        kernels of T and of the input map (a, b), and the residual's own
        kernel, are compared with a 30-digit evaluation of their sympy expressions at points drawn from ``seed``
        (:attr:`LinearizationCheck.code_checks`).

        Examples
        --------
        >>> from hierflat.models import flexible_joint
        >>> feedback_linearize(flexible_joint()).verify(symbolic=True).ok
        True
        """
        res, u = self.closed_loop_residual_expr()
        ext = self.extended_system
        code, code_errors = self._check_code(seed)
        try:
            fn = compile_exprs(res, [ext.states, u], name=f"{self.system.name}.residual", subs=dict(ext.params))
        except CodegenMismatchError as exc:
            return LinearizationCheck(
                max_residual=math.inf, points=0, symbolic=None, code_checks=code, code_errors=(*code_errors, str(exc))
            )
        code = (*code, fn.check)
        rng = np.random.default_rng(seed)
        worst, used = 0.0, 0
        for _ in range(10 * points):
            if used == points:
                break
            x = rng.uniform(-1.0, 1.0, self.n)
            if self.is_singular(x):
                continue
            # near the singular set the input map's entries grow like 1/det and the residual measures the
            # rounding of their cancellation, not the linearization: such points are drawn again
            if not np.linalg.cond(self.b(x)) < 1e6:
                continue
            uu = rng.normal(size=self.m)
            xi = self.T(x)
            ref = self.linear_system.A @ xi + self.linear_system.B @ uu
            r = np.abs(fn(x, uu)) / (1.0 + np.abs(ref))
            if float(np.max(r)) > 1e-10:
                # a large expression loses digits to cancellation in double precision: the residual at this
                # point is evaluated again with 30 digits (what the model gives, not what rounding gives)
                r = np.abs(self._residual_30_digits(res, u, x, uu)) / (1.0 + np.abs(ref))
            worst = max(worst, float(np.max(r)))
            used += 1
        sym: bool | None = None
        bad: tuple[int, ...] = ()
        if symbolic:
            # First for all parameter values; rows that need the given values
            # (e.g. epsilon = 0) are retried with those values as exact rationals.
            exact = {k: sp.Rational(repr(v)) for k, v in ext.params.items()}
            t_proof = time.perf_counter()
            unproved = []
            for i, e in enumerate(res):
                # past the budget a row is not proved (never called proved): sympy may take minutes on some rows
                if time.perf_counter() - t_proof > symbolic_budget or not (
                    _proves_zero(e) or (exact and _proves_zero(sp.sympify(e).xreplace(exact)))
                ):
                    unproved.append(i)
            bad = tuple(unproved)
            sym = not bad
        return LinearizationCheck(
            max_residual=worst,
            points=used,
            symbolic=sym,
            unproved_rows=bad,
            code_checks=code,
            code_errors=code_errors,
        )

    def _residual_30_digits(self, res, u, x, uu) -> np.ndarray:
        ext = self.extended_system
        reps = {k: sp.Float(float(v), 30) for k, v in ext.params.items()}
        reps.update({s_: sp.Float(float(v), 30) for s_, v in zip(ext.states, x)})
        reps.update({s_: sp.Float(float(v), 30) for s_, v in zip(u, uu)})
        return np.array([float(sp.sympify(e).xreplace(reps).evalf(30)) for e in res], dtype=float)

    def _check_code(self, seed: int) -> tuple[tuple[CodeCheck, ...], tuple[str, ...]]:
        """Compare the kernels of T, of the input map and of the guard with their expressions (fresh points from
        ``seed``)."""
        ext = self.extended_system
        checks, errors = [], []
        kernels = (
            (self._T, self.T_expr),
            (self._input_kernel, list(self._input_exprs)),
            (self.kernels["guard"], list(self.guard_exprs)),
        )
        for fn, exprs in kernels:
            if not len(exprs):
                continue
            try:
                checks.append(check_compiled(fn, exprs, [ext.states], subs=dict(ext.params), seed=seed))
            except CodegenMismatchError as exc:
                errors.append(str(exc))
        return tuple(checks), tuple(errors)

    def model_inputs(self, x, w) -> np.ndarray:
        """The model's own inputs ``w = α(x) + β(x) w̃`` for the inputs ``w̃`` the transformed design commands.

        Parameters
        ----------
        x : array_like, shape (..., n0) or (..., n)
            Model states (the extended state's compensator states after them are ignored).
        w : array_like, shape (..., m)
            The transformed inputs w̃ (:attr:`Result.w` of a run of this design).

        Returns
        -------
        ndarray, shape (..., m)
            The inputs of :attr:`original_system` (``w`` itself when the design has no input transformation).
        """
        w = np.asarray(w, dtype=float)
        if self.input_transform is None:
            return w.copy()
        tr = self.input_transform
        kern = self._engine_memo.get(("model_inputs",))
        if kern is None:
            states = self.original_system.states
            rhs = tr.alpha + tr.beta * sp.Matrix(tr.new_inputs)
            kern = compile_exprs(list(rhs), [states, tr.new_inputs], name=f"{self.system.name}.model_inputs",
                                 subs={k: float(v) for k, v in tr.params.items()})  # fmt: skip
            self._engine_memo[("model_inputs",)] = kern
        n0 = self.original_system.n
        x = np.asarray(x, dtype=float)[..., :n0]
        with np.errstate(divide="ignore", invalid="ignore"):  # (NaN where the commands are undefined)
            return np.asarray(kern(x, w), dtype=float)

    def _check_transform(self, x) -> None:
        """``SingularityError`` where the input transformation itself is undefined (a factor of its singular set
        vanishes: the model's inputs ``w = α(x) + β(x) w̃`` do not exist there)."""
        factors = [self.guard_exprs[i] for i in self.transform_guards]
        vals = np.asarray(self.kernels["guard"](x), dtype=float)[..., list(self.transform_guards)]
        bad = ~(np.abs(vals) > TRANSFORM_TOL)
        if np.any(bad):
            k = int(np.argwhere(np.atleast_2d(bad))[0][-1])
            raise SingularityError(
                f"{self.system.name}: the input transformation {self.input_transform.describe()} is undefined at "
                f"this state: {factors[k]} = 0 (it is singular where {self.singular_condition}). Start away from "
                "that set.",
                condition=self.singular_condition,
                value=float(np.atleast_1d(vals)[k] if np.ndim(vals) == 1 else np.atleast_2d(vals)[0, k]),
            )

    def _compensator_hint(self) -> str:
        """For a prolonged design: which start values the singular set may involve (the compensator states)."""
        comp = [str(c) for c in self.compensator_states]
        if not comp:
            return ""
        named = [c for c in comp if c in self.singular_condition]
        if not named:
            return ""
        return (
            f" (the singular set involves the compensator state{'s' if len(named) > 1 else ''} {', '.join(named)}: "
            f"the prolonged input's value at the start, which x0 gives after the model's states; a nonzero value "
            f"moves it off the set)"
        )

    def is_singular(self, x) -> bool | np.ndarray:
        """Whether ``x`` lies on (numerically near) the singular set."""
        try:
            self.input_map(x)
        except SingularityError:
            return True
        return False

    def __repr__(self) -> str:
        pro = dict(self.prolongation) or "none (static)"
        tr = "" if self.input_transform is None else f", input transformation: {self.input_transform.describe()}"
        return (
            f"Linearization({self.system.name!r}, relative_degrees={self.relative_degrees}, "
            f"prolongation={pro}{tr}, singular set: {self.singular_condition})"
        )


def _build(system, ext, spec_names, an: _Analysis, singular_tol: float, transform: InputTransform | None = None,
           original: ControlAffineSystem | None = None) -> Linearization:  # fmt: skip
    D = an.decoupling
    det_raw = D.det(method="berkowitz")
    det, factors = _singular_factors(det_raw, ext.params)
    if transform is not None:  # where the transformation itself is undefined
        factors = tuple(factors) + tuple(
            f for f in transform.singular_set if all(sp.simplify(f - g) != 0 for g in factors)
        )
    undefined = _undefined_factors(det_raw, ext.params, factors)
    adj = D.adjugate()
    lfr = sp.ImmutableMatrix(an.lfr)
    T_expr = sp.ImmutableMatrix([e for chain in an.chains for e in chain])
    b_expr = sp.ImmutableMatrix(adj / det)
    a_expr = sp.ImmutableMatrix(-(adj * lfr) / det)
    params = dict(ext.params)
    T_fn = compile_exprs(T_expr, [ext.states], name=f"{system.name}.T", subs=params)
    input_exprs = (det, *list(D), *list(adj), *list(adj * lfr))
    kern = compile_exprs(list(input_exprs), [ext.states], name=f"{system.name}.input_map", subs=params)
    return Linearization(
        system=system,
        extended_system=ext,
        prolongation=FrozenMap(spec_names),
        relative_degrees=an.relative_degrees,
        decoupling_matrix=D,
        decoupling_determinant=det,
        singular_set=factors,
        T_expr=T_expr,
        lfr_expr=lfr,
        a_expr=a_expr,
        b_expr=b_expr,
        linear_system=LinearSystem.brunovsky(an.relative_degrees),
        xi_names=_xi_names(system.output_names, an.relative_degrees),
        singular_tol=float(singular_tol),
        _T=T_fn,
        _input_kernel=kern,
        _input_exprs=input_exprs,
        input_transform=transform,
        original_system=original,
        undefined_set=undefined,
    )


def _single_input_error(system, an: _Analysis) -> NotLinearizableError:
    """A single-input system is flat only if it is static feedback linearizable: prolonging its one input
    cannot help, and the output's relative degree must equal the state dimension."""
    return NotLinearizableError(
        f"{system.name} has one input, and with output {system.output_names[0]} its relative degree is "
        f"{an.relative_degrees[0]} < {system.n} states.  A single-input system is flat only if it is static "
        f"feedback linearizable (an output of relative degree n exists, which needs the distributions "
        f"span{{g, ad_f g, …, ad_f^(k) g}} to be involutive for k < n − 1); prolonging its input never helps. "
        f"Choose an output of relative degree {system.n} if there is one; if there is none, the system is not "
        f"flat and no output works (e.g. the cart-pole)."
    )


def _rank_deficiency_detail(system, an: _Analysis) -> str:
    D = an.decoupling
    rows = []
    for i in range(D.shape[0]):
        used = [str(system.inputs[j]) for j in range(D.shape[1]) if D[i, j] != 0]
        rows.append(f"{system.output_names[i]}: {', '.join(used)}")
    return "inputs in each row: " + "; ".join(rows)


def feedback_linearize(
    system: ControlAffineSystem,
    prolong: Mapping | str | None = None,
    *,
    max_prolongation: int | None = None,
    singular_tol: float = 1e-10,
) -> Linearization:
    """Feedback linearize ``system`` with its outputs as flat outputs (eq. 9).

    Parameters
    ----------
    system : ControlAffineSystem
        The model Σ0 of eq. (8); it needs as many outputs as inputs.
    prolong : None, "auto", or mapping input -> int
        ``None`` (default): static feedback linearization only; a model that
        needs prolongation is refused with a message that suggests one.
        A mapping such as ``{"w1": 2}`` puts that many integrators in front of
        each named input (dynamic extension, appended states ``w1, w1_dot``
        and new input ``w1_ddot``).  ``"auto"`` searches for the prolongation
        with the fewest integrators that makes the decoupling matrix
        generically invertible with Σ r_i equal to the extended state dimension.
    max_prolongation : int, optional
        Largest total number of integrators the ``"auto"`` search tries
        (default: the state dimension n).
    singular_tol : float
        States where ``|det D(x)| <= singular_tol * Π_i ‖D_i(x)‖`` are
        reported as singular by :meth:`Linearization.input_map`.

    Returns
    -------
    Linearization

    Raises
    ------
    NotLinearizableError
        If a relative degree is undefined, the decoupling matrix is singular
        everywhere and no prolongation within the limit helps, or the outputs
        leave internal (zero) dynamics.

    Examples
    --------
    >>> from hierflat.models import quadrotor
    >>> lin = feedback_linearize(quadrotor.simplified_model(), prolong={"w1": 2})
    >>> lin.relative_degrees
    (4, 4, 4, 2)
    """
    if not isinstance(system, ControlAffineSystem):
        raise TypeError(f"feedback_linearize needs a ControlAffineSystem, got {type(system).__name__}")
    if system.p != system.m:
        raise NotLinearizableError(
            f"{system.name} has {system.p} outputs and {system.m} inputs; input-output feedback "
            f"linearization needs as many (flat) outputs as inputs"
        )
    if not (isinstance(singular_tol, (int, float)) and 0 <= singular_tol < 1):
        raise ValueError(f"singular_tol must be a number in [0, 1), got {singular_tol!r}")
    if max_prolongation is None:
        max_prolongation = system.n
    if (
        isinstance(max_prolongation, bool)
        or not isinstance(max_prolongation, (int, np.integer))
        or max_prolongation < 0
    ):
        raise ValueError(
            f"max_prolongation must be a whole number of integrators >= 0 (default: the state dimension "
            f"{system.n}), got {max_prolongation!r}"
        )
    max_prolongation = int(max_prolongation)
    an0 = _analyze(system, _ZeroTester(system))
    names = ", ".join(system.output_names)

    def zero_dynamics_error(sys_, an):
        if sys_.m == 1:
            return _single_input_error(sys_, an)
        return NotLinearizableError(
            f"{sys_.name}: with outputs ({names}) the relative degrees {an.relative_degrees} sum to "
            f"{sum(an.relative_degrees)} < {sys_.n} states while the decoupling matrix is invertible: "
            f"{sys_.n - sum(an.relative_degrees)}-dimensional internal (zero) dynamics remain, and "
            f"prolonging inputs cannot remove them (zero dynamics are invariant under dynamic "
            f"extension).  Choose other (flat) outputs."
        )

    if isinstance(prolong, str):
        if prolong != "auto":
            raise ModelError(f"prolong must be None, 'auto' or a mapping input -> int, got {prolong!r}")
        if an0.rank == system.m:
            if sum(an0.relative_degrees) == system.n:
                return _build(system, system, {}, an0, singular_tol)
            raise zero_dynamics_error(system, an0)
        res = _search_prolongation(system, an0, max_prolongation)
        if res.spec is None:
            tres = _search_with_transforms(system, an0, max_prolongation)
            if tres.transform is not None:
                sys_t = tres.transform.apply(system)
                ext = prolong_system(sys_t, tres.spec)
                an = _analyze(ext, _ZeroTester(ext))
                return _build(sys_t, ext, dict(tres.spec), an, singular_tol, tres.transform, system)
            stopped = (
                "; the search stopped at its time budget of 60 s before trying them all" if tres.out_of_time else ""
            )
            raise NotLinearizableError(
                f"{system.name}: the decoupling matrix of outputs ({names}) has generic rank "
                f"{an0.rank} < {system.m} ({_rank_deficiency_detail(system, an0)}), and none of the "
                f"{res.tried} prolongations of its inputs with at most {max_prolongation} integrators made it "
                f"invertible with sum of relative degrees = state dimension, nor any after the input "
                f"transformations tried ({'; '.join(tres.tried) or 'none applies'}{stopped}).  These outputs may "
                f"not be "
                f"flat: a flat output's derivatives must determine the state and the inputs (for a car pulling "
                f"trailers, the last trailer's position; for a PVTOL with ε ≠ 0, (x − ε sin θ, y + ε cos θ)).  "
                f"Try other outputs, or a larger max_prolongation."
            )
        prolong = res.spec

    spec = _normalize_prolongation(system, prolong)
    if not spec:
        if an0.rank == system.m:
            if sum(an0.relative_degrees) == system.n:
                return _build(system, system, {}, an0, singular_tol)
            raise zero_dynamics_error(system, an0)
        res = _search_prolongation(system, an0, min(max_prolongation, 2 * system.m), time_budget=10.0)
        hint = (
            f"Pass prolong={res.spec!r} (found by a search), or prolong='auto'."
            if res.spec
            else "Pass prolong='auto' to search for a dynamic extension, or prolong={input: k}."
        )
        raise NotLinearizableError(
            f"{system.name} is not static feedback linearizable with outputs ({names}): relative "
            f"degrees {an0.relative_degrees}, and the decoupling matrix has generic rank {an0.rank} < "
            f"{system.m} ({_rank_deficiency_detail(system, an0)}).  {hint}"
        )
    if system.m == 1 and sum(an0.relative_degrees) != system.n:
        raise _single_input_error(system, an0)  # (prolonging the one input cannot help)
    ext = prolong_system(system, spec)
    an = _analyze(ext, _ZeroTester(ext))
    spec_names = {str(w): k for w, k in spec.items()}
    if an.rank < ext.m:
        raise NotLinearizableError(
            f"{system.name} prolonged by {spec_names}: the decoupling matrix has generic rank "
            f"{an.rank} < {ext.m} ({_rank_deficiency_detail(ext, an)}).  Prolong other inputs, or "
            f"pass prolong='auto' to search."
        )
    if sum(an.relative_degrees) != ext.n:
        raise NotLinearizableError(
            f"{system.name} prolonged by {spec_names}: relative degrees {an.relative_degrees} sum to "
            f"{sum(an.relative_degrees)}, not the {ext.n} extended states, so internal dynamics remain "
            f"(too many integrators, or the wrong inputs).  Pass prolong='auto' to search for the "
            f"smallest prolongation."
        )
    return _build(system, ext, spec_names, an, singular_tol)
