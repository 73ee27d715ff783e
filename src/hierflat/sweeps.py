"""Robustness sweeps: thousands of scenario variations, one CSV row per run.

:func:`sweep` runs a grid (or a random sample) of variations of a
:class:`~hierflat.scenario.Scenario` — λ, gains, noise kind and magnitude,
seed, initial-state perturbation, architecture — and appends one row per run
to a CSV file as runs finish: the parameters, the status, the final and
maximum output error, bound (7) and whether it held, peak inputs and states,
and the wall time.  Every row carries a stable ``run_key`` (a hash of the
base scenario and the run's parameters), so an interrupted sweep resumes
where it stopped and re-running a finished sweep does no work.  A run that
fails (singular, diverged, or an exception such as an infeasible LMI while
designing) is recorded with its status and never stops the sweep.

Execution (``executor=``):

* ``"batch"`` — in this process: runs that share a design are integrated
  together by the compiled batch kernel
  (:func:`hierflat.engine.simulate_batch`), in parallel over runs;
* ``"processes"`` — local worker processes, each running batches;
* ``"dask"`` — a Dask cluster (``scheduler="tcp://host:8786"`` or a
  ``distributed.Client``), each task a batch;
* ``"auto"`` (default) — ``"dask"`` when a scheduler is given, else
  ``"batch"`` up to 2,000 pending runs and ``"processes"`` beyond.

Every executor runs the same batches through the same code, so a sweep gives
identical rows (the wall time aside) wherever it runs.

Grid parameters
---------------
``decay``
    λ of eq. (3) (positive numbers).
``K``
    ``"synthesize"``, a gain matrix or ``{"per_chain": [...], "scale": s}``.
``architecture``
    ``"two-level"`` or ``"three-level"`` (``two_level``/``three_level`` accepted).
``noise_kind``, ``noise_magnitude``, ``noise_rate``, ``seed``
    Measurement noise: ``"none"``, ``"constant"`` (a bias of
    ``noise_magnitude`` on every measured state), ``"uniform"`` (in
    ``[-a, a]``) or ``"gaussian"`` (std ``a``), sampled at ``noise_rate`` Hz
    (default: the base scenario's, else 100) with seed ``seed``.
``noise``
    A whole noise specification, as in a scenario file.
``x0_offset.<state>``
    Added to that component of the start state (e.g. ``x0_offset.z``).
``x0_perturbation``, ``x0_seed``
    A uniform random perturbation in ``[-a, a]`` of every plant state, drawn
    with ``x0_seed`` (default: ``seed``, else 0).
any other scenario field
    ``tracking_gains``, ``R``, ``region``, ``plan``, ``disturbance``, ... —
    passed to :meth:`Scenario.with_changes`.

Start-state perturbations are applied to the run, not to the plan: the plan
is the one the base scenario makes from its own ``x0`` (an initial-state
error, as in the paper's x(t0) versus x_e(t0)).

Columns of the file
-------------------
``run_key``, ``scenario``, one column per grid parameter (JSON for lists and
mappings), then ``status`` (``ok``, ``diverged``, ``singular``, ``error``),
``error_type`` and ``message`` (why a run failed, e.g. ``InfeasibleLMIError``
when Lemma 1 has no solution for that λ and K), ``architecture``,
``final_error`` and ``max_error`` (‖y − η‖ at the last and worst output
time), ``bound`` (eq. 7), ``bound_held`` (the run finished and its bounded
error stayed below the bound: ‖y − η‖ two-level, ‖y_d − η‖ three-level),
``max_tracking_error`` and ``final_tracking_error`` (three-level ‖y − y_d‖),
``t_stop``, ``peak_<input>`` (max |w_j| reaching the plant), ``peak_abs_<state>``
(max |x_i| of each plant state: attitude, velocities, ...),
``rhs_evaluations`` and ``wall_time`` (seconds; for runs integrated together,
the batch's time shared in proportion to their right-hand-side evaluations).
Errors and peaks are evaluated at the scenario's output times (``solver.t_eval``;
default 100 per unit time).

Failures that are not results
-----------------------------
A row says how a *run* ended.  A failure of the machinery around it is never
written as a row: a worker process that died (``BrokenProcessPool``, a lost
Dask worker: ``KilledWorker``, ``CancelledError``, ``CommClosedError``), an
``OSError`` of any kind (``PermissionError``, a full disk, ...), a
``MemoryError``, an ``EOFError`` or a pickling error, an exception raised from
inside the compiled-kernel cache (:data:`INFRASTRUCTURE_ERRORS` lists the type
names), and Ctrl-C (``KeyboardInterrupt``).  With worker processes or Dask, so
is any exception that escapes a task: a run's own failures are caught inside
the task and become its row, so what escapes is not a result.  The
affected runs are retried (``retries=2`` more attempts by default; a broken
process pool is replaced by a fresh one), and when a run still fails the sweep
stops with :class:`SweepInfrastructureError`: the rows that finished stay in
the file and running the same sweep again resumes.  A resume also re-runs rows
that older versions of hierflat wrote with such an error as their status.
Ctrl-C cancels the pending runs, terminates the worker processes at once and
raises :class:`SweepInterrupted` (``hierflat sweep`` exits with code 130);
workers also exit by themselves when the sweep's process dies.

The file
--------
Before anything is written, the file is read and checked: it must be empty or
a sweep file with the same parameter columns, its rows must come from the same
base scenario (their run keys are recomputed), and every row must be
complete.  A file that fails is left byte for byte as it was and the error says
why.  Malformed rows (a missing or extra cell, an unknown status, a run key
that does not match its parameters, a second row for one run) are reported
with their line numbers; ``repair=True`` (``--repair``) rewrites the file
without them, atomically (a new file renamed over the old one), and runs them
again.  Each batch of rows is appended with one ``write`` of complete lines,
so a crash leaves at most a torn last line; it is detected at resume, dropped
and its run done again.  The file is locked while a sweep writes it; a second
sweep on it fails with :class:`SweepLockedError`, naming the process that
holds it where the platform says (Linux).
"""

from __future__ import annotations

import argparse
import csv
import errno
import hashlib
import io
import itertools
import json
import math
import os
import stat
import sys
import time
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "sweep",
    "SweepResult",
    "SweepInterrupted",
    "SweepInfrastructureError",
    "SweepFileError",
    "SweepLockedError",
    "AccuracyCheck",
    "check_sample",
    "expand_grid",
    "run_key",
    "parse_grid",
    "MAX_RUNS",
    "SweepSchedulerError",
    "load_sweep",
    "plot_sweep",
    "add_sweep_arguments",
    "add_plot_arguments",
    "cli_sweep",
    "cli_plot",
]

_NOISE_KINDS = ("none", "constant", "uniform", "gaussian")
_RUN_LEVEL = ("noise", "noise_kind", "noise_magnitude", "noise_rate", "seed", "x0", "x0_perturbation", "x0_seed")
_NOT_IN_GRID = ("name", "description", "noise_on_compensator", "solver", "model", "design_model")
#: Pending runs up to which ``executor="auto"`` stays in this process.
AUTO_BATCH_LIMIT = 2000
#: Extra attempts of a run whose attempt failed for a reason outside it (see the module documentation).
DEFAULT_RETRIES = 2
#: Runs a sweep may have at most unless ``max_runs=`` (``--max-runs``) says otherwise: a larger grid is
#: refused before it is built (split it into several sweeps, or draw ``samples=`` runs from it).
MAX_RUNS = 1_000_000
#: Bytes read at most to find a file's first line (the header of a sweep file) before reading the rest.
_HEADER_LIMIT = 1 << 20


def _statuses() -> tuple[str, ...]:
    """Every status a row can have: the run statuses of :class:`~hierflat.simulation.Status`, then ``error``."""
    from .simulation import Status

    return (*(s.value for s in Status), "error")


