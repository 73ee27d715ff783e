"""Scenarios as data: a YAML file describes a plant, a hierarchy and a run.

A scenario file holds ``defaults:`` (deep-merged into every scenario) and
``scenarios:`` (a mapping name -> scenario)::

    defaults:
      model: quadrotor.full            # the plant (Section IV, eq. 13)
      design_model: quadrotor.simplified
      prolong: {w1: 2}
      outputs: [x, y, z]
      x0: [1.5, 2.5, 3.5, 0, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1]
      t_span: [0, 20]
      plan: {kind: straight_line, z0: [1, 2, 3], zf: [5, 7, 8]}
    scenarios:
      two_level:
        architecture: two-level
        decay: 3
        K: {per_chain: [-3.129, -1.678, -0.3294, -0.025], scale: 1.0e3}

Every field is validated when the file is loaded; errors name the field path
and the expected form (``scenarios.two_level.decay: expected a positive
number, got 'three'``), and unknown fields get a did-you-mean suggestion.
The shipped file ``paper_quadrotor`` (``hierflat/scenarios/paper_quadrotor.yaml``)
holds the paper's two scenarios, commented field by field.

Fields of a scenario
--------------------
model, design_model
    A registered model name: a shipped one (see :data:`MODELS`), one registered
    from Python with :func:`hierflat.models.register_model`, or an entry point of
    the group ``hierflat.models``.  ``"package.module:function"`` (a function that
    returns a :class:`~hierflat.systems.ControlAffineSystem`) is accepted only
    with an explicit opt-in (``load_scenarios(..., allow_import=True)``,
    ``hierflat run --allow-import``), and never for the standard library,
    builtins or private modules: a scenario file is data and cannot choose
    code to run.  ``design_model`` (the model the controller is designed on)
    defaults to ``model``.
model_params, design_params
    Keyword arguments of the model functions (``{L: 3.0, g: 9.81}``); the
    design model gets ``model_params`` unless ``design_params`` is given.
prolong
    ``{input: integrators}``, ``"auto"`` or null (static), as for
    :func:`~hierflat.linearization.feedback_linearize`.
architecture
    ``two-level`` (Fig. 1) or ``three-level`` (Fig. 2).
outputs
    Flat outputs in the abstraction (default: the leading outputs that the
    plan's dimension covers, the controllers' rule).
decay, K, R, region
    λ of eq. (3); K: ``synthesize`` (default), ``{per_chain: [...], scale: s}``
    (the same gains on every abstracted chain, block diagonal, the paper's
    form) or a full matrix; R: ``auto`` (default: ``zero_lag`` where it exists,
    else ``min_gamma``), ``min_gamma`` (eq. 6, the paper's choice, which leaves
    a steady lag behind a moving plan), ``zero_lag``, a number (times the
    identity) or a matrix; ``region``: ``[centre, radius]``
    of the pole disk used when K is synthesized.
tracking_gains, tracking_poles, xi_d0
    Three-level only: the gains of eq. (12) (constant term first; one list for
    every chain, a list per chain, or a mapping output -> list), or instead
    the closed-loop poles of each tracking loop (same shapes; numbers or
    complex numbers written as text, ``"-2+1j"``, in conjugate pairs, all with
    negative real part), and the flat reference's start: ``measured``,
    ``{T_of: [state]}`` or a flat state.  Gains that look listed in reverse
    order (the reversed list places the poles far closer together) are
    refused; the report prints the poles the gains give.
auxiliary
    ``{output: {gains: [...], reference: r}}`` for flat outputs outside the
    abstraction (default: the paper's yaw PD, reference 0).
x0, t_span
    Extended start state (compensator states appended) and ``[t0, tf]``.
plan
    ``{kind: straight_line, z0, zf}``, ``{kind: polynomial_from_states, xf, ...}``
    or ``{kind: constrained, xf, constraints: [{bounds: w1, lo, hi}, {tilt: 0.3}], ...}``;
    ``t0``, ``tf`` default to ``t_span``.
noise, noise_on_compensator, disturbance
    ``{kind: constant, value}``, ``{kind: uniform, magnitude, rate, seed}``,
    ``{kind: gaussian, std, rate, seed}`` or null; a constant input disturbance.
solver
    ``{method, rtol, atol, t_eval, max_step, divergence_limit}`` of
    :func:`~hierflat.simulation.simulate`.

File limits: at most 1 MiB of UTF-8 text, nested at most 32 levels deep, and
no YAML anchors or aliases (``&name``, ``*name``: a 400-byte file of nested
aliases expands into gigabytes); put shared settings under ``defaults``.

Merging: ``defaults`` and a scenario are merged key by key, recursively for
mappings; a mapping with a ``kind`` (plan, noise) is replaced, not merged,
when the scenario changes its kind; ``null`` means "the default".  Fields
that only apply to the three-level architecture (``tracking_gains``,
``tracking_poles``, ``xi_d0``) may sit in ``defaults``: two-level scenarios ignore them there,
but refuse them when set in the scenario itself.

Examples
--------
>>> from hierflat.scenario import load_scenarios
>>> scen = load_scenarios("paper_quadrotor")
>>> sorted(scen)
['three_level', 'two_level']
>>> res = scen["two_level"].build().run()            # doctest: +SKIP
>>> res.ok, res.bound_held                           # doctest: +SKIP
(True, True)
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import inspect
import json
import math
import re
import sys
import time
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from .abstraction import Abstraction, abstract
from .controllers import (
    ChainLayout,
    ThreeLevelController,
    TrackingLoop,
    TwoLevelController,
    check_gain_order,
    gains_from_poles,
    hurwitz_gains,
)
from .linearization import Linearization, feedback_linearize
from .models.catalog import ENTRY_POINT_GROUP, SHIPPED_MODELS, get_model, registered_models
from .noise import ConstantBias, GaussianNoise, UniformNoise
from .simfunction import SimulationFunction, simulation_function
from .simulation import Result, simulate
from .status import check_solver_options
from .systems import ControlAffineSystem, LinearSystem

__all__ = [
    "MODELS",
    "Scenario",
    "BuiltScenario",
    "ScenarioError",
    "load_scenarios",
    "shipped_scenarios",
    "run_file",
    "add_run_arguments",
    "add_allow_import_argument",
    "cli_run",
    "read_yaml",
    "MAX_FILE_BYTES",
    "MAX_DEPTH",
]

#: The shipped model names usable in ``model:`` / ``design_model:`` (read-only); models registered with
#: :func:`hierflat.models.register_model` or declared as entry points are usable too.
MODELS: Mapping[str, str] = SHIPPED_MODELS

#: Largest scenario file read (bytes) and deepest nesting of its mappings and lists.
MAX_FILE_BYTES = 1 << 20
MAX_DEPTH = 32

_FIELDS = (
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
    "solver",
)
_REQUIRED = {
    "model": "a registered model name (shipped: " + ", ".join(repr(k) for k in MODELS) + ")",
    "architecture": "'two-level' or 'three-level'",
    "decay": "a positive number (λ of eq. 3), e.g. decay: 3.0",
    "x0": "a list of numbers (the extended start state), e.g. x0: [0, 0, 0, 1]",
    "t_span": "a pair [t0, tf] with tf > t0, e.g. t_span: [0, 20]",
    "plan": "a mapping with a kind, e.g. plan: {kind: straight_line, z0: [1, 2, 3], zf: [5, 7, 8]}",
}
_THREE_LEVEL_ONLY = ("tracking_gains", "tracking_poles", "xi_d0")
_ARCHITECTURES = ("two-level", "three-level")
_METHODS = ("auto", "compiled", "RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
#: Defaults of the ``solver:`` mapping (those of :func:`hierflat.simulate`; null max_step = no limit).
_SOLVER_DEFAULTS = MappingProxyType(
    {"method": "auto", "rtol": 1e-8, "atol": 1e-10, "t_eval": None, "max_step": None, "divergence_limit": 1e6}
)
_PLAN_KEYS = MappingProxyType(
    {
        "straight_line": ("kind", "z0", "zf", "t0", "tf", "hold"),
        "polynomial_from_states": ("kind", "x0", "xf", "outputs", "t0", "tf", "hold"),
        "constrained": (
            "kind", "x0", "xf", "outputs", "t0", "tf", "fixed", "constraints", "degree", "grid",
            "singular_margin", "tolerance", "max_iter", "hold",
        ),
    }
)  # fmt: skip
_NOISE_KEYS = MappingProxyType(
    {
        "constant": ("kind", "value"),
        "uniform": ("kind", "magnitude", "rate", "seed"),
        "gaussian": ("kind", "std", "rate", "seed"),
    }
)
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_MODEL_REF_RE = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_]\w*$")


# =========================================================================== errors and locations
class ScenarioError(ValueError):
    """A scenario file or value is invalid; the message names the field and the expected form.

    Attributes
    ----------
    path : str
        Dotted path of the offending field, e.g. ``"scenarios.two_level.decay"``.
    """

    def __init__(self, message: str, *, path: str = ""):
        super().__init__(message)
        self.path = path


def _dotted(path: Sequence) -> str:
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + str(p)
    return out or "<root>"


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _suggest(word: str, choices: Sequence[str]) -> str:
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}? " if close else ""


@dataclass(frozen=True)
class _Source:
    """Where a scenario's data came from: a name and the line of each path (None when unknown)."""

    name: str
    lines: Mapping[tuple, int | None]


