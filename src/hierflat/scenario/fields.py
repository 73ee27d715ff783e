"""The fields of a scenario (names, required ones, allowed keys) and the validator of each field."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .._frozen import FrozenMap
from ..controllers import check_gain_order, gains_from_poles, hurwitz_gains
from ..models.catalog import SHIPPED_MODELS
from ..noise import PARAMETER_FORMS, NoiseModel, noise_class, noise_from_data, noise_kinds
from ..status import check_solver_options
from .errors import _At, _blame
from .values import (
    _bool,
    _check_keys,
    _choice,
    _integer,
    _is_number,
    _mapping,
    _matrix,
    _number,
    _plain,
    _string,
    _vector,
)

#: The shipped model names usable in ``model:`` / ``design_model:`` (read-only); models registered with
#: :func:`hierflat.models.register_model` or declared as entry points are usable too.
MODELS: Mapping[str, str] = SHIPPED_MODELS

#: The fields of a scenario, in the order of the file's documentation (``Scenario.to_dict`` keys).
SCENARIO_FIELDS = (
    "description",
    "model",
    "model_params",
    "design_model",
    "design_params",
    "prolong",
    "architecture",
    "outputs",
    "decay",
    "K",
    "R",
    "region",
    "tracking_gains",
    "tracking_poles",
    "xi_d0",
    "auxiliary",
    "x0",
    "t_span",
    "plan",
    "noise",
    "noise_on_compensator",
    "disturbance",
    "robust",
    "obstacles",
    "solver",
)
_FIELDS = SCENARIO_FIELDS  # the former private name
_REQUIRED = {
    "model": "a registered model name (shipped: " + ", ".join(repr(k) for k in MODELS) + ")",
    "architecture": "'two-level' or 'three-level'",
    "decay": "a positive number (λ of eq. 3), e.g. decay: 3.0",
    "x0": "a list of numbers (the extended start state), e.g. x0: [0, 0, 0, 1]",
    "t_span": "a pair [t0, tf] with tf > t0, e.g. t_span: [0, 20]",
    "plan": "a mapping with a kind, e.g. plan: {kind: straight_line, z0: [1, 2, 3], zf: [5, 7, 8]}",
}
#: The fields only the three-level hierarchy uses (a two-level scenario ignores them in ``defaults``).
THREE_LEVEL_FIELDS = ("tracking_gains", "tracking_poles", "xi_d0")
_THREE_LEVEL_ONLY = THREE_LEVEL_FIELDS
_ARCHITECTURES = ("two-level", "three-level")
_METHODS = ("auto", "compiled", "RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
#: Defaults of the ``solver:`` mapping (those of :func:`hierflat.simulate`; null max_step = no limit).
_SOLVER_DEFAULTS = FrozenMap(
    {"method": "auto", "rtol": 1e-8, "atol": 1e-10, "t_eval": None, "max_step": None, "divergence_limit": 1e6}
)
_PLAN_KEYS = FrozenMap(
    {
        "straight_line": ("kind", "z0", "zf", "t0", "tf", "hold"),
        "polynomial_from_states": ("kind", "x0", "xf", "outputs", "t0", "tf", "hold"),
        "constrained": (
            "kind", "x0", "xf", "outputs", "t0", "tf", "fixed", "constraints", "degree", "grid",
            "singular_margin", "tolerance", "max_iter", "hold",
        ),
        "reach_avoid": (
            "kind", "z0", "zf", "t0", "tf", "hold", "workspace", "bound", "start_value", "max_speed",
            "start_velocity", "goal_velocity", "via", "cells",
        ),
    }
)  # fmt: skip
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def _v_prolong(at: _At, v):
    if v is None or v == "auto":
        return v
    if isinstance(v, str):
        raise at.expected("a mapping input -> number of integrators (e.g. {w1: 2}), 'auto' or null", v)
    m = _mapping(at, v, "a mapping input -> number of integrators (e.g. {w1: 2}), 'auto' or null")
    return FrozenMap({k: _integer(at / k, x, minimum=0) for k, x in m.items()})


def _v_names(at: _At, v, what="flat output names") -> tuple[str, ...]:
    if not isinstance(v, (list, tuple)) or not v:
        raise at.expected(f"a non-empty list of {what}, e.g. [x, y, z]", v)
    out = tuple(_string(at / i, x, "a name (string)") for i, x in enumerate(v))
    if len(set(out)) != len(out):
        raise at.error(f"lists a name twice: {list(out)}")
    return out


def _v_K(at: _At, v):
    if v is None or v == "synthesize":
        return "synthesize"
    form = "'synthesize', {per_chain: [gains], scale: number} or a full matrix (list of rows)"
    if isinstance(v, str):
        raise at.expected(form, v)
    if isinstance(v, Mapping):
        _mapping(at, v, form)
        _check_keys(at, v, ("per_chain", "scale"))
        if "per_chain" not in v:
            raise (at / "per_chain").error(
                "missing required field; expected the gains of one chain, e.g. [-3.129, -1.678, -0.3294, -0.025]"
            )
        gains = _vector(at / "per_chain", v["per_chain"])
        scale = 1.0 if v.get("scale") is None else _number(at / "scale", v["scale"])
        return FrozenMap({"per_chain": gains, "scale": scale})
    return _matrix(at, v, form)


def _v_R(at: _At, v):
    if v is None:
        return "auto"
    if isinstance(v, str):
        return _choice(
            at, v, ("auto", "min_gamma", "zero_lag"), "'auto', 'min_gamma', 'zero_lag', a number or a matrix; one of"
        )
    if _is_number(v):
        return _number(at, v)
    return _matrix(at, v, "'auto', 'min_gamma', 'zero_lag', a number (times the identity) or a matrix")


def _v_gains(at: _At, v, what: str) -> tuple[float, ...]:
    g = _vector(at, v, form="a list of gains (constant term first), e.g. [40, 70, 50, 12]")
    with _blame(at):
        hurwitz_gains(g, what=what)
        check_gain_order(g, what=what)
    return g


_POLE_FORM = "a list of poles (numbers, or complex numbers as text such as '-2+1j'), e.g. [-2, -2, '-3+1j', '-3-1j']"


def _pole(at: _At, v) -> complex:
    if _is_number(v):
        return complex(float(v))
    if isinstance(v, str):
        try:
            z = complex(v.replace(" ", ""))  # complex() parses text; it evaluates nothing
        except ValueError:
            raise at.expected("a pole: a number or a complex number as text such as '-2+1j'", v) from None
        if not (math.isfinite(z.real) and math.isfinite(z.imag)):
            raise at.expected("a finite pole", v)
        return z
    raise at.expected("a pole: a number or a complex number as text such as '-2+1j'", v)


def _pole_data(z: complex):
    """A pole in the data form of the file: a float when real, else text like '-2+1j'."""
    if z.imag == 0:
        return float(z.real)
    return f"{z.real:.17g}{z.imag:+.17g}j"


def _v_poles(at: _At, v, what: str) -> tuple:
    if not isinstance(v, (list, tuple)) or not v:
        raise at.expected(_POLE_FORM, v)
    poles = [_pole(at / i, p) for i, p in enumerate(v)]
    with _blame(at):
        gains_from_poles(poles, what=what)
    return tuple(_pole_data(z) for z in poles)


def _per_chain(at: _At, v, form: str, item: Callable, what: str):
    """One list for every chain, a list per chain, or {output: list}; each list checked by ``item``."""
    if isinstance(v, Mapping):
        _mapping(at, v, form)
        if not v:
            raise at.expected(form, v)
        return FrozenMap({k: item(at / k, x, f"{what} for {k}") for k, x in v.items()})
    if not isinstance(v, (list, tuple)) or not v:
        raise at.expected(form, v)
    if all(isinstance(x, (list, tuple)) for x in v):
        return tuple(item(at / i, x, what) for i, x in enumerate(v))
    return item(at, v, what)


def _v_tracking_poles(at: _At, v):
    form = "poles of the tracking loops: a list (every chain), a list per chain, or {output: list}"
    return _per_chain(at, v, form, _v_poles, "tracking poles")


def _v_tracking(at: _At, v):
    form = "gains of eq. (12), constant term first: a list (every chain), a list per chain, or {output: list}"
    return _per_chain(at, v, form, _v_gains, "tracking gains")


def _v_xi_d0(at: _At, v):
    form = "'measured', {T_of: [extended state]} or a flat state (list of numbers)"
    if v is None or v == "measured":
        return "measured"
    if isinstance(v, str):
        raise at.expected(form, v)
    if isinstance(v, Mapping):
        _mapping(at, v, form)
        _check_keys(at, v, ("T_of",))
        if "T_of" not in v:
            raise (at / "T_of").error("missing required field; expected the extended state whose T(x) starts ξ_d")
        return FrozenMap({"T_of": _vector(at / "T_of", v["T_of"])})
    return _vector(at, v, form=form)


def _v_auxiliary(at: _At, v):
    if v is None:
        return None
    m = _mapping(at, v, "a mapping output -> {gains: [...], reference: number}")
    out = {}
    for name, spec in m.items():
        a = at / name
        if isinstance(spec, (list, tuple)):
            spec = {"gains": spec}
        spec = _mapping(a, spec, "{gains: [...], reference: number} (or just the list of gains)")
        _check_keys(a, spec, ("gains", "reference"))
        if "gains" not in spec:
            raise (a / "gains").error(
                "missing required field; expected a list of gains, constant term first, e.g. [2, 1]"
            )
        gains = _v_gains(a / "gains", spec["gains"], f"auxiliary gains for {name}")
        ref = 0.0 if spec.get("reference") is None else _number(a / "reference", spec["reference"])
        out[name] = FrozenMap({"gains": gains, "reference": ref})
    return FrozenMap(out)


def _v_t_span(at: _At, v) -> tuple[float, float]:
    form = "a pair [t0, tf] with tf > t0"
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise at.expected(form, v)
    t0, tf = (_number(at / i, x) for i, x in enumerate(v))
    if not tf > t0:
        raise at.expected(form, v)
    return (t0, tf)


def _v_constraint(at: _At, v):
    form = "{bounds: name, lo: number, hi: number} or {tilt: max_angle}"
    m = _mapping(at, v, form)
    if "bounds" in m and "tilt" in m:
        raise at.error("give either bounds or tilt in one constraint, not both")
    if "bounds" in m:
        _check_keys(at, m, ("bounds", "lo", "hi"))
        name = _string(at / "bounds", m["bounds"], "a state or input name")
        lo = None if m.get("lo") is None else _number(at / "lo", m["lo"])
        hi = None if m.get("hi") is None else _number(at / "hi", m["hi"])
        if lo is None and hi is None:
            raise at.error("a bounds constraint needs lo, hi or both")
        if lo is not None and hi is not None and not lo < hi:
            raise at.error(f"bounds need lo < hi, got lo={lo:g}, hi={hi:g}")
        return FrozenMap({"bounds": name, "lo": lo, "hi": hi})
    if "tilt" in m:
        _check_keys(at, m, ("tilt", "pitch", "roll"))
        ang = _number(at / "tilt", m["tilt"], positive=True, form="a tilt angle in (0, pi) radians")
        if not ang < math.pi:
            raise (at / "tilt").expected("a tilt angle in (0, pi) radians", m["tilt"])
        out = {"tilt": ang}
        for k in ("pitch", "roll"):
            if m.get(k) is not None:
                out[k] = _string(at / k, m[k], "a state name")
        return FrozenMap(out)
    _check_keys(at, m, ("bounds", "tilt"), what="constraint kind")
    raise at.expected(form, v)


def _v_plan(at: _At, v):
    form = "a mapping with a kind: " + ", ".join(repr(k) for k in _PLAN_KEYS)
    m = _mapping(at, v, form)
    if "kind" not in m:
        raise (at / "kind").error(f"missing required field; expected one of {', '.join(repr(k) for k in _PLAN_KEYS)}")
    kind = _choice(at / "kind", m["kind"], tuple(_PLAN_KEYS), "a plan kind, one of")
    _check_keys(at, m, _PLAN_KEYS[kind], what=f"field for plan kind {kind!r}")
    out: dict[str, Any] = {"kind": kind}
    for k in ("t0", "tf"):
        out[k] = None if m.get(k) is None else _number(at / k, m[k])
    if out["t0"] is not None and out["tf"] is not None and not out["tf"] > out["t0"]:
        raise at.error(f"the plan needs tf > t0, got t0={out['t0']:g}, tf={out['tf']:g}")
    out["hold"] = False if m.get("hold") is None else _bool(at / "hold", m["hold"])
    if kind == "reach_avoid":
        return _v_reach_avoid(at, m, out)
    if kind == "straight_line":
        for k in ("z0", "zf"):
            if m.get(k) is None:
                raise (at / k).error("missing required field; expected a list of numbers (abstract state z = Πξ)")
        out["z0"] = _vector(at / "z0", m["z0"])
        out["zf"] = _vector(
            at / "zf", m["zf"], length=len(out["z0"]), form=f"a list of {len(out['z0'])} numbers (as many as z0)"
        )
        return FrozenMap(out)
    if m.get("xf") is None:
        raise (at / "xf").error("missing required field; expected the extended end state (list of numbers)")
    out["x0"] = None if m.get("x0") is None else _vector(at / "x0", m["x0"])
    out["xf"] = _vector(at / "xf", m["xf"])
    out["outputs"] = None if m.get("outputs") is None else _v_names(at / "outputs", m["outputs"])
    if kind == "polynomial_from_states":
        return FrozenMap(out)
    fixed = m.get("fixed")
    if fixed is not None:
        fm = _mapping(at / "fixed", fixed, "a mapping flat output -> value, e.g. {phi: 0.0}")
        fixed = FrozenMap({k: _number(at / "fixed" / k, x) for k, x in fm.items()})
    out["fixed"] = fixed
    cons = m.get("constraints")
    if cons is None:
        cons = ()
    if not isinstance(cons, (list, tuple)):
        raise (at / "constraints").expected("a list of {bounds: name, lo, hi} or {tilt: max_angle}", cons)
    out["constraints"] = tuple(_v_constraint(at / "constraints" / i, c) for i, c in enumerate(cons))
    out["degree"] = None if m.get("degree") is None else _integer(at / "degree", m["degree"], minimum=1)
    out["grid"] = 101 if m.get("grid") is None else _integer(at / "grid", m["grid"], minimum=2)
    out["singular_margin"] = (
        1e-3 if m.get("singular_margin") is None else _number(at / "singular_margin", m["singular_margin"], nonneg=True)
    )
    out["tolerance"] = 1e-6 if m.get("tolerance") is None else _number(at / "tolerance", m["tolerance"], positive=True)
    out["max_iter"] = 100 if m.get("max_iter") is None else _integer(at / "max_iter", m["max_iter"], minimum=1)
    return FrozenMap(out)


_SHAPE_FORM = (
    "{box: {lower: [...], upper: [...]}}, {ball: {center: [...], radius: r}} or {polytope: {A: [[...], ...], b: [...]}}"
)


def _v_shape(at: _At, v):
    """One obstacle or via region: ``{box: {lower, upper}}``, ``{ball: {center, radius}}``, ``{polytope: {A, b}}``."""
    if isinstance(v, Mapping) and isinstance(v.get("kind"), str):  # (the form Scenario.to_dict writes back)
        v = {v["kind"]: {k: x for k, x in v.items() if k != "kind"}}
    m = _mapping(at, v, _SHAPE_FORM)
    if len(m) != 1:
        raise at.expected(_SHAPE_FORM + " (one kind per entry)", v)
    kind = _choice(at, next(iter(m)), ("box", "ball", "polytope"), "an obstacle kind, one of")
    a = at / kind
    spec = _mapping(a, m[kind], _SHAPE_FORM)
    keys = {"box": ("lower", "upper"), "ball": ("center", "radius"), "polytope": ("A", "b")}[kind]
    _check_keys(a, spec, keys)
    for k in keys:
        if spec.get(k) is None:
            raise (a / k).error(f"missing required field of a {kind}")
    if kind == "box":
        lo = _vector(a / "lower", spec["lower"])
        hi = _vector(a / "upper", spec["upper"], length=len(lo), form=f"a list of {len(lo)} numbers (as lower)")
        data = {"lower": lo, "upper": hi}
    elif kind == "ball":
        data = {"center": _vector(a / "center", spec["center"]),
                "radius": _number(a / "radius", spec["radius"], positive=True)}  # fmt: skip
    else:
        A = _matrix(a / "A", spec["A"])
        b = _vector(a / "b", spec["b"], length=len(A), form=f"a list of {len(A)} numbers (one per row of A)")
        data = {"A": tuple(tuple(map(float, r)) for r in A), "b": b}
    from ..planning import Ball, Box, Polytope  # (checked by the shapes themselves: lower < upper, bounded, ...)

    with _blame(at):
        {"box": Box, "ball": Ball, "polytope": Polytope}[kind](**data)
    return FrozenMap({"kind": kind, **data})


def _v_obstacles(at: _At, v):
    """``obstacles: [ {box: ...}, {ball: ...}, {polytope: ...} ]`` in the space of the abstracted outputs."""
    if v is None:
        return None
    if not isinstance(v, (list, tuple)):
        raise at.expected("a list of obstacles, each " + _SHAPE_FORM, v)
    return tuple(_v_shape(at / i, o) for i, o in enumerate(v))


def _v_reach_avoid(at: _At, m, out):
    """The fields of ``plan: {kind: reach_avoid, ...}`` (see :func:`hierflat.planning.reach_avoid`)."""
    for k in ("z0", "zf"):
        if m.get(k) is None:
            raise (at / k).error("missing required field; expected a list of numbers (the planned outputs)")
    out["z0"] = _vector(at / "z0", m["z0"])
    n = len(out["z0"])
    out["zf"] = _vector(at / "zf", m["zf"], length=n, form=f"a list of {n} numbers (as many as z0)")
    ws = m.get("workspace")
    if ws is None:
        raise (at / "workspace").error("missing required field; expected {lower: [...], upper: [...]}")
    wm = _mapping(at / "workspace", ws, "a mapping {lower: [...], upper: [...]}")
    _check_keys(at / "workspace", wm, ("lower", "upper"))
    form = f"a list of {n} numbers"
    out["workspace"] = FrozenMap(  # (in the file's form, so that to_dict and from_dict give it back)
        {k: _vector(at / "workspace" / k, wm.get(k), length=n, form=form) for k in ("lower", "upper")}
    )
    b = m.get("bound", "design")
    if b != "design" and not _is_number(b):
        raise (at / "bound").expected("'design' (the decaying bound (7) of this scenario's design) or a number", b)
    out["bound"] = "design" if b == "design" else _number(at / "bound", b, nonneg=True)
    sv = m.get("start_value")
    out["start_value"] = None if sv is None else _number(at / "start_value", sv, nonneg=True)
    ms = m.get("max_speed")
    out["max_speed"] = None if ms is None else _number(at / "max_speed", ms, positive=True)
    for k in ("start_velocity", "goal_velocity"):
        val = m.get(k)
        if val == "free" and k == "goal_velocity":
            out[k] = "free"
        else:
            out[k] = None if val is None else _vector(at / k, val, length=n, form=f"a list of {n} numbers")
    vias = m.get("via") or ()
    if not isinstance(vias, (list, tuple)):
        raise (at / "via").expected("a list of {region: <shape>, window: [earliest, latest]}", vias)
    vs = []
    for i, v in enumerate(vias):
        a = at / "via" / i
        vm = _mapping(a, v, "a mapping {region: <shape>, window: [earliest, latest] (optional)}")
        _check_keys(a, vm, ("region", "window"))
        if vm.get("region") is None:
            raise (a / "region").error("missing required field; expected " + _SHAPE_FORM)
        w = vm.get("window")
        if w is not None:
            if not isinstance(w, (list, tuple)) or len(w) != 2:
                raise (a / "window").expected("a pair [earliest, latest]", w)
            w = tuple(_number(a / "window" / j, x) for j, x in enumerate(w))
            if not w[0] <= w[1]:
                raise (a / "window").expected("a pair [earliest, latest] with earliest <= latest", list(w))
        vs.append(FrozenMap({"region": _v_shape(a / "region", vm["region"]), "window": w}))
    out["via"] = tuple(vs)
    c = m.get("cells")
    out["cells"] = None if c is None else _integer(at / "cells", c, minimum=16)
    return FrozenMap(out)


def _v_noise(at: _At, v):
    """A noise mapping ``{kind: ..., <parameters>}`` of a registered kind (see :mod:`hierflat.noise`), checked
    field by field with its model's parameters, then by the model itself."""
    if v is None:
        return None
    kinds = noise_kinds()
    form = "null or a mapping with a kind: " + ", ".join(repr(k) for k in kinds)
    m = _mapping(at, v, form)
    if "kind" not in m:
        raise (at / "kind").error(f"missing required field; expected one of {', '.join(repr(k) for k in kinds)}")
    kind = _choice(at / "kind", m["kind"], kinds, "a noise kind, one of")
    cls = noise_class(kind)
    _check_keys(at, m, ("kind", *(p.name for p in cls.parameters)), what=f"field for noise kind {kind!r}")
    out: dict[str, Any] = {"kind": kind}
    for prm in cls.parameters:
        out[prm.name] = _noise_parameter(at / prm.name, prm, m.get(prm.name))
    with _blame(at):
        cls.from_data(out)  # the model's own checks, reported at this field
    return FrozenMap(out)


