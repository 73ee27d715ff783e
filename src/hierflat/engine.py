"""The compiled closed-loop engine: generated kernels + an explicit Runge–Kutta pair (Tsitouras 5(4) by default).

For a (design linearization, plant, layout) structure this module generates
one Python module containing

* scalar kernels for the plant's dynamics and outputs, and one kernel for the
  design's T(x) together with its input map ([det D, D, adj D, adj D·L_f^r h]),
  so that the trigonometry they share is computed once (common subexpressions
  shared by :func:`sympy.cse`);
* the closed loop of Figs. 1 and 2 (abstract system from a polynomial plan,
  interface (4), flat reference system and tracking loop (12), auxiliary
  loops, compensator of the prolongation, input map), written once in
  ``_LOOP`` below with the model's dimensions as constants and every
  per-run number (K, R, P, Q, plan coefficients, gains, disturbance, ...) in
  one flat parameter vector;
* an adaptive Runge–Kutta pair (Tsitouras or Dormand–Prince 5(4)) with error control and
  continuous (dense) output, which restarts at the sample instants of the
  measurement noise and never returns to Python inside a run; at every
  output time it evaluates the run's figures of merit on the fly
  (‖y − η‖, ‖y_d − η‖, ‖y − y_d‖, peak |w_j| and |x_i|);
* the run loop ``_run``, compiled once and called for a single run and, with
  the GIL released, from several threads for a batch (:func:`simulate_batch`).

Where a C compiler is installed the module's text is translated to C99 and
built by it in a few seconds (:mod:`hierflat.sim.native`; the results equal
numba's to the bit); otherwise, or with ``HIERFLAT_JIT=numba``, the module is
compiled with numba.  Either build is written to a cache folder keyed on a
hash of its source (``$HIERFLAT_CACHE_DIR``, default ``~/.cache/hierflat``),
so compilation is paid once per model across processes.  The cache is
treated as code (:mod:`hierflat._cache`): its folders are private (0700,
owned by the user, else refused with a warning and an in-memory compile),
modules run from their verified source text, never from bytecode, numba's
files are checked before they are unpickled, a C library is opened only with
the SHA-256 recorded at its build, and a corrupt entry is named,
removed and rebuilt.  The generated code
is deterministic: the cache never changes results, and a run gives the same
numbers alone, in a batch, or on another worker.

:func:`simulate_batch` is the public entry point for many runs;
:func:`hierflat.simulation.simulate` uses the same kernels for one run.
"""

from __future__ import annotations

from .sim.batch import BatchResult, RunSpec, simulate_batch
from .sim.kernels import (
    COMPILED_INTEGRATORS,
    DEFAULT_INTEGRATOR,
    INTEGRATOR_NAMES,
    STATS_INFO,
    STATUS_CODES,
    SUPPORTED,
    ClosedLoopKernels,
    cache_dir,
    check_integrator,
    kernels_for,
    model_parameters,
    plan_polynomial,
    run_single,
    split_at_plan_end,
    structure_key,
    unsupported_reason,
)

__all__ = [
    "ClosedLoopKernels",
    "RunSpec",
    "BatchResult",
    "simulate_batch",
    "kernels_for",
    "structure_key",
    "cache_dir",
    "plan_polynomial",
    "run_single",
    "unsupported_reason",
    "check_integrator",
    "split_at_plan_end",
    "model_parameters",
    "SUPPORTED",
    "STATUS_CODES",
    "COMPILED_INTEGRATORS",
    "DEFAULT_INTEGRATOR",
    "INTEGRATOR_NAMES",
    "STATS_INFO",
]