@dataclass(frozen=True)
class _At:
    """A position in the scenario data, for error messages."""

    path: tuple
    src: _Source
    scenario: tuple = ()  # ("scenarios", name): paths under it may be inherited from "defaults"

    def __truediv__(self, key) -> _At:
        return _At(self.path + (key,), self.src, self.scenario)

    @property
    def dotted(self) -> str:
        return _dotted(self.path)

    def _where(self) -> str:
        lines = self.src.lines
        if not lines:
            return ""

        def deepest(p: tuple, floor: int) -> tuple | None:
            for k in range(len(p), floor - 1, -1):
                if p[:k] in lines:
                    return p[:k]
            return None

        own = deepest(self.path, 0)
        sc = self.scenario
        if sc and self.path[: len(sc)] == sc and len(self.path) > len(sc):
            rest = self.path[len(sc) :]
            dflt = deepest(("defaults",) + rest, 2)
            if dflt is not None and (own is None or len(dflt) - 1 > len(own) - len(sc)):
                line = lines[dflt]
                at_line = f", {self.src.name} line {line}" if line is not None else ""
                return f" (inherited from {_dotted(dflt)}{at_line})"
        if own is not None and lines.get(own) is not None:
            return f" ({self.src.name}, line {lines[own]})"
        return ""

    def error(self, message: str) -> ScenarioError:
        return ScenarioError(f"{self.dotted}: {message}{self._where()}", path=self.dotted)

    def expected(self, form: str, got: Any) -> ScenarioError:
        return self.error(f"expected {form}, got {_show(got)}")


@contextmanager
def _blame(at: _At, what: str = ""):
    """Re-raise errors of a build step as a ScenarioError naming the field (the cause is chained)."""
    try:
        yield
    except ScenarioError:
        raise
    except (ValueError, TypeError, RuntimeError, ArithmeticError, LookupError, ImportError) as exc:
        prefix = f"{what}: " if what else ""
        raise at.error(f"{prefix}{type(exc).__name__}: {exc}") from exc


# =========================================================================== primitive validators
def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _number(at: _At, v, *, positive=False, nonneg=False, finite=True, form=None) -> float:
    kind = "a positive number" if positive else "a number >= 0" if nonneg else "a number"
    if not _is_number(v):
        err = at.expected(form or kind, v)
        if isinstance(v, str) and re.fullmatch(r"[-+]?[0-9.]+[eE][0-9]+", v.strip()):
            err = ScenarioError(
                f"{err} (text, not a number: YAML 1.1 readers such as yaml.safe_load read {v} as a string; "
                f"write {v.lower().replace('e', 'e+')} or load the file with load_scenarios)",
                path=err.path,
            )
        raise err
    x = float(v)
    if finite and not math.isfinite(x):
        raise at.expected(form or f"a finite {kind.removeprefix('a ')}", v)
    if (positive and not x > 0) or (nonneg and not x >= 0):
        raise at.expected(form or kind, v)
    return x


def _integer(at: _At, v, *, minimum: int | None = None, form=None) -> int:
    ok = isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))
    if not ok or (minimum is not None and v < minimum):
        raise at.expected(form or ("an integer" if minimum is None else f"an integer >= {minimum}"), v)
    return int(v)


def _bool(at: _At, v) -> bool:
    if not isinstance(v, (bool, np.bool_)):
        raise at.expected("true or false", v)
    return bool(v)


def _string(at: _At, v, form="a string") -> str:
    if not isinstance(v, str) or not v:
        raise at.expected(form, v)
    return v


def _choice(at: _At, v, choices: Sequence[str], what: str = "one of") -> str:
    form = f"{what} " + ", ".join(repr(c) for c in choices)
    if not isinstance(v, str):
        raise at.expected(form, v)
    if v not in choices:
        hint = _suggest(v, choices).strip()
        raise at.error(f"expected {form}, got {v!r}" + (f"; {hint}" if hint else ""))
    return v


def _vector(at: _At, v, *, length: int | None = None, form=None, nonneg=False) -> tuple[float, ...]:
    form = form or (f"a list of {length} numbers" if length else "a list of numbers")
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or not v:
        raise at.expected(form, v)
    if length is not None and len(v) != length:
        raise at.expected(form, v)
    return tuple(
        _number(at / i, x, nonneg=nonneg, form="a finite number" + (" >= 0" if nonneg else "")) for i, x in enumerate(v)
    )


def _matrix(at: _At, v, form="a matrix (a list of rows of numbers)") -> tuple[tuple[float, ...], ...]:
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if not isinstance(v, (list, tuple)) or not v or not all(isinstance(r, (list, tuple)) for r in v):
        raise at.expected(form, v)
    rows = tuple(_vector(at / i, r) for i, r in enumerate(v))
    if len({len(r) for r in rows}) != 1:
        raise at.error(f"expected {form} with rows of equal length, got row lengths {[len(r) for r in rows]}")
    return rows


def _mapping(at: _At, v, form: str) -> Mapping:
    if not isinstance(v, Mapping):
        raise at.expected(form, v)
    for k in v:
        if not isinstance(k, str):
            raise (at / str(k)).error(f"keys must be strings, got {k!r}")
    return v


def _check_keys(at: _At, m: Mapping, allowed: Sequence[str], *, what: str = "field") -> None:
    for k in m:
        if k not in allowed:
            hint = _suggest(k, allowed)
            raise (at / k).error(f"unknown {what}; {hint}allowed: {', '.join(allowed)}")


def _plain(v):
    """Immutable data -> JSON/YAML-ready data (lists, dicts, floats)."""
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


# =========================================================================== models
_HOW_TO_REGISTER = (
    "register the function from Python before loading the file (@hierflat.models.register_model('name') on it, "
    "then model: name), or declare it as an entry point in the group '" + ENTRY_POINT_GROUP + "' of an installed "
    "package"
)


#: Libraries (top-level import names) that hold no user models but have functions that evaluate text,
#: unpickle data or run commands (sympify, parse_expr, yaml.unsafe_load, pandas.read_pickle, ...): refused
#: as ``module:function`` targets even with the opt-in.  hierflat's own dependencies and common tooling.
LIBRARIES_REFUSED = frozenset(
    {
        "sympy", "mpmath", "numpy", "scipy", "pandas", "yaml", "_yaml", "matplotlib", "cvxpy", "clarabel",
        "control", "numba", "llvmlite", "dask", "distributed", "cloudpickle", "dill", "joblib", "hypothesis",
        "pytest", "_pytest", "pip", "setuptools", "pkg_resources", "_distutils_hack", "IPython", "jinja2",
        "markupsafe", "fsspec", "torch", "jax", "jaxlib", "tensorflow", "numexpr", "sklearn", "skimage", "PIL",
        "lxml", "requests", "urllib3", "paramiko", "fabric", "invoke", "plumbum", "sh", "pexpect", "psutil",
    }
)  # fmt: skip


def _refuse_import_target(at: _At, mod_name: str, fn_name: str) -> None:
    """Refuse, before anything is imported, targets a scenario file may never name even with the opt-in."""
    parts = mod_name.split(".")
    top = parts[0]
    if top == "builtins" or top in sys.builtin_module_names or top in sys.stdlib_module_names:
        raise at.error(
            f"refusing to import {mod_name}:{fn_name}: {top!r} is part of Python's standard library or its builtins, "
            f"which hold no models but can run commands, read or delete files; name a registered model, or a "
            f"function of your own package"
        )
    if top in LIBRARIES_REFUSED:
        raise at.error(
            f"refusing to import {mod_name}:{fn_name}: {top!r} is a library, not a model package, and some of its "
            f"functions evaluate text or unpickle data (sympify, yaml.unsafe_load, ...); name a function of your "
            f"own package that returns a ControlAffineSystem, or register one"
        )
    private = [p for p in (*parts, fn_name) if p.startswith("_")]
    if private:
        raise at.error(
            f"refusing to import {mod_name}:{fn_name}: {private[0]!r} is private (starts with '_'); name a public "
            f"model function"
        )
    if top == "hierflat" and parts[:2] != ["hierflat", "models"]:
        raise at.error(
            f"refusing to import {mod_name}:{fn_name}: only hierflat.models holds model functions; use a registered "
            f"name ({', '.join(repr(k) for k in MODELS)})"
        )


def _resolve_model(at: _At, ref: str, allow_import: bool = False) -> Callable[..., ControlAffineSystem]:
    """A registered model name -> its function; ``'package.module:function'`` only with ``allow_import``.

    Nothing is imported for a refused reference: a scenario file cannot make
    hierflat import or call code unless the caller opted in, and even then
    never the standard library, builtins, private modules or hierflat internals.
    """
    if not isinstance(ref, str) or not ref:
        raise at.expected(_REQUIRED["model"], ref)
    if ref in MODELS or ":" not in ref:
        try:
            return get_model(ref)
        except KeyError:
            known = list(registered_models())
            raise at.error(
                f"unknown model {ref!r}; {_suggest(ref, known)}registered models: "
                f"{', '.join(repr(k) for k in known)}. To use a model of your own, {_HOW_TO_REGISTER}"
            ) from None
    if not _MODEL_REF_RE.match(ref):
        raise at.expected("a registered model name, or 'package.module:function' (with allow_import)", ref)
    mod_name, fn_name = ref.split(":")
    if not allow_import:
        raise at.error(
            f"{ref!r} would import and call code named by the scenario file, which is refused by default "
            f"(a scenario file is data). To use it, {_HOW_TO_REGISTER}; or, if you trust this file, opt in with "
            f"'hierflat run --allow-import' / load_scenarios(..., allow_import=True)"
        )
    _refuse_import_target(at, mod_name, fn_name)
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise at.error(
            f"cannot import module {mod_name!r} ({type(exc).__name__}: {exc}); put the folder that holds it "
            f"on sys.path (PYTHONPATH) or install it"
        ) from exc
    fn = getattr(module, fn_name, None)
    if fn is None:
        public = [n for n in dir(module) if not n.startswith("_")]
        hint = _suggest(fn_name, public).strip()
        raise at.error(f"module {mod_name!r} has no function {fn_name!r}" + (f"; {hint}" if hint else ""))
    if not inspect.isfunction(fn):
        raise at.error(
            f"{ref!r} is a {type(fn).__name__}, not a Python function; name a function that returns a "
            f"ControlAffineSystem"
        )
    mod_of_fn = getattr(fn, "__module__", "") or ""
    if mod_of_fn.split(".")[0] in sys.stdlib_module_names or mod_of_fn.split(".")[0] == "builtins":
        raise at.error(
            f"refusing {ref!r}: it is {mod_of_fn}.{fn.__qualname__}, a function of the standard library; name a "
            f"model function"
        )
    if mod_of_fn.split(".")[0] in LIBRARIES_REFUSED:  # a library function re-exported by the named module
        raise at.error(
            f"refusing {ref!r}: it is {mod_of_fn}.{fn.__qualname__}, a function of the library "
            f"{mod_of_fn.split('.')[0]!r}, not a model function; name a function of your own package"
        )
    return fn


