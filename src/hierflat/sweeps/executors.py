"""The three executors: in this process (batch), local worker processes, a Dask cluster."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .errors import SweepSchedulerError
from .failures import _describe, _InfraFailure
from .runs import _run_group
from .workers import _run_task, _worker_init


def connect_scheduler(address: str):
    """A ``distributed.Client`` of the scheduler at ``address``; :class:`SweepSchedulerError` if unreachable."""
    try:
        import distributed
    except ImportError:  # pragma: no cover - an optional dependency
        raise ImportError(
            "executor='dask' needs dask's distributed scheduler: pip install 'dask[distributed]'"
        ) from None
    try:
        return distributed.Client(address)
    except (OSError, TimeoutError) as exc:  # dask: OSError("Timed out trying to connect to ...")
        raise SweepSchedulerError(str(address), f"{type(exc).__name__}: {exc}") from None


def _run_here(base, tasks, cache, write, retries: int, counts: dict, stopped) -> None:
    """The batch executor: each task in this process, retried when an attempt fails outside its runs."""
    for t in tasks:
        attempt = 1
        while True:
            try:
                _run_group(base, t["design"], t["runs"], cache, threads=None, on_rows=write,
                           controller=t.get("controller"))  # fmt: skip
                break
            except _InfraFailure as exc:
                if attempt > retries:
                    raise stopped(exc.cause, attempt) from exc
                attempt += 1
                counts["retried"] += len(t["runs"])


def _spawn_blocked():
    """A context in which new processes start with SIGINT blocked (they inherit the mask; POSIX)."""
    import contextlib
    import signal

    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - Windows
        return contextlib.nullcontext()

    @contextlib.contextmanager
    def blocked():
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)

    return blocked()


def _stop_pool(pool) -> None:
    """Cancel what a process pool has not started and terminate its workers now (Ctrl-C, an error)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        try:
            proc.terminate()
        except (OSError, ValueError, AttributeError):  # pragma: no cover - already gone
            pass
    deadline = time.monotonic() + 2.0
    for proc in procs:
        try:
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(1.0)
        except (OSError, ValueError, AttributeError):  # pragma: no cover - already gone
            pass
    # wait for the pool's manager thread to see its workers gone and close its wakeup pipe: left running,
    # it races the interpreter's exit, which writes to that pipe (CPython 3.11: "OSError: [Errno 9] Bad file
    # descriptor" and a traceback after a Ctrl-C under load)
    manager = getattr(pool, "_executor_manager_thread", None)
    if manager is not None:
        manager.join(2.0)
        # and take the pool's wakeup out of the registry the interpreter's exit writes to: under load the
        # manager can be closing that pipe as it is written (the join alone did not always win the race)
        import concurrent.futures.process as cfp

        getattr(cfp, "_threads_wakeups", {}).pop(manager, None)


def _submit(pool, live: dict, tasks, i: int) -> None:
    with _spawn_blocked():  # a worker started now never sees the terminal's Ctrl-C: this process stops it
        live[pool.submit(_run_task, tasks[i])] = i


def _unguarded_main_hint() -> str:
    """For workers that all died before any result: the likeliest cause when the sweep runs from a script."""
    main = sys.modules.get("__main__")
    if getattr(main, "__file__", None) is None:  # an interactive session, python -c, a notebook
        return ""
    return (
        f"; the workers died before any run finished: each worker process starts by importing your script "
        f"({Path(main.__file__).name}), so a script that calls sweep(..., executor='processes') (or 'auto' for "
        f"large sweeps) must do so under 'if __name__ == \"__main__\":'"
    )


def _run_processes(tasks, nworkers: int, write, retries: int, counts: dict, stopped) -> None:
    """Local worker processes; a pool whose worker died is replaced and the runs in flight run again."""
    import concurrent.futures as cf
    import multiprocessing as mp

    # spawn: a clean interpreter per worker (forking a process whose OpenMP pool is running is unsafe)
    ctx = mp.get_context("spawn")
    attempts = [1] * len(tasks)
    todo = list(range(len(tasks)))
    results = 0
    while todo:
        with _spawn_blocked():  # workers never see the terminal's Ctrl-C: this process stops them
            pool = cf.ProcessPoolExecutor(max_workers=min(nworkers, len(todo)), mp_context=ctx,
                                          initializer=_worker_init, initargs=(os.getpid(),))  # fmt: skip
        try:
            live: dict = {}
            for i in todo:
                _submit(pool, live, tasks, i)
            todo, broken = [], False
            while live:
                finished, _ = cf.wait(list(live), return_when=cf.FIRST_COMPLETED)
                for fut in finished:
                    i = live.pop(fut)
                    try:
                        rows = fut.result()
                    except Exception as exc:  # never a result: retry the task, or stop
                        broken = broken or isinstance(exc, cf.BrokenExecutor)
                        if attempts[i] > retries:
                            cause = _describe(exc)
                            if broken and not results:
                                cause += _unguarded_main_hint()
                            raise stopped(cause, attempts[i]) from exc
                        attempts[i] += 1
                        counts["retried"] += len(tasks[i]["runs"])
                        if broken:
                            todo.append(i)  # to a new pool, once every task in flight has come back
                        else:
                            _submit(pool, live, tasks, i)
                        continue
                    results += 1
                    write(rows)
            pool.shutdown(wait=True)
        except BaseException:
            _stop_pool(pool)
            raise


def _run_dask(tasks, scheduler, write, retries: int, counts: dict, stopped) -> None:
    try:
        import distributed
    except ImportError:  # pragma: no cover - an optional dependency
        raise ImportError(
            "executor='dask' needs dask's distributed scheduler: pip install 'dask[distributed]'"
        ) from None
    own = not isinstance(scheduler, distributed.Client)
    client = connect_scheduler(scheduler) if own else scheduler
    live: dict = {}
    try:
        attempts = [1] * len(tasks)
        for i, t in enumerate(tasks):
            live[client.submit(_run_task, t, pure=False)] = i
        queue = distributed.as_completed(list(live))
        for fut in queue:
            i = live.pop(fut)
            try:
                rows = fut.result()
            except Exception as exc:  # a lost worker, a cancelled task, an OSError in the task: never a result
                if attempts[i] > retries:
                    raise stopped(_describe(exc), attempts[i]) from exc
                attempts[i] += 1
                counts["retried"] += len(tasks[i]["runs"])
                again = client.submit(_run_task, tasks[i], pure=False)
                live[again] = i
                queue.add(again)
                continue
            write(rows)
    except BaseException:
        if live:
            try:
                client.cancel(list(live))
            except Exception:  # pragma: no cover - the scheduler is gone
                pass
        raise
    finally:
        if own:
            client.close()
