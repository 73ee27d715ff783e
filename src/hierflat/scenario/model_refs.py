"""Model references of a scenario file: registered names, and ``package.module:function`` behind the opt-in.

Nothing is imported for a refused reference (see :func:`_resolve_model`).
"""

from __future__ import annotations

import importlib
import inspect
import re
import sys
from collections.abc import Callable, Mapping

from ..models.catalog import ENTRY_POINT_GROUP, get_model, registered_models
from ..systems import ControlAffineSystem
from .errors import _At, _blame, _suggest
from .fields import _REQUIRED, MODELS
from .values import _plain

MODEL_REF_RE = re.compile(r"^[A-Za-z_][\w]*(\.[A-Za-z_][\w]*)*:[A-Za-z_]\w*$")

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
    if not MODEL_REF_RE.match(ref):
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


def _call_model(at: _At, ref: str, params: Mapping, params_at: _At, allow_import: bool) -> ControlAffineSystem:
    fn = _resolve_model(at, ref, allow_import)
    with _blame(params_at, f"calling {ref} with {dict(params)}"):
        sys_ = fn(**{k: _plain(v) for k, v in params.items()})
    if not isinstance(sys_, ControlAffineSystem):
        raise at.error(
            f"{ref} returned {type(sys_).__name__}; the model function must return a hierflat ControlAffineSystem"
        )
    return sys_