# =========================================================================== results
@dataclass(frozen=True)
class SweepResult:
    """What :func:`sweep` did.

    Attributes
    ----------
    path : Path
        The CSV file (one row per run).
    runs : int
        Distinct runs in the sweep.
    skipped : int
        Runs already in the file when the sweep started (not run again).
    computed : int
        Runs computed by this call.
    failed : int
        Of those, runs whose status is not ``ok``.
    executor : str
        How they ran.
    wall_time : float
        Seconds this call took.
    retried : int
        Run attempts repeated by this call because an attempt failed for a
        reason outside the run (a dead worker, an ``OSError``, ...); the rows
        are those of the attempt that finished.
    replaced : int
        Rows found in the file that recorded such a failure as their status
        (written by an older hierflat) or were malformed and repaired
        (``repair=True``); they were removed and their runs done again.
    """

    path: Path
    runs: int
    skipped: int
    computed: int
    failed: int
    executor: str
    wall_time: float
    retried: int = 0
    replaced: int = 0

    def to_pandas(self):
        """The whole sweep file as a ``pandas.DataFrame``."""
        return load_sweep(self.path)

    def __str__(self) -> str:
        extra = f", {self.retried} run attempts repeated after infrastructure failures" if self.retried else ""
        extra += f", {self.replaced} earlier rows replaced" if self.replaced else ""
        return (
            f"sweep {self.path}: {self.runs} runs ({self.skipped} already done, {self.computed} computed, "
            f"{self.failed} not ok{extra}) with {self.executor} in {self.wall_time:.2f} s"
        )


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C (``KeyboardInterrupt``); the rows that finished are in the file.

    Pending runs were cancelled and worker processes terminated.  Running the
    same sweep again resumes where it stopped.

    Attributes
    ----------
    path : Path
        The sweep file.
    done : int
        Runs in the file (earlier calls and this one).
    runs : int
        Runs in the sweep.
    """

    def __init__(self, path: Path, done: int, runs: int):
        super().__init__(
            f"sweep interrupted: {done} of {runs} runs are in {path}; run the same sweep again to resume "
            f"(finished runs are kept and not run again)"
        )
        self.path = Path(path)
        self.done = done
        self.runs = runs

    def __str__(self) -> str:
        return str(self.args[0])

    def __reduce__(self):
        return (type(self), (self.path, self.done, self.runs))


class SweepInfrastructureError(RuntimeError):
    """A sweep stopped because runs kept failing for a reason outside them, after the retries.

    A dead worker process, an ``OSError`` (permissions, a full disk, ...), a
    ``MemoryError`` or a broken kernel cache is not a result of a run: it is
    not written as a row.  The rows that finished are in the file; fix the
    cause and run the same sweep again to resume.

    Attributes
    ----------
    path : Path
        The sweep file.
    done, runs : int
        Runs in the file, and in the sweep.
    cause : str
        The last failure, as ``"Type: message"``.
    """

    def __init__(self, path: Path, done: int, runs: int, cause: str, attempts: int):
        super().__init__(
            f"sweep stopped: a batch of runs failed {attempts} times for a reason outside the runs ({cause}); "
            f"{done} of {runs} runs are in {path} and no failed attempt was written as a row. Fix the cause "
            f"(permissions, free disk space or memory, the kernel cache folder) and run the same sweep again to "
            f"resume"
        )
        self.path = Path(path)
        self.done = done
        self.runs = runs
        self.cause = cause
        self.attempts = attempts

    def __reduce__(self):
        return (type(self), (self.path, self.done, self.runs, self.cause, self.attempts))


class SweepFileError(ValueError):
    """The output file cannot take this sweep's rows: not a sweep file, another sweep, or malformed rows.

    Nothing was written: the file is as it was.

    Attributes
    ----------
    path : Path
    lines : tuple of int
        The malformed lines (1-based, the header is line 1), if that is the problem.
    """

    def __init__(self, message: str, path: Path, lines: Sequence[int] = ()):
        super().__init__(message)
        self.path = Path(path)
        self.lines = tuple(lines)

    def __reduce__(self):
        return (type(self), (str(self), self.path, self.lines))


class SweepLockedError(RuntimeError):
    """Another sweep is writing the output file.

    Attributes
    ----------
    path : Path
    pid : int or None
        The process holding the file, where the platform says (Linux).
    """

    def __init__(self, path: Path, pid: int | None = None, command: str = ""):
        who = f" (process {pid}{': ' + command if command else ''})" if pid is not None else ""
        super().__init__(
            f"another sweep is writing {path}{who}; wait for it to finish or stop it, or write to another file "
            f"(out=... / -o)"
        )
        self.path = Path(path)
        self.pid = pid
        self.command = command

    def __reduce__(self):
        return (type(self), (self.path, self.pid, self.command))


class SweepSchedulerError(ConnectionError):
    """The Dask scheduler a sweep was given could not be reached (an ``OSError``).

    Raised before the sweep file is touched.  ``address`` is the scheduler's
    address; the message says how to check it.
    """

    def __init__(self, address: str, cause: str):
        self.address, self.cause = address, cause
        super().__init__(_scheduler_message(address, cause))

    def __str__(self) -> str:
        return _scheduler_message(self.address, self.cause)

    def __reduce__(self):
        return (type(self), (self.address, self.cause))


def _scheduler_message(address: str, cause: str) -> str:
    return (
        f"could not reach the Dask scheduler at {address} ({cause}); the sweep file was not touched. Check that "
        f"`dask scheduler` is running there and listening on that address and port (it prints 'Scheduler at: "
        f"tcp://HOST:PORT' when it starts), that a firewall lets you reach it, and that workers are attached "
        f"(`dask worker {address}`); or drop --scheduler / scheduler= to run on this machine"
    )


def _connect(address: str):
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


@dataclass(frozen=True)
class AccuracyCheck:
    """Sweep rows compared with a tight-tolerance reference solution (see :func:`check_sample`).

    Attributes
    ----------
    run_keys : tuple of str
        The rows checked.
    max_final_error_deviation, max_max_error_deviation : float
        Largest ``|row − reference|`` of the final and the maximum output error.
    status_agrees : bool
        Whether every checked row has the reference's status.
    tolerance : float
    passed : bool
    reference : str
        The reference method and tolerances.
    """

    run_keys: tuple[str, ...]
    max_final_error_deviation: float
    max_max_error_deviation: float
    status_agrees: bool
    tolerance: float
    passed: bool
    reference: str

    def __str__(self) -> str:
        return (
            f"accuracy check on {len(self.run_keys)} runs against {self.reference}: "
            f"max |final error - ref| = {self.max_final_error_deviation:.2e}, "
            f"max |max error - ref| = {self.max_max_error_deviation:.2e}, statuses agree: {self.status_agrees} "
            f"-> {'passed' if self.passed else 'FAILED'} (tolerance {self.tolerance:g})"
        )


# =========================================================================== the base scenario
def _resolve_base(base, scenario: str | None, allow_import: bool = False):
    from .scenario import BuiltScenario, Scenario, load_scenarios

    if isinstance(base, BuiltScenario):
        base = base.scenario
    if isinstance(base, Scenario):
        if scenario is not None and scenario != base.name:
            raise ValueError(f"scenario={scenario!r} was given with a Scenario named {base.name!r}; drop scenario=")
        return base
    if isinstance(base, (str, Path)) or hasattr(base, "__fspath__"):
        scen = load_scenarios(base, allow_import=True) if allow_import else load_scenarios(base)
        if scenario is None:
            if len(scen) != 1:
                raise ValueError(
                    f"{base} holds {len(scen)} scenarios ({', '.join(scen)}); say which to sweep with "
                    f"scenario='name' (--scenario NAME on the command line)"
                )
            return next(iter(scen.values()))
        if scenario not in scen:
            raise ValueError(f"no scenario {scenario!r} in {base}; scenarios: {', '.join(scen)}")
        return scen[scenario]
    raise TypeError(
        f"base must be a Scenario, a BuiltScenario, or a scenario file path/shipped name (with scenario=...), "
        f"got {type(base).__name__}"
    )


def _base_fingerprint(base) -> str:
    data = {"name": base.name, "scenario": base.to_dict()}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


# =========================================================================== grids
def _fail(param: str, msg: str) -> ValueError:
    return ValueError(f"grid parameter {param!r}: {msg}")


def _is_num(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _plain(v):
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (np.floating,)):
        return float(v)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _check_value(param: str, v, base):
    """Validate one grid value; returns it in plain form.  Design-level values are tried on ``base``."""
    v = _plain(v)
    if param == "decay":
        if not (_is_num(v) and math.isfinite(v) and v > 0):
            raise _fail(param, f"values must be positive numbers (λ of eq. 3), got {v!r}")
        return float(v)
    if param in ("noise_magnitude", "x0_perturbation"):
        if not (_is_num(v) and math.isfinite(v) and v >= 0):
            raise _fail(param, f"values must be numbers >= 0, got {v!r}")
        return float(v)
    if param == "noise_rate":
        if not (_is_num(v) and math.isfinite(v) and v > 0):
            raise _fail(param, f"values must be positive sample rates in Hz, got {v!r}")
        return float(v)
    if param in ("seed", "x0_seed"):
        if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0):
            raise _fail(param, f"values must be integers >= 0, got {v!r}")
        return int(v)
    if param == "noise_kind":
        if v not in _NOISE_KINDS:
            raise _fail(param, f"values must be one of {', '.join(_NOISE_KINDS)}, got {v!r}")
        return v
    if param.startswith("x0_offset."):
        if not (_is_num(v) and math.isfinite(v)):
            raise _fail(param, f"values must be finite numbers, got {v!r}")
        return float(v)
    if param == "architecture" and isinstance(v, str):
        v = v.replace("_", "-")
    # a scenario field: let the scenario layer validate it
    from .scenario import ScenarioError

    trial = {param: v}
    if param in ("tracking_gains", "xi_d0"):  # three-level fields: valid for the three-level runs of the grid
        trial["architecture"] = "three-level"
    try:
        base.with_changes(**_design_changes(trial))
    except ScenarioError as exc:
        # reject the value itself; a clash with another field may be resolved by another swept
        # parameter, and otherwise becomes the status of the runs concerned
        if param in exc.path.replace("[", ".").split("."):
            raise _fail(param, f"value {v!r} is not valid: {exc}") from None
    return v


def _check_param(param, base) -> None:
    from .scenario import _FIELDS

    if not isinstance(param, str) or not param:
        raise ValueError(f"grid keys must be parameter names (strings), got {param!r}")
    if param in _RUN_LEVEL or param.startswith("x0_offset."):
        return
    if param in _NOT_IN_GRID or param not in _FIELDS:
        import difflib

        known = ["decay", "K", "architecture", "noise_kind", "noise_magnitude", "noise_rate", "seed", "noise",
                 "x0_offset.<state>", "x0_perturbation", "x0_seed"]  # fmt: skip
        others = [f for f in _FIELDS if f not in known and f not in _NOT_IN_GRID]
        close = difflib.get_close_matches(param, known + others, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        why = "cannot be swept" if param in _NOT_IN_GRID else "is not a sweep parameter"
        raise ValueError(f"grid parameter {param!r} {why}; {hint}parameters: {', '.join(known + others)}")


def _distribution(param: str, spec: Mapping, rng, n: int):
    if len(spec) != 1:
        raise _fail(param, f"a distribution is one of {{'uniform': [lo, hi]}}, {{'loguniform': [lo, hi]}}, "
                           f"{{'randint': [lo, hi]}}, got {dict(spec)!r}")  # fmt: skip
    ((kind, lim),) = spec.items()
    if kind not in ("uniform", "loguniform", "randint") or not (isinstance(lim, (list, tuple)) and len(lim) == 2):
        raise _fail(param, f"unknown distribution {dict(spec)!r}; use uniform, loguniform or randint with [lo, hi]")
    lo, hi = lim
    if not (_is_num(lo) and _is_num(hi) and hi >= lo):
        raise _fail(param, f"distribution limits must be numbers with hi >= lo, got {lim!r}")
    if kind == "uniform":
        return [float(x) for x in rng.uniform(lo, hi, n)]
    if kind == "loguniform":
        if lo <= 0:
            raise _fail(param, f"loguniform needs lo > 0, got {lim!r}")
        return [float(x) for x in np.exp(rng.uniform(np.log(lo), np.log(hi), n))]
    return [int(x) for x in rng.integers(int(lo), int(hi) + 1, n)]


def _check_max_runs(max_runs) -> None:
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, (int, np.integer))
                                 or max_runs < 1):  # fmt: skip
        raise ValueError(f"max_runs must be a positive integer or None (no limit), got {max_runs!r}")


def _too_many(n: int, what: str, max_runs: int) -> ValueError:
    return ValueError(
        f"{what} has {n:,} runs, more than max_runs={max_runs:,} (hierflat refuses it before building it: "
        f"the runs alone would take memory and time beyond one sweep). Split the sweep into several smaller "
        f"ones (e.g. one per value of a parameter; they may append to the same file in turn, as rows already "
        f"in it are not run again), draw a random subset with samples=N (--samples N), or raise the limit "
        f"with max_runs= (--max-runs) if you mean it"
    )


def expand_grid(
    base,
    grid: Mapping[str, Any] | None = None,
    samples: int | None = None,
    *,
    seed: int = 0,
    max_runs: int | None = MAX_RUNS,
):
    """The runs of a sweep: ``[(run_key, params), ...]`` in a deterministic order, duplicates removed.

    Parameters
    ----------
    base : Scenario
    grid : mapping of parameter name to a list of values
        A full factorial grid (the product of the lists), or with ``samples``,
        the values to draw from: a list (uniform choice) or a distribution
        ``{"uniform": [lo, hi]}``, ``{"loguniform": [lo, hi]}``,
        ``{"randint": [lo, hi]}``.
    samples : int, optional
        Draw this many runs at random instead of the full grid.
    seed : int
        Seed of the random sample.
    max_runs : int or None
        Refuse a sweep of more runs than this (the product of the lists'
        lengths, or ``samples``) before building it; default
        :data:`MAX_RUNS`.  None: no limit.

    Raises
    ------
    ValueError
        A bad grid (the message names the parameter), or more runs than
        ``max_runs``.

    Examples
    --------
    >>> runs = expand_grid(base, {"decay": [1.0, 3.0], "noise_magnitude": [0.0, 0.1]})   # doctest: +SKIP
    >>> len(runs), runs[0][1]                                                            # doctest: +SKIP
    (4, {'decay': 1.0, 'noise_magnitude': 0.0})
    """
    grid = {} if grid is None else grid
    if not isinstance(grid, Mapping):
        raise TypeError(f"grid must be a mapping of parameter name to a list of values, got {type(grid).__name__}")
    params = list(grid)
    for p in params:
        _check_param(p, base)
    if ("noise" in grid) and any(k in grid for k in ("noise_kind", "noise_magnitude", "noise_rate")):
        raise ValueError("grid parameter 'noise' cannot be combined with noise_kind/noise_magnitude/noise_rate; "
                         "use one form")  # fmt: skip
    if "x0" in grid and ("x0_perturbation" in grid or any(p.startswith("x0_offset.") for p in grid)):
        raise ValueError("grid parameter 'x0' cannot be combined with x0_offset.* or x0_perturbation; use one form")
    _check_max_runs(max_runs)
    if samples is not None:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise ValueError(f"samples must be a positive integer (the number of random runs), got {samples!r}")
        if not grid:
            raise ValueError("samples needs a grid to draw from: give grid={'decay': {'uniform': [1, 5]}, ...}")
        if max_runs is not None and samples > max_runs:
            raise _too_many(int(samples), f"samples={samples:,}", int(max_runs))
    elif max_runs is not None:  # the grid's size, before a value is checked or a run is built
        sizes = {
            p: len(v) for p, v in grid.items() if not isinstance(v, (str, bytes, Mapping)) and hasattr(v, "__len__")
        }
        n = math.prod(sizes.values())
        if n > max_runs:
            axes = " x ".join(f"{p}: {k:,}" for p, k in sizes.items())
            raise _too_many(n, f"the grid ({axes})", int(max_runs))
    columns: dict[str, list] = {}
    rng = np.random.default_rng(seed)
    for p in params:
        vals = grid[p]
        if isinstance(vals, Mapping) and samples is not None:
            columns[p] = [_check_value(p, v, base) for v in _distribution(p, vals, rng, int(samples))]
            continue
        if isinstance(vals, Mapping):
            raise _fail(p, f"a distribution ({dict(vals)!r}) needs samples=N (random sampling); a full grid "
                           f"takes a list of values")  # fmt: skip
        if isinstance(vals, (str, bytes)) or not isinstance(vals, (list, tuple, np.ndarray, range)):
            raise _fail(p, f"expected a list of values, got {vals!r}; write {p}: [{vals!r}] for one value")
        if max_runs is not None and len(vals) > max_runs:  # e.g. range(10**12): never made a list
            raise _fail(p, f"{len(vals):,} values, more than max_runs={max_runs:,}; give fewer values, or "
                           f"raise max_runs= (--max-runs)")  # fmt: skip
        vals = list(vals)
        if not vals:
            raise _fail(p, "the list of values is empty; give at least one value")
        checked = []
        memo: dict[str, Any] = {}
        for v in vals:
            k = json.dumps(_plain(v), sort_keys=True, default=str)
            if k not in memo:
                memo[k] = _check_value(p, v, base)
            checked.append(memo[k])
        if samples is not None:
            idx = rng.integers(0, len(checked), int(samples))
            columns[p] = [checked[i] for i in idx]
        else:
            columns[p] = checked
    if samples is not None:
        combos = [tuple(columns[p][i] for p in params) for i in range(int(samples))]
    else:
        combos = list(itertools.product(*(columns[p] for p in params))) if params else [()]
    fp = _base_fingerprint(base)
    out, seen = [], set()
    for combo in combos:
        prm = dict(zip(params, combo))
        key = run_key(fp, prm)
        if key in seen:
            continue
        seen.add(key)
        out.append((key, prm))
    return out


def run_key(base_fingerprint: str, params: Mapping[str, Any]) -> str:
    """The stable key of a run: a hash of the base scenario's fingerprint and the run's parameters."""
    text = json.dumps({"base": base_fingerprint, "params": _plain(dict(params))}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _split(params: Mapping[str, Any]) -> tuple[dict, dict]:
    design, run = {}, {}
    for k, v in params.items():
        if k in _RUN_LEVEL or k.startswith("x0_offset."):
            run[k] = v
        else:
            design[k] = v
    return design, run


# =========================================================================== failures that are not results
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


# =========================================================================== running one batch
def _noise_for(run: Mapping[str, Any], base_noise):
    """The noise object of a run (None: no noise) from its parameters and the scenario's noise."""
    from .noise import ConstantBias, GaussianNoise, UniformNoise
    from .scenario import _as_data

    if "noise" in run:
        spec = run["noise"]
        if spec is None:
            return None
        kind = spec.get("kind")
        if kind == "constant":
            return ConstantBias(spec["value"])
        if kind == "uniform":
            return UniformNoise(spec["magnitude"], rate=float(spec.get("rate", 100.0)), seed=int(spec.get("seed", 0)))
        return GaussianNoise(spec["std"], rate=float(spec.get("rate", 100.0)), seed=int(spec.get("seed", 0)))
    keys = ("noise_kind", "noise_magnitude", "noise_rate", "seed")
    if not any(k in run for k in keys):
        return base_noise
    bspec = _as_data(base_noise) if base_noise is not None else {}
    kind = run.get("noise_kind", bspec.get("kind"))
    if kind is None:
        raise ValueError(
            "the base scenario has no noise and the grid gives no noise_kind; add noise_kind to the grid "
            "(none, constant, uniform, gaussian)"
        )
    if kind == "none":
        return None
    amp_key = {"constant": "value", "uniform": "magnitude", "gaussian": "std"}[kind]
    if "noise_magnitude" in run:
        amp = run["noise_magnitude"]
    elif bspec.get("kind") == kind:
        amp = bspec[amp_key]
    else:
        raise ValueError(f"noise_kind {kind!r} needs a magnitude: add noise_magnitude to the grid")
    rate = float(run.get("noise_rate", bspec.get("rate", 100.0)))
    seed = int(run.get("seed", bspec.get("seed", 0)))
    if kind == "constant":
        return ConstantBias(amp)
    if kind == "uniform":
        return UniformNoise(amp, rate=rate, seed=seed)
    return GaussianNoise(amp, rate=rate, seed=seed)


