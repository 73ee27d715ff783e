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

A controller of your own
------------------------
``sweep(base, grid, controller=factory, ...)`` runs, instead of the
scenario's hierarchy, the controller ``factory(built)`` returns for each
design (``built``: its :class:`~hierflat.scenario.BuiltScenario`), any
object following :mod:`hierflat.sim.protocol`.  Its runs go through
:func:`hierflat.simulate` one at a time (not the compiled batch), on the
plant's own states; their rows have the same columns, with ``bound`` NaN,
``bound_held`` False and ``architecture`` the controller's class name.  The
factory must be a function or class at the top level of a module, so that
worker processes and Dask workers can import it (a lambda or closure is
refused before anything runs); its qualified name is part of the run keys.
On the command line: ``hierflat sweep FILE --controller package.module:function
--allow-import``.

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
    (default: the base scenario's, else 100) with seed ``seed``; or the kind
    of a model registered with :func:`hierflat.noise.register_noise`
    (``noise_magnitude`` sets its ``magnitude_parameter``, its other
    parameters are the base scenario's when it has that kind).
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
default 100 per unit time, at least 101).  A scenario with ``obstacles`` adds ``min_distance``
(each run's closest approach), ``certified_clearance`` and ``within_margin`` (for a
``reach_avoid`` plan) and ``touched``; its runs go one at a time.  A scenario with a ``robust`` field (a certified
bound on the true plant, :mod:`hierflat.robust`) adds ``robust_bound``,
``robust_held`` (the run finished, stayed in the region and under its bound),
``robust_region_held`` (the bound's assumption) and ``robust_error`` (what
stopped the bound: a start outside the region, a noise too large to certify);
its runs are integrated one at a time, and each noise bound's certificate is
computed once per design.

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

The package
-----------
One module per part: :mod:`~hierflat.sweeps.grid` (grids and run keys),
:mod:`~hierflat.sweeps.runs` (running one design's runs), :mod:`~hierflat.sweeps.rows`
(rows and CSV cells), :mod:`~hierflat.sweeps.store` (the file: checks, lock, appends,
repair), :mod:`~hierflat.sweeps.executors` and :mod:`~hierflat.sweeps.workers` (where
runs execute), :mod:`~hierflat.sweeps.failures` (what is not a result),
:mod:`~hierflat.sweeps.runner` (:func:`sweep`), :mod:`~hierflat.sweeps.accuracy`,
:mod:`~hierflat.sweeps.plot` and :mod:`~hierflat.sweeps.command_line`.  The names below
are importable from ``hierflat.sweeps``.
"""

from __future__ import annotations

from .accuracy import AccuracyCheck, check_sample
from .command_line import _oserror_message as _oserror_message  # tested in test_sweeps_robust
from .command_line import add_plot_arguments, add_sweep_arguments, cli_plot, cli_sweep, parse_grid
from .errors import (
    SweepFileError,
    SweepInfrastructureError,
    SweepInterrupted,
    SweepLockedError,
    SweepSchedulerError,
)
from .failures import INFRASTRUCTURE_ERRORS as INFRASTRUCTURE_ERRORS
from .failures import _is_infrastructure as _is_infrastructure  # tested in test_sweeps_robust
from .grid import MAX_RUNS, expand_grid, run_key
from .plot import plot_sweep
from .results import SweepResult
from .runner import AUTO_BATCH_LIMIT as AUTO_BATCH_LIMIT
from .runner import DEFAULT_RETRIES as DEFAULT_RETRIES
from .runner import sweep
from .store import _Sheet as _Sheet  # tested in test_sweeps and test_sweeps_robust
from .store import load_sweep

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

# the public classes say they are hierflat.sweeps' (messages, pickles and documentation name them so)
for _cls in (SweepResult, AccuracyCheck, SweepInterrupted, SweepInfrastructureError, SweepFileError,
             SweepLockedError, SweepSchedulerError):  # fmt: skip
    _cls.__module__ = __name__
del _cls
