"""The sweep itself: check the options and the grid, lock and check the file, group the runs, execute."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .base import _base_fingerprint, _resolve_base
from .errors import SweepInfrastructureError, SweepInterrupted
from .executors import _run_dask, _run_here, _run_processes, connect_scheduler
from .failures import _infra_row
from .grid import MAX_RUNS, _check_max_runs, _plain, _split, expand_grid
from .progress import _Progress
from .results import SweepResult
from .rows import _cells, _columns
from .runs import _noise_for
from .store import _check_regular, _Sheet
from .user import _check_method, _factory_name
from .workers import _Recorder, _ship

#: Pending runs up to which ``executor="auto"`` stays in this process.
AUTO_BATCH_LIMIT = 2000
#: Extra attempts of a run whose attempt failed for a reason outside it (see the module documentation).
DEFAULT_RETRIES = 2


def sweep(
    base,
    grid: Mapping[str, Any] | None = None,
    samples: int | None = None,
    *,
    out,
    scenario: str | None = None,
    executor: str = "auto",
    scheduler=None,
    workers: int | None = None,
    progress: bool = True,
    seed: int = 0,
    chunk_size: int | None = None,
    cache: dict | None = None,
    retries: int = DEFAULT_RETRIES,
    repair: bool = False,
    allow_import: bool = False,
    max_runs: int | None = MAX_RUNS,
    controller=None,
) -> SweepResult:
    """Run a grid (or a random sample) of variations of a scenario; one CSV row per run.

    Parameters
    ----------
    base : Scenario, BuiltScenario, or path / shipped name of a scenario file
        The scenario the variations start from (with ``scenario=`` naming it
        inside a file that holds several).
    grid : mapping of parameter name to list of values, optional
        See the module documentation for the parameters; the sweep is the
        product of the lists.  None: the base scenario alone.
    samples : int, optional
        Draw this many runs at random from the grid instead (lists are drawn
        from uniformly; ``{"uniform": [lo, hi]}``, ``{"loguniform": [lo, hi]}``
        and ``{"randint": [lo, hi]}`` are distributions), with ``seed``.
    out : path
        The CSV file.  Rows already in it (same base and parameters: same
        ``run_key``) are not run again; new rows are appended and flushed as
        runs finish.  The file is checked before anything is written to it
        (see the module documentation).
    scenario : str, optional
        Which scenario of the file ``base`` names.
    executor : {"auto", "batch", "processes", "dask"}
        Where the runs execute (see the module documentation).
    scheduler : str or distributed.Client, optional
        The Dask scheduler (``"tcp://host:8786"``); implies ``executor="dask"``.
    workers : int, optional
        Worker processes for ``"processes"`` (default: the number of CPUs).
    progress : bool
        A progress line with rate and ETA on stderr.
    seed : int
        Seed of ``samples``.
    chunk_size : int, optional
        Runs per batch task (default: 256 in this process; sized to give each
        worker several tasks otherwise).
    cache : dict, optional
        Reuse designs (models, linearizations, simulation functions) across
        calls, as for :meth:`Scenario.build`; it never changes results.
    retries : int
        Extra attempts of a batch of runs whose attempt failed for a reason
        outside the runs (a dead worker, an ``OSError``, a ``MemoryError``, a
        broken kernel cache); every batch in flight when a worker process dies
        counts one failed attempt.  Default 2.
    repair : bool
        Rewrite a file with malformed rows without them (atomically) and run
        them again, instead of refusing it.
    allow_import : bool
        With ``base`` a scenario file: accept ``model: "package.module:function"``
        in it, as for :func:`hierflat.scenario.load_scenarios` (only for files
        you trust).
    max_runs : int or None
        Refuse a sweep of more runs than this before building the grid
        (default :data:`MAX_RUNS`, one million); None: no limit.  Split a
        larger sweep into several (they may append to one file in turn).
    controller : callable, optional
        Run a controller of your own instead of the scenario's hierarchy:
        ``controller(built)`` is called with the
        :class:`~hierflat.scenario.BuiltScenario` of each design (its plant,
        linearization, x0, t_span, ...) and returns a controller following
        :mod:`hierflat.sim.protocol`; its runs go through
        :func:`hierflat.simulate` on the plant's own states (the first
        ``plant.n`` entries of the scenario's x0), one at a time, and their
        rows have the same columns (``bound`` NaN, ``bound_held`` False,
        ``architecture`` the controller's class name).  The controller is
        made once per design and used for each of its runs, so it must keep
        its run's state in its states ``c``.  It must be a function or class
        defined at the top level of a module (worker processes and Dask
        workers import it by name); a lambda or closure is refused before
        anything runs.  Its qualified name is part of the run keys: a file
        of the hierarchy's rows is not resumed as this controller's.

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        A bad grid (the message names the parameter), more runs than
        ``max_runs``, or a ``controller`` with a base scenario whose
        ``solver.method`` is ``compiled``.
    TypeError
        ``controller`` is not a module-level function or class (a lambda, a
        closure, a ``functools.partial``, ...).
    SweepFileError
        ``out`` is not a regular file (a device such as ``/dev/zero``, a
        FIFO; refused before reading it), not a file of this sweep, or has malformed rows (a
        ``ValueError``; the file is left unchanged).
    ScenarioError
        If the base scenario itself does not build.
    SweepLockedError
        If another sweep is writing ``out`` (a ``RuntimeError``).
    SweepSchedulerError
        ``scheduler`` names an address where no Dask scheduler answers (a
        ``ConnectionError``); raised before ``out`` is touched.
    SweepInfrastructureError
        Runs kept failing for a reason outside them after ``retries`` (a
        ``RuntimeError``); the rows that finished are in the file.
    SweepInterrupted
        Ctrl-C (a ``KeyboardInterrupt``); the rows that finished are in the
        file, pending runs were cancelled and worker processes stopped.

    Examples
    --------
    >>> from hierflat.sweeps import sweep
    >>> res = sweep("paper_quadrotor", {"decay": [1, 3, 5], "noise_kind": ["uniform"],
    ...             "noise_magnitude": [0.0, 0.1, 0.3], "seed": [0, 1]},
    ...             scenario="two_level", out="sweep.csv")                    # doctest: +SKIP
    >>> res.computed, res.to_pandas()["max_error"].max()                     # doctest: +SKIP
    (18, 0.92)
    """
    wall0 = time.perf_counter()
    _check_options(executor, scheduler, workers, chunk_size, retries)
    cname = None if controller is None else _factory_name(controller)  # a lambda: refused before anything
    _check_max_runs(max_runs)
    base = _resolve_base(base, scenario, allow_import=allow_import)
    if cname is not None:
        _check_method(base, cname)
    runs = expand_grid(base, grid, samples, seed=seed, max_runs=max_runs, controller=controller)
    params = list(grid or {})
    path = Path(out)
    _check_regular(path)  # before connecting anywhere: a device or FIFO is refused first

    own_client = None
    if scheduler is not None and isinstance(scheduler, (str, os.PathLike)):
        own_client = scheduler = connect_scheduler(str(scheduler))  # an unreachable scheduler: the file untouched
    try:
        sheet = _Sheet(path)
        sheet.open()
        try:
            return _sweep_locked(base, runs, params, sheet, executor, scheduler, workers, progress, chunk_size,
                                 cache, wall0, retries, repair, controller)  # fmt: skip
        finally:
            sheet.close()
    finally:
        if own_client is not None:
            own_client.close()


def _check_options(executor, scheduler, workers, chunk_size, retries) -> None:
    """Refuse an unknown executor, a scheduler without Dask (or Dask without one), and bad counts."""
    if executor not in ("auto", "batch", "processes", "dask"):
        raise ValueError(f"executor must be 'auto', 'batch', 'processes' or 'dask', got {executor!r}")
    if scheduler is not None and executor not in ("auto", "dask"):
        raise ValueError(f"scheduler= is for executor='dask' (got executor={executor!r}); drop one of them")
    if executor == "dask" and scheduler is None:
        raise ValueError(
            "executor='dask' needs scheduler='tcp://host:port' (start one with `dask scheduler` and "
            "`dask worker tcp://host:port`), or use executor='processes' on this machine"
        )
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise ValueError(f"retries must be an integer >= 0 (extra attempts of a failed batch), got {retries!r}")


def _sweep_locked(base, runs, params, sheet, executor, scheduler, workers, progress, chunk_size, cache, wall0,
                  retries, repair, controller=None):  # fmt: skip
    """The body of :func:`sweep`, with the file locked."""
    path = sheet.path
    fp = _base_fingerprint(base, None if controller is None else _factory_name(controller))
    scanned = sheet.scan(params, fp, repair=repair)
    header = scanned.header
    # rows of an older hierflat that recorded an infrastructure failure as a result: run again
    stale = {n for n, cells in scanned.rows if _infra_row(dict(zip(header, cells)))} if header else set()
    done = {cells[0] for n, cells in scanned.rows if n not in stale}
    replaced = len(stale) + len(scanned.bad)
    pending = [(k, p) for k, p in runs if k not in done]
    skipped = len(runs) - len(pending)
    if executor == "auto":
        executor = "dask" if scheduler is not None else ("batch" if len(pending) <= AUTO_BATCH_LIMIT else "processes")
    if not pending:  # a finished sweep: nothing to build, run or write
        return SweepResult(path, len(runs), skipped, 0, 0, executor, time.perf_counter() - wall0)
    # names for the columns: the base scenario's plant
    cache = {} if cache is None else cache
    used = _Recorder(cache)
    built0 = base.build(used)
    inputs = tuple(built0.plant.input_names)
    states = tuple(built0.plant.state_names)
    # a controller of the user's own reads the plant's own states; the hierarchies the extended ones
    names = built0.plant.state_names if controller is not None else built0.linearization.extended_system.state_names
    _check_offsets(params, base.name, list(names))
    _check_noises(pending, built0.simulate_kwargs["noise"])
    # the first write, once everything was checked
    robust = base.robust is not None and controller is None
    obstacles = built0.workspace is not None and controller is None
    sheet.start(_columns(params, inputs, states, robust, obstacles), drop=stale)

    counts = {"failed": 0, "done": 0, "retried": 0}
    bar = _Progress(len(pending), progress)
    n_in, n_st = len(inputs), len(states)

    def write(rows):
        sheet.append([_cells(r, base.name, params, n_in, n_st, robust, obstacles) for r in rows])
        counts["done"] += len(rows)
        counts["failed"] += sum(r["status"] != "ok" for r in rows)
        bar.update(len(rows))

    def stopped(cause: str, attempts: int) -> SweepInfrastructureError:
        return SweepInfrastructureError(path, skipped + counts["done"], len(runs), cause, attempts)

    nworkers = workers or os.cpu_count() or 1
    tasks = _tasks(base, _groups(pending), _chunk_size(executor, chunk_size, len(pending), nworkers), fp, controller)
    try:
        if executor == "batch":
            _run_here(base, tasks, cache, write, retries, counts, stopped)
        else:
            data, designs, models = base.to_dict(), _ship(used.used), _noise_models(base, pending)
            for t in tasks:
                t["data"], t["designs"], t["noise_models"] = data, designs, models
            if executor == "processes":
                _run_processes(tasks, nworkers, write, retries, counts, stopped)
            else:
                _run_dask(tasks, scheduler, write, retries, counts, stopped)
    except KeyboardInterrupt as exc:
        if isinstance(exc, SweepInterrupted):
            raise
        raise SweepInterrupted(path, skipped + counts["done"], len(runs)) from None
    finally:
        bar.close()
    wall = time.perf_counter() - wall0
    return SweepResult(path, len(runs), skipped, counts["done"], counts["failed"], executor, wall,
                       counts["retried"], replaced)  # fmt: skip


def _check_offsets(params: Sequence[str], name: str, names: Sequence[str]) -> None:
    """Every swept ``x0_offset.<state>`` names a state of the base scenario's extended system."""
    for prm in params:
        if prm.startswith("x0_offset.") and prm.split(".", 1)[1] not in names:
            raise ValueError(f"grid parameter {prm!r}: {name} has no state {prm.split('.', 1)[1]!r}; "
                             f"states: {', '.join(names)}")  # fmt: skip


def _check_noises(pending: Sequence[tuple[str, dict]], base_noise) -> None:
    """A noise the runs cannot have is a bad grid (a ``ValueError``), not a column of failed rows."""
    noise_keys = ("noise", "noise_kind", "noise_magnitude", "noise_rate", "seed")
    seen_noise = set()
    for _, p in pending:
        spec = {k: p[k] for k in noise_keys if k in p}
        sk = json.dumps(_plain(spec), sort_keys=True, default=str)
        if sk in seen_noise:
            continue
        seen_noise.add(sk)
        if "x0_perturbation" in p and set(spec) == {"seed"}:
            continue
        try:
            _noise_for(spec, base_noise)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"grid parameters {sorted(spec)}: {exc}") from None