def _x0_for(run: Mapping[str, Any], built, names: Sequence[str] | None = None) -> np.ndarray:
    """The start state of a run: the scenario's x0 with the run's offsets and perturbation."""
    x0 = np.array(built.x0, dtype=float)
    names = list(built.linearization.extended_system.state_names) if names is None else list(names)
    if "x0" in run:
        v = np.asarray(run["x0"], dtype=float).ravel()
        if v.size != x0.size:
            raise ValueError(f"grid parameter 'x0': has {v.size} components, expected {x0.size} ({names})")
        return v
    for k, v in run.items():
        if k.startswith("x0_offset."):
            nm = k.split(".", 1)[1]
            if nm not in names:
                raise ValueError(f"grid parameter {k!r}: no state {nm!r}; states: {names}")
            x0[names.index(nm)] += float(v)
    a = float(run.get("x0_perturbation", 0.0))
    if a > 0:
        rng = np.random.default_rng(int(run.get("x0_seed", run.get("seed", 0))))
        n0 = built.plant.n
        x0[:n0] += rng.uniform(-a, a, n0)
    return x0


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return v
    return json.dumps(_plain(v), sort_keys=True)


def _fmt_param(v) -> str:
    """A parameter value as a CSV cell: JSON, except a word that JSON would not read back as itself."""
    v = _plain(v)
    if isinstance(v, str) and not any(c in v for c in "\r\n"):  # a line break would split the row
        try:
            json.loads(v)
        except ValueError:
            return v
    return json.dumps(v, sort_keys=True)


def _parse_param(cell: str):
    try:
        return json.loads(cell)
    except ValueError:
        return cell


def _read_rows(path) -> list[dict]:
    """The complete rows of a sweep file as dicts, parameters parsed back (``row["params"]``)."""
    sc, _ = _read_text(path)
    header = sc.header
    params = header[2 : header.index("status")]
    out = []
    for _, cells in sc.rows:
        row = dict(zip(header, cells))
        row["params"] = {k: _parse_param(row[k]) for k in params}
        out.append(row)
    return out