def _check_params(at: _At, fn: Callable, params: Mapping, label: str, fix: str = "") -> None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):  # builtins without a signature: accept anything
        return
    ps = sig.parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in ps.values()):
        return
    names = [n for n, p in ps.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    for k in params:
        if k not in names:
            takes = f"its parameters: {', '.join(names)}" if names else "it takes no parameters"
            raise (at / k).error(f"{label} has no parameter {k!r}; {_suggest(k, names)}{takes}{fix}")


def _param_value(at: _At, v):
    if _is_number(v) or isinstance(v, (str, bool)):
        return v.item() if isinstance(v, (np.floating, np.integer)) else v
    if isinstance(v, (list, tuple, np.ndarray)):
        return _vector(at, v)
    raise at.expected("a number, string, boolean or list of numbers", v)


def _params(at: _At, v) -> Mapping[str, Any]:
    if v is None:
        return MappingProxyType({})
    m = _mapping(at, v, "a mapping of parameter names to values, e.g. {L: 3.0, g: 9.81}")
    return MappingProxyType({k: _param_value(at / k, x) for k, x in m.items()})


def _params_key(params: Mapping) -> tuple:
    return tuple(sorted((k, _key(v)) for k, v in params.items()))


def _key(v):
    """Hashable form of scenario data (for cache keys)."""
    if isinstance(v, Mapping):
        return tuple(sorted((k, _key(x)) for k, x in v.items()))
    if isinstance(v, (list, tuple)):
        return tuple(_key(x) for x in v)
    return v


# =========================================================================== field validators
def _v_prolong(at: _At, v):
    if v is None or v == "auto":
        return v
    if isinstance(v, str):
        raise at.expected("a mapping input -> number of integrators (e.g. {w1: 2}), 'auto' or null", v)
    m = _mapping(at, v, "a mapping input -> number of integrators (e.g. {w1: 2}), 'auto' or null")
    return MappingProxyType({k: _integer(at / k, x, minimum=0) for k, x in m.items()})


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
        return MappingProxyType({"per_chain": gains, "scale": scale})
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
        return MappingProxyType({k: item(at / k, x, f"{what} for {k}") for k, x in v.items()})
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
        return MappingProxyType({"T_of": _vector(at / "T_of", v["T_of"])})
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
        out[name] = MappingProxyType({"gains": gains, "reference": ref})
    return MappingProxyType(out)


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
        return MappingProxyType({"bounds": name, "lo": lo, "hi": hi})
    if "tilt" in m:
        _check_keys(at, m, ("tilt", "pitch", "roll"))
        ang = _number(at / "tilt", m["tilt"], positive=True, form="a tilt angle in (0, pi) radians")
        if not ang < math.pi:
            raise (at / "tilt").expected("a tilt angle in (0, pi) radians", m["tilt"])
        out = {"tilt": ang}
        for k in ("pitch", "roll"):
            if m.get(k) is not None:
                out[k] = _string(at / k, m[k], "a state name")
        return MappingProxyType(out)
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
    if kind == "straight_line":
        for k in ("z0", "zf"):
            if m.get(k) is None:
                raise (at / k).error("missing required field; expected a list of numbers (abstract state z = Πξ)")
        out["z0"] = _vector(at / "z0", m["z0"])
        out["zf"] = _vector(
            at / "zf", m["zf"], length=len(out["z0"]), form=f"a list of {len(out['z0'])} numbers (as many as z0)"
        )
        return MappingProxyType(out)
    if m.get("xf") is None:
        raise (at / "xf").error("missing required field; expected the extended end state (list of numbers)")
    out["x0"] = None if m.get("x0") is None else _vector(at / "x0", m["x0"])
    out["xf"] = _vector(at / "xf", m["xf"])
    out["outputs"] = None if m.get("outputs") is None else _v_names(at / "outputs", m["outputs"])
    if kind == "polynomial_from_states":
        return MappingProxyType(out)
    fixed = m.get("fixed")
    if fixed is not None:
        fm = _mapping(at / "fixed", fixed, "a mapping flat output -> value, e.g. {phi: 0.0}")
        fixed = MappingProxyType({k: _number(at / "fixed" / k, x) for k, x in fm.items()})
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
    return MappingProxyType(out)


def _v_noise(at: _At, v):
    if v is None:
        return None
    form = "null or a mapping with a kind: " + ", ".join(repr(k) for k in _NOISE_KEYS)
    m = _mapping(at, v, form)
    if "kind" not in m:
        raise (at / "kind").error(f"missing required field; expected one of {', '.join(repr(k) for k in _NOISE_KEYS)}")
    kind = _choice(at / "kind", m["kind"], tuple(_NOISE_KEYS), "a noise kind, one of")
    _check_keys(at, m, _NOISE_KEYS[kind], what=f"field for noise kind {kind!r}")
    amp = {"constant": "value", "uniform": "magnitude", "gaussian": "std"}[kind]
    if m.get(amp) is None:
        raise (at / amp).error("missing required field; expected a number or one number per measured state")
    a = at / amp
    val = m[amp]
    nonneg = kind != "constant"
    value = (
        _vector(a, val, nonneg=nonneg) if isinstance(val, (list, tuple, np.ndarray)) else _number(a, val, nonneg=nonneg)
    )
    out: dict[str, Any] = {"kind": kind, amp: value}
    if kind != "constant":
        out["rate"] = 100.0 if m.get("rate") is None else _number(at / "rate", m["rate"], positive=True)
        out["seed"] = 0 if m.get("seed") is None else _integer(at / "seed", m["seed"], minimum=0)
    return MappingProxyType(out)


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
    return MappingProxyType(out)


def _noise_object(spec):
    if spec is None:
        return None
    kind = spec["kind"]
    if kind == "constant":
        return ConstantBias(_plain(spec["value"]))
    if kind == "uniform":
        return UniformNoise(_plain(spec["magnitude"]), rate=spec["rate"], seed=spec["seed"])
    return GaussianNoise(_plain(spec["std"]), rate=spec["rate"], seed=spec["seed"])


def _as_data(value):
    """Python objects accepted by with_changes (arrays, noise models) -> plain data."""
    if isinstance(value, ConstantBias):
        return {"kind": "constant", "value": _plain(value.value)}
    if isinstance(value, UniformNoise):
        return {"kind": "uniform", "magnitude": _plain(value.magnitude), "rate": value.rate, "seed": value.seed}
    if isinstance(value, GaussianNoise):
        return {"kind": "gaussian", "std": _plain(value.std), "rate": value.rate, "seed": value.seed}
    return _plain(value)


# =========================================================================== Scenario
@dataclass(frozen=True)
class Scenario:
    """A validated scenario: plant, design, hierarchy, plan and run settings (see the module docs).

    Build it with :func:`load_scenarios` or :meth:`from_dict`; all values are
    immutable (tuples, read-only mappings) and in the data form of the file.

    Examples
    --------
    >>> scen = load_scenarios("paper_quadrotor")["two_level"]
    >>> scen.decay, scen.architecture
    (3.0, 'two-level')
    >>> scen.with_changes(decay=2.0, noise={"kind": "constant", "value": 0.1}).decay
    2.0
    """

    name: str
    model: str
    architecture: str
    decay: float
    x0: tuple[float, ...]
    t_span: tuple[float, float]
    plan: Mapping[str, Any]
    description: str = ""
    model_params: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    design_model: str | None = None
    design_params: Mapping[str, Any] | None = None
    prolong: Mapping[str, int] | str | None = None
    outputs: tuple[str, ...] | None = None
    K: Any = "synthesize"
    R: Any = "auto"
    region: tuple[float, float] | None = None
    tracking_gains: Any = None
    tracking_poles: Any = None
    xi_d0: Any = None
    auxiliary: Mapping[str, Mapping[str, Any]] | None = None
    noise: Mapping[str, Any] | None = None
    noise_on_compensator: bool = False
    disturbance: tuple[float, ...] | None = None
    solver: Mapping[str, Any] = field(default_factory=lambda: _SOLVER_DEFAULTS)
    source: str = field(default="<dict>", compare=False)
    #: Whether ``model: "package.module:function"`` was allowed (an opt-in of the caller, never of the file).
    allow_import: bool = field(default=False, compare=False)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_dict(
        cls, name: str, data: Mapping[str, Any], *, source: str = "<dict>", allow_import: bool = False
    ) -> Scenario:
        """Validate one scenario given as plain data (no ``defaults`` merging).

        ``allow_import`` as for :func:`load_scenarios`.

        Examples
        --------
        >>> s = Scenario.from_dict("hover", {"model": "pvtol", "prolong": "auto", "architecture": "two-level",
        ...     "decay": 1.0, "x0": [0, 0, 0, 0, 0, 0, 1, 0], "t_span": [0, 5],
        ...     "plan": {"kind": "straight_line", "z0": [0, 0], "zf": [1, 1]}})
        >>> s.plan["zf"]
        (1.0, 1.0)
        """
        src = _Source(source, {})
        at = _At(("scenarios", name), src, ("scenarios", name))
        return _validate(name, data, at, frozenset(), source, allow_import=bool(allow_import))

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain data (lists and dicts), every field present: ``from_dict`` gives it back."""
        return {k: _plain(getattr(self, k)) for k in _FIELDS}

    def with_changes(self, **changes: Any) -> Scenario:
        """A validated copy with some fields replaced (for sweeps over λ, noise, ...).

        Values are given in the data form of the file; numpy arrays and the
        noise models of :mod:`hierflat.noise` are accepted too.  A field is
        replaced whole (mappings are not merged); ``name=`` renames.

        Examples
        --------
        >>> from hierflat.noise import ConstantBias
        >>> base = load_scenarios("paper_quadrotor")["two_level"]
        >>> sweep = [base.with_changes(name=f"lam{lam}", decay=lam) for lam in (1.0, 2.0)]
        >>> base.with_changes(noise=ConstantBias(0.1)).noise["value"]
        0.1
        """
        data = self.to_dict()
        name = self.name
        for k, v in changes.items():
            if k == "name":
                name = v
                continue
            if k not in _FIELDS:
                raise ScenarioError(
                    f"with_changes: unknown field {k!r}; {_suggest(k, _FIELDS)}fields: {', '.join(_FIELDS)}",
                    path=k,
                )
            data[k] = _as_data(v)
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise ScenarioError(
                f"with_changes: name must be letters, digits, '_', '-' or '.', got {name!r}", path="name"
            )
        return Scenario.from_dict(name, data, source=self.source, allow_import=self.allow_import)

    # ------------------------------------------------------------------ helpers
    def __hash__(self) -> int:
        return hash((self.name, _key(self.to_dict())))

    def __repr__(self) -> str:
        design = f", design_model={self.design_model!r}" if self.design_model else ""
        noise = f", noise={self.noise['kind']!r}" if self.noise else ""
        return (
            f"Scenario(name={self.name!r}, architecture={self.architecture!r}, model={self.model!r}{design}, "
            f"decay={self.decay:g}, plan={self.plan['kind']!r}, t_span={list(self.t_span)}{noise})"
        )

    @property
    def design_model_name(self) -> str:
        """The design model (``design_model``, or ``model`` when not given)."""
        return self.design_model or self.model

    @property
    def design_parameters(self) -> Mapping[str, Any]:
        """Keyword arguments of the design model (``design_params``, else ``model_params``)."""
        return self.model_params if self.design_params is None else self.design_params

    def build(self, cache: MutableMapping | None = None) -> BuiltScenario:
        """Construct plant, linearization, abstraction, simulation function, plan and controller.

        Parameters
        ----------
        cache : dict, optional
            Pass the same dict to several builds to reuse expensive objects:
            models (keyed on name and parameters), linearizations (design
            model, parameters, prolongation) and simulation functions (chains,
            λ, K, R, region).  Every cached object is a deterministic function
            of its key, so a cache never changes results.

        Returns
        -------
        BuiltScenario

        Raises
        ------
        ScenarioError
            When a step fails; the message names the field responsible and
            the original error is chained (``__cause__``).

        Examples
        --------
        >>> cache = {}
        >>> built = load_scenarios("paper_quadrotor")["two_level"].build(cache)   # doctest: +SKIP
        >>> built.run().summary()                                                   # doctest: +SKIP
        """
        return _build(self, cache)


def _validate(name, data, at: _At, inherited: frozenset, source: str, *, allow_import: bool = False) -> Scenario:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise at.error("scenario names may hold letters, digits, '_', '-' and '.' (they name output files)")
    m = _mapping(at, data, "a mapping of scenario fields")
    _check_keys(at, m, _FIELDS)
    for k, form in _REQUIRED.items():
        if m.get(k) is None:
            raise (at / k).error(f"missing required field; expected {form}")
    kw: dict[str, Any] = {"name": name, "source": source, "allow_import": allow_import}
    desc = m.get("description")
    if desc is not None and not isinstance(desc, str):
        raise (at / "description").expected("a string", desc)
    kw["description"] = desc or ""
    kw["architecture"] = _choice(at / "architecture", m["architecture"], _ARCHITECTURES)
    three = kw["architecture"] == "three-level"

    # models: resolved (imported) now so that a wrong name fails at load time
    kw["model"] = _string(at / "model", m["model"], _REQUIRED["model"])
    model_fn = _resolve_model(at / "model", kw["model"], allow_import)
    kw["model_params"] = _params(at / "model_params", m.get("model_params"))
    _check_params(at / "model_params", model_fn, kw["model_params"], f"model {kw['model']!r}")
    dm = m.get("design_model")
    kw["design_model"] = None if dm is None else _string(at / "design_model", dm, _REQUIRED["model"])
    design_fn = model_fn if dm is None else _resolve_model(at / "design_model", dm, allow_import)
    dp = m.get("design_params")
    kw["design_params"] = None if dp is None else _params(at / "design_params", dp)
    if kw["design_params"] is None:
        if dm is not None:
            _check_params(
                at / "model_params",
                design_fn,
                kw["model_params"],
                f"design model {dm!r}",
                "; give design_params for the design model",
            )
    else:
        _check_params(at / "design_params", design_fn, kw["design_params"], f"design model {dm or kw['model']!r}")

    kw["prolong"] = _v_prolong(at / "prolong", m.get("prolong"))
    kw["outputs"] = None if m.get("outputs") is None else _v_names(at / "outputs", m["outputs"])
    kw["decay"] = _number(at / "decay", m["decay"], positive=True, form="a positive number (λ of eq. 3)")
    kw["K"] = _v_K(at / "K", m.get("K"))
    kw["R"] = _v_R(at / "R", m.get("R"))
    if m.get("region") is not None:
        if kw["K"] != "synthesize":
            raise (at / "region").error(
                "region (the pole disk) applies only when K is synthesized; remove it or set K: synthesize"
            )
        r = m["region"]
        if not isinstance(r, (list, tuple)) or len(r) != 2:
            raise (at / "region").expected("a pair [centre, radius] (centre < 0, radius > 0)", r)
        c = _number(at / "region" / 0, r[0])
        rad = _number(at / "region" / 1, r[1], positive=True)
        kw["region"] = (c, rad)

    for k in _THREE_LEVEL_ONLY:
        if m.get(k) is not None and not three:
            if k in inherited:
                continue  # a three-level setting in defaults: two-level scenarios ignore it
            raise (at / k).error(
                "applies only to architecture: three-level (the flat reference system and the tracking "
                "loop of eq. 12); remove it or set architecture: three-level"
            )
    if three:
        has_g, has_p = m.get("tracking_gains") is not None, m.get("tracking_poles") is not None
        if has_g and has_p:  # one set in the scenario overrides the other inherited from defaults
            g_inh, p_inh = "tracking_gains" in inherited, "tracking_poles" in inherited
            if g_inh != p_inh:
                has_g, has_p = p_inh, g_inh
            else:
                raise (at / "tracking_poles").error(
                    "give tracking_gains or tracking_poles, not both (the poles determine the gains)"
                )
        if not (has_g or has_p):
            raise (at / "tracking_gains").error(
                "missing required field for architecture: three-level; expected the gains of eq. (12), "
                "constant term first, e.g. tracking_gains: [40, 70, 50, 12], or the poles of the tracking "
                "loops, e.g. tracking_poles: [-2, -2, -3, -3]"
            )
        if has_g:
            kw["tracking_gains"] = _v_tracking(at / "tracking_gains", m["tracking_gains"])
        else:
            kw["tracking_poles"] = _v_tracking_poles(at / "tracking_poles", m["tracking_poles"])
        kw["xi_d0"] = _v_xi_d0(at / "xi_d0", m.get("xi_d0"))
    kw["auxiliary"] = _v_auxiliary(at / "auxiliary", m.get("auxiliary"))
    kw["x0"] = _vector(at / "x0", m["x0"], form="a list of numbers (the extended start state)")
    kw["t_span"] = _v_t_span(at / "t_span", m["t_span"])
    kw["plan"] = _v_plan(at / "plan", m["plan"])
    kw["noise"] = _v_noise(at / "noise", m.get("noise"))
    noc = m.get("noise_on_compensator")
    kw["noise_on_compensator"] = False if noc is None else _bool(at / "noise_on_compensator", noc)
    d = m.get("disturbance")
    kw["disturbance"] = (
        None if d is None else _vector(at / "disturbance", d, form="a list of numbers (one per plant input)")
    )
    kw["solver"] = _v_solver(at / "solver", m.get("solver"))
    return Scenario(**kw)


# =========================================================================== loading
def _merge(base, over):
    """Deep merge of mappings; a mapping whose ``kind`` changes is replaced, not merged."""
    if isinstance(base, Mapping) and isinstance(over, Mapping):
        if "kind" in base and "kind" in over and base["kind"] != over["kind"]:
            return dict(over)
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return over


def _yaml_loader_class(name: str = "<text>"):
    """A SafeLoader that reads 1e3 as a float (YAML 1.2), refuses anchors and aliases and bounds the nesting.

    Built per call (no global state).  Refusing ``&anchor`` / ``*alias`` at composition, before anything is
    expanded, is what makes a "billion laughs" file fail in microseconds instead of taking gigabytes.
    """
    import yaml

    class Loader(yaml.SafeLoader):
        _depth = 0

        def compose_node(self, parent, index):
            event = self.peek_event()
            line = event.start_mark.line + 1 if event.start_mark is not None else "?"
            if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
                sign = "*" if isinstance(event, yaml.AliasEvent) else "&"
                raise ScenarioError(
                    f"{name}, line {line}: YAML anchors and aliases ({sign}{event.anchor}) are not accepted in "
                    f"scenario and grid files (a few hundred bytes of nested aliases expand into gigabytes); write the "
                    f"values out, or put settings shared by several scenarios under defaults:"
                )
            self._depth += 1
            try:
                if self._depth > MAX_DEPTH:
                    raise ScenarioError(
                        f"{name}, line {line}: nested more than {MAX_DEPTH} levels deep; a scenario needs a few "
                        f"levels (scenarios: name: field: value), so the file is not a scenario file"
                    )
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )
    return Loader


def _parse_yaml(text: str, name: str) -> tuple[Any, dict[tuple, int]]:
    try:
        import yaml
    except ImportError as exc:  # pragma: no cover - PyYAML is a dependency
        raise ScenarioError("reading scenario files needs PyYAML: pip install pyyaml") from exc
    loader = _yaml_loader_class(name)(text)
    lines: dict[tuple, int] = {}

    plain_tags = ("tag:yaml.org,2002:map", "tag:yaml.org,2002:seq")

    def walk(node, path):
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)) and node.tag not in plain_tags:
            raise ScenarioError(
                f"{name}, line {node.start_mark.line + 1}: the YAML tag {node.tag!r} is not accepted in scenario "
                f"files (they hold plain mappings, lists and values); remove the tag"
            )
        if isinstance(node, yaml.MappingNode):
            loader.flatten_mapping(node)
            out = {}
            for knode, vnode in node.value:
                if not isinstance(knode, yaml.ScalarNode):
                    raise ScenarioError(f"{name}, line {knode.start_mark.line + 1}: mapping keys must be plain names")
                key = str(knode.value)
                p = path + (key,)
                if key in out:
                    raise ScenarioError(
                        f"{_dotted(p)}: duplicate key ({name}, lines {lines[p]} and {knode.start_mark.line + 1}); "
                        f"give each field once",
                        path=_dotted(p),
                    )
                lines[p] = knode.start_mark.line + 1
                out[key] = walk(vnode, p)
            return out
        if isinstance(node, yaml.SequenceNode):
            out = []
            for i, item in enumerate(node.value):
                lines[path + (i,)] = item.start_mark.line + 1
                out.append(walk(item, path + (i,)))
            return out
        return loader.construct_object(node, deep=True)

    try:
        node = loader.get_single_node()
        data = None if node is None else walk(node, ())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{name}: not valid YAML: {exc}; fix the syntax at the line shown") from exc
    except RecursionError:  # pragma: no cover - MAX_DEPTH keeps composition far below the limit
        raise ScenarioError(f"{name}: nested too deeply to be a scenario file") from None
    finally:
        loader.dispose()
    lines[()] = 1
    return data, lines


def _paths(data, path=()) -> dict[tuple, None]:
    if len(path) > MAX_DEPTH:
        raise ScenarioError(f"{_dotted(path[:3])}...: nested more than {MAX_DEPTH} levels deep")
    out = {path: None}
    if isinstance(data, Mapping):
        for k, v in data.items():
            out.update(_paths(v, path + (k,)))
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            out.update(_paths(v, path + (i,)))
    return out


def _shipped_dir():
    return resources.files("hierflat") / "scenarios"


def shipped_scenarios() -> list[str]:
    """Names of the scenario files shipped with hierflat (usable as ``load_scenarios(name)``).

    Examples
    --------
    >>> "paper_quadrotor" in shipped_scenarios()
    True
    """
    d = _shipped_dir()
    if not d.is_dir():  # pragma: no cover - the folder is package data
        return []
    return sorted(p.name[: -len(".yaml")] for p in d.iterdir() if p.name.endswith(".yaml"))


def _read_text(path: Path, label: str) -> str:
    """The UTF-8 text of a scenario file, read with bounds: size, text (not binary) and encoding."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(
            f"cannot read scenario file {label}: {exc.strerror or exc}; check the path and its permissions"
        ) from exc
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(
            f"{label} is larger than {MAX_FILE_BYTES // 1024} KiB, far more than a scenario file needs; "
            f"is it the right file? Split it into several scenario files"
        )
    if raw[:2] in (b"\xff\xfe", b"\xfe\xff") or raw[:4] in (b"\xff\xfe\x00\x00", b"\x00\x00\xfe\xff"):
        raise ScenarioError(
            f"{label} is UTF-16 or UTF-32 encoded text (it starts with a byte-order mark); save it as UTF-8"
        )
    if b"\x00" in raw:
        raise ScenarioError(
            f"{label} is a binary file, not a YAML scenario file (it holds NUL bytes); name a .yaml file"
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{label} is not UTF-8 text (byte {exc.start} is {raw[exc.start : exc.start + 1]!r}): is it a binary "
            f"file? Save the scenario file as UTF-8"
        ) from None


