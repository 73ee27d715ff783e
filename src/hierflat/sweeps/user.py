"""A controller of the user's own through a sweep: the factory's check and name, and its runs through simulate.

``sweep(..., controller=factory)`` calls ``factory(built)`` with the
:class:`~hierflat.scenario.BuiltScenario` of each design and runs the
controller it returns (see :mod:`hierflat.sim.protocol`) with
:func:`hierflat.simulate`, on the plant's own states.  Worker processes and
Dask workers receive the factory pickled by reference (its module and
qualified name), so it must be a function or class defined at the top level
of a module they can import.
"""

from __future__ import annotations

import importlib
import inspect
import pickle
import time
from collections.abc import Callable, Sequence
from typing import Any

from .failures import _describe, _InfraFailure, _is_infrastructure
from .rows import _error_row, _result_row

_HOW = (
    "define it with def (or as a class) at the top level of a module, e.g. def pid(built): return PID(...) in "
    "mycontrollers.py, and pass controller=mycontrollers.pid; parameters it needs belong in that function or class"
)


def _factory_name(factory: Callable[..., Any]) -> str:
    """The qualified name ``module:qualname`` of a controller factory (part of the sweep's run keys).

    Raises
    ------
    TypeError
        The factory is not callable, or is not a module-level function or class (a lambda, a function
        defined inside another, a ``functools.partial``, a bound method or an instance): worker processes
        could not import it by name, and its name would not say which controller made a row.
    """
    if not callable(factory):
        raise TypeError(
            f"controller= must be a function or class called with each design's BuiltScenario, got "
            f"{type(factory).__name__}; {_HOW}"
        )
    if not (inspect.isfunction(factory) or inspect.isclass(factory)):
        raise TypeError(
            f"controller= must be a module-level function or class (the sweep's worker processes import it by "
            f"its name), got a {type(factory).__name__} ({factory!r}); {_HOW}"
        )
    module, qualname = getattr(factory, "__module__", None), factory.__qualname__
    if factory.__name__ == "<lambda>" or "<lambda>" in qualname:
        raise TypeError(
            f"controller= got a lambda ({module}.{qualname}): a lambda cannot be pickled for the sweep's "
            f"worker processes and has no name for the sweep's run keys; {_HOW}"
        )
    if "<locals>" in qualname:
        raise TypeError(
            f"controller= got {qualname}, defined inside a function (a closure): it cannot be pickled for the "
            f"sweep's worker processes; {_HOW}"
        )
    if not module or _lookup(module, qualname) is not factory:
        raise TypeError(
            f"controller= got {module}.{qualname}, which cannot be imported under that name (module {module!r} "
            f"does not give this object as {qualname!r}); {_HOW}"
        )
    try:
        pickle.dumps(factory, protocol=pickle.HIGHEST_PROTOCOL)
    except Exception as exc:  # pickling by reference failed: the workers could not receive it
        raise TypeError(
            f"controller= {module}.{qualname} cannot be pickled ({type(exc).__name__}: {exc}); {_HOW}"
        ) from None
    return f"{module}:{qualname}"


def _raise_if_infrastructure(exc: Exception) -> None:
    """Raise ``_InfraFailure`` when ``exc`` is a failure outside the run (never a row)."""
    if _is_infrastructure(exc):
        raise _InfraFailure(_describe(exc)) from exc


def _lookup(module: str, qualname: str):
    """What the attribute path ``qualname`` of the module ``module`` is (None when there is none)."""
    try:
        obj: Any = importlib.import_module(module)
    except Exception:
        return None
    for part in qualname.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


def _check_method(base, name: str) -> None:
    """A controller of the user's own runs on scipy: a base scenario that insists on the compiled engine is
    refused before any run (``solver.method`` cannot be swept)."""
    method = base.solver["method"]
    if method == "compiled":
        raise ValueError(
            f"controller={name} runs through hierflat.simulate on scipy's integrators, but the base scenario "
            f"{base.name} sets solver.method: compiled (only for the hierarchies); set solver.method to auto or a "
            f"scipy method such as RK45 or DOP853"
        )


def _run_user(built, factory: Callable[..., Any], prepared: Sequence[tuple]) -> list[dict]:
    """The rows of a design's runs with the controller ``factory(built)`` returns, each through ``simulate``.

    ``prepared`` holds ``(key, params, x0, noise)`` with ``x0`` the plant's own start state.  A factory that
    raises gives every run of the design an error row; a run that raises gives its own.
    """
    from ..simulation import simulate

    t0 = time.perf_counter()
    try:
        ctl = factory(built)
    except Exception as exc:  # the design's controller could not be made: the status of its runs
        _raise_if_infrastructure(exc)
        wall = (time.perf_counter() - t0) / max(len(prepared), 1)
        return [_error_row(k, p, exc, wall) for k, p, _, _ in prepared]
    kw = dict(built.simulate_kwargs)
    n_plant = built.plant.n
    rows: list[dict] = []
    for k, p, x0, nz in prepared:
        t1 = time.perf_counter()
        try:
            r = simulate(built.plant, ctl, x0, built.t_span, **{**kw, "noise": nz})
        except Exception as exc:
            _raise_if_infrastructure(exc)
            rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
            continue
        rows.append(_result_row(k, p, r, n_plant=n_plant, wall=time.perf_counter() - t1))
    return rows
