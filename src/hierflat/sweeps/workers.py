"""The worker side of the processes and Dask executors: a task's runs, the design cache, the parent watch."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping, MutableMapping
from typing import Any

from .runs import _run_group

#: Design cache of a worker process (processes and Dask executors): linearizations and simulation
#: functions are deterministic functions of their keys, so the cache never changes results.
_WORKER_CACHE: dict = {}


def _run_task(task: Mapping[str, Any]) -> list[dict]:
    """A worker's unit of work: one design, a chunk of its runs (processes and Dask executors).

    Raises (instead of returning rows) when the attempt failed for a reason outside the runs.
    """
    from ..noise import register_noise
    from ..scenario import Scenario

    for cls in task.get("noise_models", ()):  # unpickled by reference: their modules are imported here
        register_noise(cls)
    extra = {"allow_import": True} if task.get("allow_import") else {}
    sc = Scenario.from_dict(task["name"], task["data"], source=task["source"], **extra)
    key = task["cache_key"]
    if key not in _WORKER_CACHE and len(_WORKER_CACHE) >= 4:  # long-lived workers: keep the last few sweeps
        _WORKER_CACHE.pop(next(iter(_WORKER_CACHE)))
    cache = _WORKER_CACHE.setdefault(key, {})
    if task.get("designs") and not cache:  # the base design, derived once by the sweep's process
        import pickle

        try:
            cache.update(pickle.loads(task["designs"]))
        except Exception:  # pragma: no cover - cannot be rebuilt here: derive it again
            cache.clear()
    return _run_group(sc, task["design"], task["runs"], cache, threads=1, controller=task.get("controller"))


class _Recorder(MutableMapping):
    """A design cache that records the entries a build used (to ship them to worker processes)."""

    def __init__(self, inner: MutableMapping):
        self.inner = inner
        self.used: dict = {}

    def __getitem__(self, key):
        value = self.inner[key]
        self.used[key] = value
        return value

    def __setitem__(self, key, value) -> None:
        self.inner[key] = value
        self.used[key] = value

    def __delitem__(self, key) -> None:
        del self.inner[key]
        self.used.pop(key, None)

    def __contains__(self, key) -> bool:
        return key in self.inner

    def __iter__(self):
        return iter(self.inner)

    def __len__(self) -> int:
        return len(self.inner)


def _ship(entries: Mapping) -> bytes | None:
    """The base design's cache entries (model, linearization, simulation function) pickled for the workers.

    They are deterministic functions of their keys, so a worker that receives them computes what it would
    have derived itself (symbolically, in seconds), only sooner; None when they cannot be pickled.
    """
    import pickle

    try:
        return pickle.dumps(dict(entries), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:  # e.g. a user's model that does not pickle: the workers derive it
        return None


#: How often a worker process checks that the sweep's process is still alive (seconds).
_PARENT_POLL = 0.5


def _worker_init(parent: int) -> None:
    """Initializer of a sweep's worker process: Ctrl-C is the parent's to handle, and the worker dies with it.

    SIGINT is ignored (the sweep's process cancels the work and terminates its workers).  On Linux the
    kernel kills the worker when its parent dies (``prctl(PR_SET_PDEATHSIG, SIGKILL)``); everywhere, a
    daemon thread exits the worker when its parent process changes (the parent died: the worker was
    re-parented).
    """
    import signal
    import threading

    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except (ValueError, OSError):  # pragma: no cover - not the main thread of the worker
        pass
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - no libc symbol: the thread below still watches
            pass
    if os.getppid() != parent:  # the parent died before the watch began
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), name="hierflat-sweep-parent-watch", daemon=True).start()


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(_PARENT_POLL)
        if os.getppid() != parent:
            os._exit(1)