def _read_source(source) -> tuple[Any, _Source, str]:
    if isinstance(source, Mapping):
        try:
            paths = _paths(source)
        except RecursionError:
            raise ScenarioError(
                f"the scenario data is nested more than {MAX_DEPTH} levels deep (or refers to itself)"
            ) from None
        return source, _Source("<dict>", paths), "<dict>"
    if not isinstance(source, (str, Path)) and not hasattr(source, "__fspath__"):
        raise ScenarioError(
            f"source must be a path to a YAML file, the name of a shipped scenario file "
            f"({', '.join(shipped_scenarios())}) or a dict, got {type(source).__name__}"
        )
    p = Path(source)
    if p.is_dir():
        raise ScenarioError(f"{str(source)!r} is a folder; name a scenario file (YAML) in it")
    if p.is_file():
        text = _read_text(p, str(p))
        return (*_yaml_with_lines(text, p.name), str(p))
    shipped = shipped_scenarios()
    stem = str(source).removesuffix(".yaml")
    if isinstance(source, str) and stem in shipped:
        res = _shipped_dir() / f"{stem}.yaml"
        return (*_yaml_with_lines(res.read_text(encoding="utf-8"), f"{stem}.yaml"), f"{stem}.yaml")
    raise ScenarioError(
        f"no scenario file {str(source)!r}: it is neither a file nor a shipped scenario file; "
        f"{_suggest(stem, shipped)}shipped: {', '.join(shipped) or 'none'}"
    )