def _design_changes(design: Mapping[str, Any]) -> dict:
    """The scenario changes of a design; a two-level design drops the three-level-only fields."""
    changes = dict(design)
    if changes.get("architecture") == "two-level":
        changes.setdefault("tracking_gains", None)
        changes.setdefault("xi_d0", None)
        if changes["tracking_gains"] is not None and "tracking_gains" in design:
            changes["tracking_gains"] = None  # swept for the three-level runs; not used by two-level ones
    return changes


def _error_row(key, params, exc: BaseException, wall: float) -> dict:
    cause = exc.__cause__ if exc.__cause__ is not None else exc
    return {
        "run_key": key,
        "params": params,
        "status": "error",
        "error_type": type(cause).__name__,
        "message": f"{type(exc).__name__}: {exc}".replace("\r", " ").replace("\n", " "),
        "wall_time": wall,
    }


def _result_row(key, params, *, status, message, arch, final, mx, bound, held, max_trk, fin_trk, t_stop,
                peaks_w, peaks_x, nfev, wall) -> dict:  # fmt: skip
    return {
        "run_key": key,
        "params": params,
        "status": status,
        "error_type": "",
        "message": message.replace("\r", " ").replace("\n", " "),
        "architecture": arch,
        "final_error": final,
        "max_error": mx,
        "bound": bound,
        "bound_held": bool(held) and status == "ok",
        "max_tracking_error": max_trk,
        "final_tracking_error": fin_trk,
        "t_stop": t_stop,
        "peak_inputs": [float(v) for v in peaks_w],
        "peak_states": [float(v) for v in peaks_x],
        "rhs_evaluations": int(nfev),
        "wall_time": wall,
    }


def _run_group(scenario, design: Mapping, runs: Sequence[tuple[str, dict]], cache: dict, threads: int | None,
               on_rows=None) -> list[dict]:  # fmt: skip
    """Build one design and run its runs (compiled batch when possible); one row dict per run."""
    from .engine import RunSpec, simulate_batch, unsupported_reason
    from .simulation import Status

    rows: list[dict] = []
    t0 = time.perf_counter()
    try:
        sc = scenario.with_changes(**_design_changes(design)) if design else scenario
        built = sc.build(cache)
    except Exception as exc:  # a design failure is this group's status, never the sweep's end
        if _is_infrastructure(exc):
            raise _InfraFailure(_describe(exc)) from exc
        wall = (time.perf_counter() - t0) / max(len(runs), 1)
        rows = [_error_row(k, p, exc, wall) for k, p in runs]
        if on_rows is not None:
            on_rows(rows)
        return rows
    kw = built.simulate_kwargs
    n_plant = built.plant.n
    names = built.linearization.extended_system.state_names
    prepared = []
    for k, p in runs:
        t1 = time.perf_counter()
        try:
            _, run = _split(p)
            prepared.append((k, p, _x0_for(run, built, names), _noise_for(run, kw["noise"])))
        except Exception as exc:
            if _is_infrastructure(exc):
                raise _InfraFailure(_describe(exc)) from exc
            rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
    ctl = built.controller
    compiled = kw["method"] in ("auto", "compiled")
    compiled = compiled and unsupported_reason(ctl, kw["disturbance"], built.t_span[1]) is None
    if compiled and prepared:
        specs = [RunSpec(ctl, x0, noise=nz, disturbance=kw["disturbance"]) for _, _, x0, nz in prepared]
        t1 = time.perf_counter()
        try:
            res = simulate_batch(
                built.plant,
                specs,
                built.t_span,
                t_eval=kw["t_eval"],
                rtol=kw["rtol"],
                atol=kw["atol"],
                noise_on_compensator=kw["noise_on_compensator"],
                divergence_limit=kw["divergence_limit"],
                max_step=kw["max_step"],
                threads=threads,
            )
        except Exception as exc:  # e.g. a bad noise value in one run: run them one by one to find it
            if _is_infrastructure(exc):
                raise _InfraFailure(_describe(exc)) from exc
            compiled = False
        else:
            wall = time.perf_counter() - t1
            share = res.rhs_evaluations / max(int(res.rhs_evaluations.sum()), 1)
            for i, (k, p, _, _) in enumerate(prepared):
                rows.append(_result_row(
                    k, p, status=res.status[i].value, message=res.message[i], arch=res.architecture[i],
                    final=res.final_output_error[i], mx=res.max_output_error[i], bound=res.bound[i],
                    held=res.bound_held[i], max_trk=res.max_tracking_error[i], fin_trk=res.final_tracking_error[i],
                    t_stop=res.t_stop[i], peaks_w=res.peak_inputs[i], peaks_x=res.peak_states[i, :n_plant],
                    nfev=res.rhs_evaluations[i], wall=wall * share[i],
                ))  # fmt: skip
    if not compiled:
        from .errors import SingularityError

        for k, p, x0, nz in prepared:
            t1 = time.perf_counter()
            try:
                r = built.run(x0=x0, noise=nz)
            except SingularityError as exc:
                rows.append({**_error_row(k, p, exc, time.perf_counter() - t1), "status": "singular"})
                continue
            except Exception as exc:
                if _is_infrastructure(exc):
                    raise _InfraFailure(_describe(exc)) from exc
                rows.append(_error_row(k, p, exc, time.perf_counter() - t1))
                continue
            three = r.tracking_error is not None
            rows.append(_result_row(
                k, p, status=r.status.value, message=r.message, arch=r.architecture, final=r.final_output_error,
                mx=r.max_output_error, bound=r.bound, held=r.bound_held and r.status is Status.OK,
                max_trk=r.max_tracking_error if three else math.nan,
                fin_trk=float(r.tracking_error[-1]) if three and r.tracking_error.size else math.nan,
                t_stop=r.t_stop,
                peaks_w=np.nanmax(np.abs(r.w), axis=0) if r.w.shape[0] else np.full(r.w.shape[1], math.nan),
                peaks_x=np.max(np.abs(r.x[:, :n_plant]), axis=0) if r.x.shape[0] else np.full(n_plant, math.nan),
                nfev=r.rhs_evaluations, wall=time.perf_counter() - t1,
            ))  # fmt: skip
    if on_rows is not None:
        on_rows(rows)
    return rows


#: Design cache of a worker process (processes and Dask executors): linearizations and simulation
#: functions are deterministic functions of their keys, so the cache never changes results.
_WORKER_CACHE: dict = {}


def _run_task(task: Mapping[str, Any]) -> list[dict]:
    """A worker's unit of work: one design, a chunk of its runs (processes and Dask executors).

    Raises (instead of returning rows) when the attempt failed for a reason outside the runs.
    """
    from .scenario import Scenario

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
    return _run_group(sc, task["design"], task["runs"], cache, threads=1)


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


# =========================================================================== the CSV file
_KEY_CHARS = frozenset("0123456789abcdef")
#: Malformed lines listed in an error message (the count is always given).
_LIST_LINES = 12


@dataclass(frozen=True)
class _Scan:
    """What a sweep file holds, checked line by line (nothing is changed by reading it).

    ``rows``: (line number, cells) of the well-formed rows, first occurrence of each run key;
    ``bad``: (line number, why) of the malformed ones; ``torn``: the file ends in a line without its
    newline (a write cut off by a crash), which is not a row; ``size``: bytes up to the torn line.
    """

    header: list[str] | None
    rows: tuple[tuple[int, list[str]], ...]
    bad: tuple[tuple[int, str], ...]
    torn: bool
    size: int


def _not_sweep(path: Path, why: str) -> SweepFileError:
    return SweepFileError(
        f"{path} is not a sweep file ({why}); hierflat left it unchanged. Write the sweep to another file "
        f"(out=... / -o) or move that file away",
        path,
    )


