"""Failures that are not results: which exceptions are the machinery around a run (never written as a row)."""

from __future__ import annotations

from collections.abc import Mapping


def _builtin_oserror_names() -> set[str]:
    import builtins

    return {n for n, v in vars(builtins).items() if isinstance(v, type) and issubclass(v, OSError)}


#: Names of the exception types that are failures of the machinery around a run, never a result of it.
#: Rows of older files whose ``error_type`` (or the type at the start of ``message``) is one of these are
#: run again at resume.
INFRASTRUCTURE_ERRORS: frozenset[str] = frozenset(
    _builtin_oserror_names()
    | {
        "MemoryError",
        "KeyboardInterrupt",
        "SystemExit",
        "EOFError",
        "PickleError",
        "PicklingError",
        "UnpicklingError",
        "BrokenExecutor",
        "BrokenProcessPool",
        "BrokenThreadPool",
        "CancelledError",
        "FutureCancelledError",
        "KilledWorker",
        "CommClosedError",
        "StreamClosedError",
        "_RemoteTraceback",  # the cause attached to a worker's failure by concurrent.futures
        "_InfraFailure",
    }
)

#: Modules whose exceptions are kernel-cache failures (reading or rebuilding compiled code), not run results.
_CACHE_MODULES = ("hierflat._cache", "numba.core.caching")


class _InfraFailure(RuntimeError):
    """A run attempt failed for a reason outside the run (raised by a task; never written as a row)."""

    def __init__(self, cause: str):
        super().__init__(cause)
        self.cause = cause


def _from_kernel_cache(exc: BaseException) -> bool:
    """Whether ``exc`` was raised from inside the compiled-kernel cache (loading or rebuilding kernels)."""
    seen = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        tb = e.__traceback__
        while tb is not None:
            frame = tb.tb_frame
            mod = frame.f_globals.get("__name__", "")
            if mod in _CACHE_MODULES or (mod == "hierflat.engine" and frame.f_code.co_name == "_load"):
                return True
            tb = tb.tb_next
        e = e.__cause__ or e.__context__
    return False


def _is_infrastructure(exc: BaseException) -> bool:
    """Whether ``exc`` is a failure of the machinery around a run (see :data:`INFRASTRUCTURE_ERRORS`)."""
    import concurrent.futures as cf
    import pickle

    if isinstance(exc, (_InfraFailure, OSError, MemoryError, KeyboardInterrupt, SystemExit, EOFError,
                        pickle.PickleError, cf.BrokenExecutor, cf.CancelledError)):  # fmt: skip
        return True
    if any(c.__name__ in INFRASTRUCTURE_ERRORS for c in type(exc).__mro__):  # Dask's, without importing it
        return True
    return _from_kernel_cache(exc)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, _InfraFailure):
        return exc.cause
    text = str(exc).replace("\n", " ").strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _infra_row(row: Mapping[str, str]) -> bool:
    """Whether a row of a sweep file records an infrastructure failure instead of a result (older files)."""
    if row.get("status") != "error":
        return False
    head = (row.get("message") or "").split(":", 1)[0].strip()
    return row.get("error_type", "") in INFRASTRUCTURE_ERRORS or head in INFRASTRUCTURE_ERRORS