def read_yaml(path: str | Path) -> Any:
    """Read a YAML data file (a sweep's grid file, say) with the bounds of scenario files.

    At most :data:`MAX_FILE_BYTES` of UTF-8 text, nested at most
    :data:`MAX_DEPTH` levels, no anchors or aliases, no tags, no duplicate
    keys; YAML 1.2 numbers (``1e3`` is a float).

    Raises
    ------
    ScenarioError
        Naming the file, the line where known, and the fix.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "grid.yaml"
    >>> _ = f.write_text("decay: [1, 3, 1e1]")
    >>> read_yaml(f)
    {'decay': [1, 3, 10.0]}
    """
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(f"{str(path)!r} is a folder; name a YAML file")
    data, _ = _parse_yaml(_read_text(p, str(p)), p.name)
    return data


def _yaml_with_lines(text: str, name: str) -> tuple[Any, _Source]:
    data, lines = _parse_yaml(text, name)
    return data, _Source(name, lines)


def load_scenarios(source: str | Path | Mapping[str, Any], *, allow_import: bool = False) -> dict[str, Scenario]:
    """Load and validate every scenario of a file (``defaults`` merged into each).

    Parameters
    ----------
    source : path, str or dict
        A YAML file, the name of a shipped file (see :func:`shipped_scenarios`),
        or the parsed content as a dict with ``scenarios`` (and optionally
        ``defaults`` and ``description``).
    allow_import : bool
        Accept ``model: "package.module:function"``: hierflat then imports
        that module and calls the function with ``model_params`` when the
        scenario is built.  Off by default, since a scenario file is data: with
        it off only registered models can be named (see
        :func:`hierflat.models.register_model`).  Turn it on only for files you
        trust; even then the standard library, builtins, private modules and
        hierflat's own non-model modules are refused before anything is imported.

    Returns
    -------
    dict of str to Scenario
        In the file's order.

    Raises
    ------
    ScenarioError
        Naming the field, the expected form and, for files, the line.

    Examples
    --------
    >>> scen = load_scenarios("paper_quadrotor")
    >>> scen["three_level"].tracking_gains
    (40.0, 70.0, 50.0, 12.0)
    >>> load_scenarios({"scenarios": {"a": {"model": "pvtol", "architecture": "two-level", "decay": "three",
    ...     "x0": [0], "t_span": [0, 1], "plan": {"kind": "straight_line", "z0": [0], "zf": [1]}}}})
    Traceback (most recent call last):
    ...
    hierflat.scenario.ScenarioError: scenarios.a.decay: expected a positive number (λ of eq. 3), got 'three'
    """
    data, src, label = _read_source(source)
    root = _At((), src)
    top = _mapping(root, data, "a mapping with 'scenarios' (and optionally 'defaults', 'description')")
    _check_keys(root, top, ("description", "defaults", "scenarios"), what="top-level key")
    if top.get("description") is not None:
        _string(root / "description", top["description"])
    defaults = top.get("defaults") or {}
    _mapping(root / "defaults", defaults, "a mapping of scenario fields merged into every scenario")
    _check_keys(root / "defaults", defaults, _FIELDS)
    scen = top.get("scenarios")
    if not scen:
        raise (root / "scenarios").error("missing or empty; expected a mapping of scenario names to scenarios")
    _mapping(root / "scenarios", scen, "a mapping of scenario names to scenarios")
    out: dict[str, Scenario] = {}
    for name, raw in scen.items():
        at = _At(("scenarios", name), src, ("scenarios", name))
        if raw is None:
            raw = {}
        _mapping(at, raw, "a mapping of scenario fields")
        merged = _merge(defaults, raw)
        inherited = frozenset(k for k in defaults if k not in raw)
        out[name] = _validate(name, merged, at, inherited, label, allow_import=bool(allow_import))
    return out