def _groups(pending: Sequence[tuple[str, dict]]) -> dict[str, tuple[dict, list]]:
    """The runs grouped by design (everything but the run-level parameters), in the grid's order in a group."""
    groups: dict[str, tuple[dict, list]] = {}
    for k, p in pending:
        design, _ = _split(p)
        gk = json.dumps(_plain(design), sort_keys=True, default=str)
        groups.setdefault(gk, (design, []))[1].append((k, p))
    return groups


def _chunk_size(executor: str, chunk_size: int | None, pending: int, nworkers: int) -> int:
    """Runs per task: 256 in this process, else sized to give each worker several tasks."""
    if executor == "batch":
        return chunk_size or 256
    return chunk_size or max(8, min(256, math.ceil(pending / (4 * nworkers))))


def _tasks(base, groups: Mapping[str, tuple[dict, list]], size: int, fp: str, controller=None) -> list[dict]:
    """The tasks of a sweep: one design and up to ``size`` of its runs each (data and designs added later);
    ``controller``: the factory of a controller of the user's own (pickled by reference for workers)."""
    return [
        {
            "name": base.name,
            "data": None,
            "source": base.source,
            "allow_import": bool(getattr(base, "allow_import", False)),
            "design": design,
            "runs": members[a : a + size],
            "cache_key": fp,
            "controller": controller,
        }  # fmt: skip
        for design, members in groups.values()
        for a in range(0, len(members), size)
    ]


def _noise_models(base, pending: Sequence[tuple[str, dict]]) -> tuple[type, ...]:
    """The classes of the registered noise kinds of a sweep that are not shipped ones, for the workers.

    A worker process registers them before it reads the scenario (unpickling a class imports its module).
    """
    from ..noise import SHIPPED_NOISE_KINDS, noise_class

    kinds = {base.noise["kind"]} if base.noise is not None else set()
    for _, p in pending:
        spec = p.get("noise")
        kinds |= {k for k in (p.get("noise_kind"), spec.get("kind") if isinstance(spec, Mapping) else None) if k}
    return tuple(noise_class(k) for k in sorted(kinds) if k not in SHIPPED_NOISE_KINDS and k != "none")