def _check_regular(path: Path, st: os.stat_result | None = None) -> None:
    """Refuse a path that exists and is not a regular file (a device such as /dev/zero, a FIFO, a socket).

    Such a "file" may yield bytes forever or block: it is refused before a byte is read.
    """
    if st is None:
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(21, "is a folder, not a file: give the sweep's CSV file", str(path))
    if not stat.S_ISREG(st.st_mode):
        kind = ("a character device" if stat.S_ISCHR(st.st_mode) else "a block device" if stat.S_ISBLK(st.st_mode)
                else "a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "not a regular file")  # fmt: skip
        raise SweepFileError(
            f"{path} is {kind}, not a regular file; a sweep file must be a regular CSV file. hierflat read "
            f"nothing from it; give a file path (out=... / -o), e.g. -o sweep.csv",
            path,
        )


def _read_header(path: Path, read) -> bytes:
    """Up to :data:`_HEADER_LIMIT` bytes through ``read(n)``: the first line, checked to be a sweep header.

    Returns the bytes read (to be completed by the caller); a first line longer than the limit, or one
    that is not the header of a sweep file, is a :class:`SweepFileError` without reading further.
    """
    head = b""
    while len(head) < _HEADER_LIMIT:
        b = read(_HEADER_LIMIT - len(head))
        if not b:
            return head  # the whole file: short enough to check in full
        head += b
        if b"\n" in b:
            break
    nl = head.find(b"\n")
    if nl < 0:
        raise _not_sweep(path, f"its first line is longer than {_HEADER_LIMIT:,} bytes: not a sweep header")
    _scan(path, head[: nl + 1])  # the header alone: raises for a file that is not a sweep file
    return head


def _scan(path: Path, raw: bytes, params: Sequence[str] | None = None, fingerprint: str | None = None) -> _Scan:
    """Check a sweep file's bytes: header, then every row (cells, run key, status, duplicates).

    With ``params``, the header must have those parameter columns; with ``fingerprint`` (of the base
    scenario), every row's run key must be the key of its parameters.
    """
    if not raw:
        return _Scan(None, (), (), False, 0)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _not_sweep(path, f"not UTF-8 text: byte {exc.start} is {raw[exc.start : exc.start + 1]!r}") from None
    lines = text.split("\n")
    tail = lines.pop()  # "" when the file ends with a newline
    torn = bool(tail)
    size = len(raw) - len(tail.encode("utf-8"))
    if not lines:  # one line without its newline: a header cut off by a crash, or not a sweep file
        if "run_key,scenario".startswith(tail) or tail.startswith("run_key,scenario,"):
            return _Scan(None, (), (), True, 0)
        raise _not_sweep(path, f"its only line is {tail[:60]!r}")
    if "\0" in text:
        raise _not_sweep(path, "it holds NUL bytes (a binary file)")
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]  # a file saved with CRLF line ends
    try:
        header = next(csv.reader([lines[0]]))
    except csv.Error as exc:
        raise _not_sweep(path, f"line 1 is not CSV: {exc}") from None
    if len(header) < 3 or header[:2] != ["run_key", "scenario"] or "status" not in header:
        raise _not_sweep(path, f"its first line is {lines[0][:80]!r}, not the header of a sweep file")
    got = header[2 : header.index("status")]
    if params is not None and got != list(params):
        raise SweepFileError(
            f"{path} holds another sweep (parameters {got}, this one sweeps {list(params)}); hierflat left it "
            f"unchanged. Write to another file (out=... / -o) or delete it",
            path,
        )
    statuses = set(_statuses())
    i_status = header.index("status")
    rows: list[tuple[int, list[str]]] = []
    bad: list[tuple[int, str]] = []
    first: dict[str, int] = {}
    foreign = 0
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue  # a blank line is no row (and no duplicate)
        try:
            cells = next(csv.reader([line]))
        except csv.Error as exc:
            bad.append((n, f"not CSV ({exc})"))
            continue
        if len(cells) != len(header):
            more = "extra" if len(cells) > len(header) else "missing"
            bad.append((n, f"{len(cells)} cells instead of {len(header)} ({more} cells)"))
            continue
        key = cells[0]
        if len(key) != 16 or not set(key) <= _KEY_CHARS:
            bad.append((n, f"{key[:20]!r} is not a run key"))
            continue
        if cells[i_status] not in statuses:
            bad.append((n, f"unknown status {cells[i_status][:30]!r}"))
            continue
        if fingerprint is not None:
            prm = {k: _parse_param(c) for k, c in zip(got, cells[2:i_status])}
            if run_key(fingerprint, prm) != key:
                foreign += 1
                bad.append((n, "its run key is not the key of its parameters in this sweep (the row was edited, "
                               "or comes from another base scenario)"))  # fmt: skip
                continue
        if key in first:
            bad.append((n, f"a second row for run {key} (first on line {first[key]})"))
            continue
        first[key] = n
        rows.append((n, cells))
    if fingerprint is not None and foreign and not rows:
        raise SweepFileError(
            f"{path} holds a sweep of another base scenario: none of its {foreign} run keys matches this "
            f"scenario with its parameters (the scenario or its file changed since). hierflat left it unchanged; "
            f"write to another file (out=... / -o) or delete it",
            path,
        )
    return _Scan(header, tuple(rows), tuple(bad), torn, size)


def _bad_lines_text(path: Path, bad: Sequence[tuple[int, str]]) -> str:
    shown = "; ".join(f"line {n}: {why}" for n, why in bad[:_LIST_LINES])
    more = f"; and {len(bad) - _LIST_LINES} more" if len(bad) > _LIST_LINES else ""
    return f"{path} has {len(bad)} malformed row{'s' if len(bad) != 1 else ''} ({shown}{more})"


def _holder_of_lock(fd: int) -> tuple[int | None, str]:
    """The process holding the flock of the file open on ``fd``, and its command line (Linux; else None)."""
    try:
        st = os.fstat(fd)
        ident = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
        with open("/proc/locks", encoding="ascii", errors="replace") as fh:
            for line in fh:
                parts = line.split()
                if "FLOCK" in parts and "->" not in parts and ident in parts:
                    pid = int(parts[parts.index(ident) - 1])
                    try:
                        with open(f"/proc/{pid}/cmdline", "rb") as c:
                            cmd = c.read().replace(b"\0", b" ").decode(errors="replace").strip()
                    except OSError:
                        cmd = ""
                    return pid, cmd[:200]
    except (OSError, ValueError, AttributeError):
        pass
    return None, ""


class _Sheet:
    """The sweep file, held under an exclusive lock while a sweep reads and appends to it.

    :meth:`open` takes the lock without changing a byte; :meth:`scan` reads and checks the file;
    :meth:`start` is the first write (after every check passed): it drops a torn last line, rewrites the
    file without the rows to replace (atomically) and writes the header of a new file; :meth:`append`
    writes complete lines with one ``write`` per batch.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None
        self._created = False
        self.scanned: _Scan | None = None

    # ------------------------------------------------------------------ lock
    def open(self) -> None:
        _check_regular(self.path)  # before opening: /dev/zero or a FIFO is never read (nor blocked on)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(5):  # the file may be replaced (repaired) by the sweep holding it between open and lock
            flags = os.O_RDWR | os.O_APPEND | getattr(os, "O_CLOEXEC", 0)
            try:
                fd = os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o666)
                created = True
            except FileExistsError:
                _check_regular(self.path)
                fd = os.open(self.path, flags | getattr(os, "O_NONBLOCK", 0))
                created = False
                try:
                    _check_regular(self.path, os.fstat(fd))  # replaced between the check and the open
                    if hasattr(os, "set_blocking"):
                        os.set_blocking(fd, True)
                except BaseException:
                    os.close(fd)
                    raise
            if not self._lock(fd):
                pid, cmd = _holder_of_lock(fd)
                os.close(fd)
                raise SweepLockedError(self.path, pid, cmd)
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                self._fd, self._created = fd, created
                return
            os.close(fd)
        raise SweepLockedError(self.path)  # pragma: no cover - replaced five times in a row: someone writes it

    @staticmethod
    def _lock(fd: int) -> bool:
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no lock
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        except OSError as exc:  # pragma: no cover - a file system without locks: go on unlocked
            import errno

            if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                return True
            raise
        return True

    # ------------------------------------------------------------------ read
    def read(self) -> bytes:
        """The file's bytes; the first line is read (at most :data:`_HEADER_LIMIT` bytes) and checked first."""
        assert self._fd is not None
        os.lseek(self._fd, 0, os.SEEK_SET)
        fd = self._fd
        chunks = [_read_header(self.path, lambda n: os.read(fd, n))]
        while True:
            b = os.read(self._fd, 1 << 20)
            if not b:
                return b"".join(chunks)
            chunks.append(b)

    def scan(self, params: Sequence[str], fingerprint: str, repair: bool = False) -> _Scan:
        """Check the file (nothing written); malformed rows are an error unless ``repair``."""
        sc = _scan(self.path, self.read(), params, fingerprint)
        if sc.bad and not repair:
            lines = [n for n, _ in sc.bad]
            raise SweepFileError(
                f"{_bad_lines_text(self.path, sc.bad)}; hierflat left the file unchanged and did not resume, "
                f"since their runs would be run again and appended. Delete those lines (their runs are then done "
                f"again), or resume with repair=True (hierflat sweep --repair), which rewrites the file without "
                f"them (atomically) and runs them again",
                self.path,
                lines,
            )
        self.scanned = sc
        return sc

    # ------------------------------------------------------------------ write
    def start(self, columns: list[str], drop: set[int] = frozenset()) -> None:
        """The first write: check the header, then drop a torn line / rewrite without lines ``drop``."""
        assert self._fd is not None and self.scanned is not None
        sc = self.scanned
        if sc.header is not None and sc.header != columns:
            raise SweepFileError(
                f"{self.path} holds a sweep with other columns ({len(sc.header)}) than this one ({len(columns)}: "
                f"the model's inputs and states differ); hierflat left it unchanged. Write to another file "
                f"(out=... / -o) or delete it",
                self.path,
            )
        drop = set(drop) | {n for n, _ in sc.bad}
        if drop:
            self._rewrite(drop, sc.size)
        elif sc.torn:  # a write cut off by a crash: drop the partial line, keep every complete byte
            os.ftruncate(self._fd, sc.size)
        if sc.header is None:
            self._write(self._text([columns]))

    def _rewrite(self, drop: set[int], size: int) -> None:
        """Replace the file by a copy without lines ``drop`` (1-based), atomically, keeping the lock."""
        assert self._fd is not None
        raw = self.read()[:size]
        kept = [ln for n, ln in enumerate(raw.split(b"\n")[:-1], start=1) if n not in drop]
        data = b"".join(ln + b"\n" for ln in kept)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.repair")
        flags = os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        fd = os.open(tmp, flags, 0o600)
        try:
            self._lock(fd)  # locked before it takes the file's name: no other sweep can take it
            if hasattr(os, "fchmod"):  # the file keeps its permissions
                os.fchmod(fd, os.fstat(self._fd).st_mode & 0o7777)
            self._write(data, fd)
            os.fsync(fd)
            os.replace(tmp, self.path)
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        os.close(self._fd)
        self._fd = fd

    @staticmethod
    def _text(cells: Sequence[Sequence[str]]) -> bytes:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        for c in cells:
            w.writerow(c)
        return buf.getvalue().encode("utf-8")

    def _write(self, data: bytes, fd: int | None = None) -> None:
        fd = self._fd if fd is None else fd
        view = memoryview(data)
        while view:  # one write() for the whole batch; a short write (a full disk) continues, then raises
            n = os.write(fd, view)
            view = view[n:]

    def append(self, cells: list[list[str]]) -> None:
        """Append complete rows: one ``write`` of whole lines (a crash leaves at most a torn last line)."""
        if cells:
            self._write(self._text(cells))

    def close(self) -> None:
        if self._fd is not None:
            try:
                empty = os.fstat(self._fd).st_size == 0
            finally:
                os.close(self._fd)
                self._fd = None
            if self._created and empty:  # nothing was written: leave no file behind
                self.path.unlink(missing_ok=True)