# =========================================================================== building
def _cached(cache: MutableMapping, key: tuple, make: Callable[[], Any]):
    if key in cache:
        return cache[key]
    value = make()
    cache[key] = value
    return value


def _call_model(at: _At, ref: str, params: Mapping, params_at: _At, allow_import: bool) -> ControlAffineSystem:
    fn = _resolve_model(at, ref, allow_import)
    with _blame(params_at, f"calling {ref} with {dict(params)}"):
        sys_ = fn(**{k: _plain(v) for k, v in params.items()})
    if not isinstance(sys_, ControlAffineSystem):
        raise at.error(
            f"{ref} returned {type(sys_).__name__}; the model function must return a hierflat ControlAffineSystem"
        )
    return sys_


def _resolve_outputs(sc: Scenario, at: _At, lin: Linearization) -> tuple[str, ...]:
    names = tuple(lin.system.output_names)
    plan_out = sc.plan.get("outputs")
    if sc.outputs is not None and plan_out is not None and tuple(plan_out) != sc.outputs:
        raise (at / "plan" / "outputs").error(
            f"plans outputs {list(plan_out)} but the abstraction has outputs {list(sc.outputs)}; "
            f"they must agree (drop plan.outputs to use outputs)"
        )
    if sc.outputs is not None:
        chosen, where = sc.outputs, at / "outputs"
    elif plan_out is not None:
        chosen, where = tuple(plan_out), at / "plan" / "outputs"
    elif sc.plan["kind"] == "straight_line":
        p = len(sc.plan["z0"])
        if p > len(names):
            raise (at / "plan" / "z0").error(
                f"has {p} components but {lin.system.name} has only {len(names)} flat outputs {list(names)}"
            )
        return names[:p]  # the controllers' default: the leading outputs
    else:
        return names
    for i, o in enumerate(chosen):
        if o not in names:
            raise (where / i).error(
                f"{o!r} is not a flat output; {_suggest(o, names)}the flat outputs are {list(names)}"
            )
    return tuple(chosen)


def _build_K(sc: Scenario, at: _At, degrees: Sequence[int], n: int, m: int):
    if sc.K == "synthesize":
        return None
    if isinstance(sc.K, Mapping):
        gains = np.asarray(sc.K["per_chain"], dtype=float)
        if len(set(degrees)) != 1 or gains.size != degrees[0]:
            raise (at / "K" / "per_chain").error(
                f"has {gains.size} gains, but the abstracted chains have relative degrees {list(degrees)}; "
                f"per_chain needs chains of one length and one gain per state of a chain (else give a full "
                f"{m} x {n} matrix)"
            )
        Kb = sc.K["scale"] * gains
        return np.kron(np.eye(m), Kb[None, :])
    K = np.array(sc.K, dtype=float)
    if K.shape != (m, n):
        raise (at / "K").error(
            f"must be a {m} x {n} matrix (abstracted inputs x states), got {K.shape[0]} x {K.shape[1]}"
        )
    return K


def _build_R(sc: Scenario, at: _At, m: int, k: int):
    if isinstance(sc.R, str):
        return sc.R
    if isinstance(sc.R, float):
        return sc.R * np.eye(m, k)
    R = np.array(sc.R, dtype=float)
    if R.shape != (m, k):
        raise (at / "R").error(
            f"must be a {m} x {k} matrix (inputs x abstract inputs), got {R.shape[0]} x {R.shape[1]}"
        )
    return R


def _build_plan(sc: Scenario, at: _At, lin: Linearization, outputs: tuple[str, ...], layout: ChainLayout):
    from . import planning

    p = sc.plan
    pat = at / "plan"
    t0 = sc.t_span[0] if p["t0"] is None else p["t0"]
    tf = sc.t_span[1] if p["tf"] is None else p["tf"]
    kind = p["kind"]
    with _blame(pat):
        if kind == "straight_line":
            if len(p["z0"]) != len(outputs):
                raise (pat / "z0").error(
                    f"has {len(p['z0'])} components for the {len(outputs)} abstracted outputs {list(outputs)}"
                )
            plan = planning.straight_line(p["z0"], p["zf"], t0, tf, names=outputs, hold=p["hold"])
        else:
            x0 = sc.x0 if p["x0"] is None else p["x0"]
            if kind == "polynomial_from_states":
                plan = planning.polynomial_from_states(lin, x0, p["xf"], t0, tf, outputs=outputs, hold=p["hold"])
            else:
                fixed = p["fixed"]
                if fixed is None:  # outputs outside the abstraction: held at their auxiliary reference
                    aux = sc.auxiliary or {}
                    fixed = {
                        layout.names[i]: float(aux[layout.names[i]]["reference"]) if layout.names[i] in aux else 0.0
                        for i in layout.auxiliary
                    }
                cons = []
                for c in p["constraints"]:
                    if "bounds" in c:
                        cons.append(planning.bounds_constraint(c["bounds"], c["lo"], c["hi"]))
                    else:
                        cons.append(
                            planning.tilt_constraint(c["tilt"], **{k: c[k] for k in ("pitch", "roll") if k in c})
                        )
                plan = planning.constrained(
                    lin,
                    x0,
                    p["xf"],
                    t0,
                    tf,
                    outputs=outputs,
                    fixed=dict(fixed),
                    constraints=cons,
                    singular_margin=p["singular_margin"],
                    grid=p["grid"],
                    degree=p["degree"],
                    tolerance=p["tolerance"],
                    max_iter=p["max_iter"],
                    hold=p["hold"],
                )
    if not plan.covers(sc.t_span):
        raise pat.error(
            f"the plan covers [{plan.t0:g}, {plan.tf:g}] but t_span is [{sc.t_span[0]:g}, {sc.t_span[1]:g}]; "
            f"drop plan.t0/plan.tf (they default to t_span), set hold: true, or shorten t_span"
        )
    return plan


def _build_auxiliary(sc: Scenario, at: _At, layout: ChainLayout):
    if sc.auxiliary is None:
        return None
    loops = {}
    for name, spec in sc.auxiliary.items():
        a = at / "auxiliary" / name
        if name not in layout.names:
            raise a.error(
                f"{name!r} is not a flat output; {_suggest(name, layout.names)}"
                f"the flat outputs are {list(layout.names)}"
            )
        i = layout.names.index(name)
        if i in layout.abstracted:
            raise a.error(f"{name!r} is in the abstraction (outputs); auxiliary loops are for the other flat outputs")
        if len(spec["gains"]) != layout.degrees[i]:
            raise (a / "gains").error(
                f"has {len(spec['gains'])} gains, but the chain of {name!r} has relative degree "
                f"{layout.degrees[i]}: give {layout.degrees[i]} gains, constant term first"
            )
        loops[name] = TrackingLoop(gains=spec["gains"], reference=spec["reference"])
    return loops


def _tracking_gains(sc: Scenario, at: _At, layout: ChainLayout) -> dict[str, Any]:
    """Keyword arguments of ThreeLevelController: ``tracking_gains=`` or ``tracking_poles=``, checked per chain."""
    field_ = "tracking_gains" if sc.tracking_poles is None else "tracking_poles"
    word = "gains" if field_ == "tracking_gains" else "poles"
    a = at / field_
    names = [layout.names[i] for i in layout.abstracted]
    degs = [layout.degrees[i] for i in layout.abstracted]
    tg = getattr(sc, field_)
    if isinstance(tg, Mapping):
        for k in tg:
            if k not in names:
                raise (a / k).error(
                    f"is not an abstracted output; {_suggest(k, names)}the abstracted outputs are {names}"
                )
        missing = [n for n in names if n not in tg]
        if missing:
            raise a.error(f"has no {word} for abstracted outputs {missing}")
        per = [(a / n, tg[n]) for n in names]
    elif tg and isinstance(tg[0], tuple):
        if len(tg) != len(names):
            raise a.error(f"has {len(tg)} {word[:-1]} lists for the {len(names)} abstracted outputs {names}")
        per = [(a / i, g) for i, g in enumerate(tg)]
    else:
        per = [(a, tg)] * len(names)
    for (where, g), r, nm in zip(per, degs, names):
        if len(g) != r:
            raise where.error(f"has {len(g)} {word}, but the chain of {nm!r} has relative degree {r}: give {r} {word}")
    if word == "gains":
        return {"tracking_gains": tg if not isinstance(tg, Mapping) else dict(tg)}
    poles = {nm: [_pole(where, z) for z in g] for (where, g), nm in zip(per, names)}
    return {"tracking_poles": poles}