def _noise_parameter(at: _At, prm, val):
    """One parameter of a noise mapping, checked by its form (see :data:`hierflat.noise.PARAMETER_FORMS`)."""
    if val is None:
        if prm.required:
            need = "a number or one number per measured state" if prm.form in ("size", "offset") else None
            raise at.error(f"missing required field; expected {need or PARAMETER_FORMS[prm.form]}")
        return prm.default
    if prm.form in ("size", "offset"):
        nonneg = prm.form == "size"
        if isinstance(val, (list, tuple, np.ndarray)):
            return _vector(at, val, nonneg=nonneg)
        return _number(at, val, nonneg=nonneg)
    if prm.form == "positive":
        return _number(at, val, positive=True)
    if prm.form == "count":
        return _integer(at, val, minimum=0)
    return _number(at, val)


def _v_solver(at: _At, v):
    m = {} if v is None else _mapping(at, v, "a mapping with method, rtol, atol, t_eval, max_step, divergence_limit")
    _check_keys(at, m, tuple(_SOLVER_DEFAULTS))
    out = dict(_SOLVER_DEFAULTS)
    for k, x in m.items():
        if x is None:
            continue
        a = at / k
        if k == "method":
            out[k] = _choice(a, x, _METHODS, "a method, one of")
        elif k == "t_eval":
            out[k] = _integer(a, x, minimum=2, form="a number of output times (integer >= 2) or null")
        else:
            out[k] = _number(a, x, positive=True)
    try:  # the same ranges simulate() enforces, reported here with the field named
        check_solver_options(out["rtol"], out["atol"], out.get("max_step"), out.get("divergence_limit", 1e6))
    except (TypeError, ValueError) as exc:
        raise at.error(str(exc)) from None
    return FrozenMap(out)