def _read_text(path) -> tuple[_Scan, str]:
    """A sweep file's checked content (for reading it): malformed rows are an error naming their lines."""
    path = Path(path)
    _check_regular(path)
    with open(path, "rb") as fh:
        head = _read_header(path, fh.read)
        raw = head + fh.read()
    sc = _scan(path, raw)
    if sc.header is None:
        raise SweepFileError(f"{path} holds no runs yet (it is empty); run the sweep first", path)
    if sc.bad:
        raise SweepFileError(
            f"{_bad_lines_text(path, sc.bad)}. Delete those lines, or run the sweep again with repair=True "
            f"(hierflat sweep --repair) to rewrite the file without them and run them again",
            path,
            [n for n, _ in sc.bad],
        )
    lines = raw[: sc.size].decode("utf-8").split("\n")
    keep = {1} | {n for n, _ in sc.rows}
    return sc, "".join(ln + "\n" for n, ln in enumerate(lines[:-1], start=1) if n in keep)


_RESULT_COLUMNS = ("status", "error_type", "message", "architecture", "final_error", "max_error", "bound",
                   "bound_held", "max_tracking_error", "final_tracking_error", "t_stop")  # fmt: skip


def _result_columns(params: Sequence[str]) -> list[str]:
    # a swept architecture is already a parameter column
    return [c for c in _RESULT_COLUMNS if c not in params]


def _columns(params: list[str], input_names, state_names) -> list[str]:
    cols = ["run_key", "scenario", *params, *_result_columns(params)]
    cols += [f"peak_{nm}" for nm in input_names]
    cols += [f"peak_abs_{nm}" for nm in state_names]
    cols += ["rhs_evaluations", "wall_time"]
    return cols


def _cells(row: dict, scen_name: str, params: list[str], n_in: int, n_st: int) -> list[str]:
    p = row["params"]
    out = [row["run_key"], scen_name, *[_fmt_param(p.get(k)) for k in params]]
    failed = "architecture" not in row  # the run failed before it could run
    vals = {"status": row["status"], "error_type": row["error_type"], "message": row["message"]}
    if not failed:
        vals.update(
            architecture=row["architecture"], final_error=_fmt(row["final_error"]), max_error=_fmt(row["max_error"]),
            bound=_fmt(row["bound"]), bound_held=_fmt(row["bound_held"]),
            max_tracking_error=_fmt(row["max_tracking_error"]),
            final_tracking_error=_fmt(row["final_tracking_error"]), t_stop=_fmt(row["t_stop"]),
        )  # fmt: skip
    out += [vals.get(c, "") for c in _result_columns(params)]
    out += [""] * (n_in + n_st) if failed else [_fmt(v) for v in (*row["peak_inputs"], *row["peak_states"])]
    out += ["" if failed else _fmt(row["rhs_evaluations"]), _fmt(row["wall_time"])]
    return out


def load_sweep(path):
    """A sweep file as a ``pandas.DataFrame`` (one row per run).

    The file is checked first: a malformed row (a missing or extra cell, an
    unknown status, a second row for one run) raises :class:`SweepFileError`
    naming its line; a torn last line (a write cut off by a crash) is not a
    row and is left out.

    Examples
    --------
    >>> df = load_sweep("sweep.csv")                           # doctest: +SKIP
    >>> df.groupby("decay")["max_error"].max()                 # doctest: +SKIP
    """
    import pandas as pd

    _, text = _read_text(path)
    return pd.read_csv(io.StringIO(text), keep_default_na=True)


# =========================================================================== progress
class _Progress:
    """A plain-text progress line on stderr: done/total, rate and ETA."""

    def __init__(self, total: int, enabled: bool, label: str = "sweep", stream=None):
        self.total = total
        self.done = 0
        self.enabled = enabled and total > 0
        self.stream = stream if stream is not None else sys.stderr
        self.label = label
        self.t0 = time.perf_counter()
        self._last = 0.0

    def _tty(self) -> bool:
        return bool(getattr(self.stream, "isatty", lambda: False)())

    def update(self, k: int) -> None:
        self.done += k
        if not self.enabled:
            return
        now = time.perf_counter()
        tty = self._tty()
        if now - self._last < (0.2 if tty else 5.0) and self.done < self.total:
            return
        self._last = now
        el = max(now - self.t0, 1e-9)
        rate = self.done / el
        eta = (self.total - self.done) / rate if rate > 0 else math.inf
        pct = 100.0 * self.done / self.total
        line = f"{self.label}: {self.done}/{self.total} runs ({pct:5.1f}%) {rate:8.1f} runs/s, ETA {eta:6.1f} s"
        # on a terminal the line is rewritten in place; in a log, one line every few seconds
        self.stream.write(f"\r{line} " if tty else f"{line}\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            end = f"{self.label}: {self.done}/{self.total} runs in {time.perf_counter() - self.t0:.2f} s"
            self.stream.write(f"\r{end}{' ' * 30}\n" if self._tty() else f"{end}\n")
            self.stream.flush()


# =========================================================================== sweep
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

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        A bad grid (the message names the parameter), or more runs than
        ``max_runs``.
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
    _check_max_runs(max_runs)
    base = _resolve_base(base, scenario, allow_import=allow_import)
    runs = expand_grid(base, grid, samples, seed=seed, max_runs=max_runs)
    params = list(grid or {})
    path = Path(out)
    _check_regular(path)  # before connecting anywhere: a device or FIFO is refused first

    own_client = None
    if scheduler is not None and isinstance(scheduler, (str, os.PathLike)):
        own_client = scheduler = _connect(str(scheduler))  # an unreachable scheduler: the file untouched
    try:
        sheet = _Sheet(path)
        sheet.open()
        try:
            return _sweep_locked(base, runs, params, sheet, executor, scheduler, workers, progress, chunk_size,
                                 cache, wall0, retries, repair)  # fmt: skip
        finally:
            sheet.close()
    finally:
        if own_client is not None:
            own_client.close()


def _sweep_locked(base, runs, params, sheet, executor, scheduler, workers, progress, chunk_size, cache, wall0,
                  retries, repair):  # fmt: skip
    """The body of :func:`sweep`, with the file locked."""
    path = sheet.path
    fp = _base_fingerprint(base)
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
    names = list(built0.linearization.extended_system.state_names)
    for prm in params:
        if prm.startswith("x0_offset.") and prm.split(".", 1)[1] not in names:
            raise ValueError(f"grid parameter {prm!r}: {base.name} has no state {prm.split('.', 1)[1]!r}; "
                             f"states: {', '.join(names)}")  # fmt: skip
    noise_keys = ("noise", "noise_kind", "noise_magnitude", "noise_rate", "seed")
    seen_noise = set()
    for _, p in pending:  # a noise the runs cannot have is a bad grid, not a column of failed rows
        spec = {k: p[k] for k in noise_keys if k in p}
        sk = json.dumps(_plain(spec), sort_keys=True, default=str)
        if sk in seen_noise:
            continue
        seen_noise.add(sk)
        if "x0_perturbation" in p and set(spec) == {"seed"}:
            continue
        try:
            _noise_for(spec, built0.simulate_kwargs["noise"])
        except (ValueError, TypeError) as exc:
            raise ValueError(f"grid parameters {sorted(spec)}: {exc}") from None
    # the first write, once everything was checked
    sheet.start(_columns(params, inputs, states), drop=stale)

    # group by design (everything but the run-level parameters), keep the grid's order within a group
    groups: dict[str, tuple[dict, list]] = {}
    for k, p in pending:
        design, _ = _split(p)
        gk = json.dumps(_plain(design), sort_keys=True, default=str)
        groups.setdefault(gk, (design, []))[1].append((k, p))

    counts = {"failed": 0, "done": 0, "retried": 0}
    bar = _Progress(len(pending), progress)
    n_in, n_st = len(inputs), len(states)

    def write(rows):
        sheet.append([_cells(r, base.name, params, n_in, n_st) for r in rows])
        counts["done"] += len(rows)
        counts["failed"] += sum(r["status"] != "ok" for r in rows)
        bar.update(len(rows))

    def stopped(cause: str, attempts: int) -> SweepInfrastructureError:
        return SweepInfrastructureError(path, skipped + counts["done"], len(runs), cause, attempts)

    nworkers = workers or os.cpu_count() or 1
    if executor == "batch":
        size = chunk_size or 256
    else:
        size = chunk_size or max(8, min(256, math.ceil(len(pending) / (4 * nworkers))))
    tasks = [
        {
            "name": base.name,
            "data": None,
            "source": base.source,
            "allow_import": bool(getattr(base, "allow_import", False)),
            "design": design,
            "runs": members[a : a + size],
            "cache_key": fp,
        }  # fmt: skip
        for design, members in groups.values()
        for a in range(0, len(members), size)
    ]
    try:
        if executor == "batch":
            _run_here(base, tasks, cache, write, retries, counts, stopped)
        else:
            data, designs = base.to_dict(), _ship(used.used)
            for t in tasks:
                t["data"], t["designs"] = data, designs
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


def _run_here(base, tasks, cache, write, retries: int, counts: dict, stopped) -> None:
    """The batch executor: each task in this process, retried when an attempt fails outside its runs."""
    for t in tasks:
        attempt = 1
        while True:
            try:
                _run_group(base, t["design"], t["runs"], cache, threads=None, on_rows=write)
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


def _submit(pool, live: dict, tasks, i: int) -> None:
    with _spawn_blocked():  # a worker started now never sees the terminal's Ctrl-C: this process stops it
        live[pool.submit(_run_task, tasks[i])] = i


def _run_processes(tasks, nworkers: int, write, retries: int, counts: dict, stopped) -> None:
    """Local worker processes; a pool whose worker died is replaced and the runs in flight run again."""
    import concurrent.futures as cf
    import multiprocessing as mp

    # spawn: a clean interpreter per worker (forking a process whose OpenMP pool is running is unsafe)
    ctx = mp.get_context("spawn")
    attempts = [1] * len(tasks)
    todo = list(range(len(tasks)))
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
                            raise stopped(_describe(exc), attempts[i]) from exc
                        attempts[i] += 1
                        counts["retried"] += len(tasks[i]["runs"])
                        if broken:
                            todo.append(i)  # to a new pool, once every task in flight has come back
                        else:
                            _submit(pool, live, tasks, i)
                        continue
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
    client = _connect(scheduler) if own else scheduler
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


# =========================================================================== accuracy check
def check_sample(
    base,
    path,
    n: int = 5,
    *,
    scenario: str | None = None,
    seed: int = 0,
    rtol: float = 1e-11,
    atol: float = 1e-13,
    tolerance: float = 1e-6,
    keys: Sequence[str] | None = None,
) -> AccuracyCheck:
    """Re-run a sample of a sweep's rows with scipy's DOP853 at tight tolerances and compare.

    Parameters
    ----------
    base, scenario
        The sweep's base scenario (as for :func:`sweep`).
    path : path
        The sweep file.
    n : int
        How many rows (drawn with ``seed`` among the rows that did not fail
        to build).
    rtol, atol : float
        Tolerances of the reference solution.
    tolerance : float
        Largest accepted ``|row − reference|`` of the final and maximum
        output errors (relative to ``max(1, |reference|)``).
    keys : sequence of str, optional
        Check these run keys instead of a random sample.

    Returns
    -------
    AccuracyCheck

    Examples
    --------
    >>> print(check_sample("paper_quadrotor", "sweep.csv", n=3, scenario="two_level"))   # doctest: +SKIP
    """
    from .errors import SingularityError

    base = _resolve_base(base, scenario)
    rows = _read_rows(path)
    fp = _base_fingerprint(base)
    usable = [r for r in rows if r["status"] != "error"]
    if keys is None:
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(usable), size=min(n, len(usable)), replace=False) if usable else []
        sel = [usable[int(i)] for i in sorted(pick)]
    else:
        want = set(keys)
        sel = [r for r in usable if r["run_key"] in want]
    dev_f = dev_m = 0.0
    agree = True
    cache: dict = {}
    for row in sel:
        p = row["params"]
        if run_key(fp, p) != row["run_key"]:
            raise ValueError(f"run {row['run_key']} of {path} does not come from this base scenario ({base.name})")
        design, run = _split(p)
        sc = base.with_changes(**_design_changes(design)) if design else base
        built = sc.build(cache)
        try:
            ref = built.run(x0=_x0_for(run, built), noise=_noise_for(run, built.simulate_kwargs["noise"]),
                            method="DOP853", rtol=rtol, atol=atol)  # fmt: skip
        except SingularityError:
            agree &= row["status"] == "singular"
            continue
        agree &= ref.status.value == row["status"]
        if ref.ok and row["status"] == "ok":
            dev_f = max(dev_f, abs(float(row["final_error"]) - ref.final_output_error)
                        / max(1.0, abs(ref.final_output_error)))  # fmt: skip
            dev_m = max(dev_m, abs(float(row["max_error"]) - ref.max_output_error)
                        / max(1.0, abs(ref.max_output_error)))  # fmt: skip
    passed = bool(agree and dev_f <= tolerance and dev_m <= tolerance)
    return AccuracyCheck(tuple(r["run_key"] for r in sel), dev_f, dev_m, bool(agree), tolerance, passed,
                         f"scipy DOP853 (rtol {rtol:g}, atol {atol:g})")  # fmt: skip