def _build(sc: Scenario, cache: MutableMapping | None) -> BuiltScenario:
    t_start = time.perf_counter()
    if cache is None:
        cache = {}
    elif not isinstance(cache, MutableMapping):
        raise TypeError(f"cache must be a dict (or None), got {type(cache).__name__}")
    at = _At(("scenarios", sc.name), _Source(sc.source, {}))

    plant = _cached(
        cache,
        ("model", sc.model, _params_key(sc.model_params)),
        lambda: _call_model(at / "model", sc.model, sc.model_params, at / "model_params", sc.allow_import),
    )
    dparams_at = at / ("model_params" if sc.design_params is None else "design_params")
    dname = sc.design_model_name
    design = _cached(
        cache,
        ("model", dname, _params_key(sc.design_parameters)),
        lambda: _call_model(at / "design_model", dname, sc.design_parameters, dparams_at, sc.allow_import),
    )
    prolong = sc.prolong if not isinstance(sc.prolong, Mapping) else dict(sc.prolong)
    pkey = sc.prolong if not isinstance(sc.prolong, Mapping) else _params_key(sc.prolong)

    def linearize():
        with _blame(at / "prolong", f"linearizing {design.name}"):
            return feedback_linearize(design, prolong=prolong)

    lin = _cached(cache, ("linearization", dname, _params_key(sc.design_parameters), pkey), linearize)

    outputs = _resolve_outputs(sc, at, lin)
    idx = [lin.system.output_names.index(o) for o in outputs]
    degrees = tuple(lin.relative_degrees[i] for i in idx)
    with _blame(at / "outputs"):
        layout = ChainLayout.of(lin, list(outputs), sum(degrees))
        linear_system = layout.brunovsky()
        ab = abstract(linear_system)
    K = _build_K(sc, at, degrees, linear_system.n, linear_system.m)
    R = _build_R(sc, at, linear_system.m, ab.k)

    def synthesize():
        with _blame(at / "decay", "simulation function (Lemma 1)"):
            return simulation_function(linear_system, ab, decay=sc.decay, K=K, R=R, region=sc.region)

    sf_key = ("simulation_function", degrees, sc.decay, _key(sc.K), _key(sc.R), sc.region)
    sf = _cached(cache, sf_key, synthesize)

    x0 = np.array(sc.x0, dtype=float)
    if x0.size != lin.n:
        ext = list(lin.extended_system.state_names)
        extra = (
            f" (the {lin.system.n} plant states, then the compensator states {list(lin.compensator_states)} "
            f"of the prolongation {dict(lin.prolongation)})"
            if lin.compensator_states
            else ""
        )
        raise (at / "x0").error(f"has {x0.size} components; expected {lin.n}{extra}: {ext}")
    if bool(lin.is_singular(x0)):
        raise (at / "x0").error(
            f"the start state is on the singular set of the design's input map (singular where "
            f"{lin.singular_condition}); move x0 off it"
        )
    plan = _build_plan(sc, at, lin, outputs, layout)
    aux = _build_auxiliary(sc, at, layout)
    with _blame(at / "architecture"):
        if sc.architecture == "two-level":
            controller = TwoLevelController(lin, sf, plan, outputs=list(outputs), auxiliary=aux)
        else:
            tracking = _tracking_gains(sc, at, layout)
            if isinstance(sc.xi_d0, Mapping):
                xs = np.array(sc.xi_d0["T_of"], dtype=float)
                if xs.size != lin.n:
                    raise (at / "xi_d0" / "T_of").error(
                        f"has {xs.size} components; expected the {lin.n} extended states "
                        f"{list(lin.extended_system.state_names)}"
                    )
                with _blame(at / "xi_d0" / "T_of"):
                    xi_d0 = lin.T(xs)
            elif isinstance(sc.xi_d0, tuple):
                xi_d0 = np.array(sc.xi_d0, dtype=float)
                if xi_d0.size not in (lin.n, linear_system.n):
                    raise (at / "xi_d0").error(
                        f"has {xi_d0.size} components; expected {linear_system.n} (the abstracted chains) or "
                        f"{lin.n} (the whole flat state)"
                    )
            else:
                xi_d0 = "measured"
            with _blame(at / next(iter(tracking))):
                controller = ThreeLevelController(
                    lin, sf, plan, outputs=list(outputs), auxiliary=aux, xi_d0=xi_d0, **tracking
                )

    measured = plant.n + (lin.n - lin.system.n if sc.noise_on_compensator else 0)
    noise = _noise_object(sc.noise)
    if sc.noise is not None:
        amp = next(k for k in ("value", "magnitude", "std") if k in sc.noise)
        val = sc.noise[amp]
        if isinstance(val, tuple) and len(val) != measured:
            raise (at / "noise" / amp).error(
                f"has {len(val)} entries; expected one number or one per measured state ({measured}: the plant "
                f"states{' and the compensator states' if sc.noise_on_compensator else ''})"
            )
    dist = None
    if sc.disturbance is not None:
        if len(sc.disturbance) != plant.m:
            raise (at / "disturbance").error(
                f"has {len(sc.disturbance)} entries; expected one per plant input {list(plant.input_names)}"
            )
        dist = np.array(sc.disturbance, dtype=float)
    s = sc.solver
    kwargs = MappingProxyType(
        {
            "t_eval": s["t_eval"],
            "method": s["method"],
            "rtol": s["rtol"],
            "atol": s["atol"],
            "noise": noise,
            "noise_on_compensator": sc.noise_on_compensator,
            "disturbance": dist,
            "divergence_limit": s["divergence_limit"],
            "max_step": math.inf if s["max_step"] is None else s["max_step"],
        }
    )
    x0.setflags(write=False)
    return BuiltScenario(
        scenario=sc,
        plant=plant,
        design_model=design,
        linearization=lin,
        layout=layout,
        linear_system=linear_system,
        abstraction=ab,
        simulation_function=sf,
        plan=plan,
        controller=controller,
        x0=x0,
        t_span=sc.t_span,
        simulate_kwargs=kwargs,
        build_time=time.perf_counter() - t_start,
    )


@dataclass(frozen=True, eq=False)
class BuiltScenario:
    """Everything a scenario describes, constructed: run it with :meth:`run`.

    Attributes
    ----------
    scenario : Scenario
    plant : ControlAffineSystem
        The true plant (``model``).
    design_model : ControlAffineSystem
        The model the controller is designed on.
    linearization : Linearization
        Of the design model (T, a, b).
    layout : ChainLayout
        Which flat outputs are abstracted and where their chains sit.
    linear_system : LinearSystem
        Σ1: the Brunovsky system of the abstracted chains.
    abstraction : Abstraction
        Σ2 (Theorem 3).
    simulation_function : SimulationFunction
        M, K, R, λ, γ (Lemma 1, Theorem 2).
    plan : Plan
    controller : TwoLevelController or ThreeLevelController
    x0 : ndarray
        Extended start state (read-only).
    t_span : (float, float)
    simulate_kwargs : Mapping
        Keyword arguments of :func:`~hierflat.simulation.simulate`.
    build_time : float
        Seconds :meth:`Scenario.build` took.
    """

    scenario: Scenario
    plant: ControlAffineSystem
    design_model: ControlAffineSystem
    linearization: Linearization
    layout: ChainLayout
    linear_system: LinearSystem
    abstraction: Abstraction
    simulation_function: SimulationFunction
    plan: Any
    controller: TwoLevelController | ThreeLevelController
    x0: np.ndarray
    t_span: tuple[float, float]
    simulate_kwargs: Mapping[str, Any]
    build_time: float = 0.0

    def run(self, **overrides: Any) -> Result:
        """Simulate: ``simulate(plant, controller, x0, t_span, **simulate_kwargs)``.

        Parameters
        ----------
        **overrides
            Replace ``x0``, ``t_span`` or any keyword of
            :func:`~hierflat.simulation.simulate` (``noise=ConstantBias(0.1)``,
            ``method="DOP853"``, ``t_eval=201``, ...) for this run only.

        Returns
        -------
        Result

        Examples
        --------
        >>> built = load_scenarios("paper_quadrotor")["two_level"].build()   # doctest: +SKIP
        >>> built.run(method="RK45", t_eval=201).ok                          # doctest: +SKIP
        True
        """
        allowed = ("x0", "t_span", *self.simulate_kwargs)
        for k in overrides:
            if k not in allowed:
                raise TypeError(
                    f"run() got an unknown option {k!r}; {_suggest(k, allowed)}options: {', '.join(allowed)}"
                )
        kw = dict(self.simulate_kwargs)
        kw.update(overrides)
        x0 = kw.pop("x0", self.x0)
        t_span = kw.pop("t_span", self.t_span)
        return simulate(self.plant, self.controller, x0, t_span, **kw)


# =========================================================================== running files
def _num(x) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _record(sc: Scenario, built: BuiltScenario | None, res: Result | None, error: str | None, timing: dict) -> dict:
    rec: dict[str, Any] = {"name": sc.name, "source": sc.source, "scenario": sc.to_dict()}
    if built is not None:
        sf = built.simulation_function
        rec["design"] = {
            "abstracted_outputs": [built.layout.names[i] for i in built.layout.abstracted],
            "relative_degrees": list(built.linearization.relative_degrees),
            "prolongation": dict(built.linearization.prolongation),
            "decay": sf.decay,
            "gamma_gain": sf.gamma_gain,
            "R_rule": sf.R_rule,
            "K_given": sf.K_given,
            "K": sf.K.tolist(),
            "R": sf.R.tolist(),
        }
        ctl = built.controller
        if isinstance(ctl, ThreeLevelController):
            names = [built.layout.names[i] for i in built.layout.abstracted]
            rec["design"]["tracking_gains"] = {n: g.tolist() for n, g in zip(names, ctl.tracking_gains)}
            rec["design"]["tracking_poles"] = {n: [_pole_data(complex(z)) for z in p]
                                               for n, p in zip(names, ctl.tracking_poles)}  # fmt: skip
    if res is not None:
        rec["result"] = {
            "status": res.status.value,
            "message": res.message,
            "architecture": res.architecture,
            "bound": _num(res.bound),
            "bound_held": res.bound_held,
            "max_output_error": _num(res.max_output_error),
            "final_output_error": _num(res.final_output_error),
            "max_tracking_error": _num(res.max_tracking_error),
            "final_tracking_error": None if res.tracking_error is None else _num(res.tracking_error[-1]),
            "t_stop": res.t_stop,
            "final_state": [_num(v) for v in res.x[-1]] if res.x.shape[0] else [],
            "state_names": list(res.state_names),
            "noise": res.noise,
            "method": res.method,
            "wall_time": res.wall_time,
            "rhs_evaluations": res.rhs_evaluations,
        }
    else:
        rec["result"] = {"status": "error", "message": error}
    rec["timing"] = timing
    return rec