def _noise_object(spec):
    """The noise model of a validated noise mapping (None for none)."""
    return None if spec is None else noise_from_data(_plain(spec))


def to_scenario_data(value):
    """A value ``Scenario.with_changes`` accepts (arrays, noise models, plain data) in the data form of a file.

    Examples
    --------
    >>> from hierflat.noise import UniformNoise
    >>> to_scenario_data(UniformNoise(0.1, rate=20.0))
    {'kind': 'uniform', 'magnitude': 0.1, 'rate': 20.0, 'seed': 0}
    """
    if isinstance(value, NoiseModel):
        return value.to_data()
    return _plain(value)


_as_data = to_scenario_data  # the former private name


def _v_robust(at: _At, v):
    """``robust: {region: {state: [lower, upper], ...}, noise_bound: number}`` (see :mod:`hierflat.robust`)."""
    if v is None:
        return None
    form = "a mapping {region: {state: [lower, upper], ...}, noise_bound: number (optional)}"
    m = _mapping(at, v, form)
    _check_keys(at, m, ("region", "noise_bound"))
    if "region" not in m:
        raise (at / "region").error(
            "missing required field; expected the box the robust bound holds in, a mapping state -> [lower, upper], "
            "e.g. region: {theta: [-0.5, 0.5], theta_dot: [-2, 2]}"
        )
    reg = _mapping(at / "region", m["region"], "a mapping state -> [lower, upper]")
    if not reg:
        raise (at / "region").error("the region is empty; give at least the states the mismatch depends on")
    out = {}
    for name, pair in reg.items():
        a = at / "region" / name
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise a.expected("a pair [lower, upper] with lower <= upper", pair)
        lo, hi = (_number(a / i, x) for i, x in enumerate(pair))
        if not lo <= hi:
            raise a.expected("a pair [lower, upper] with lower <= upper", pair)
        out[str(name)] = (lo, hi)
    nb = m.get("noise_bound")
    if nb is not None:
        nb = _number(at / "noise_bound", nb)
        if not nb >= 0:
            raise (at / "noise_bound").expected("a number >= 0 (the bound on |n_i| of every measured state)", nb)
    return FrozenMap({"region": FrozenMap(out), "noise_bound": nb})