# =========================================================================== plots
_FAIL_STYLE = {"diverged": ("x", "tab:red"), "singular": ("^", "tab:purple"), "error": ("s", "black")}


def plot_sweep(path, out_png=None, *, x: str = "decay", y: str = "noise_magnitude", color: str = "max_error",
               title: str | None = None):  # fmt: skip
    """Stability map and error distribution of a sweep file.

    Left: a map over ``x`` × ``y`` (default λ × noise magnitude); each cell's
    colour is the worst ``color`` (default the maximum output error) over the
    runs in it (seeds, ...), log scale; cells where a run failed are marked
    by the failure kind (diverged, singular, error).  Right: the distribution
    of the maximum error relative to bound (7) for the runs that finished
    (≤ 1: the bound held), with the count of each status.

    Parameters
    ----------
    path : path
        A sweep file (CSV).
    out_png : path, optional
        Where to save the figure.
    x, y : str
        Columns of the map; a missing or constant ``y`` gives a one-row map.
    color : str
        Numeric column coloured on the map.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> fig = plot_sweep("sweep.csv", "sweep.png")            # doctest: +SKIP
    """
    import matplotlib

    if out_png is not None and matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
        try:
            import matplotlib.pyplot as plt_

            plt_.switch_backend("Agg")
        except Exception:  # pragma: no cover
            pass
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    df = load_sweep(path)
    if df.empty:
        raise ValueError(f"{path} holds no runs yet; run the sweep first")
    for col in (x, color):
        if col not in df.columns:
            raise ValueError(f"{path} has no column {col!r}; columns: {', '.join(df.columns)}")
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.5))
    has_y = y in df.columns and df[y].nunique(dropna=False) > 1
    xs = df[x]
    ys = df[y] if has_y else np.zeros(len(df))
    xv = sorted(set(xs.tolist()), key=_sort_key)
    yv = sorted(set(list(ys)), key=_sort_key)
    xi = {v: i for i, v in enumerate(xv)}
    yi = {v: i for i, v in enumerate(yv)}
    val = np.full((len(yv), len(xv)), np.nan)
    fail: dict[tuple[int, int], str] = {}
    for (_, row), yy in zip(df.iterrows(), ys):
        i, j = yi[yy], xi[row[x]]
        st = row["status"]
        if st != "ok":
            prev = fail.get((i, j))
            order = {"error": 3, "diverged": 2, "singular": 1}
            if prev is None or order.get(st, 0) > order.get(prev, 0):
                fail[(i, j)] = st
            continue
        c = row[color]
        if c == c and (val[i, j] != val[i, j] or c > val[i, j]):
            val[i, j] = c
    pos = val[np.isfinite(val) & (val > 0)]
    norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.0001)) if pos.size else None
    im = ax0.imshow(np.where(val > 0, val, np.nan), origin="lower", aspect="auto", cmap="viridis", norm=norm)
    if pos.size:
        fig.colorbar(im, ax=ax0, label=f"worst {color} (runs that finished)")
    seen = set()
    for (i, j), st in fail.items():
        mk, col = _FAIL_STYLE.get(st, ("o", "gray"))
        ax0.scatter([j], [i], marker=mk, color=col, s=80, label=st if st not in seen else None, zorder=3)
        seen.add(st)
    if seen:
        ax0.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=len(seen), fontsize=8,
                   title="a run in the cell failed", title_fontsize=8, frameon=False)  # fmt: skip
    ax0.set_xticks(range(len(xv)))
    ax0.set_xticklabels([_label(v) for v in xv], rotation=45 if len(xv) > 8 else 0, fontsize=8)
    ax0.set_yticks(range(len(yv)))
    ax0.set_yticklabels([_label(v) for v in yv] if has_y else [""], fontsize=8)
    ax0.set_xlabel("λ" if x == "decay" else x)
    ax0.set_ylabel(y if has_y else "")
    ax0.set_title("stability map")
    okr = df[df["status"] == "ok"]
    ratio = (okr["max_error"] / okr["bound"]).to_numpy(dtype=float) if "bound" in okr else np.array([])
    ratio = ratio[np.isfinite(ratio)]
    counts = df["status"].value_counts().to_dict()
    label = ", ".join(f"{k}: {counts[k]}" for k in _statuses() if k in counts)
    if ratio.size:
        ax1.hist(ratio, bins=min(50, max(5, ratio.size // 5)), color="tab:blue", alpha=0.8)
        ax1.axvline(1.0, color="tab:red", ls="--", label="bound (7)")
        ax1.legend(fontsize=8)
    ax1.set_xlabel("max ‖y − η‖ / bound (7)")
    ax1.set_ylabel("runs")
    ax1.set_title(f"error distribution ({label})", fontsize=10)
    fig.suptitle(title or f"sweep {Path(path).name}: {len(df)} runs")
    fig.tight_layout()
    if out_png is not None:
        fig.savefig(out_png, dpi=110)
    return fig


def _sort_key(v):
    if isinstance(v, (int, float, np.integer, np.floating)) and not (isinstance(v, float) and math.isnan(v)):
        return (0, float(v), "")
    return (1, 0.0, str(v))


def _label(v) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{v:g}"
    return str(v)


# =========================================================================== command line
def _parse_value(text: str):
    t = text.strip()
    if t.lower() in ("none", "null"):
        return None
    try:
        return json.loads(t)
    except ValueError:
        return t


def parse_grid(items: Sequence[str], *, max_runs: int | None = MAX_RUNS) -> dict[str, list]:
    """``["decay=1,3,5", "noise_magnitude=0:0.7:8", "K=synthesize"]`` -> a grid mapping.

    ``KEY=V1,V2,...`` lists values (numbers, words, or JSON such as
    ``[[...]]``); ``KEY=LO:HI:N`` gives N evenly spaced numbers; ``KEY=[...]``
    is a JSON list.  An ``N`` above ``max_runs`` (default :data:`MAX_RUNS`;
    None: no limit) is refused before a value is made.

    Raises
    ------
    ValueError
        A malformed item, or a range of more than ``max_runs`` values.

    Examples
    --------
    >>> parse_grid(["decay=1,3", "noise_magnitude=0:0.2:3", "noise_kind=uniform"])
    {'decay': [1, 3], 'noise_magnitude': [0.0, 0.1, 0.2], 'noise_kind': ['uniform']}
    """
    grid: dict[str, list] = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,... (e.g. decay=1,3,5 or noise_magnitude=0:0.7:8)")
        key, text = item.split("=", 1)
        key, text = key.strip(), text.strip()
        if not key or not text:
            raise ValueError(f"--grid {item!r}: expected KEY=V1,V2,... with a name and at least one value")
        parts = text.split(":")
        if len(parts) == 3 and all(_is_num(_parse_value(q)) for q in parts):
            lo, hi, num = (_parse_value(q) for q in parts)
            if not (isinstance(num, int) and not isinstance(num, bool) and num >= 1):
                raise ValueError(f"--grid {item!r}: LO:HI:N needs an integer N >= 1")
            if max_runs is not None and num > max_runs:
                raise ValueError(
                    f"--grid {item!r}: N = {num:,} values, more than the {max_runs:,} runs a sweep may have "
                    f"(--max-runs); give a smaller N, or split the range into {-(-num // max_runs)} sweeps over "
                    f"consecutive parts of [{lo}, {hi}], each with N <= {max_runs:,} (they may append to the same "
                    f"file in turn)"
                )
            vals = [float(v) for v in np.linspace(lo, hi, num)]
        elif text.startswith("["):
            vals = _parse_value(text)
            if not isinstance(vals, list):
                raise ValueError(f"--grid {item!r}: not a JSON list")
        else:
            vals = [_parse_value(v) for v in _split_top(text)]
        grid.setdefault(key, []).extend(vals)
    return grid


def _split_top(text: str) -> list[str]:
    """Split on commas outside brackets and braces."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [s for s in out if s.strip()]


def _read_grid_file(path) -> Mapping:
    """The mapping of a ``--grid-file``; an unreadable or malformed file is a ``ValueError`` naming it."""
    import yaml

    try:
        _check_regular_input(Path(path), "grid file")
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"cannot read the grid file {path} (--grid-file): not UTF-8 text ({exc.reason}); "
                         f"give a YAML or JSON mapping parameter -> list of values") from None  # fmt: skip
    except OSError as exc:
        raise ValueError(f"cannot read the grid file {path} (--grid-file): {exc.strerror or exc}; check that "
                         f"path (a YAML or JSON mapping parameter -> list of values)") from None  # fmt: skip
    try:
        extra = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"the grid file {path} (--grid-file) is not valid YAML ({exc}); fix the grid file") from None
    if not isinstance(extra, Mapping):
        raise ValueError(f"the grid file {path} (--grid-file): expected a mapping parameter -> list of values, "
                         f"got {type(extra).__name__}")  # fmt: skip
    return extra


def _check_regular_input(path: Path, what: str) -> None:
    """A file to read must be a regular file: a device such as /dev/zero would be read forever."""
    try:
        st = os.stat(path)
    except OSError:
        return  # reading it raises the real cause
    if not stat.S_ISREG(st.st_mode):
        raise OSError(errno.EINVAL, f"not a regular file (a folder, device or FIFO): give the {what}", str(path))


def _oserror_message(exc: OSError, out) -> str:
    """The CLI's text of an ``OSError``: the sweep-file hint only for errors about the sweep file itself."""
    where = f" ({exc.filename})" if exc.filename else ""
    text = f"{exc.strerror or exc}{where}"
    if exc.filename is not None and out is not None:
        try:
            target = Path(os.path.abspath(os.fsdecode(exc.filename)))
            outp = Path(os.path.abspath(os.fspath(out)))
        except (TypeError, ValueError):  # pragma: no cover - a filename that is no path
            target = outp = None
        if target is not None and (target == outp or target in outp.parents
                                   or target.parent == outp.parent and target.name.startswith(outp.name)):  # fmt: skip
            return f"cannot write the sweep file {out}: {text}; check the path and its permissions (-o names " \
                   f"the sweep file)"  # fmt: skip
    return f"{text} (not the sweep file {out}, which was left unchanged); fix that cause and run the same command again"


def add_sweep_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat sweep`` to ``parser`` (see :func:`cli_sweep`)."""
    parser.add_argument("file", help="scenario file (YAML), or the name of a shipped one (e.g. paper_quadrotor)")
    parser.add_argument("--scenario", "-s", default=None, metavar="NAME",
                        help="the scenario to vary (needed when the file holds several)")  # fmt: skip
    parser.add_argument("--grid", "-g", action="append", default=[], metavar="KEY=VALUES",
                        help="a swept parameter: KEY=V1,V2,... or KEY=LO:HI:N (repeatable), e.g. "
                             "--grid decay=1,3,5 --grid noise_kind=uniform --grid noise_magnitude=0:0.7:8")  # fmt: skip
    parser.add_argument("--grid-file", default=None, metavar="GRID.yaml",
                        help="a YAML/JSON mapping parameter -> list of values (merged with --grid)")  # fmt: skip
    parser.add_argument("--samples", type=int, default=None, metavar="N",
                        help="draw N random runs from the grid instead of the full product")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0, help="seed of --samples (default 0)")
    parser.add_argument("--out", "-o", default="sweep.csv", help="the sweep file (CSV; default sweep.csv)")
    parser.add_argument("--executor", choices=["auto", "batch", "processes", "dask"], default="auto",
                        help="where runs execute (default auto: batch here, processes for large sweeps, "
                             "dask with --scheduler)")  # fmt: skip
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="a Dask scheduler address")
    parser.add_argument("--workers", type=int, default=None, help="worker processes for --executor processes")
    parser.add_argument("--chunk-size", type=int, default=None, help="runs per batch task")
    parser.add_argument("--retries", type=int, default=DEFAULT_RETRIES, metavar="N",
                        help="extra attempts of runs that failed for a reason outside them: a dead worker, a "
                             f"permission or disk error, ... (default {DEFAULT_RETRIES}); never written as "
                             "rows")  # fmt: skip
    parser.add_argument("--repair", action="store_true",
                        help="rewrite an output file with malformed rows without them (atomically) and run "
                             "them again, instead of refusing it")  # fmt: skip
    parser.add_argument("--max-runs", type=int, default=MAX_RUNS, metavar="N",
                        help=f"refuse a sweep of more than N runs before building it (default {MAX_RUNS:,}); "
                             "split a larger one into several sweeps")  # fmt: skip
    from .scenario import add_allow_import_argument

    add_allow_import_argument(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    return parser


def cli_sweep(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat sweep FILE [--scenario NAME] --grid KEY=VALUES ... [--samples N] [--out sweep.csv]
    [--executor ...] [--scheduler tcp://...] [--retries N] [--repair] [--allow-import]``.

    Returns 0 when the sweep completed (failed runs are rows, not errors);
    2 for a bad grid, scenario or output file (the file is left unchanged);
    1 when another sweep holds the file, or runs kept failing for a reason
    outside them (a dead worker, a permission or disk error) — the rows that
    finished are kept; 130 after Ctrl-C, with the rows that finished kept.
    Each error prints its cause and how to go on, never a traceback.

    Examples
    --------
    >>> cli_sweep(["paper_quadrotor", "-s", "two_level", "--grid", "decay=1,3,5", "--out", "s.csv"])  # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_sweep_arguments(argparse.ArgumentParser(prog="hierflat sweep", description="robustness sweep"))
        args = parser.parse_args(None if args is None else list(args))
    from .scenario import ScenarioError

    def fail(msg: str, code: int) -> int:
        print(f"hierflat sweep: error: {msg}", file=sys.stderr, flush=True)
        return code

    try:
        import yaml

        yaml_error: type | tuple = yaml.YAMLError
    except ImportError:  # pragma: no cover - PyYAML is a dependency
        yaml_error = ()
    max_runs = getattr(args, "max_runs", MAX_RUNS)
    try:
        grid = parse_grid(args.grid, max_runs=max_runs)
        if args.grid_file:
            for k, v in _read_grid_file(args.grid_file).items():
                grid.setdefault(k, []).extend(v if isinstance(v, list) else [v])
        res = sweep(args.file, grid or None, args.samples, out=args.out, scenario=args.scenario,
                    executor=args.executor, scheduler=args.scheduler, workers=args.workers,
                    progress=not args.quiet, seed=args.seed, chunk_size=args.chunk_size,
                    retries=getattr(args, "retries", DEFAULT_RETRIES), repair=getattr(args, "repair", False),
                    allow_import=getattr(args, "allow_import", False), max_runs=max_runs)  # fmt: skip
    except KeyboardInterrupt as exc:
        msg = str(exc) if isinstance(exc, SweepInterrupted) else "sweep interrupted; run the same command to resume"
        print(f"hierflat sweep: {msg}", file=sys.stderr, flush=True)
        return 130
    except (SweepLockedError, SweepInfrastructureError, SweepSchedulerError) as exc:  # before OSError: the last is one
        return fail(str(exc), 1)
    except (ValueError, ScenarioError) as exc:  # SweepFileError included: the file is unchanged
        return fail(str(exc), 2)
    except yaml_error as exc:
        return fail(f"the grid file {args.grid_file} is not valid YAML ({exc}); fix the grid file", 2)
    except OSError as exc:
        return fail(_oserror_message(exc, args.out), 1 if isinstance(exc, PermissionError) else 2)
    print(res)
    return 0


def add_plot_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the arguments of ``hierflat plot`` to ``parser`` (see :func:`cli_plot`)."""
    parser.add_argument("file", help="a sweep file (CSV) written by hierflat sweep")
    parser.add_argument("--out", "-o", default=None, help="the figure (PNG; default: FILE with .png)")
    parser.add_argument("--x", default="decay", help="column on the map's x axis (default decay)")
    parser.add_argument("--y", default="noise_magnitude", help="column on the map's y axis (default noise_magnitude)")
    parser.add_argument("--color", default="max_error", help="column coloured on the map (default max_error)")
    return parser


def cli_plot(args: argparse.Namespace | Sequence[str] | None = None) -> int:
    """``hierflat plot sweep.csv [--out sweep.png] [--x decay] [--y noise_magnitude] [--color max_error]``.

    Returns 0 on success, 2 when the file cannot be plotted.

    Examples
    --------
    >>> cli_plot(["sweep.csv", "--out", "sweep.png"])     # doctest: +SKIP
    0
    """
    if args is None or not isinstance(args, argparse.Namespace):
        parser = add_plot_arguments(argparse.ArgumentParser(prog="hierflat plot", description="plot a sweep file"))
        args = parser.parse_args(None if args is None else list(args))
    out = args.out or str(Path(args.file).with_suffix(".png"))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plot_sweep(args.file, out, x=args.x, y=args.y, color=args.color)
        plt.close(fig)
    except OSError as exc:
        where = exc.filename or args.file
        if str(where) == str(out):
            fix = f"write the figure into a folder that exists and that you can write (-o/--out; now {out})"
        else:
            fix = f"check that the sweep file {args.file} exists and is readable"
        print(f"hierflat plot: error: cannot use {where}: {exc.strerror or exc}\n  fix: {fix}", file=sys.stderr)
        return 2
    except (ValueError, KeyError) as exc:
        print(
            f"hierflat plot: error: {exc}\n  fix: plot a file written by 'hierflat sweep' (--x/--y/--color name "
            f"its columns)",
            file=sys.stderr,
        )
        return 2
    print(f"wrote {out}")
    return 0