def _fmt(x, spec=".4g") -> str:
    return "–" if x is None else format(x, spec)


def _show_pole_list(poles) -> str:
    out = []
    for z in (complex(str(p).replace(" ", "")) if isinstance(p, str) else complex(p) for p in poles):
        out.append(f"{z.real:.4g}" if abs(z.imag) < 1e-3 * abs(z) else f"{z.real:.4g}{z.imag:+.4g}j")
    return "[" + ", ".join(out) + "]"


def _report(path: Path, label: str, records: list[dict], total: float) -> None:
    lines = [
        f"# Scenarios of `{label}`",
        "",
        "| scenario | architecture | status | bound (7) | held | max ‖y − η‖ | final ‖y − η‖ | max ‖y − y_d‖ "
        "| run [ms] | method |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    notes = []
    for r in records:
        res = r["result"]
        sc = r["scenario"]
        if res["status"] == "error":
            lines.append(f"| {r['name']} | {sc['architecture']} | **error** | – | – | – | – | – | – | – |")
            notes.append(f"- **{r['name']}**: {res['message']}")
            continue
        lines.append(
            f"| [{r['name']}]({r['name']}.png) | {res['architecture']} | {res['status']} | {_fmt(res['bound'])} "
            f"| {'yes' if res['bound_held'] else '**no**'} | {_fmt(res['max_output_error'])} "
            f"| {_fmt(res['final_output_error'])} | {_fmt(res['max_tracking_error'])} "
            f"| {res['wall_time'] * 1e3:.1f} | {res['method']} |"
        )
        if res["message"]:
            notes.append(f"- **{r['name']}**: {res['message']}")
        poles = (r.get("design") or {}).get("tracking_poles")
        if poles:
            per = "; ".join(f"{n}: {_show_pole_list(p)}" for n, p in poles.items())
            notes.append(f"- {r['name']}: tracking loops (eq. 12) place the poles {per}")
        if sc.get("description"):
            notes.append(f"- {r['name']}: {sc['description']}")
    lines += [
        "",
        "Bound (7) is max{V(z0, ξ0), γ(‖v‖∞)} (paper, Section II-A). For two-level runs it bounds ‖y − η‖; "
        "for three-level runs it bounds the flat reference, ‖y_d − η‖, and the plant's tracking error "
        "‖y − y_d‖ is reported beside it. Run times are those of the simulation alone (not the linearization "
        "or the LMIs); the first run of a model in a process also loads, or compiles, its kernels.",
        "",
    ]
    if notes:
        lines += ["## Notes", "", *notes, ""]
    lines += [f"{len(records)} scenario(s) in {total:.1f} s; one `<name>.json` per scenario holds the numbers.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def run_file(
    source: str | Path | Mapping[str, Any],
    out_dir: str | Path,
    names: Sequence[str] | None = None,
    stream=sys.stderr,
    *,
    cache: MutableMapping | None = None,
    keep_going: bool = False,
    allow_import: bool = False,
) -> dict[str, Result]:
    """Run the scenarios of a file; write ``<name>.png``, ``<name>.json`` and ``report.md``.

    Parameters
    ----------
    source : path, str or dict
        As for :func:`load_scenarios`.
    out_dir : path
        Output folder (created).
    names : sequence of str, optional
        Run only these scenarios (default: all, in the file's order).
    stream : file or None
        Where the progress line of each scenario goes (None: silent).
    cache : dict, optional
        Shared across the scenarios (and across calls if given), see :meth:`Scenario.build`.
    keep_going : bool
        When a scenario fails to build or run: record the error in its JSON
        and in the report and go on (True), or raise (False, the default).
    allow_import : bool
        As for :func:`load_scenarios` (``model: "package.module:function"``).

    Returns
    -------
    dict of str to Result
        The scenarios that ran (runs that diverged included; they have a status).

    Examples
    --------
    >>> results = run_file("paper_quadrotor", "results/paper")     # doctest: +SKIP
    [1/2] two_level: ok, bound (7) = 3.241 held, max ||y - eta|| = 0.866 (build 0.65 s, run 12.0 ms)
    [2/2] three_level: ok, bound (7) = 0.06663 held, max ||y - eta|| = 1.518, max ||y - y_d|| = 1.555 (...)
    """
    t_all = time.perf_counter()
    scenarios = load_scenarios(source, allow_import=allow_import)
    label = next(iter(scenarios.values())).source
    if names is not None:
        if isinstance(names, str):
            names = [names]
        for n in names:
            if n not in scenarios:
                raise ScenarioError(
                    f"no scenario {n!r} in {label}; {_suggest(n, list(scenarios))}scenarios: {', '.join(scenarios)}"
                )
        chosen = {n: scenarios[n] for n in dict.fromkeys(names)}
    else:
        chosen = scenarios
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = {} if cache is None else cache
    results: dict[str, Result] = {}
    records = []
    import matplotlib.pyplot as plt

    for i, (name, sc) in enumerate(chosen.items(), 1):
        t0 = time.perf_counter()
        built = res = None
        error = None
        try:
            built = sc.build(cache)
            res = built.run()
        except Exception as exc:
            if not keep_going:
                raise
            error = f"{type(exc).__name__}: {exc}"
        timing = {"build_s": None if built is None else built.build_time, "total_s": time.perf_counter() - t0}
        if res is not None:
            fig = res.plot(title=f"{name}: {res.architecture}, {res.status.value}, bound (7) = {res.bound:.3g}")
            try:
                fig.savefig(out / f"{name}.png", dpi=110)
            finally:
                plt.close(fig)
            results[name] = res
        rec = _record(sc, built, res, error, timing)
        (out / f"{name}.json").write_text(json.dumps(rec, indent=2, allow_nan=False), encoding="utf-8")
        records.append(rec)
        if stream is not None:
            if res is None:
                line = f"error: {error}"
            else:
                held = "held" if res.bound_held else "NOT held"
                line = f"{res.status.value}, bound (7) = {res.bound:.4g} {held}"
                line += f", max ||y - eta|| = {res.max_output_error:.4g}"
                if res.tracking_error is not None:
                    line += f", max ||y - y_d|| = {res.max_tracking_error:.4g}"
                line += f" (build {timing['build_s']:.2f} s, run {res.wall_time * 1e3:.1f} ms)"
            print(f"[{i}/{len(chosen)}] {name}: {line}", file=stream, flush=True)
    _report(out / "report.md", label, records, time.perf_counter() - t_all)
    return results


# =========================================================================== command line
def add_run_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat run`` to ``parser`` (see :func:`cli_run`)."""
    parser.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    parser.add_argument(
        "--scenario", "-s", action="extend", nargs="+", metavar="NAME", default=None,
        help="run only these scenarios (repeatable; default: all)",
    )  # fmt: skip
    parser.add_argument("--out", default=None, help="output folder (default: results/<file name>)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_allow_import_argument(parser)
    return parser


def scenario_error_fix(exc: ScenarioError) -> str:
    """The fix line for a ScenarioError: a field to correct, or (for a file refused whole) the cause above."""
    if getattr(exc, "path", ""):
        return f"correct the field {exc.path} in the scenario file"
    return "do what the message above says: the file must be a plain UTF-8 YAML mapping of data"


def add_allow_import_argument(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--allow-import`` (accept ``model: "package.module:function"`` in the file) to ``parser``."""
    parser.add_argument(
        "--allow-import",
        action="store_true",
        help="let the file name model functions as 'package.module:function': the module is imported and the "
        "function called with the file's model_params, so this runs code the file names -- use it only for files "
        "you trust. The standard library, builtins, private modules and common libraries (sympy, yaml, numpy, "
        "pandas, ...) are refused even so. Default: registered models only",
    )
    return parser


def cli_run(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat run FILE [--scenario NAME ...] [--out DIR] [--quiet]``.

    Runs the scenarios with :func:`run_file`, recording failures and going on.

    Parameters
    ----------
    args : argparse.Namespace or list of str
        Parsed arguments (from a parser set up by :func:`add_run_arguments`)
        or the command line after ``run``.

    Returns
    -------
    int
        0 when every scenario ran, 1 when some failed to build or run, 2 when
        the file is invalid.

    Examples
    --------
    >>> cli_run(["paper_quadrotor", "--scenario", "two_level", "--out", "results/paper"])  # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_run_arguments(
            argparse.ArgumentParser(prog="hierflat run", description="run the scenarios of a file")
        )
        args = parser.parse_args(None if args is None else list(args))
    out = args.out or str(Path("results") / Path(str(args.file)).name.removesuffix(".yaml").removesuffix(".yml"))
    stream = None if getattr(args, "quiet", False) else sys.stderr
    t0 = time.perf_counter()
    try:
        allow = bool(getattr(args, "allow_import", False))
        results = run_file(args.file, out, names=args.scenario, stream=stream, keep_going=True, allow_import=allow)
    except ScenarioError as exc:
        print(
            f"hierflat: error: {exc}\n  fix: {scenario_error_fix(exc)} (its fields are "
            f"described in the documentation of hierflat.scenario)",
            file=sys.stderr,
        )
        return 2
    n_all = len(dict.fromkeys(args.scenario)) if args.scenario else len(load_scenarios(args.file, allow_import=allow))
    failed = n_all - len(results)
    print(
        f"wrote {out}/report.md and {len(results)} figure(s) ({time.perf_counter() - t0:.1f} s)"
        + (f"; {failed} scenario(s) failed, see the report" if failed else "")
    )
    if failed:
        print(
            f"hierflat: error: {failed} of {n_all} scenario(s) failed to build or run\n"
            f"  fix: read the error of each in {out}/report.md (and <scenario>.json there)",
            file=sys.stderr,
        )
    return 1 if failed else 0
